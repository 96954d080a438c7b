"""Sensitivities of the rate to every gain, by autodiff of the slow mode (Section 4)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .._errors import CertificateError, GainError, MatchingError
from .._loop._spectra import _slow_mode_derivative
from .._util._checks import check_flag
from .._util._json import jsonable
from .._util._parse import parse_positive
from .._util._progress import Progress, ProgressArg
from ._certified import _certify_point
from ._gain_space import GainSpace, gain_space

__all__ = ["Sensitivities", "sensitivities"]


@dataclass
class Sensitivities:
    """``d(rate)/d(gain)`` at a design point (`sensitivities`).

    Attributes
    ----------
    rows : list of dict
        Per gain: ``gain``, ``value``, ``d_true`` (autodiff), ``d_true_fd`` (central finite difference),
        ``d_right``, ``d_left`` (one-sided, at a repeated slow mode), ``elasticity``
        (``(d rate / rate) / (d gain / gain)``), ``d_certified`` (finite difference, if computed),
        ``guideline`` (its sign), ``advice`` (``"raise"``, ``"lower"``, ``"no effect"``) and
        ``agrees`` (whether the advice has the guideline's sign).
    true_local_rate, certified_rate : float
    slow_mode : dict
        The slowest eigenvalue, its status (``"simple real"``, ``"complex pair"``, ``"tied"`` (distinct
        modes share the slowest real part), ``"repeated"`` (a multiple eigenvalue), ``"near-defective"``),
        its condition number and the relative gap to the next mode.
    """

    space: GainSpace
    theta: np.ndarray
    rows: list
    true_local_rate: float
    certified_rate: float
    slow_mode: dict
    method: str
    timings: dict = field(default_factory=dict)

    def table(self) -> str:
        """The table: which gain to turn and which way."""
        has_c = any(np.isfinite(r.get("d_certified", np.nan)) for r in self.rows)
        hdr = (
            f"{'gain':>8s} {'value':>10s} {'d rate/d gain':>14s} {'FD check':>11s} {'elasticity':>10s}"
            + (f" {'d cert/d gain':>13s}" if has_c else "")
            + f" {'turn it':>9s} {'guideline':>9s}  agrees"
        )
        lines = [hdr]
        for r in self.rows:
            g = {1: "+", -1: "-", 0: "none"}[r["guideline"]]
            ag = "-" if r["agrees"] is None else ("yes" if r["agrees"] else "NO")
            d = r["d_true"]
            dtxt = f"{d:14.5g}" if np.isfinite(d) else f"{'kink':>14s}"
            lines.append(
                f"{r['gain']:>8s} {r['value']:10.5g} {dtxt} {r['d_true_fd']:11.4g} {r['elasticity']:10.4g}"
                + (f" {r.get('d_certified', np.nan):13.5g}" if has_c else "")
                + f" {r['advice']:>9s} {g:>9s}  {ag}"
            )
        return "\n".join(lines)

    def summary(self) -> str:
        """The slowest mode, the method and the table (`table`) as text."""
        sm = self.slow_mode
        lam = sm["eigenvalue"]
        lines = [
            f"Sensitivities of the rate for {self.space.description}",
            f"true local rate {self.true_local_rate:.6g} 1/s"
            + (f", certified {self.certified_rate:.6g} 1/s" if np.isfinite(self.certified_rate) else ""),
            f"slowest mode: lambda = {lam.real:.6g}{lam.imag:+.6g}j ({sm['status']}; condition number "
            f"{sm['kappa']:.3g}; next mode {100 * sm['gap']:.3g} % faster)"
            if np.isfinite(sm["gap"])
            else f"slowest mode: lambda = {lam.real:.6g}{lam.imag:+.6g}j ({sm['status']})",
            f"derivatives: {self.method}",
        ]
        if sm["status"] in ("repeated", "tied"):
            lines.append(
                f"the slowest real part is shared by {sm['multiplicity']} modes ({sm['status']}): the rate "
                "has a kink; 'd_right'/'d_left' are the one-sided derivatives (the table shows 'kink' "
                "where they differ)"
            )
        if sm["status"] == "near-defective":
            lines.append(
                "the slowest eigenvalue is nearly defective (close to critical damping): its derivative is "
                "ill-conditioned; the table uses finite differences"
            )
        if np.isfinite(sm["gap"]) and sm["gap"] < 0.02:
            lines.append(
                f"note: another mode is only {100 * sm['gap']:.2g} % faster; the derivative holds only "
                "for small changes"
            )
        lines.append(self.table())
        lines.append(
            "'turn it': the direction that raises the rate; elasticity = % change of the rate per % change of the gain"
        )
        return "\n".join(lines)

    def __str__(self):
        return self.summary()

    def to_dict(self) -> dict:
        """Plain JSON: the design point, the rates, the slowest mode and one row per gain."""
        sm = dict(self.slow_mode)
        lam = sm.pop("eigenvalue")
        sm["eigenvalue"] = [float(lam.real), float(lam.imag)]
        return jsonable(
            {
                "controller": self.space.description,
                "gains": self.space.values(self.theta),
                "true_local_rate": self.true_local_rate,
                "certified_rate": self.certified_rate,
                "slow_mode": sm,
                "method": self.method,
                "rows": [{k: v for k, v in r.items()} for r in self.rows],
                "timings_s": self.timings,
            }
        )

    def plot(self, ax=None):
        """Bar chart of the elasticities, with the guideline's sign marked on each bar."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(7, 3.8))
        names = [r["gain"] for r in self.rows]
        el = np.array([r["elasticity"] for r in self.rows])
        colors = ["tab:green" if r["agrees"] else "tab:red" if r["agrees"] is False else "0.6" for r in self.rows]
        ax.bar(names, np.nan_to_num(el), color=colors)
        for k, r in enumerate(self.rows):
            g = {1: "guideline +", -1: "guideline -", 0: "no guideline"}[r["guideline"]]
            ax.annotate(g, (k, np.nan_to_num(el[k])), ha="center", va="bottom" if el[k] >= 0 else "top", fontsize=7)
        ax.axhline(0, color="k", lw=0.8)
        ax.set_ylabel("elasticity of the true local rate")
        ax.set_title(
            f"{self.space.system.name}: which gain to turn (green: as the guideline says, red: against it)", fontsize=9
        )
        return ax


def sensitivities(
    model,
    gains=None,
    *,
    full=False,
    certified=False,
    rel_step=1e-5,
    cert_rel_step=0.02,
    certify_kw=None,
    seed=0,
    progress: ProgressArg = False,
) -> Sensitivities:
    r"""Derivatives of the rate with respect to each gain at a design point.

    The true local rate ``r = -max Re lambda(A)`` (``A`` the closed-loop Jacobian
    at ``(q*, 0)``) is differentiated exactly: ``dA/dgain`` by forward-mode
    autodiff through the closed loop (16)-(17), then
    ``d lambda = w^H (dA) v / (w^H v)`` with the left/right eigenvectors of the
    slowest eigenvalue (numpy). A complex pair has one derivative (both share
    ``Re lambda``). Several modes sharing the slowest real part (a tie, or a
    multiple eigenvalue, whose first-order changes are the eigenvalues of the
    reduced matrix ``W^H (dA) V`` over its cluster) give a kink: the one-sided
    derivatives are the extreme changes over the tie. A nearly defective one (critical
    damping; condition number above 1e4) has an ill-conditioned derivative, and
    finite differences are reported instead. Every derivative is checked
    against a central finite difference.

    Parameters
    ----------
    model : ClosedLoop or GainSpace
    gains : sequence of str, optional
        Default: the diagonal gain entries (PID) or ``kv`` and the potential gain (IDA), plus all
        parameters with ``full=True``.
    full : bool
        Include off-diagonal entries (PID) and shaping parameters (IDA).
    certified : bool
        Also central finite differences of the certified rate (two `pbctune.certify` calls per gain).
    rel_step : float
        Relative step of the finite-difference check of the true rate.
    cert_rel_step : float
        Relative step for the certified rate (its sampling makes small steps noisy).
    certify_kw : dict, optional
        Settings of those certificates (default reduced sampling and ``bisection_tol=1e-5``).
    seed : int
    progress : bool or callable

    Returns
    -------
    Sensitivities
    """
    progress = Progress(progress, "tune")  # one clock for every message of this call
    t0 = time.perf_counter()
    check_flag(full, "full")
    rel_step = parse_positive(rel_step, "rel_step (the finite-difference step, relative)")
    cert_rel_step = parse_positive(cert_rel_step, "cert_rel_step (the certificate's finite-difference step, relative)")
    space = gain_space(model)
    if gains is None:
        gains = space.names if full else space.diagonal
    gains = [gains] if isinstance(gains, str) else list(gains)
    idx = [space.index(g) for g in gains]
    th = space.base.copy()
    why = space.check(th)
    if why is not None:
        raise GainError(f"the design point is not admissible: {why}")
    A = space.jacobians(th)[0]
    dA_full = space.jacobian_derivative(th)
    dA = dA_full[:, :, idx]
    info = _slow_mode_derivative(A, dA)
    r0 = float(-np.linalg.eigvals(A).real.max())
    # finite-difference check (one batch)
    h = np.array([rel_step * max(abs(th[i]), 1.0) for i in idx])
    T = np.repeat(th[None], 2 * len(idx), axis=0)
    for k, i in enumerate(idx):
        T[2 * k, i] += h[k]
        T[2 * k + 1, i] -= h[k]
    rr = -np.linalg.eigvals(space.jacobians(T)).real.max(axis=1)
    # a gain on the boundary of its admissible set (e.g. K_D = 0) gets a forward difference
    inside = np.array([space.check(T[2 * k + 1]) is None for k in range(len(idx))])
    rr[1::2] = np.where(inside, rr[1::2], r0)
    fd = (rr[0::2] - rr[1::2]) / (np.where(inside, 2.0, 1.0) * h)
    fd_r = (rr[0::2] - r0) / h
    fd_l = (r0 - rr[1::2]) / h
    method = "autodiff of the closed-loop Jacobian + left/right eigenvectors (finite-difference check)"
    if info["status"] == "near-defective":
        info["d"], info["d_right"], info["d_left"] = fd, fd_r, fd_l
        method = "central finite differences (the slowest eigenvalue is nearly defective)"
    t1 = time.perf_counter()
    c0 = float("nan")
    dcert = np.full(len(idx), np.nan)
    if certified:
        kw = {"bisection_tol": 1e-5}
        kw.update(certify_kw or {})
        c0 = _certify_point(space.closed_loop(th), kw, seed).rate
        for k, i in enumerate(idx):
            hc = cert_rel_step * max(abs(th[i]), 1e-3)
            vals = []
            for sgn in (+1, -1):
                t = th.copy()
                t[i] += sgn * hc
                try:
                    vals.append(_certify_point(space.closed_loop(t), kw, seed).rate)
                except (CertificateError, GainError, MatchingError):
                    vals.append(np.nan)
            dcert[k] = (vals[0] - vals[1]) / (2 * hc)
            Progress(progress, "tune")(f"certified rate derivative for {gains[k]}: {dcert[k]:.5g}")
    rows = []
    for k, (g, i) in enumerate(zip(gains, idx)):
        d = float(info["d"][k])
        dd = d if np.isfinite(d) else float(info["d_right"][k])
        dref = dcert[k] if certified and np.isfinite(dcert[k]) else dd
        el = dd * th[i] / r0 if r0 != 0 else np.nan
        eref = dref * th[i] / (c0 if certified and np.isfinite(c0) else r0)
        if not np.isfinite(dref) or abs(eref) < 1e-3 and abs(dref) * max(abs(th[i]), 1.0) < 1e-3 * abs(r0):
            advice = "no effect"
        else:
            advice = "raise" if dref > 0 else "lower"
        sgn = space.guideline(g)[0]
        agrees = None if sgn == 0 or advice == "no effect" else (advice == "raise") == (sgn > 0)
        row = {
            "gain": g,
            "value": float(th[i]),
            "d_true": d,
            "d_true_fd": float(fd[k]),
            "d_right": float(info["d_right"][k]),
            "d_left": float(info["d_left"][k]),
            "elasticity": float(el),
            "guideline": sgn,
            "advice": advice,
            "agrees": agrees,
        }
        if certified:
            row["d_certified"] = float(dcert[k])
        rows.append(row)
    # most effective first: the change of the rate for a 1 % change of the gain (for +1 unit if it is 0)
    rows.sort(
        key=lambda r: (
            -abs(
                np.nan_to_num(r["d_true"] if np.isfinite(r["d_true"]) else r["d_right"])
                * max(abs(r["value"]) * 0.01, 0.01 if r["value"] else 1.0)
            )
        )
    )
    return Sensitivities(
        space=space,
        theta=th,
        rows=rows,
        true_local_rate=r0,
        certified_rate=float(c0),
        slow_mode={k: info[k] for k in ("eigenvalue", "status", "kappa", "gap", "multiplicity")},
        method=method,
        timings={"true": t1 - t0, "certified": time.perf_counter() - t1},
    )
