"""The sweep's labelled result: an xarray Dataset, its netCDF / Zarr file and the flat ``sweep.csv``."""

from __future__ import annotations

import csv
import json
import os
from typing import TYPE_CHECKING

import numpy as np

from .._errors import InputError
from ._evaluate import FIGURES
from ._plan import Plan

if TYPE_CHECKING:  # xarray costs about 0.4 s to import: only sweeps load it
    import xarray as xr

__all__ = ["assemble", "write_csv", "write_dataset", "FORMATS"]

#: Output formats of the dataset.
FORMATS = ("netcdf", "zarr")

_LONG = {
    "true_local_rate": "true local rate -max Re(lambda) of the closed-loop Jacobian at (q*, 0)",
    "certified_rate": "sampled certified rate (pbctune.certify, best valid certificate)",
    "proven_rate": "rigorously proven rate (certify(..., prove=True))",
}
_STRINGS = ("status", "reason", "proof_status")


def assemble(plan: Plan, results: dict, attrs: dict) -> xr.Dataset:
    """The Dataset of a finished sweep.

    Parameters
    ----------
    plan : Plan
    results : dict
        ``{batch id: result of evaluate_batch}``, every batch of the plan.
    attrs : dict
        Attributes (model, gains, region, version, inputs); non-scalar values are stored as JSON text.
    """
    import xarray as xr

    k = plan.size
    flat = {f: np.full(k, np.nan) for f in FIGURES}
    flat.update({s: np.empty(k, dtype=object) for s in _STRINGS})
    for res in results.values():
        idx = np.asarray(res["index"], dtype=int)
        for f in FIGURES:
            flat[f][idx] = np.asarray(res[f], dtype=np.float64)
        for s in _STRINGS:
            flat[s][idx] = np.asarray(res[s], dtype=object)
    dims = plan.dims
    data = {}
    for f in FIGURES:
        data[f] = (dims, flat[f].reshape(plan.shape), {"units": "1/s", "long_name": _LONG[f]})
    for s in _STRINGS:
        data[s] = (dims, flat[s].reshape(plan.shape))
    coords = {}
    if plan.mode == "sample":
        for v in plan.varies:
            coords[v.name] = (("sample",), plan.columns[v.name])
        coords["sample"] = np.arange(k)
    else:
        for v in plan.varies:
            coords[v.name] = v.values
        if plan.poses is not None:
            poses = np.asarray(plan.poses)
            coords["pose"] = np.arange(len(poses))
            for j, q in enumerate(_pose_columns(plan)):
                coords[q] = (("pose",), poses[:, j])
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update({key: _attr(v) for key, v in attrs.items()})
    return ds


def _attr(v):
    if isinstance(v, (str, int, float)) and not isinstance(v, bool):
        return v
    if isinstance(v, bool):
        return int(v)
    return json.dumps(v, default=lambda o: np.asarray(o).tolist())


def _pose_columns(plan: Plan) -> list:
    return [c for c in plan.columns if c not in {v.name for v in plan.varies} and c != "pose"]


def csv_columns(plan: Plan) -> list:
    """Columns of ``sweep.csv``: the varied quantities as named in --vary (poses: ``pose, q1..qn``), then the figures."""
    cols = []
    if plan.poses is not None:
        cols += ["pose"] + _pose_columns(plan)
    cols += [v.name for v in plan.varies]
    return cols + list(FIGURES) + ["status", "reason"]


def write_csv(plan: Plan, ds: xr.Dataset, path: str) -> str:
    """One row per configuration (C order of the dimensions); NaN as empty cells."""
    cols = csv_columns(plan)
    flat = {f: ds[f].values.reshape(-1) for f in list(FIGURES) + ["status", "reason"]}
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for i in range(plan.size):
            row = []
            for c in cols:
                v = plan.columns[c][i] if c in plan.columns else flat[c][i]
                if isinstance(v, (float, np.floating)):
                    row.append("" if not np.isfinite(v) else repr(float(v)))
                elif isinstance(v, (int, np.integer)):
                    row.append(str(int(v)))
                else:
                    row.append(str(v))
            w.writerow(row)
    return path


def write_dataset(ds: xr.Dataset, out: str, fmt: str) -> str:
    """``sweep.nc`` (netCDF 3 via scipy, no extra dependency) or ``sweep.zarr``.

    Raises
    ------
    InputError
        Unknown format.
    ImportError
        ``"zarr"`` without the zarr package (the message says how to install it).
    """
    if fmt == "netcdf":
        path = os.path.join(out, "sweep.nc")
        tmp = os.path.join(out, ".sweep-tmp.nc")
        ds.to_netcdf(tmp, engine="scipy")
        os.replace(tmp, path)
        return path
    if fmt == "zarr":
        try:
            import zarr  # pyright: ignore[reportMissingImports]  # noqa: F401 - optional dependency, may be absent
        except ImportError as exc:
            raise ImportError(
                "format 'zarr' needs the zarr package: pip install zarr (or write netCDF: --format netcdf)."
            ) from exc
        path = os.path.join(out, "sweep.zarr")
        ds.to_zarr(path, mode="w")
        return path
    raise InputError(f"format must be 'netcdf' or 'zarr'; got {fmt!r}.")
