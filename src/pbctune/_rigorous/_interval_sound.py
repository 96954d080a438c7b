"""Numpy intervals whose elementary functions are proven by arb: the evaluations that decide a proof (issue 10).

`IntervalBackend` is rigorous for ``+ - * /``, ``sqrt`` and sums under its stated assumption (numpy
performs them as IEEE 754 double operations, correctly rounded to nearest, and every result is moved one
ulp outward), but its ``sin, cos, exp, log, tanh, asinh`` are the platform's libm values widened by a few
ulps, which nothing proves. `SoundIntervalBackend` keeps the vectorized numpy arithmetic and replaces only
those values: each function is evaluated in arb ball arithmetic (python-flint) at the interval's end
points (the floats themselves, taken as exact), and the balls are rounded outward to floats. The rest of
each rule (monotonicity, the extrema of ``sin`` and ``cos`` inside an interval) is the same as the screen's.

Compared with evaluating a whole program in arb, the end points' intervals keep what midpoint-radius balls
lose on wide boxes (a product of two balls about 0 is up to 1.5 times wider than the product of the
intervals, and this compounds through a program), and the arithmetic runs on whole arrays instead of one
Python object per number.
"""

from __future__ import annotations

import numpy as np

from ._arb import _need_flint, arb_bounds, arb_precision
from ._interval import IntervalBackend

__all__ = ["SoundIntervalBackend"]

#: the arb method of each numpy function the interval rules call
_ARB_NAME = {np.sin: "sin", np.cos: "cos", np.exp: "exp", np.log: "log", np.tanh: "tanh", np.arcsinh: "asinh"}


#: arb's working precision for the elementary functions (bits): twice a double's, so that values near 0 of
#: large arguments (``sin`` of the double nearest pi) are enclosed to a few ulps of themselves
ELEMENTARY_PREC = 128


def _arb_values(name: str, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward float bounds of the arb function ``name`` at the finite floats ``x`` (each value once)."""
    flint = _need_flint()
    u, inv = np.unique(x, return_inverse=True)
    balls = np.empty(u.shape, dtype=object)
    with arb_precision(max(flint.ctx.prec, ELEMENTARY_PREC)):
        for i, f in enumerate(u.tolist()):
            balls[i] = getattr(flint.arb(f), name)()
    lo, hi = arb_bounds(balls)
    return lo[inv], hi[inv]


class SoundIntervalBackend(IntervalBackend):
    """`IntervalBackend` with ``sin, cos, exp, log, tanh, asinh`` at the end points evaluated in arb.

    Sound under the assumption stated in `pbctune._rigorous._interval` for the IEEE operations; the
    elementary functions are proven by arb at the precision in force (`arb_precision`).
    """

    name = "numpy-interval (IEEE 754 double, outward nextafter rounding) with arb elementary functions"

    def _fn_bounds(self, fn, x):
        name = _ARB_NAME.get(fn)
        if name is None:  # a new rule calling another libm function must add its arb counterpart here
            raise TypeError(f"SoundIntervalBackend has no arb counterpart of {fn!r}")
        x = np.asarray(x, dtype=np.float64)
        flat = x.ravel()
        fin = np.isfinite(flat)
        lo = np.empty(flat.shape)
        hi = np.empty(flat.shape)
        if fin.any():
            lo[fin], hi[fin] = _arb_values(name, flat[fin])
        if not fin.all():
            # +-inf (the limits of exp, tanh, asinh, log are exact IEEE values; sin and cos give NaN, which the
            # periodic rule replaces by [-1, 1] on an unbounded interval) and NaN (no information: unbounded)
            with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
                y = fn(flat[~fin])
            lo[~fin] = np.where(np.isnan(flat[~fin]), -np.inf, y)
            hi[~fin] = np.where(np.isnan(flat[~fin]), np.inf, y)
        return lo.reshape(x.shape), hi.reshape(x.shape)
