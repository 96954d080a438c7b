"""Batched simulation of closed loops (pbctune's Rosenbrock methods or diffrax)."""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import InputError, ModelError, PbcError
from .._util._batch import chunks, pow2_bucket
from .._util._options import check_choice
from .._util._program_cache import cached_jit
from ._arguments import check_arguments
from ._field import closed_loop_field, describe_field
from ._rosenbrock import RODAS4, RODAS5, rosenbrock_solve

__all__ = ["SimulationResult", "simulate"]


@dataclass
class SimulationResult:
    """Trajectories of a closed loop.

    Attributes
    ----------
    t : ndarray (T,)
    x : ndarray (k, T, 2n)
        States ``(q, p)`` in the plant's coordinates.
    u : ndarray (k, T, m)
        Control inputs along the trajectories.
    Hd : ndarray (k, T)
        Closed-loop energy ``H_d`` (17) along the trajectories.
    x_star : ndarray (2n,)
    field : str
        ``"plant"`` (14) under the law, or ``"target"`` (16).
    stats : dict
        Solver, tolerances, step control (``pcoeff``, ``icoeff``, ``max_steps``),
        steps taken (max and mean over the batch, rejected steps), which
        implementation of the field was used, the compiled batch size, wall time.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    Hd: np.ndarray
    x_star: np.ndarray
    field: str
    stats: dict = dataclasses.field(default_factory=dict)  # the `field` attribute shadows the name here

    @property
    def n(self):
        return self.x.shape[-1] // 2

    @property
    def q(self):
        """Configurations, shape (k, T, n)."""
        return self.x[..., : self.n]

    @property
    def p(self):
        """Momenta, shape (k, T, n)."""
        return self.x[..., self.n :]

    def error(self):
        """State error ``x(t) - x*``, shape (k, T, 2n)."""
        return self.x - self.x_star

    def error_norm(self):
        """``||x(t) - x*||`` in the plant's coordinates, shape (k, T)."""
        return np.linalg.norm(self.error(), axis=-1)

    def joint_errors(self):
        """Per-joint position errors ``q(t) - q*``, shape (k, T, n)."""
        return self.q - self.x_star[: self.n]

    def settling_times(self, tol=0.02):
        """Per-joint 2 % settling time: last time ``|q_i - q*_i|`` exceeds ``tol |q_i(0) - q*_i|``.

        Returns an array (k, n); NaN if not settled within the horizon, 0 if never outside.
        """
        from .._util._parse import parse_positive

        tol = parse_positive(tol, "tol (the settling band, relative to the initial error)")
        if not tol < 1:
            raise InputError(f"tol must be below 1 (a band relative to the initial error, e.g. 0.02); got {tol!r}.")
        e = np.abs(self.joint_errors())  # (k, T, n)
        thr = tol * np.maximum(e[:, :1, :], 1e-300)
        above = e > thr
        T = e.shape[1]
        any_above = above.any(axis=1)  # (k, n)
        last = T - 1 - np.argmax(above[:, ::-1, :], axis=1)  # last index above the threshold
        out = np.full(any_above.shape, np.nan)
        out[~any_above] = 0.0
        settled = any_above & (last < T - 1)
        out[settled] = self.t[np.minimum(last + 1, T - 1)][settled]
        return out


#: The solvers by name: diffrax's class names, and the names of pbctune's own (below). diffrax is imported only where a program is traced (a
#: warm start runs the saved simulation program without it: about 0.4 s of every command's start).
_SOLVERS = {
    "tsit5": "Tsit5",
    "dopri5": "Dopri5",
    "dopri8": "Dopri8",
    "kvaerno3": "Kvaerno3",
    "kvaerno4": "Kvaerno4",
    "kvaerno5": "Kvaerno5",
}

#: pbctune's own Rosenbrock methods (`pbctune._simulate._rosenbrock`), by name.
_ROSENBROCK = {"rodas4": RODAS4, "rodas5": RODAS5}
_SOLVERS.update({name: tab.name for name, tab in _ROSENBROCK.items()})

#: Integration outcomes as small integers, from diffrax's public RESULTS comparisons (vmap-safe).
_SUCCESS, _MAX_STEPS, _OTHER_FAILURE = 0, 1, 2


def _result_code(result):
    """``_SUCCESS``, ``_MAX_STEPS`` or ``_OTHER_FAILURE`` for a diffrax result (traceable)."""
    import diffrax

    code = jnp.where(
        result == diffrax.RESULTS.successful,
        _SUCCESS,
        jnp.where(result == diffrax.RESULTS.max_steps_reached, _MAX_STEPS, _OTHER_FAILURE),
    )
    return code.astype(jnp.int64)  # strongly typed: a saved program returns it so too (pbctune._util._program_cache)


def _solver(name):
    """A solver's name (lower case, checked) or the diffrax solver instance given."""
    if isinstance(name, str):
        return check_choice(
            name.lower(),
            sorted(_SOLVERS),
            "solver",
            hint=f"unknown solver {name!r}: pass one of these names or a diffrax solver instance "
            "(e.g. diffrax.Kvaerno5()).",
        )
    diffrax = sys.modules.get("diffrax")  # whoever made a diffrax solver has imported diffrax
    if diffrax is None or not isinstance(name, diffrax.AbstractSolver):
        raise InputError(f"solver must be a name ({sorted(_SOLVERS)}) or a diffrax solver instance; got {name!r}.")
    return name


def _solver_name(solver) -> str:
    """diffrax's class name of a solver given by name or as an instance."""
    return _SOLVERS[solver] if isinstance(solver, str) else type(solver).__name__


#: Smallest compiled batch, so that every batch size <= 8 shares one compilation (the certificate's
#: empirical check simulates 6 trajectories; `pbctune reproduce` one more with the same program). Rows
#: are not free: PERA S3 for 3 s at rtol 1e-9 took 0.26 s for one trajectory, 0.64 s for a batch of 4,
#: 0.85 s for 8 and 1.44 s for 16 (2 cores).
_MIN_BATCH = 8


@cached_jit(checks_as_nan=True)  # simulate() validates ts and dt0 before diffrax checks them
def _solve_batch(closed_loop, fn, solver, x0, ts, rtol, atol, pcoeff, icoeff, dtmax, max_steps, dt0):
    """Integrate a batch and evaluate ``u`` and ``H_d`` on the saved states (one compiled program).

    ``solver``: a name of `_SOLVERS` (the solver is made here, while tracing) or a diffrax solver.
    """
    if solver in _ROSENBROCK:
        return _rosenbrock_batch(closed_loop, fn, solver, x0, ts, rtol, atol, pcoeff, icoeff, dtmax, max_steps, dt0)
    import diffrax

    if isinstance(solver, str):
        solver = getattr(diffrax, _SOLVERS[solver])()
    term = diffrax.ODETerm(lambda t, y, args: fn(y))
    controller = diffrax.PIDController(rtol=rtol, atol=atol, pcoeff=pcoeff, icoeff=icoeff, dtmax=dtmax)

    def one(y0):
        sol = diffrax.diffeqsolve(
            term,
            solver,
            ts[0],
            ts[-1],
            dt0,
            y0,
            saveat=diffrax.SaveAt(ts=ts),
            stepsize_controller=controller,
            max_steps=max_steps,
            throw=False,
        )
        ys = sol.ys
        assert ys is not None  # SaveAt(ts=...) always saves
        u, Hd = _controls_and_energy(closed_loop, fn, ys, y0)
        steps = [jnp.asarray(sol.stats[k]).astype(jnp.int64) for k in ("num_steps", "num_rejected_steps")]
        return ys, u, Hd, *steps, _result_code(sol.result)  # strongly typed (diffrax's counts are weak)

    return jax.vmap(one)(x0)


def _controls_and_energy(closed_loop, fn, ys, y0):
    """``u`` and ``H_d`` on the saved states of one trajectory; NaN past a failure (where states are inf)."""
    ok = jnp.all(jnp.isfinite(ys), axis=-1, keepdims=True)
    ysafe = jnp.where(ok, ys, y0)
    u, Hd = jax.vmap(lambda y: (fn.parts(y)[1], closed_loop.Hd_x(y)))(ysafe)
    return jnp.where(ok, u, jnp.nan), jnp.where(ok[:, 0], Hd, jnp.nan)


def _rosenbrock_batch(closed_loop, fn, solver, x0, ts, rtol, atol, pcoeff, icoeff, dtmax, max_steps, dt0):
    """`_solve_batch` with one of pbctune's Rosenbrock methods (one loop over the whole batch)."""
    ys, ns, nr, code = rosenbrock_solve(
        fn,
        x0,
        ts,
        rtol,
        atol,
        tableau=_ROSENBROCK[solver],
        pcoeff=pcoeff,
        icoeff=icoeff,
        dtmax=dtmax,
        max_steps=max_steps,
        dt0=dt0,
    )
    u, Hd = jax.vmap(lambda y, y0: _controls_and_energy(closed_loop, fn, y, y0))(ys, x0)
    return ys, u, Hd, ns.astype(jnp.int64), nr.astype(jnp.int64), code.astype(jnp.int64)


@cached_jit
def _eval_field(fn, x):
    return jax.vmap(fn)(x)


def simulate(
    closed_loop,
    x0,
    t_final=None,
    *,
    n_points=None,
    t_eval=None,
    field="plant",
    solver="rodas5",
    rtol=1e-6,
    atol=1e-9,
    pcoeff=0.3,
    icoeff=0.3,
    dtmax=None,
    max_steps=100_000,
    dt0=None,
    fast=True,
    chunk=1024,
    progress=False,
) -> SimulationResult:
    """Simulate a closed loop from one or many initial states (batched with `jax.vmap`).

    Parameters
    ----------
    closed_loop : ClosedLoop
    x0 : array_like (2n,) or (k, 2n)
        Initial states ``(q, p)`` in the plant's coordinates, at time ``t_eval[0]``
        (0 by default).
    t_final : float, optional
        Horizon in seconds (default 5); not together with ``t_eval``.
    n_points : int, optional
        Number of saved, evenly spaced times in ``[0, t_final]`` (default 501); not together
        with ``t_eval``.
    t_eval : array_like, optional
        Saved times, non-decreasing; integration runs from ``t_eval[0]`` to ``t_eval[-1]``.
    field : {"plant", "target"}
        ``"plant"``: the plant (14) driven by the control law (the algebraic
        loop in ``ydot`` solved exactly); ``"target"``: ``F_d grad H_d`` (16).
    solver : str or diffrax solver
        ``"rodas5"`` (default) or ``"rodas4"``: pbctune's Rosenbrock methods of
        order 5 and 4 (L-stable, one Jacobian and one factorization per step, no
        Newton iterations), for stiff loops (PERA S1 has a mode near -3300 1/s);
        ``"kvaerno4"``, ``"kvaerno5"``, ``"kvaerno3"``: diffrax's L-stable
        ESDIRKs; ``"tsit5"``, ``"dopri5"``, ``"dopri8"`` for non-stiff loops; or
        any diffrax solver instance. On PERA, the UR5 and the Panda Rodas5 is 1.5-2.4x faster than
        Rodas4 and 4-7x faster than Kvaerno4 at the same tolerances, with
        smaller errors (``benchmarks/simulate.py``).
    rtol, atol : float
        Tolerances of the step-size controller (and of an ESDIRK's Newton
        iterations). The defaults give errors of about 1e-7 in the state
        on PERA; ``||x - x*||`` is then accurate to about ``rtol ||x*|| + atol``,
        so fit decay rates far into the tail with tighter values (e.g.
        ``rtol=1e-10, atol=1e-13``).
    pcoeff, icoeff : float
        Coefficients of the PI step-size controller (`diffrax.PIDController`);
        ``pcoeff=0, icoeff=1`` is diffrax's default I controller.
    dtmax : float, optional
        Largest step.
    max_steps : int
        Step budget per trajectory.
    dt0 : float, optional
        Initial step (default chosen by the controller).
    fast : bool
        Use the fast plant field of PID-PBC loops (`PIDPlantField`); ``False``
        integrates `ClosedLoop.plant_field` itself.
    chunk : int
        Largest number of trajectories per compiled batch (memory bound).
    progress : bool or callable
        ``True`` prints a line per chunk to stderr; a callable is called as
        ``progress(done, total)``.

    Returns
    -------
    SimulationResult

    Raises
    ------
    InputError
        Any argument of the wrong type or value, named (checked before anything is
        compiled): states of the wrong shape or not finite, a bad time grid, ``t_eval``
        together with ``t_final`` or ``n_points``, tolerances outside ``(0, 1)``, a step
        budget below 1, a flag that is not a boolean.
    OptionError
        Unknown ``field`` or ``solver``.
    PbcError
        A trajectory that failed (step budget exhausted, or NaN/inf from the model: a
        `ModelError`).
    """
    args = check_arguments(
        closed_loop,
        x0,
        t_final,
        n_points,
        t_eval,
        rtol,
        atol,
        pcoeff,
        icoeff,
        dtmax,
        max_steps,
        dt0,
        fast,
        chunk,
        progress,
    )
    x0, ts, rtol, atol, pcoeff, icoeff, dtmax, max_steps, dt0, chunk, progress = args
    fn = closed_loop_field(closed_loop, field, fast=fast)
    sol_obj = _solver(solver)
    f0 = np.asarray(_eval_field(fn, jnp.asarray(x0)))
    if not np.all(np.isfinite(f0)):
        i = int(np.nonzero(~np.all(np.isfinite(f0), axis=1))[0][0])
        raise ModelError(
            f"the closed-loop vector field is NaN or inf at the initial state x0[{i}] = {x0[i].tolist()}: "
            "M(q), U(q) or grad U(q) of the model is not finite there. Fix the model or start elsewhere."
        )
    k, T = len(x0), len(ts)
    B = max(pow2_bucket(k, max(1, int(chunk))), min(_MIN_BATCH, int(chunk)))
    Tb = max(8, pow2_bucket(T))
    ts_pad = np.concatenate([ts, np.full(Tb - T, ts[-1])])
    if progress is True:  # a bar on a terminal, plain lines otherwise (pbctune._util._progress)
        from .._util._progress import Progress

        progress = Progress(True, "simulate").counter("trajectories")
    rtol_j, atol_j = jnp.asarray(float(rtol)), jnp.asarray(float(atol))
    dtmax_j = None if dtmax is None else jnp.asarray(float(dtmax))
    dt0_j = None if dt0 is None else jnp.asarray(float(dt0))
    t0 = time.perf_counter()
    xs_, us_, hs_, ns_, nr_, rs_ = [], [], [], [], [], []
    if callable(progress):
        progress(0, k)  # starts the clock (the first batch includes the compilation)
    for start, xb, keep in chunks(x0, B):
        ys, u, Hd, ns, nr, res = _solve_batch(
            closed_loop,
            fn,
            sol_obj,
            jnp.asarray(xb),
            jnp.asarray(ts_pad),
            rtol_j,
            atol_j,
            float(pcoeff),
            float(icoeff),
            dtmax_j,
            int(max_steps),
            dt0_j,
        )
        xs_.append(np.asarray(ys)[:keep, :T])
        us_.append(np.asarray(u)[:keep, :T])
        hs_.append(np.asarray(Hd)[:keep, :T])
        ns_.append(np.asarray(ns)[:keep])
        nr_.append(np.asarray(nr)[:keep])
        rs_.append(np.asarray(res)[:keep])
        if callable(progress):
            progress(min(start + B, k), k)
    ys = np.concatenate(xs_)
    u = np.concatenate(us_)
    Hd = np.concatenate(hs_)
    nsteps, nrej, res = np.concatenate(ns_), np.concatenate(nr_), np.concatenate(rs_)
    wall = time.perf_counter() - t0
    _raise_failures(res, nsteps, nrej, ys, ts, x0, max_steps)
    stats = {
        "solver": _solver_name(sol_obj),
        "rtol": float(rtol),
        "atol": float(atol),
        "pcoeff": float(pcoeff),
        "icoeff": float(icoeff),
        "max_steps": int(max_steps),
        "field": field,
        "field_impl": describe_field(fn),
        "steps_max": int(nsteps.max()),
        "steps_mean": float(nsteps.mean()),
        "rejected_mean": float(nrej.mean()),
        "wall_s": wall,
        "trajectories": k,
        "batch": B,
    }
    return SimulationResult(t=ts, x=ys, u=u, Hd=Hd, x_star=np.asarray(closed_loop.x_star), field=field, stats=stats)


def _raise_failures(res, nsteps, nrej, ys, ts, x0, max_steps):
    """Turn diffrax's result codes into errors that name the trajectory, the cause and a remedy."""
    ok = res == _SUCCESS
    if np.all(ok):
        return
    bad = int(np.nonzero(~ok)[0][0])
    fin = np.all(np.isfinite(ys[bad]), axis=-1)
    last = int(np.nonzero(fin)[0][-1]) if fin.any() else 0
    where = f"after t = {ts[last]:.6g} s (last saved state x = {ys[bad, last].tolist()})"
    collapsed = nrej[bad] > 0.5 * nsteps[bad] or res[bad] != _MAX_STEPS
    if collapsed:
        raise ModelError(
            f"the integration of trajectory {bad} (x0 = {x0[bad].tolist()}) failed {where}: the step size collapsed "
            f"({int(nrej[bad])} of {int(nsteps[bad])} steps rejected), which means the vector field returns NaN or inf "
            "ahead of that state or the trajectory escapes. Check that M(q) stays positive definite and U(q), grad U(q) "
            "finite along the trajectory, or start closer to the equilibrium."
        )
    raise PbcError(
        f"the integration of trajectory {bad} (x0 = {x0[bad].tolist()}) reached max_steps={max_steps} "
        f"{where}. Raise max_steps, loosen rtol/atol, or, with an explicit solver, use the default implicit one (solver='rodas5')."
    )
