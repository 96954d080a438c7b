"""Rate maps (Section 4): the true and certified rate along one gain, with the paper's guideline."""

from __future__ import annotations

import csv
import io
import json
import time
from dataclasses import dataclass, field

import numpy as np

from .._errors import CertificateError, GainError, MatchingError
from .._loop._spectra import _joint_rates, _modes
from .._util._json import jsonable
from .._util._progress import Progress
from ._certified import _CERT_KEYS, _REDUCED_CERTIFY, _cert_row, _certify_point
from ._gain_space import GainSpace, gain_space

__all__ = ["RateMap", "rate_map"]


@dataclass
class RateMap:
    """True local and certified rates over a grid of one or two gains (`rate_map`).

    Attributes
    ----------
    gains : tuple of str
        The varied gains (one or two).
    values : tuple of ndarray
        Their grid values.
    true_rate : ndarray
        ``-max Re lambda`` of the closed-loop Jacobian, shape (k,) or (k1, k2) (NaN where the gains are
        inadmissible).
    eigenvalues : ndarray (complex)
        All eigenvalues at each grid point, shape (..., 2n).
    joint_rates : ndarray
        Rate of the slowest mode dominated by each joint (``argmax |v_q|`` of its eigenvector), (..., n).
    joint_real : ndarray of bool
        Whether that mode is real (the joint is over- or critically damped).
    cert : dict of ndarray
        ``certified`` (best valid certificate), ``optimized``, ``sharp``, ``corrected`` and ``paper``
        ((13) as printed, **not a bound**, ERRATA E7); NaN where not computed.
    cert_mask : ndarray of bool
        Where a certificate was computed.
    cert_notes : dict
        Grid index -> reason, where certification failed.
    guideline : tuple of int
        Sign of the paper's guideline for each gain (`GUIDELINE`).
    base : dict
        The values of all gains at the design point.
    """

    space: GainSpace
    gains: tuple
    values: tuple
    true_rate: np.ndarray
    eigenvalues: np.ndarray
    joint_rates: np.ndarray
    joint_real: np.ndarray
    cert: dict
    cert_mask: np.ndarray
    cert_notes: dict
    guideline: tuple
    guideline_reasons: tuple
    base: dict
    invalid: dict = field(default_factory=dict)
    certify_settings: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)

    @property
    def ndim(self):
        return len(self.gains)

    # ------------------------------------------------------------- findings
    def guideline_misses(self):
        """Where moving the gain(s) in the guideline's direction lowers the true local rate.

        Returns
        -------
        ndarray of bool
            1-D: per grid interval (length k - 1), True where the rate falls from
            left to right against a ``+`` guideline (rises against ``-``). 2-D: per
            grid point, True where the directional derivative along the
            guideline direction is negative.
        """
        r = self.true_rate
        scale = np.nanmax(np.abs(r)) if np.any(np.isfinite(r)) else 1.0
        tol = 1e-9 * max(scale, 1e-300)
        if self.ndim == 1:
            s = self.guideline[0]
            return (s * np.diff(r) < -tol) if s else np.zeros(len(r) - 1, dtype=bool)
        g = np.array(self.guideline, dtype=float)
        if not np.any(g):
            return np.zeros(r.shape, dtype=bool)
        d0 = np.gradient(r, self.values[0], axis=0)
        d1 = np.gradient(r, self.values[1], axis=1)
        # directional derivative in normalized gain units (per relative change of each axis)
        w0 = g[0] * (self.values[0].max() - self.values[0].min())
        w1 = g[1] * (self.values[1].max() - self.values[1].min())
        dd = w0 * d0[...] + w1 * d1
        return dd < -tol * max(abs(w0), abs(w1))

    def findings(self) -> list:
        """Plain-language findings: maximum, where the guideline misses, the varied joint's slow mode."""
        out = []
        r = self.true_rate
        if not np.any(np.isfinite(r)):
            return ["no admissible gains on the grid"]
        if self.ndim == 1:
            name = self.gains[0]
            v = self.values[0]
            i = int(np.nanargmax(r))
            top = np.nonzero(np.isfinite(r) & (r >= r[i] * (1 - 1e-6)))[0]
            where = (
                f"{name} = {v[i]:.4g}"
                if len(top) == 1
                else f"{name} in [{v[top[0]]:.4g}, {v[top[-1]]:.4g}] (a plateau: another mode limits the rate)"
            )
            fin = np.nonzero(np.isfinite(r))[0]
            a0, a1 = fin[0], fin[-1]
            out.append(
                f"true local rate: {r[a0]:.4g} 1/s at {name} = {v[a0]:.4g}, maximum {r[i]:.4g} 1/s at "
                f"{where}, {r[a1]:.4g} 1/s at {name} = {v[a1]:.4g}"
            )
            if len(fin) < len(r):
                why = sorted(set(self.invalid.values()))
                out.append(f"{len(r) - len(fin)} grid points are inadmissible ({'; '.join(why)})")
            s = self.guideline[0]
            word = {1: "raising", -1: "lowering", 0: None}[s]
            if word:
                miss = self.guideline_misses()
                for a, b in _runs(miss):
                    lo, hi = v[a], v[b + 1]
                    r_from, r_to = (r[a], r[b + 1]) if s > 0 else (r[b + 1], r[a])
                    out.append(
                        f"guideline misses on {name} in [{lo:.4g}, {hi:.4g}]: {word} {name} there lowers the "
                        f"true rate ({r_from:.4g} -> {r_to:.4g} 1/s); the guideline (Section 4) says {word} "
                        "it raises the rate"
                    )
                if not miss.any():
                    out.append(f"on this range the true rate follows the guideline ({word} {name} never lowers it)")
            else:
                out.append(f"Section 4 states no direction for {name}: {self.guideline_reasons[0]}")
            j = _joint_of(self.space, name)
            if j is not None and self.joint_rates.shape[-1] > j:
                jr = self.joint_rates[:, j]
                real = self.joint_real[:, j]
                if np.any(np.isfinite(jr)):
                    k = int(np.nanargmax(jr))
                    f0, f1 = np.nonzero(np.isfinite(jr))[0][[0, -1]]
                    txt = (
                        f"joint {j + 1}'s slow mode: {jr[f0]:.4g} 1/s at {name} = {v[f0]:.4g}, peak {jr[k]:.4g} "
                        f"1/s at {name} = {v[k]:.4g}, {jr[f1]:.4g} 1/s at {name} = {v[f1]:.4g}"
                    )
                    if real.any() and not real.all():
                        c = int(np.argmax(real)) if not real[0] else int(np.argmax(~real))
                        txt += (
                            f"; it is {'real (overdamped)' if real[f1] else 'complex (underdamped)'} from "
                            f"{name} ~ {v[c]:.4g} on"
                        )
                    kind = self.space.kind_of(name)
                    if kind == "kp" and real[f1] and jr[f1] < jr[k]:
                        txt += f"; in the overdamped regime raising {name} lowers it (slow pole ~ K_I/K_P, ERRATA E10)"
                    out.append(txt)
        else:
            i, j = np.unravel_index(int(np.nanargmax(r)), r.shape)
            (n0, n1), (v0, v1) = self.gains, self.values
            out.append(
                f"true local rate: max {r[i, j]:.4g} 1/s at {n0} = {v0[i]:.4g}, {n1} = {v1[j]:.4g}; "
                f"min {np.nanmin(r):.4g} 1/s"
            )
            miss = self.guideline_misses()
            if any(self.guideline):
                frac = float(np.mean(miss[np.isfinite(r)]))
                out.append(
                    f"moving in the guideline's direction ({_dir_text(self.gains, self.guideline)}) lowers "
                    f"the true rate on {100 * frac:.1f} % of the grid"
                )
        c = self.cert["certified"]
        t = self.true_rate
        sel = self.cert_mask & np.isfinite(c) & np.isfinite(t) & (t > 0)
        if sel.any():
            ratio = c[sel] / t[sel]
            out.append(
                f"certified rate / true local rate at the {int(sel.sum())} certified points: "
                f"{100 * ratio.min():.2f} % to {100 * ratio.max():.2f} %"
            )
            pp = self.cert["paper"][sel]
            if np.any(np.isfinite(pp)) and np.any(pp > t[sel] * (1 + 1e-9)):
                out.append(
                    "the paper's (13) as printed exceeds the true local rate at "
                    f"{int(np.sum(pp > t[sel] * (1 + 1e-9)))} of them (it is not a bound, ERRATA E7)"
                )
        if self.cert_notes:
            out.append(f"{len(self.cert_notes)} grid points could not be certified (see cert_notes)")
        return out

    def summary(self) -> str:
        """Findings and a table of the grid (1-D) or its extremes (2-D)."""
        sp = self.space
        head = [
            f"Rate map of {', '.join(self.gains)} for {sp.description}",
            f"other gains: {_fmt_base(self.base, self.gains, sp)}",
            "guideline (Section 4): "
            + "; ".join(
                f"{g}: {'+' if s > 0 else '-' if s < 0 else 'no direction'}" for g, s in zip(self.gains, self.guideline)
            ),
        ]
        lines = head + ["findings:"] + [f"  - {f}" for f in self.findings()]
        if self.ndim == 1:
            lines.append(f"{self.gains[0]:>12s} {'true 1/s':>10s} {'certified':>10s} {'paper(13)':>10s}")
            c, p = self.cert["certified"], self.cert["paper"]
            for k, v in enumerate(self.values[0]):
                if self.cert_mask[k] or k in (0, len(self.values[0]) - 1) or k % max(1, len(self.values[0]) // 10) == 0:
                    lines.append(f"{v:12.5g} {self.true_rate[k]:10.5g} {c[k]:10.5g} {p[k]:10.5g}")
        return "\n".join(lines)

    def __str__(self):
        return self.summary()

    # ------------------------------------------------------------- data
    def to_dict(self) -> dict:
        """Plain-JSON description (grid, rates, findings)."""
        d = {
            "model": self.space.system.name,
            "controller": self.space.description,
            "gains": list(self.gains),
            "values": [v.tolist() for v in self.values],
            "base": self.base,
            "guideline": {
                g: {"sign": s, "reason": why} for g, s, why in zip(self.gains, self.guideline, self.guideline_reasons)
            },
            "true_local_rate": jsonable(np.asarray(self.true_rate, dtype=float)),
            "joint_rates": jsonable(np.asarray(self.joint_rates, dtype=float)),
            "joint_overdamped": self.joint_real.tolist(),
            "certified_mask": self.cert_mask.tolist(),
            "cert": {k: jsonable(np.asarray(v, dtype=float)) for k, v in self.cert.items()},
            "cert_notes": {str(k): v for k, v in self.cert_notes.items()},
            "guideline_misses": self.guideline_misses().tolist(),
            "findings": self.findings(),
            "certify_settings": jsonable(self.certify_settings),
            "timings_s": {k: round(v, 3) for k, v in self.timings.items()},
        }
        return d

    def to_json(self, path=None) -> str:
        """JSON text of `to_dict`.

        Parameters
        ----------
        path : str or path-like, optional
            Also write it there.

        Returns
        -------
        str
        """
        text = json.dumps(self.to_dict(), indent=2)
        if path is not None:
            with open(path, "w") as fh:
                fh.write(text + "\n")
        return text

    def to_csv(self, path=None) -> str:
        """One row per grid point: gain value(s), true rate, joint rates, certified rates (empty if not computed).

        Parameters
        ----------
        path : str or path-like, optional
            Also write it there.

        Returns
        -------
        str
            The CSV text (header first; NaN written as ``nan``).
        """
        buf = io.StringIO()
        w = csv.writer(buf)
        n = self.joint_rates.shape[-1]
        w.writerow(
            list(self.gains)
            + ["true_local_rate"]
            + [f"joint{i + 1}_slow_mode_rate" for i in range(n)]
            + [f"{k}_rate" for k in _CERT_KEYS]
        )
        if self.ndim == 1:
            idx = [(k,) for k in range(len(self.values[0]))]
        else:
            idx = [(i, j) for i in range(len(self.values[0])) for j in range(len(self.values[1]))]
        for ix in idx:
            row = [repr(float(self.values[a][ix[a]])) for a in range(self.ndim)]
            row.append(_csvnum(self.true_rate[ix]))
            row += [_csvnum(v) for v in self.joint_rates[ix]]
            row += [_csvnum(self.cert[k][ix]) if self.cert_mask[ix] else "" for k in _CERT_KEYS]
            w.writerow(row)
        text = buf.getvalue()
        if path is not None:
            with open(path, "w", newline="") as fh:
                fh.write(text)
        return text

    # ------------------------------------------------------------- figure
    def plot(self, ax=None, *, joints=True, paper=True):
        """Curve (one gain) or heat map (two gains) with the guideline's direction and its misses marked.

        One gain: the true local rate, each joint's slowest mode (dashed; the
        varied joint's critical damping marked), the certified rates (circles),
        the printed (13) on a second axis (crosses, not a bound), the
        intervals where raising the gain lowers the rate against a ``+``
        guideline (shaded) and the guideline's direction (arrow). Two gains: a
        heat map of the true local rate with contours, the certified points,
        the design point and hatching where the guideline's direction lowers it.

        Parameters
        ----------
        ax : matplotlib Axes, optional
        joints : bool
            Draw each joint's slowest mode (one gain).
        paper : bool
            Draw the printed (13) where certificates were computed (one gain).

        Returns
        -------
        matplotlib Axes
        """
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(7.5, 4.6))
        if self.ndim == 1:
            self._plot1(ax, joints, paper)
        else:
            self._plot2(ax)
        return ax

    def _plot1(self, ax, joints, paper):
        name = self.gains[0]
        v, r = self.values[0], self.true_rate
        s = self.guideline[0]
        miss = self.guideline_misses()
        first = True
        for a, b in _runs(miss):
            ax.axvspan(
                v[a],
                v[b + 1],
                color="tab:red",
                alpha=0.12,
                lw=0,
                label="guideline misses: rate falls as " + name + (" rises" if s > 0 else " falls") if first else None,
            )
            first = False
        if joints:
            jv = _joint_of(self.space, name)
            for j in range(self.joint_rates.shape[-1]):
                jr = self.joint_rates[:, j]
                if np.any(np.isfinite(jr)):
                    ax.plot(
                        v, jr, lw=1.4 if j == jv else 0.8, ls="--", color=f"C{j}", label=f"joint {j + 1} slowest mode"
                    )
            if jv is not None and np.any(np.isfinite(self.joint_rates[:, jv])):
                real = self.joint_real[:, jv]
                if real.any() and not real.all() and not real[0]:
                    c = int(np.argmax(real))
                    ax.axvline(v[c], color=f"C{jv}", lw=0.8, ls="-.")
                    ax.annotate(
                        f"joint {jv + 1}: overdamped beyond",
                        (v[c], 0.97),
                        xycoords=("data", "axes fraction"),
                        fontsize=7,
                        color=f"C{jv}",
                        ha="left",
                        va="top",
                        xytext=(3, 0),
                        textcoords="offset points",
                    )
        ax.plot(v, r, color="k", lw=2.0, label="true local rate (-max Re lambda)")
        c = self.cert["certified"]
        if np.any(self.cert_mask & np.isfinite(c)):
            ax.plot(
                v[self.cert_mask],
                c[self.cert_mask],
                "o",
                color="tab:red",
                ms=6,
                mfc="none",
                mew=1.6,
                label="certified rate (optimized S)",
            )
        base = self.base.get(name)
        if base is not None and v.min() <= base <= v.max():
            ax.axvline(base, color="0.4", lw=0.8, ls=":", label=f"design point {name} = {base:.4g}")
        ax.set_xlabel(name)
        ax.set_ylabel("rate [1/s]")
        ax.set_ylim(bottom=0)
        ax.grid(True, alpha=0.3)
        if paper and np.any(self.cert_mask & np.isfinite(self.cert["paper"])):
            ax2 = ax.twinx()
            pm = self.cert_mask & np.isfinite(self.cert["paper"])
            ax2.plot(
                v[pm], self.cert["paper"][pm], "x", color="0.45", ms=6, label="paper (13) as printed (not a bound)"
            )
            ax2.set_ylabel("paper (13) as printed [1/s]", color="0.45")
            ax2.tick_params(axis="y", colors="0.45")
            ax2.ticklabel_format(axis="y", useOffset=False)
            ax2.set_ylim(0, 1.25 * float(np.nanmax(self.cert["paper"][pm])) or 1.0)
            h2, l2 = ax2.get_legend_handles_labels()
        else:
            h2, l2 = [], []
        h1, l1 = ax.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3, frameon=False)
        word = {1: f"raise {name} => faster", -1: f"lower {name} => faster", 0: "no direction stated"}[s]
        ax.annotate(
            "",
            xy=(0.97 if s >= 0 else 0.03, 1.03),
            xytext=(0.03 if s >= 0 else 0.97, 1.03),
            xycoords="axes fraction",
            arrowprops=dict(arrowstyle="->", color="tab:blue", lw=1.5)
            if s
            else dict(arrowstyle="-", color="0.6", lw=1.0),
        )
        ax.set_title(f"{self.space.system.name}: rate vs {name}   (guideline, Sec. 4: {word})", fontsize=9, pad=14)

    def _plot2(self, ax):
        import matplotlib.pyplot as plt

        (n0, n1), (v0, v1) = self.gains, self.values
        r = self.true_rate
        pc = ax.pcolormesh(v1, v0, r, shading="auto", cmap="viridis")
        cb = plt.colorbar(pc, ax=ax)
        cb.set_label("true local rate [1/s]")
        if np.all(np.isfinite(r)) and np.nanmax(r) > np.nanmin(r):
            cs = ax.contour(v1, v0, r, levels=8, colors="w", linewidths=0.6)
            ax.clabel(cs, fontsize=6, fmt="%.3g")
        miss = self.guideline_misses()
        if miss.any() and not miss.all():
            ax.contourf(v1, v0, miss.astype(float), levels=[0.5, 1.5], colors="none", hatches=["//"])
            ax.contour(v1, v0, miss.astype(float), levels=[0.5], colors="tab:red", linewidths=1.2)
        elif miss.all():
            ax.text(
                0.5,
                0.02,
                "guideline misses everywhere on this grid",
                transform=ax.transAxes,
                ha="center",
                color="tab:red",
                fontsize=8,
            )
        cm = self.cert_mask & np.isfinite(self.cert["certified"])
        if cm.any():
            I, J = np.nonzero(cm)
            ax.plot(v1[J], v0[I], "o", ms=3, color="w")
            for i, j in zip(I, J):
                ax.annotate(
                    f"{self.cert['certified'][i, j]:.3g}",
                    (v1[j], v0[i]),
                    fontsize=6,
                    color="w",
                    xytext=(2, 2),
                    textcoords="offset points",
                )
        b0, b1 = self.base.get(n0), self.base.get(n1)
        if b0 is not None and b1 is not None:
            ax.plot([b1], [b0], "*", color="tab:orange", ms=11, label="design point")
        g = self.guideline
        if any(g):
            dx, dy = 0.14 * g[1], 0.14 * g[0]
            cx, cy = 0.14, 0.84
            ax.annotate(
                "",
                xy=(cx + dx / 2, cy + dy / 2),
                xytext=(cx - dx / 2, cy - dy / 2),
                xycoords="axes fraction",
                textcoords="axes fraction",
                arrowprops=dict(arrowstyle="-|>", color="w", lw=2.2),
            )
            ax.text(
                cx,
                cy - 0.13,
                f"guideline (Sec. 4):\n{_dir_text(self.gains, g)} => faster",
                transform=ax.transAxes,
                ha="center",
                va="top",
                fontsize=7,
                color="k",
                bbox=dict(boxstyle="round", fc="w", ec="tab:red", alpha=0.85),
            )
        ax.set_xlabel(n1)
        ax.set_ylabel(n0)
        ax.set_title(
            f"{self.space.system.name}: true local rate (hatched: the guideline's direction lowers it)", fontsize=9
        )


def _runs(mask):
    """Contiguous runs ``(start, end)`` of True in a 1-D mask."""
    out, start = [], None
    for i, m in enumerate(list(mask) + [False]):
        if m and start is None:
            start = i
        elif not m and start is not None:
            out.append((start, i - 1))
            start = None
    return out


def _joint_of(space, name):
    if space.kind != "pid":
        return None
    i = space.index(name)
    mat, a, b = space.layout[i]
    return a if a == b else None


def _dir_text(gains, signs):
    return ", ".join(f"{'+' if s > 0 else '-' if s < 0 else '0'}{g}" for g, s in zip(gains, signs))


def _fmt_base(base, skip, space):
    return ", ".join(f"{k} = {v:.4g}" for k, v in base.items() if k not in skip and (v != 0 or k in space.diagonal))


def _csvnum(v):
    v = float(v)
    return repr(v) if np.isfinite(v) else "nan"


def _subset(k, count):
    if count <= 0:
        return np.zeros(0, dtype=int)
    if count >= k:
        return np.arange(k)
    return np.unique(np.round(np.linspace(0, k - 1, count)).astype(int))


def rate_map(model, gains, values, *, certify_points=9, certify_kw=None, seed=0, progress=False) -> RateMap:
    r"""True local and certified rates over a grid of one or two gains (Section 4, ERRATA E10).

    Parameters
    ----------
    model : ClosedLoop or GainSpace
        The design point; the gains not varied keep its values (see `gain_space`).
    gains : str or (str, str)
        Gain names, e.g. ``"kp2"`` or ``("kp2", "ki2")`` (see `GainSpace`).
    values : array_like or (array_like, array_like)
        Grid values of each gain.
    certify_points : int
        Certificates (`pbctune.certify`) computed at this many evenly spaced
        points of a 1-D grid (per axis of a 2-D grid); 0 for none. Each costs a
        few seconds after the first (which compiles, 30-100 s on PERA); IDA-PBC
        shaping parameters recompile per point.
    certify_kw : dict, optional
        Settings for these certificates; default reduced sampling
        (``n_samples=1024, n_boundary=512, n_verify=2048, empirical=False``).
    seed : int
        Seed of every certificate's samples (the same samples at every point).
    progress : bool or callable

    Returns
    -------
    RateMap
        With the true local rate at every point (one batched, jitted
        evaluation of the closed-loop Jacobians), the rates of each joint's
        slowest mode, certificates at the chosen points (the optimized,
        sharp, corrected and printed (13) rates, the last **not** a bound), the
        paper's guideline direction and where it misses.

    Raises
    ------
    GainError
        Unknown gain name, or the same gain twice.
    """
    progress = Progress(progress, "tune")  # one clock for every message of this call
    t0 = time.perf_counter()
    space = gain_space(model)
    gains = (gains,) if isinstance(gains, str) else tuple(gains)
    if len(gains) not in (1, 2):
        raise GainError(f"rate_map varies one or two gains; got {len(gains)}: {gains}.")
    if len(gains) == 1 and not (isinstance(values, (tuple, list)) and len(values) == 1 and np.ndim(values[0]) == 1):
        values = (values,)
    values = tuple(np.asarray(v, dtype=np.float64).ravel() for v in values)
    if len(values) != len(gains):
        raise GainError(f"give one array of values per gain ({len(gains)} gains, {len(values)} arrays).")
    idx = [space.index(g) for g in gains]
    if len(set(idx)) != len(idx):
        raise GainError(f"the two gains of a heat map must differ; got {gains}.")
    gains = tuple(space.names[i] for i in idx)  # canonical names (e.g. "kp" -> "kp1" for one input)
    for g, v in zip(gains, values):
        if len(v) < 2 or not np.all(np.isfinite(v)):
            raise GainError(f"the values of {g} must be at least two finite numbers.")
    shape = tuple(len(v) for v in values)
    grid = np.stack(np.meshgrid(*values, indexing="ij"), axis=-1).reshape(-1, len(gains))
    T = np.repeat(space.base[None], len(grid), axis=0)
    T[:, idx] = grid
    why = [space.check(t) for t in T]
    ok = np.array([w is None for w in why])
    n = space.system.n
    lam = np.full((len(T), 2 * n), np.nan + 0j)
    joint = np.zeros((len(T), 2 * n), dtype=int)
    if ok.any():
        A = space.jacobians(T[ok])
        l, _, jt = _modes(A)
        lam[ok], joint[ok] = l, jt
    Progress(progress, "tune")(f"true local rates at {len(T)} grid points")
    t1 = time.perf_counter()
    true = np.full(len(T), np.nan)
    true[ok] = -lam[ok].real.max(axis=1)
    jr, jreal = _joint_rates(np.where(ok[:, None], lam, -np.inf + 0j), joint, n)
    jr[~ok] = np.nan
    # certificates on a subset
    sub = [_subset(s, certify_points) for s in shape]
    cmask = np.zeros(shape, dtype=bool)
    cmask[np.ix_(*sub)] = True
    cmask = cmask.reshape(-1)
    cert = {k: np.full(len(T), np.nan) for k in _CERT_KEYS}
    notes = {}
    todo = np.nonzero(cmask)[0]
    for c, k in enumerate(todo):
        key = tuple(int(i) for i in np.unravel_index(k, shape))
        if not ok[k]:
            notes[key if len(key) > 1 else key[0]] = f"inadmissible gains: {why[k]}"
            continue
        if not true[k] > 0:
            notes[key if len(key) > 1 else key[0]] = "not locally exponentially stable (true local rate <= 0)"
            continue
        try:
            ce = _certify_point(space.closed_loop(T[k]), certify_kw, seed)
            for kk, vv in _cert_row(ce).items():
                cert[kk][k] = vv
        except (CertificateError, GainError, MatchingError) as exc:
            notes[key if len(key) > 1 else key[0]] = f"{type(exc).__name__}: {exc}"
        Progress(progress, "tune")(
            f"certificate {c + 1}/{len(todo)} at "
            + ", ".join(f"{g} = {T[k, i]:.4g}" for g, i in zip(gains, idx))
            + f": {cert['certified'][k]:.5g} 1/s (true {true[k]:.5g})"
        )
    t2 = time.perf_counter()
    settings = dict(_REDUCED_CERTIFY)
    settings.update(certify_kw or {})
    settings.setdefault("seed", seed)
    return RateMap(
        space=space,
        gains=gains,
        values=values,
        true_rate=true.reshape(shape),
        eigenvalues=lam.reshape(shape + (2 * n,)),
        joint_rates=jr.reshape(shape + (n,)),
        joint_real=jreal.reshape(shape + (n,)),
        cert={k: v.reshape(shape) for k, v in cert.items()},
        cert_mask=cmask.reshape(shape),
        cert_notes=notes,
        guideline=tuple(space.guideline(g)[0] for g in gains),
        guideline_reasons=tuple(space.guideline(g)[1] for g in gains),
        base=space.values(),
        invalid={int(k): why[k] for k in range(len(T)) if why[k] is not None},
        certify_settings=settings if len(todo) else {},
        timings={"true_rates": t1 - t0, "certificates": t2 - t1, "total": t2 - t0},
    )
