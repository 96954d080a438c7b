"""The checks of `simulate`'s arguments: every bad value is refused by name before anything is traced."""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional, Union

import numpy as np

from .._errors import InputError
from .._util._checks import check_flag, real_array
from .._util._parse import parse_count, parse_number, parse_positive

__all__ = ["SimulateArguments", "check_arguments"]

#: Largest number of saved times (each costs 2n + m + 1 floats per trajectory; beyond this a typo is likelier).
MAX_POINTS = 10_000_000


class SimulateArguments(NamedTuple):
    """`simulate`'s arguments after their checks (plain floats and ints, the states and times as arrays)."""

    x0: np.ndarray
    ts: np.ndarray
    rtol: float
    atol: float
    pcoeff: float
    icoeff: float
    dtmax: Optional[float]
    max_steps: int
    dt0: Optional[float]
    chunk: int
    progress: Union[bool, Callable[..., Any]]


def _states(x0: Any, n2: int) -> np.ndarray:
    remedy = f"give one state of 2n = {n2} numbers (q, p) or an array (k, {n2})"
    x = real_array(x0, "x0", remedy)
    x = np.atleast_2d(x)
    if x.ndim != 2 or x.shape[1] != n2:
        raise InputError(f"initial states must have 2n = {n2} entries (q, p); got shape {np.shape(x0)}. {remedy}.")
    if len(x) == 0:
        raise InputError("no initial states given; pass at least one state (q, p).")
    if not np.all(np.isfinite(x)):
        raise InputError("x0: initial states contain NaN or inf; give finite (q, p).")
    return x


def _times(t_final: Any, n_points: Any, t_eval: Any) -> np.ndarray:
    if t_eval is not None:
        if t_final is not None or n_points is not None:
            raise InputError(
                "give either t_eval (the saved times) or t_final and n_points (an even grid on [0, t_final]), not both."
            )
        remedy = "give at least two finite, non-decreasing times, e.g. numpy.linspace(0, 5, 501)"
        ts = real_array(t_eval, "t_eval", remedy)
        if ts.ndim != 1:
            raise InputError(f"t_eval must be one-dimensional; got shape {ts.shape}. {remedy[0].upper() + remedy[1:]}.")
        if len(ts) < 2 or not np.all(np.isfinite(ts)) or np.any(np.diff(ts) < 0) or ts[-1] <= ts[0]:
            raise InputError("t_eval must hold at least two finite, non-decreasing times with t_eval[-1] > t_eval[0].")
        return ts
    tf = 5.0 if t_final is None else parse_positive(t_final, "t_final (the horizon)", unit="of seconds")
    k = 501 if n_points is None else parse_count(n_points, "n_points (saved times)", minimum=2)
    if k > MAX_POINTS:
        raise InputError(
            f"n_points = {k} saved times is more than {MAX_POINTS:,} (memory: 2n + 1 floats each per trajectory); "
            "save fewer points, or pass t_eval with the times you need."
        )
    return np.linspace(0.0, tf, k)


def _optional_positive(value: Any, what: str) -> Optional[float]:
    return None if value is None else parse_positive(value, what, unit="of seconds")


def _coefficient(value: Any, what: str) -> float:
    v = parse_number(value, what)
    if v < 0:
        raise InputError(f"{what}: expected a number >= 0, got {v!r}; e.g. pcoeff=0.3, icoeff=0.3 (diffrax's PI).")
    return v


def _tolerance(value: Any, what: str, upper: float) -> float:
    v = parse_positive(value, what)
    if not v < upper:
        raise InputError(f"{what}: expected a tolerance below {upper:g}, got {v!r}; e.g. rtol=1e-6, atol=1e-9.")
    return v


def check_arguments(
    closed_loop, x0, t_final, n_points, t_eval, rtol, atol, pcoeff, icoeff, dtmax, max_steps, dt0, fast, chunk, progress
) -> SimulateArguments:
    """Check and normalise `simulate`'s arguments (see there); an `InputError` naming the first bad one."""
    from .._loop._closed_loop import ClosedLoop

    if not isinstance(closed_loop, ClosedLoop):
        raise InputError(
            f"closed_loop must be a ClosedLoop (from pbctune.pid_pbc or pbctune.ida_pbc); got {type(closed_loop).__name__}."
        )
    x = _states(x0, 2 * closed_loop.n)
    ts = _times(t_final, n_points, t_eval)
    rt = _tolerance(rtol, "rtol", 1.0)
    at = _tolerance(atol, "atol", np.inf)
    pc, ic = _coefficient(pcoeff, "pcoeff"), _coefficient(icoeff, "icoeff")
    if pc + ic == 0.0:
        raise InputError("pcoeff and icoeff are both 0: the step size would never change; e.g. pcoeff=0.3, icoeff=0.3.")
    steps = parse_count(max_steps, "max_steps (step budget per trajectory)", minimum=1)
    batch = parse_count(chunk, "chunk (trajectories per compiled batch)", minimum=1)
    check_flag(fast, "fast")
    if not (isinstance(progress, (bool, np.bool_)) or callable(progress)):
        raise InputError(f"progress must be True, False or a callable progress(done, total); got {progress!r}.")
    return SimulateArguments(
        x0=x,
        ts=ts,
        rtol=rt,
        atol=at,
        pcoeff=pc,
        icoeff=ic,
        dtmax=_optional_positive(dtmax, "dtmax (the largest step)"),
        max_steps=steps,
        dt0=_optional_positive(dt0, "dt0 (the initial step)"),
        chunk=batch,
        progress=bool(progress) if isinstance(progress, (bool, np.bool_)) else progress,
    )
