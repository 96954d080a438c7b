"""Figures of a sweep (matplotlib, Agg): heat maps over two varied quantities, curves over one, workspace maps.

* grid over >= 2 quantities: a heat map per figure over the first two
  dimensions, the worst (smallest) rate over the other dimensions;
* grid over 1 quantity: curves;
* poses: a workspace map, each pose a point in the two joint coordinates that vary most, coloured by its rate
  (worst over the other dimensions);
* quasi-random sample: a scatter over the first two varied quantities.

Configurations without a rate are drawn in grey.
"""

from __future__ import annotations

import os

import numpy as np
import xarray as xr

__all__ = ["plot_sweep"]


def _figures(ds):
    return [f for f in ("true_local_rate", "certified_rate", "proven_rate") if np.isfinite(ds[f].values).any()]


def _worst(da: xr.DataArray, keep) -> xr.DataArray:
    other = [d for d in da.dims if d not in keep]
    return da.min(dim=other, skipna=False) if other else da


def plot_sweep(ds: xr.Dataset, out: str) -> list:
    """Write ``sweep_<figure>.png`` (grid, sample) or ``workspace_<figure>.png`` (poses) to ``out``; return the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for f in _figures(ds):
        fig, ax = plt.subplots(figsize=(5.5, 4.2))
        if "pose" in ds.dims:
            stem = "workspace"
            _workspace(ds, f, ax)
        elif "sample" in ds.dims:
            stem = "sweep"
            _scatter(ds, f, ax)
        elif len(ds[f].dims) >= 2:
            stem = "sweep"
            _heat(ds, f, ax)
        else:
            stem = "sweep"
            _curve(ds, f, ax)
        path = os.path.join(out, f"{stem}_{f}.png")
        fig.savefig(path, dpi=120, bbox_inches="tight")
        plt.close(fig)
        paths.append(path)
    return paths


def _label(f):
    return f.replace("_", " ") + " (1/s)"


def _heat(ds, f, ax):
    dx, dy = ds[f].dims[:2]
    da = _worst(ds[f], (dx, dy)).transpose(dx, dy)
    x, y = ds[dx].values, ds[dy].values
    import matplotlib

    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="0.75")
    m = ax.pcolormesh(x, y, np.ma.masked_invalid(da.values.T), shading="nearest", cmap=cmap)
    ax.figure.colorbar(m, ax=ax, label=_label(f))
    ax.set_xlabel(dx)
    ax.set_ylabel(dy)
    rest = [d for d in ds[f].dims if d not in (dx, dy)]
    ax.set_title(f + (f", worst over {', '.join(rest)}" if rest else ""), fontsize=9)


def _curve(ds, f, ax):
    (d,) = ds[f].dims
    ax.plot(ds[d].values, ds[f].values, "o-", label=f.replace("_", " "))
    for g in ("true_local_rate", "certified_rate", "proven_rate"):
        if g != f and np.isfinite(ds[g].values).any():
            ax.plot(ds[d].values, ds[g].values, ".--", lw=0.8, label=g.replace("_", " "))
    ax.set_xlabel(d)
    ax.set_ylabel("rate (1/s)")
    ax.legend(fontsize=8)
    ax.set_title(f, fontsize=9)


def _scatter_on(ax, x, y, c, f, xlabel, ylabel):
    bad = ~np.isfinite(c)
    ax.scatter(x[bad], y[bad], c="0.75", s=14, marker="x", label="no rate")
    m = ax.scatter(x[~bad], y[~bad], c=c[~bad], s=18, cmap="viridis")
    ax.figure.colorbar(m, ax=ax, label=_label(f))
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)


def _scatter(ds, f, ax):
    names = [c for c in ds.coords if c != "sample"]
    x = ds[names[0]].values
    y = ds[names[1]].values if len(names) > 1 else ds[f].values
    _scatter_on(ax, x, y, ds[f].values, f, names[0], names[1] if len(names) > 1 else _label(f))
    ax.set_title(f"{f} (quasi-random sample)", fontsize=9)


def _workspace(ds, f, ax):
    qs = [c for c in ds.coords if c != "pose" and ds[c].dims == ("pose",)]
    P = np.stack([ds[q].values for q in qs], axis=1)
    spread = np.ptp(P, axis=0)
    order = np.argsort(-spread, kind="stable")
    i = order[0]
    j = order[1] if len(order) > 1 else None
    c = _worst(ds[f], ("pose",)).values
    y = P[:, j] if j is not None else c
    _scatter_on(ax, P[:, i], y, c, f, qs[i] + " (rad)", (qs[j] + " (rad)") if j is not None else _label(f))
    ax.set_title(f"{f} over the poses (joint space)", fontsize=9)
