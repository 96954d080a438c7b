r"""The claims of Section 5 for every inertia in a box (the paper omits the PERA inertias).

Each inertia ``I_k`` ranges over ``[I_k / F, F I_k]`` around its assumed value.
The law (21) uses the model only through ``grad U`` (gravity), which does not
depend on the inertias, so with any true inertia the closed loop is
`pid_pbc` of the true plant with the same gains and ``q*`` stays its
equilibrium: the claims compare true local rates (overall, or per joint as
in `check_claims`) of the three gain sets at the same inertia.

For a claim "A is faster than B" the margin ``m(theta) = r_A / r_B - (1 + rel_tol)``
decides it (``m > 0``: holds). Over the box: its extremes are found on an
``n_grid^3`` grid (corners included) refined by bounded Powell searches from
the grid's extreme points; the claim holds *for every inertia* when the
smallest margin found is positive, *for none* when the largest is not, and
*for some* otherwise, with the fraction of grid points where it holds and a
boundary point (``m = 0`` by bisection between the worst and the best point).
These are verdicts on computed true rates at finitely many points plus local
searches, not a proof over the box.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.optimize import minimize

from .._loop._spectra import joint_true_rates, local_rate
from .._loop._uncertain import ParameterBox
from ._section5 import PAPER_CLAIMS, PERA_GAIN_SETS

__all__ = ["claims_over_inertia_box"]

_INERTIAS = ("I1", "I2", "I3")


def _rates_function(system, q_star, threshold):
    """``theta (I1, I2, I3) -> {set: (overall rate, per-joint rates)}``, memoized.

    The loops of the three gain sets are built once (`pid_pbc` on ``system``); another inertia only
    replaces the plant's parameter array (PERA is parametric, `MechanicalSystem` ``theta``), which the
    law (21) does not read (its ``kappa`` of (22) uses ``grad U(q*)``, independent of the inertias), so
    every point reuses the compiled programs of `local_rate` and `joint_true_rates`.
    """
    import equinox as eqx
    import jax.numpy as jnp

    from .._loop._pid import pid_pbc

    names = list(system.theta_names)
    idx = [names.index(k) for k in _INERTIAS]
    base = np.asarray(system.theta, dtype=np.float64)
    loops = {
        name: pid_pbc(system, np.diag(g["kp"]), np.diag(g["ki"]), np.diag(g["kd"]), q_star=q_star)
        for name, g in PERA_GAIN_SETS.items()
    }
    memo: dict = {}

    def rates(theta) -> dict:
        key = tuple(float(v) for v in np.round(np.asarray(theta, dtype=float), 15))
        if key not in memo:
            th = base.copy()
            th[idx] = key
            tj = jnp.asarray(th)
            out = {}
            for name, cl in loops.items():
                loop = eqx.tree_at(lambda c: (c.system.theta, c.controller.system.theta), cl, (tj, tj))
                out[name] = (float(local_rate(loop)), np.asarray(joint_true_rates(loop, threshold)[0]))
            memo[key] = out
        return memo[key]

    return rates, memo


def _rate(entry, joint):
    return entry[0] if joint is None else float(entry[1][joint])


def _extreme(f, starts, sign, max_evals):
    """The unit-cube point and value of the smallest ``sign * f`` from bounded Powell searches at ``starts``."""
    best_u, best_v = None, np.inf
    for u0 in starts:
        res = minimize(
            lambda u: sign * f(np.clip(u, 0, 1)), u0, method="Powell", bounds=[(0.0, 1.0)] * len(u0),
            options={"maxfev": max_evals, "xtol": 1e-4, "ftol": 1e-12},
        )  # fmt: skip
        for u, v in ((np.clip(res.x, 0, 1), float(res.fun)), (np.asarray(u0), sign * f(np.asarray(u0)))):
            if v < best_v:
                best_u, best_v = u, v
    return np.asarray(best_u), sign * best_v


def _boundary(f, u_lo, u_hi, iters=40):
    """A point on the segment from ``u_lo`` (f <= 0) to ``u_hi`` (f > 0) with ``f`` = 0 (bisection)."""
    a, b = np.asarray(u_lo, dtype=float), np.asarray(u_hi, dtype=float)
    for _ in range(iters):
        mid = 0.5 * (a + b)
        if f(mid) > 0:
            b = mid
        else:
            a = mid
    return 0.5 * (a + b)


def claims_over_inertia_box(
    system, q_star, factor: float, rel_tol: float, threshold: float, nominal_claims, *, n_grid: int = 5,
    max_evals: int = 60, progress=None,
) -> dict:  # fmt: skip
    """Verdicts of the Section 5 claims over ``I_k in [I_k / factor, factor I_k]`` and the rate bands.

    Parameters
    ----------
    system : MechanicalSystem
        The PERA model of the reproduction (its inertias are the box's centre, its other parameters fixed).
    q_star : sequence of float
    factor : float
        ``F > 1``.
    rel_tol, threshold : float
        As in `check_claims` and `joint_true_rates`.
    nominal_claims : list of dict
        `check_claims` of the nominal model (their verdicts are reported beside the box's).
    n_grid : int
        Grid points per inertia (corners included).
    max_evals : int
        Function evaluations per local search.

    Returns
    -------
    dict
        ``factor``, ``box``, ``grid_points``, ``basis``, ``claims`` (per claim: ``box_verdict`` one of
        ``"holds for every inertia"``, ``"fails for every inertia"``, ``"holds for some"``; the nominal
        verdict; smallest and largest margin with the inertias; the fraction of grid points that hold;
        a ``boundary`` point where it changes) and ``bands`` (per gain set the smallest and largest
        overall and per-joint true rate over the box, with the inertias of the slowest).
    """
    nominal = {k: float(system.params[k]) for k in _INERTIAS}
    box = ParameterBox({k: (v / factor, v * factor) for k, v in nominal.items()}, nominal)
    rates, memo = _rates_function(system, q_star, threshold)

    def at(u):
        return rates(box.lo + np.clip(u, 0, 1) * (box.hi - box.lo))

    grid = [np.array(u) for u in itertools.product(np.linspace(0, 1, n_grid), repeat=3)]
    for i, u in enumerate(grid):
        at(u)
        if progress is not None:
            progress(i + 1, len(grid))
    by_id = {c["id"]: c for c in nominal_claims}
    out_claims = []
    for cid, a, b, joint, _ in PAPER_CLAIMS:
        if cid not in by_id:
            continue

        def margin(u, a=a, b=b, joint=joint):
            r = at(u)
            return _rate(r[a], joint) / _rate(r[b], joint) - (1 + rel_tol)

        values = np.array([margin(u) for u in grid])
        order = np.argsort(values)
        u_min, m_min = _extreme(margin, [grid[order[0]]], +1, max_evals)
        u_max, m_max = _extreme(margin, [grid[order[-1]]], -1, max_evals)
        if m_min > 0:
            verdict = "holds for every inertia"
        elif m_max <= 0:
            verdict = "fails for every inertia"
        else:
            verdict = "holds for some"
        entry = {
            "id": cid,
            "statement": by_id[cid]["statement"],
            "nominal_verdict": by_id[cid]["verdict"],
            "box_verdict": verdict,
            "fraction_of_grid_holding": float(np.mean(values > 0)),
            "min_margin": float(m_min),
            "min_margin_at": box.point(u_min),
            "max_margin": float(m_max),
            "max_margin_at": box.point(u_max),
            "margin": f"r_{a} / r_{b} - (1 + {rel_tol:g})" + ("" if joint is None else f" in q{joint + 1}"),
            "boundary": None,
        }
        if verdict == "holds for some":
            entry["boundary"] = box.point(_boundary(margin, u_min, u_max))
        out_claims.append(entry)
    bands = {}
    for name in PERA_GAIN_SETS:
        overall = np.array([v[name][0] for v in memo.values()])
        joints = np.array([v[name][1] for v in memo.values()])
        thetas = list(memo)
        bands[name] = {
            "overall": [float(overall.min()), float(overall.max())],
            "joints": [[float(lo), float(hi)] for lo, hi in zip(joints.min(0), joints.max(0))],
            "slowest_at": dict(zip(_INERTIAS, map(float, thetas[int(np.argmin(overall))]))),
            "nominal_overall": float(rates(box.nominal)[name][0]),
        }
    return {
        "factor": float(factor),
        "box": box.to_dict(),
        "grid_points": len(grid),
        "points_evaluated": len(memo),
        "basis": (
            "true local rates of the true plant under the law (21) with the Table 1 gains (the law uses grad U "
            "only, which does not depend on the inertias, so q* stays the equilibrium); the extremes come from a "
            f"{n_grid}^3 grid and local searches, not a proof over the box"
        ),
        "claims": out_claims,
        "bands": bands,
    }
