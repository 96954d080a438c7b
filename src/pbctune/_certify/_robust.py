r"""Robust certificates: a rate that holds for every physical parameter in a box (issue 13).

The plant has an unknown constant parameter ``theta`` in a box; the PID-PBC law
was designed on the nominal model (`pbctune._loop._uncertain.mismatched_loop`
gives the true closed loop and its equilibrium ``q_eq(theta)``). The Lyapunov
function may depend on ``theta`` (it is only analysis), so a robust rate is the
smallest certified rate over the box: each point's certificate is the full
sampled-and-falsified `certify` of its own loop around its own equilibrium.

Steps:

1. parameter points: the box's corners, its centre, the nominal point and a
   scrambled Sobol sample (the "screen");
2. at each, the true loop, ``q_eq(theta)``, the true local rate and the steady-state
   error ``|q_eq(theta) - q*|``;
3. the worst true local rate and the worst steady-state error over the box, by
   bounded local optimization (Powell) started from the worst screen points:
   they are optimization results, not grid values;
4. `certify` at the critical points: the worst-rate point, the worst-error point,
   the nominal point and the corners (the ``max_certified`` with the smallest true
   rates when there are more). The robust certified rate is the smallest of their
   certified rates, capped by the worst true local rate.

What this is and is not: every certificate is a sampled certificate of its own
parameter point; points of the box between them are covered by the screen and the
optimizer, not by a proof over ``theta`` (the prover treats ``x`` as the box
variables, not ``theta``). The result says so in ``coverage``.
"""

from __future__ import annotations

import time
from typing import Callable, Mapping, Tuple

import numpy as np
from scipy.optimize import minimize
from scipy.stats import qmc

from .._errors import EquilibriumError, InputError
from .._loop._spectra import local_rate
from .._loop._uncertain import ParameterBox, builder_keywords, mismatched_loop
from .._util._progress import Progress, ProgressArg
from ._robust_result import ParameterPoint, RobustCertificate

__all__ = ["robust_certify"]


def _evaluator(closed_loop, box: ParameterBox, builder: Callable, fixed: dict):
    """``u -> ParameterPoint`` (true rate and equilibrium, no certificate), memoized on ``u``."""
    q_star = np.asarray(closed_loop.q_star, dtype=float)
    memo = {}

    def at(u) -> ParameterPoint:
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        key = tuple(np.round(u, 15))
        if key not in memo:
            theta = box.point(u)
            system = builder(**{**fixed, **theta})
            try:
                loop, q_eq = mismatched_loop(closed_loop, system)
                rate = local_rate(loop)
            except EquilibriumError as exc:
                memo[key] = ParameterPoint(theta, u, None, np.full_like(q_star, np.nan), -np.inf, np.inf, str(exc))
            else:
                err = float(np.abs(q_eq - q_star).max())
                memo[key] = ParameterPoint(theta, u, loop, q_eq, rate, err, None)
        return memo[key]

    return at, memo


def _refine(f, starts, n_dim, max_evals) -> np.ndarray:
    """Bounded Powell minimization of ``f`` on the unit cube from each start; the best point found."""
    best_u, best_v = None, np.inf
    for u0 in starts:
        if n_dim == 0:
            return np.asarray(u0)
        res = minimize(
            f, np.asarray(u0, dtype=float), method="Powell", bounds=[(0.0, 1.0)] * n_dim,
            options={"maxfev": max_evals, "xtol": 1e-4, "ftol": 1e-10},
        )  # fmt: skip
        cand = [(float(res.fun), np.clip(res.x, 0, 1)), (float(f(u0)), np.asarray(u0, dtype=float))]
        for v, u in cand:
            if v < best_v:
                best_v, best_u = v, u
    return np.asarray(best_u)


def robust_certify(
    closed_loop,
    parameters: Mapping[str, Tuple[float, float]],
    *,
    builder: Callable,
    n_screen: int = 16,
    max_certified: int = 10,
    refine_evals: int = 60,
    seed: int = 0,
    q_radius: float = 0.1,
    v_radius: float = 0.5,
    progress: ProgressArg = False,
    **certify_kw,
) -> RobustCertificate:
    r"""Certify an exponential rate of a PID-PBC loop for every parameter value in a box.

    Parameters
    ----------
    closed_loop : ClosedLoop
        The nominal loop (`pid_pbc` on the nominal model): its gains, ``q*`` and
        law (21)/(35) are those of the controller; its model gives the nominal
        parameters.
    parameters : mapping of str to (float, float)
        The box: per parameter (a keyword of ``builder``, e.g. ``"I1"``) its range ``(lo, hi)``.
    builder : callable
        Builds the plant from keyword parameters (e.g. `pbctune.models.pera`).
        Its other parameters keep the nominal model's values.
    n_screen : int
        Scrambled Sobol parameter points besides the corners, the centre and the nominal point.
    max_certified : int
        Most parameter points given a full certificate (the worst-rate, worst-error and
        nominal points first, then the corners by increasing true rate).
    refine_evals : int
        Function evaluations per local optimization (worst rate, worst error).
    seed : int
        Seed of the Sobol screen and of every certificate.
    q_radius, v_radius : float
        Each point is certified on `default_region` of its own loop (around its own
        equilibrium ``q_eq(theta)``) with these radii (rad, rad/s).
    progress : bool or callable
        Progress lines to stderr (or a callable).
    **certify_kw
        Passed to `certify` at each certified point (``n_samples``, ``region``, ``empirical``, ...).

    Returns
    -------
    RobustCertificate

    Raises
    ------
    InputError
        A parameter the builder does not take, a range that is not ``lo <= hi``,
        a loop that is not PID-PBC, or counts below 1.
    """
    from ._certify import certify
    from ._region import default_region

    if "region" in certify_kw:
        raise InputError(
            "region: each parameter point is certified around its own equilibrium; give q_radius and v_radius."
        )

    say = Progress(progress)
    t0 = time.perf_counter()
    system = closed_loop.system
    keys = builder_keywords(builder)
    unknown = [k for k in parameters if k not in keys]
    if unknown:
        raise InputError(
            f"parameter {unknown[0]!r}: the {getattr(builder, '__name__', 'model')} builder takes "
            f"{', '.join(keys) or 'no parameters'}."
        )
    fixed = {k: v for k, v in system.params.items() if k in keys}
    missing = [k for k in parameters if k not in fixed]
    if missing:
        raise InputError(f"parameter {missing[0]!r}: the nominal model does not report its value in params.")
    for name, v in (("n_screen", n_screen), ("max_certified", max_certified), ("refine_evals", refine_evals)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < (0 if name == "n_screen" else 1):
            raise InputError(f"{name} must be a positive whole number; got {v!r}.")
    box = ParameterBox(parameters, {k: fixed[k] for k in parameters})
    at, memo = _evaluator(closed_loop, box, builder, fixed)
    k = len(box.names)
    width = box.hi - box.lo
    u_nom = np.where(width > 0, (box.nominal - box.lo) / np.where(width > 0, width, 1.0), 0.0)

    # 1-2. the screen
    nominal_inside = box.contains(dict(zip(box.names, box.nominal)))
    screen = [np.asarray(v, dtype=float) for v in box.vertices()] + [np.full(k, 0.5)]
    if nominal_inside:
        screen.append(u_nom)
    if n_screen and not box.degenerate:
        screen += list(qmc.Sobol(k, scramble=True, seed=seed).random(n_screen))  # pyright: ignore[reportCallIssue]
    say(f"robust: screening {len(screen)} parameter points of the box {box.to_dict()}")
    pts = []
    with say.task(len(screen), "robust: true local rates over the parameter screen") as bar:
        for u in screen:
            pts.append(at(u))
            bar.update(len(pts))

    # 3. worst true local rate and worst steady-state error, by optimization
    by_rate = sorted(pts, key=lambda p: p.true_local_rate)
    u_rate = _refine(lambda u: at(u).true_local_rate, [p.u for p in by_rate[:2]], k, refine_evals)
    by_err = sorted(pts, key=lambda p: -p.steady_state_error)
    u_err = _refine(lambda u: -at(u).steady_state_error, [p.u for p in by_err[:2]], k, refine_evals)
    worst_rate, worst_err = at(u_rate), at(u_err)
    t_screen = time.perf_counter() - t0
    say(
        f"robust: worst true local rate {worst_rate.true_local_rate:.6g} 1/s at {worst_rate.theta}; worst "
        f"steady-state error {worst_err.steady_state_error:.3g} at {worst_err.theta} ({len(memo)} points, "
        f"{t_screen:.1f} s)"
    )

    # 4. certificates at the critical points
    chosen, seen = [], set()
    corners = sorted((at(v) for v in box.vertices()), key=lambda p: p.true_local_rate)
    for p in [worst_rate, worst_err, at(u_nom) if nominal_inside else None, *corners]:
        if p is None or p.key in seen or len(chosen) >= max_certified:
            continue
        seen.add(p.key)
        chosen.append(p)
    with say.task(len(chosen), "robust: certificates at the critical parameter points") as bar:
        for i, p in enumerate(chosen):
            if p.loop is not None:
                say(f"robust: [{i + 1}/{len(chosen)}] certifying at {p.theta} (true rate {p.true_local_rate:.6g})")
                region = default_region(p.loop, q_radius=q_radius, v_radius=v_radius)
                p.certificate = certify(p.loop, region, seed=seed, **certify_kw)
            bar.update(i + 1)
    return RobustCertificate.collect(
        closed_loop, box, list(memo.values()), chosen, worst_rate, worst_err, time.perf_counter() - t0
    )
