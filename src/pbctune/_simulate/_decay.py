"""Decay rates measured on simulated trajectories: fits and tail envelopes."""

from __future__ import annotations

import numpy as np

from .._errors import InputError
from .._util._checks import real_array
from .._util._parse import parse_count, parse_positive

__all__ = ["joint_empirical_rates", "empirical_rate"]


def _tail_envelope(e):
    """``max_{s >= t} |e(s)|`` along the last axis."""
    e = np.abs(np.asarray(e, dtype=float))
    return np.flip(np.maximum.accumulate(np.flip(e, axis=-1), axis=-1), axis=-1)


def _window(lo, hi) -> None:
    """``0 < lo < hi <= 1``: the relative window of the fit."""
    a, b = parse_positive(lo, "lo"), parse_positive(hi, "hi")
    if not (a < b <= 1.0):
        raise InputError(f"the fit's window needs 0 < lo < hi <= 1 (relative to ||x(0)||); got lo={lo!r}, hi={hi!r}.")


def joint_empirical_rates(sim, *, lo=1e-8, hi=1e-3, trajectory=0):
    """Per-joint decay rates fitted to the tail envelope of ``|q_i(t) - q*_i|``.

    Parameters
    ----------
    sim : SimulationResult
    lo, hi : float
        Relative window of `empirical_rate` on the envelope.
    trajectory : int
        Which trajectory of ``sim``.

    Returns
    -------
    ndarray (n,)
        In 1/s; NaN where the window holds fewer than 5 samples (horizon too short).
    """

    _window(lo, hi)
    k = len(sim.x)
    i = parse_count(trajectory, "trajectory", minimum=0)
    if i >= k:
        raise InputError(f"trajectory must be in 0..{k - 1} (this result holds {k}); got {trajectory!r}.")
    e = sim.joint_errors()[i]  # (T, n)
    env = _tail_envelope(e.T)
    return np.array([empirical_rate(sim.t, env[i], lo=lo, hi=hi) for i in range(env.shape[0])])


def empirical_rate(t, norms, *, lo=1e-9, hi=1e-3):
    """Decay rate fitted to ``log ||x(t)||`` where ``lo < ||x|| / ||x(0)|| < hi``.

    A least-squares slope over the tail of a trajectory, where the slowest
    mode dominates. Returns NaN if fewer than 5 samples fall in the window.

    Parameters
    ----------
    t : array_like, shape (k,)
    norms : array_like, shape (k,)
        ``||x(t) - x*||`` along one trajectory.
    lo, hi : float
        Relative window on the norm.

    Returns
    -------
    float
        The fitted rate in 1/s.
    """
    _window(lo, hi)
    t = real_array(t, "t", "give the saved times of one trajectory, a 1-D array")
    r = real_array(norms, "norms", "give ||x(t) - x*|| of one trajectory, a 1-D array")
    if t.ndim != 1 or r.ndim != 1 or len(t) != len(r):
        raise InputError(
            f"t and norms must be 1-D arrays of the same length (one trajectory); got shapes {t.shape} and {r.shape}."
        )
    if len(r) == 0:
        raise InputError("t and norms are empty; give the samples of one trajectory.")
    r0 = r[0] if r[0] > 0 else r.max()
    rel = r / r0
    # the window starts once the norm first drops below hi (skip early transients)
    start = np.argmax(rel < hi) if np.any(rel < hi) else len(rel)
    sel = np.zeros_like(rel, dtype=bool)
    sel[start:] = (rel[start:] > lo) & (rel[start:] < hi)
    if sel.sum() < 5:
        return float("nan")
    slope = np.polyfit(t[sel], np.log(r[sel]), 1)[0]
    return float(-slope)
