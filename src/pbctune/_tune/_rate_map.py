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
from .._util._checks import real_array
from .._util._io import atomic_write_text
from .._util._json import jsonable
from .._util._parse import parse_count
from .._util._progress import Progress, ProgressArg
from ._certified import _CERT_KEYS, _REDUCED_CERTIFY, _cert_row, _certify_point
from ._gain_space import GainSpace, gain_space
from ._rate_map_plots import _dir_text, _joint_of, _runs, plot_curve, plot_heat_map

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
            atomic_write_text(path, text + "\n")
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
            atomic_write_text(path, text)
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
            plot_curve(self, ax, joints, paper)
        else:
            plot_heat_map(self, ax)
        return ax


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


def _rate_map_certificate(space, T, k, shape, ok, why, true, cert, notes, certify_kw, seed) -> None:
    """The certificate of grid point ``k`` into ``cert`` (or the reason it has none into ``notes``)."""
    key = tuple(int(i) for i in np.unravel_index(k, shape))
    assert len(key) >= 1  # one index per varied gain (at least one)
    label = key if len(key) > 1 else key[0]
    if not ok[k]:
        notes[label] = f"inadmissible gains: {why[k]}"
        return
    if not true[k] > 0:
        notes[label] = "not locally exponentially stable (true local rate <= 0)"
        return
    try:
        ce = _certify_point(space.closed_loop(T[k]), certify_kw, seed)
        for kk, vv in _cert_row(ce).items():
            cert[kk][k] = vv
    except (CertificateError, GainError, MatchingError) as exc:
        notes[label] = f"{type(exc).__name__}: {exc}"


def rate_map(
    model, gains, values, *, certify_points=9, certify_kw=None, seed=0, progress: ProgressArg = False
) -> RateMap:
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
    certify_points = parse_count(certify_points, "certify_points", minimum=0)
    if len(values) != len(gains):
        raise GainError(f"give one array of values per gain ({len(gains)} gains, {len(values)} arrays).")
    remedy = "give a 1-D list of finite numbers per gain"
    values = tuple(real_array(v, f"the values of {g}", remedy) for g, v in zip(gains, values))
    bad = [np.shape(v) for v in values if np.ndim(v) != 1]
    if bad:
        raise GainError(f"the values of each gain must be a 1-D list of numbers; got shape {bad[0]}.")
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
    progress(f"true local rates at {len(T)} grid points")
    t1 = time.perf_counter()
    true = np.full(len(T), np.nan)
    true[ok] = -np.real(lam[ok]).max(axis=1)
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
    with progress.task(len(todo), "ratemap certificates") as bar:
        for c, k in enumerate(todo):
            _rate_map_certificate(space, T, k, shape, ok, why, true, cert, notes, certify_kw, seed)
            progress(
                f"certificate {c + 1}/{len(todo)} at "
                + ", ".join(f"{g} = {T[k, i]:.4g}" for g, i in zip(gains, idx))
                + f": {cert['certified'][k]:.5g} 1/s (true {true[k]:.5g})"
            )
            bar.update(c + 1)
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
