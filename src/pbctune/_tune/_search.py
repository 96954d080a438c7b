"""Gain synthesis for a prescribed exponential rate: search over designs, certificate of the result."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .._certify._certify import check_prove_arguments, prove_certificate, wants_proof
from .._errors import CertificateError, InputError, PbcError
from .._util._checks import check_flag, real_array
from .._util._json import jsonable
from .._util._options import check_choice
from .._util._parse import parse_count, parse_number
from .._util._progress import Progress, ProgressArg
from ._gain_space import DEFAULT_BOUNDS, gain_space
from ._program import (
    _box_corner_states,
    _cost_value,
    _free_entries,
    _margins,
    _PIDProgram,
)
from ._synthesis import Synthesis, _simulation_check

__all__ = ["synthesize"]


def _bisect_max(feasible, lo, hi, rtol=1e-6, iters=60):
    """Largest ``a`` in ``[lo, hi]`` with ``feasible(a)`` not None (``feasible(lo)`` must hold)."""
    best = feasible(lo)
    if best is None:
        return None, None
    for _ in range(iters):
        if hi - lo <= rtol * hi:
            break
        mid = 0.5 * (lo + hi)
        s = feasible(mid)
        if s is not None:
            lo, best = mid, s
        else:
            hi = mid
    return lo, best


def _search_design(space, idx, th0, lo, hi, alpha_t, cost_fn, torque_fn, progress):
    """Derivative-free design for closed loops outside the SDP (IDA-PBC, underactuated PID-PBC)."""
    from scipy.optimize import NonlinearConstraint, minimize

    def full(x):
        t = th0.copy()
        t[idx] = x
        return t

    def rate(x):
        t = full(x)
        if space.check(t) is not None:
            return -1e3
        return space.rate(t)

    def margin(x):
        return _margins(space, full(x))

    x = np.clip(th0[idx], lo, hi)
    r0 = rate(x)
    if r0 < alpha_t or (torque_fn is not None and torque_fn(full(x)) > 0):
        res = minimize(
            lambda z: -rate(z) + (1e3 * max(0.0, torque_fn(full(z))) if torque_fn else 0.0),
            x,
            method="Nelder-Mead",
            bounds=list(zip(lo, hi)),
            options={"maxfev": 1500, "xatol": 1e-8, "fatol": 1e-10},
        )
        x = np.clip(res.x, lo, hi)
        r0 = rate(x)
        Progress(progress, "tune")(f"search: best rate from the start point {r0:.6g} 1/s")
        if r0 < alpha_t or (torque_fn is not None and torque_fn(full(x)) > 1e-9):
            return None, full(x), r0
    cons = [NonlinearConstraint(rate, alpha_t, np.inf), NonlinearConstraint(margin, 1e-9, np.inf)]
    if torque_fn is not None:
        cons.append(NonlinearConstraint(lambda z: torque_fn(full(z)), -np.inf, 0.0))
    try:
        res = minimize(
            lambda z: cost_fn(full(z)),
            x,
            method="COBYQA",
            bounds=list(zip(lo, hi)),
            constraints=cons,
            options={"maxfev": 800},
        )
    except ValueError:  # pragma: no cover - older scipy
        res = minimize(lambda z: cost_fn(full(z)), x, method="COBYLA", constraints=cons, options={"maxiter": 800})
    xo = np.clip(res.x, lo, hi)
    if rate(xo) < alpha_t or np.any(margin(xo) < 0) or (torque_fn is not None and torque_fn(full(xo)) > 1e-9):
        # back off along the segment to the feasible start
        a, b = 0.0, 1.0
        for _ in range(40):
            mid = 0.5 * (a + b)
            z = x + mid * (xo - x)
            ok = rate(z) >= alpha_t and np.all(margin(z) >= 0) and (torque_fn is None or torque_fn(full(z)) <= 1e-9)
            a, b = (mid, b) if ok else (a, mid)
        xo = x + a * (xo - x)
    return full(xo), full(xo), rate(xo)


def synthesize(
    model,
    rate,
    *,
    certified=True,
    structure="diagonal",
    free=None,
    cost="size",
    bounds=None,
    torque_limit=None,
    x0=None,
    separation=None,
    certify_kw=None,
    simulate=True,
    max_iter=6,
    seed=0,
    prove=False,
    prove_budget_s=60.0,
    progress: ProgressArg = False,
) -> Synthesis:
    r"""Gains that reach a prescribed exponential rate at the least cost (Section 4, done with valid rates).

    Parameters
    ----------
    model : ClosedLoop or GainSpace
        The design to retune (model, ``q*``, law (21)/(35), the gains kept fixed).
    rate : float
        Target rate ``alpha*`` in 1/s (> 0).
    certified : bool
        ``True`` (default): the best certified rate of `pbctune.certify` with its default sampling must
        reach ``alpha*``; ``False``: the true local rate must.
    structure : {"diagonal", "full"}
        Diagonal gains (default) or full symmetric matrices (PID-PBC).
    free : sequence of str, optional
        The gains to choose: PID-PBC ``("kp", "ki")`` by default (``K_D`` kept at the design's value; add
        ``"kd"`` to free it); IDA-PBC ``("kv", "potential")`` by default (kinds, or parameter names).
    cost : {"size", "trace", "torque"} or callable
        ``"size"``: ``||K_P||_F + ||K_I||_F`` (+ ``||K_D||_F`` if free; IDA: the sum of the norms of the
        free gains); ``"trace"``: sum of their traces; ``"torque"``: the peak initial torque
        ``max |u(x0)|`` over the initial conditions ``x0``. A callable receives a dict of the gain
        matrices (cvxpy expressions on the SDP path, where it must be convex; numpy arrays or parameter
        values on the search path) and returns the cost.
    bounds : dict, optional
        ``{"kp": (lo, hi), "ki": (lo, hi), ...}`` bounds of the diagonal entries (eigenvalues for full
        matrices); defaults in `DEFAULT_BOUNDS`.
    torque_limit : float or array_like, optional
        Peak torque allowed on each joint over the trajectories from ``x0``, checked by simulation (the
        design bounds the initial torque and tightens it until the simulated peak complies).
    x0 : array_like (k, 2n), optional
        Initial states (plant coordinates) for the torque criterion and the simulation check; default
        the corners of the region ``|q - q*|_i <= 0.1`` rad at rest.
    separation : float, optional
        Pole separation ``eta`` of the damping margin ``C - (2 + eta) alpha M' > 0`` (SDP path); default 0.2
        for a certified target and 1e-3 for a true-local one.
    certify_kw : dict, optional
        Settings of the final certificate (default: `pbctune.certify`'s defaults, without its simulation,
        which the simulation check here replaces).
    simulate : bool
        Run the simulation check (torques, decay, certified envelope).
    max_iter : int
        Retargeting iterations (each one certificate).
    seed : int
        Seed of the certificates' samples.
    prove : bool or "auto"
        Prove the final certificate's rate with rigorous arithmetic (`certify`'s ``prove``; "auto": loops
        of one degree of freedom); its ``proven_rate`` and ``proof`` are then in the result. Default off.
    prove_budget_s : float
        Wall-clock budget of that proof (a hard deadline).
    progress : bool or callable

    Returns
    -------
    Synthesis
        ``feasible`` False (with the best reachable rate and the remedy in ``message``) when ``alpha*``
        cannot be reached within the bounds.

    Raises
    ------
    PbcError
        ``rate <= 0`` or not finite, bad ``structure``, ``free``, ``cost`` or bounds.

    Notes
    -----
    Certified rates never exceed the true local rate (ERRATA E7), so the design aims at a true rate a
    little above ``alpha*`` and raises that aim by the measured ratio certified/true until the
    certificate, recomputed with the default settings, reaches ``alpha*``.
    """
    progress = Progress(progress, "tune")  # one clock for every message of this call
    t0 = time.perf_counter()
    check_prove_arguments(prove, prove_budget_s)
    space = gain_space(model)
    req = _request(space, rate, certified, structure, free, cost, bounds, x0, torque_limit, separation, simulate)
    max_iter = parse_count(max_iter, "max_iter (design iterations)", minimum=1)
    prob = _Problem(space, req, structure, cost, certify_kw, seed, progress)
    timings = {}
    result_th, cert, r_true, feasible, message, iters, sim, check = _iterate(prob, req, certified, max_iter, timings)
    timings["design"] = time.perf_counter() - t0 - sum(timings.values())
    best = {}
    if not feasible:
        ts = time.perf_counter()
        result_th, cert, r_true, best, message = _best_reachable(prob, req, certified, result_th, cert, message)
        timings["best_reachable"] = time.perf_counter() - ts
    else:
        c = cert.rate if cert is not None else float("nan")
        message = (
            f"the {'certified' if certified else 'true local'} rate "
            f"{(c if certified else r_true):.6g} 1/s reaches the target {req.alpha:.6g} 1/s"
        )
    cl = space.closed_loop(result_th)
    if cert is not None and wants_proof(prove, cert.canonical.n):
        ts = time.perf_counter()
        prove_certificate(cert, prove_budget_s, seed, progress)
        timings["prove"] = time.perf_counter() - ts
    if simulate:
        ts = time.perf_counter()
        sim, check = _simulation_check(space, result_th, cl, req.X0, cert, req.alpha, req.torque_limit)
        timings["simulation"] = timings.get("simulation", 0.0) + time.perf_counter() - ts
    timings["total"] = time.perf_counter() - t0
    return Synthesis(
        target_rate=req.alpha,
        mode="certified" if certified else "local",
        feasible=bool(feasible),
        message=message,
        space=space,
        theta=np.asarray(result_th),
        closed_loop=cl,
        true_local_rate=float(r_true),
        certified_rate=float(cert.rate) if cert is not None else float("nan"),
        certificate=cert,
        cost=prob.cost_of(result_th),
        cost_name=cost if isinstance(cost, str) else "user",
        structure=structure,
        free=req.free,
        bounds={k: req.bounds[k] for k in req.bounds},
        separation=req.eta,
        method=prob.method,
        best_reachable=best,
        simulation=sim,
        check=check,
        iterations=iters,
        timings=timings,
    )


@dataclass
class _Request:
    """A validated synthesis request."""

    alpha: float
    free: tuple
    bounds: dict
    X0: np.ndarray | None
    torque_limit: np.ndarray | None
    eta: float


def _request(space, rate, certified, structure, free, cost, bounds, x0, torque_limit, separation, simulate):
    """Check every argument of `synthesize` and return a `_Request` (`PbcError` naming the input otherwise)."""
    check_flag(certified, "certified")
    check_flag(simulate, "simulate")
    try:
        if isinstance(rate, (bool, np.bool_, str)):
            raise TypeError
        alpha = float(rate)
    except (TypeError, ValueError) as exc:
        raise PbcError(f"the target rate must be a number in 1/s; got {rate!r}.") from exc
    if not np.isfinite(alpha) or alpha <= 0:
        raise PbcError(
            f"the target rate must be positive and finite (in 1/s); got {rate!r}. An exponential rate "
            "alpha > 0 means ||x(t) - x*|| <= c ||x0 - x*|| exp(-alpha t)."
        )
    check_choice(structure, ("diagonal", "full"), "structure")
    if not callable(cost):
        check_choice(cost, ("size", "trace", "torque"), "cost", hint="cost may also be a callable of the gains.")
    if free is None:
        free = ("kp", "ki") if space.kind == "pid" else ("kv", "potential")
    free = (free,) if isinstance(free, str) else tuple(free)
    if space.kind == "pid":
        bad = [f for f in free if f not in ("kp", "ki", "kd")]
        if bad or not free:
            raise PbcError(f"free must name some of 'kp', 'ki', 'kd' for PID-PBC; got {free!r}.")
    else:
        ok_names = set(space.names) | set(space.kinds)
        bad = [f for f in free if f not in ok_names]
        if bad or not free:
            raise PbcError(
                f"free must name parameters {list(space.names)} or kinds {sorted(set(space.kinds))}; got {free!r}."
            )
    bnds = {k: tuple(v) for k, v in DEFAULT_BOUNDS.items()}
    if bounds is not None and not isinstance(bounds, dict):
        raise InputError(f"bounds must be a dict {{name: (lo, hi)}}; got {bounds!r}.")
    for k, v in (bounds or {}).items():
        if k not in bnds and k not in space.names:
            raise PbcError(f"unknown bound {k!r}; give bounds for {sorted(bnds)}.")
        if isinstance(v, (str, bytes)) or np.ndim(v) != 1 or len(v) != 2:
            raise InputError(f"bounds[{k!r}] must be a pair (lo, hi) of numbers; got {v!r}.")
        lo_, hi_ = parse_number(v[0], f"bounds[{k!r}] lo"), parse_number(v[1], f"bounds[{k!r}] hi")
        if not lo_ < hi_:
            raise PbcError(f"bounds[{k!r}] = {v!r}: need lo < hi.")
        bnds[k] = (lo_, hi_)
    for k in ("kp", "kd", "kv", "potential"):
        if bnds[k][0] < 0:
            raise PbcError(f"bounds[{k!r}]: the lower bound must be >= 0 (positive semidefinite gains).")
    if bnds["ki"][0] <= 0:
        raise PbcError("bounds['ki']: the lower bound must be > 0 (K_I positive definite).")
    X0 = None
    if cost == "torque" or torque_limit is not None or simulate:
        remedy = f"give initial states (q, p) of 2n = {2 * space.system.n} numbers each"
        X0 = _box_corner_states(space) if x0 is None else np.atleast_2d(real_array(x0, "x0", remedy))
        if X0.ndim != 2 or X0.shape[1] != 2 * space.system.n or not np.all(np.isfinite(X0)):
            raise PbcError(f"x0 must have 2n = {2 * space.system.n} columns (q, p); got shape {X0.shape}.")
    if torque_limit is not None:
        m = space.system.m
        tl = real_array(torque_limit, "torque_limit", f"give one number or {m} (one per input), in N m")
        if tl.ndim > 1 or tl.size not in (1, m):
            raise InputError(f"torque_limit needs one number or {m} (one per input); got {torque_limit!r}.")
        tl = np.broadcast_to(tl.reshape(-1), (m,))
        if not np.all(np.isfinite(tl) & (tl > 0)):
            raise PbcError(f"torque_limit must be positive; got {torque_limit!r}.")
        torque_limit = tl
    eta = (0.2 if certified else 1e-3) if separation is None else parse_number(separation, "separation")
    if eta < 0:
        raise PbcError(f"separation must be >= 0; got {separation!r}.")
    return _Request(alpha, free, bnds, X0, torque_limit, eta)


class _Problem:
    """The design step of a synthesis: the SDP for fully actuated PID-PBC, a local search otherwise."""

    def __init__(self, space, req, structure, cost, certify_kw, seed, progress):
        self.space, self.req, self.cost, self.progress = space, req, cost, progress
        self.use_sdp = space.kind == "pid" and space.system.m == space.system.n
        self.method = "sdp (shifted-energy LMIs)" if self.use_sdp else "search (COBYQA on the true local rate)"
        self.certify_kw = {"empirical": False, **(certify_kw or {})}
        self.certify_kw.setdefault("seed", seed)
        self.idx, self.th_ref = _free_entries(space, req.free, structure)
        bnds = req.bounds
        self.prog = (
            _PIDProgram(space, structure, req.free, bnds, cost, req.X0, req.torque_limit) if self.use_sdp else None
        )
        if not self.use_sdp:
            kinds = space.kinds
            pick = [bnds.get(space.names[t], bnds[kinds[t] if kinds[t] in bnds else "shape"]) for t in self.idx]
            self.lo, self.hi = np.array([b[0] for b in pick]), np.array([b[1] for b in pick])
        #: per-input scaling of the torque bound, tightened when a simulated peak exceeds the limit
        self.tscale = None if req.torque_limit is None else np.ones(space.system.m)

    def cost_of(self, th):
        return _cost_value(self.space, th, self.cost, self.req.free, self.idx, self.req.X0)

    def design(self, a, e):
        """Gains of least cost with design rate ``a`` and pole separation ``e``, or None."""
        if self.use_sdp:
            assert self.prog is not None  # built whenever use_sdp
            return self.prog.solve(a, e, self.tscale)
        tf = None
        if self.req.torque_limit is not None:
            space, X0, lim = self.space, self.req.X0, self.tscale * self.req.torque_limit

            def torque_excess(th):
                return float(np.max(np.abs(space.controls(th, X0)) / lim) - 1.0)

            tf = torque_excess

        sol, _, _ = _search_design(
            self.space, self.idx, self.th_ref, self.lo, self.hi, a, self.cost_of, tf, self.progress
        )
        return sol

    def certify(self, th):
        """``(certificate or None, rate or NaN, error message or None)`` of the closed loop at ``th``."""
        from .._certify._certify import certify

        try:
            cert = certify(self.space.closed_loop(th), **self.certify_kw)
            return cert, float(cert.rate), None
        except CertificateError as exc:
            return None, float("nan"), str(exc)


def _iterate(prob, req, certified, max_iter, timings):
    """Raise the design rate until the candidate's true (or certified) rate reaches the target."""
    space, alpha = prob.space, req.alpha
    iters = []
    alpha_t = alpha * (1 + (1e-3 if certified else 1e-5))
    result_th, cert, r_true, sim, check = None, None, float("nan"), None, {}
    feasible = False
    message = ""
    for it in range(max_iter):
        th = prob.design(alpha_t, req.eta)
        if th is None:
            break
        cl = space.closed_loop(th)
        r_true = space.rate(th)  # = local_rate(cl): the same Jacobian, from the program compiled for the structure
        entry = {"design_rate": alpha_t, "true_local_rate": r_true, "cost": prob.cost_of(th)}
        prob.progress(
            f"candidate {it + 1}: design rate {alpha_t:.6g}, true local rate {r_true:.6g}, cost {entry['cost']:.6g}"
        )
        if req.torque_limit is not None:
            ts = time.perf_counter()
            sim, check = _simulation_check(space, th, cl, req.X0, None, alpha, req.torque_limit)
            timings["simulation"] = timings.get("simulation", 0.0) + time.perf_counter() - ts
            peak = np.asarray(check["peak_torque"])
            entry["peak_torque"] = peak.tolist()
            if np.any(peak > req.torque_limit * (1 + 1e-9)):
                prob.tscale = prob.tscale * np.minimum(1.0, req.torque_limit / peak * 0.995)
                entry["note"] = "simulated peak torque over the limit: initial-torque bound tightened"
                iters.append(entry)
                continue
        if r_true < alpha * (1 - 1e-12) and not certified:
            alpha_t *= (alpha / r_true) * (1 + 1e-6)
            iters.append(entry)
            continue
        ts = time.perf_counter()
        cert, c, err = prob.certify(th)
        if err is not None:
            entry["certificate_error"] = err
        timings["certify"] = timings.get("certify", 0.0) + time.perf_counter() - ts
        entry["certified_rate"] = c
        iters.append(entry)
        prob.progress(f"candidate {it + 1}: certified rate {c:.6g} 1/s")
        result_th = th
        if not certified:
            feasible = r_true >= alpha * (1 - 1e-12)
            break
        if np.isfinite(c) and c >= alpha:
            feasible = True
            break
        if not np.isfinite(c) or c <= 0:
            message = f"the candidate could not be certified ({entry.get('certificate_error', 'no certificate')})."
            alpha_t *= 1.05
            continue
        alpha_t = max(alpha_t * 1.0005, alpha_t * (alpha / c) * (1 + 2e-4))
    prob.alpha_reached = alpha_t
    return result_th, cert, r_true, feasible, message, iters, sim, check


def _best_reachable(prob, req, certified, result_th, cert, message):
    """The best design within the bounds when the target is infeasible, and the message that says so."""
    space, alpha, eta, bnds = prob.space, req.alpha, req.eta, req.bounds
    cands = []
    th_true = None
    if prob.use_sdp:
        # the fastest designs within the bounds: critically damped (the best true local rate of the LMIs),
        # and, for a certified target, also with the pole separation (often certified better)
        _, th_true = _bisect_max(lambda a: prob.design(a, min(eta, 1e-3)), alpha * 1e-6, prob.alpha_reached)
        if th_true is not None:
            cands.append(th_true)
        if certified and eta > 1e-3:
            _, th_sep = _bisect_max(lambda a: prob.design(a, eta), alpha * 1e-6, prob.alpha_reached)
            if th_sep is not None:
                cands.append(th_sep)
    else:
        # maximize the true local rate from the design point (a local search)
        th_true = _search_design(
            space, prob.idx, prob.th_ref, prob.lo, prob.hi, np.inf, prob.cost_of, None, prob.progress
        )[1]
        cands.append(th_true)
    if not cands:
        raise PbcError(
            f"no admissible gains within the bounds {bnds} satisfy the constraints at any positive rate"
            + (f" with peak torque <= {req.torque_limit.tolist()}" if req.torque_limit is not None else "")
            + ". Relax the torque limit or the bounds."
        )
    r_best_true = max(space.rate(t) for t in cands)
    scored = []
    for t in cands:
        cb, rb, _ = prob.certify(t)
        scored.append((rb, t, cb))
    if result_th is not None and cert is not None and np.isfinite(cert.rate):
        scored.append((float(cert.rate), result_th, cert))
    if certified:
        c_best, th_des, cert_b = max(scored, key=lambda z: z[0] if np.isfinite(z[0]) else -np.inf)
    else:
        c_best, th_des, cert_b = max(scored, key=lambda z: space.rate(z[1]))
    r_des = space.rate(th_des)
    best = {
        "true_local_rate": float(max(r_best_true, r_des)),
        "certified_rate": c_best,
        "gains_true": jsonable(space.matrices(th_true)) if th_true is not None else None,
        "gains_certified": jsonable(space.matrices(th_des)),
    }
    what = "certified" if certified else "true local"
    lim = "" if req.torque_limit is None else f" and peak torque <= {np.round(req.torque_limit, 6).tolist()}"
    br = (
        f"the best reachable true local rate is {best['true_local_rate']:.6g} 1/s"
        + (" (by the sufficient shifted-energy LMIs)" if prob.use_sdp else " (best found by a local search)")
        + (f" and the best certified rate {c_best:.6g} 1/s" if certified else "")
    )
    message = (
        f"INFEASIBLE: the target {what} rate {alpha:.6g} 1/s cannot be reached with gains within the "
        f"bounds {{{', '.join(f'{k}: {bnds[k]}' for k in req.free if k in bnds)}}}{lim}: {br}. Remedy: "
        "raise the upper bounds of the gains, relax the torque limit, or lower the target."
        + (" " + message if message else "")
    )
    return th_des, cert_b, r_des, best, message
