"""Numpy intervals whose elementary functions are proven: the evaluations that decide a proof (issue 10).

`IntervalBackend` is rigorous for ``+ - * /``, ``sqrt`` and sums under its stated assumption (numpy
performs them as IEEE 754 double operations, correctly rounded to nearest, and every result is moved one
ulp outward), but its ``sin, cos, exp, log, tanh, asinh`` are the platform's libm values widened by a few
ulps, which nothing proves. `SoundIntervalBackend` keeps the vectorized numpy arithmetic and replaces only
those values: each function is evaluated in arb ball arithmetic (python-flint) at the interval's end
points (the floats themselves, taken as exact), and the balls are rounded outward to floats. The rest of
each rule (monotonicity, the extrema of ``sin`` and ``cos`` inside an interval) is the same as the screen's.

``sin`` and ``cos``, the functions robot models call most, are enclosed without arb up to ``|x| <= 2^19``
(`sincos_points`): a Cody-Waite reduction by a three-part ``pi/2`` (its parts from arb) and the Taylor
polynomials with their Lagrange remainders, all in the same outward-rounded numpy arithmetic, a few ulps
wide where arb's are one. Measured (2 cores, programs of the pendulum and PERA S1 on 256 boxes): this
backend cost 1.2-2.9 times `IntervalBackend` with arb at every end point, 1.01-1.10 times with these.

Compared with evaluating a whole program in arb, the end points' intervals keep what midpoint-radius balls
lose on wide boxes (a product of two balls about 0 is up to 1.5 times wider than the product of the
intervals, and this compounds through a program), and the arithmetic runs on whole arrays instead of one
Python object per number.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from ._arb import _need_flint, arb_bounds, arb_precision
from ._interval import IntervalBackend, _down, _up

__all__ = ["SoundIntervalBackend", "sincos_points"]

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


# ----------------------------------------------------------------------------- sin and cos at floats, vectorized
def _floor_int(ball) -> int:
    f = ball.floor().unique_fmpz()
    if f is None:  # the ball straddles an integer: not the case for the constants below at 256 bits
        raise ArithmeticError(f"the floor of {ball} is not certain")
    return int(f)


def _split_pi_half():
    """``pi/2 = C1 + C2 + C3``: ``C1``, ``C2`` doubles of 32 significant bits (``k C1``, ``k C2`` exact for
    integers ``|k| <= 2^20``), ``C3`` enclosed by two doubles. From arb at 256 bits."""
    flint = _need_flint()
    with arb_precision(256):
        half_pi = flint.arb.pi() / 2
        # 2^31 (pi/2) and 2^63 (pi/2 - C1) lie strictly between integers: their floors are certain
        f1 = _floor_int(half_pi * 2**31)
        c1 = Fraction(f1, 2**31)
        f2 = _floor_int((half_pi - flint.arb(f1) / 2**31) * 2**63)
        c2 = Fraction(f2, 2**63)
        c3 = half_pi - flint.arb(f1) / 2**31 - flint.arb(f2) / 2**63
        lo3, hi3 = arb_bounds(np.array([c3], dtype=object))
    return float(c1), float(c2), float(lo3[0]), float(hi3[0])


_C1, _C2, _C3_LO, _C3_HI = _split_pi_half()

#: Taylor terms of sin and cos kept on ``|r| <= R_MAX`` (the reduced argument), and twice the larger
#: Lagrange remainder, cos's ``R_MAX^(2 N) / (2 N)!`` (sin's is ``R_MAX^(2 N + 1) / (2 N + 1)!``): 5.6e-18,
#: a twentieth of an ulp of 1
_N_TERMS = 9
R_MAX = 0.8
_REM = float(Fraction(4, 5) ** (2 * _N_TERMS) / math.factorial(2 * _N_TERMS) * 2)


def _coef(q: Fraction) -> tuple[float, float]:
    """The two doubles around ``q`` (equal where ``q`` is one): ``float`` rounds correctly, to one side."""
    f = float(q)
    if Fraction(f) == q:
        return f, f
    return (f, float(np.nextafter(f, np.inf))) if Fraction(f) < q else (float(np.nextafter(f, -np.inf)), f)


# (-1)^j / (2j+1)! and (-1)^j / (2j)!, j = 0 .. N-1, as enclosing doubles
_SIN_C = [_coef(Fraction((-1) ** j, math.factorial(2 * j + 1))) for j in range(_N_TERMS)]
_COS_C = [_coef(Fraction((-1) ** j, math.factorial(2 * j))) for j in range(_N_TERMS)]


def _imul(a, b):
    """Interval product, rounded outward (the operands' bounds as ``(lo, hi)`` arrays)."""
    p, q, r, t = a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1]
    return _down(np.minimum(np.minimum(p, q), np.minimum(r, t))), _up(np.maximum(np.maximum(p, q), np.maximum(r, t)))


def _imul_nonneg(a, b):
    """``a * b`` for an interval ``b`` with ``b_lo >= 0``, rounded outward: two products a side."""
    lo = np.minimum(a[0] * b[0], a[0] * b[1])
    hi = np.maximum(a[1] * b[0], a[1] * b[1])
    return _down(lo), _up(hi)


def _two_sum(a, b):
    """``a + b`` rounded, and its exact error (Knuth's TwoSum: exact in round to nearest without overflow)."""
    d = a + b
    bp = d - a
    return d, (a - (d - bp)) + (b - bp)


def _add_down(a, b):
    """A lower bound of ``a + b``: the rounded sum, moved one ulp down only where it rounded up."""
    d, err = _two_sum(a, b)
    return np.where(err < 0, _down(d), d)


def _add_up(a, b):
    d, err = _two_sum(a, b)
    return np.where(err > 0, _up(d), d)


def _horner(coefs, r2):
    """``sum_j coefs[j] r2^j`` in intervals (``r2 >= 0``; the coefficients as enclosing pairs of doubles).

    Each sum is moved one ulp outward, but the last one only where TwoSum's error says so: it decides the
    width (its terms' widths are scaled down by ``r2`` and the coefficients' sizes)."""
    acc = coefs[-1]
    for j, c in enumerate(reversed(coefs[:-1])):
        lo, hi = _imul_nonneg(acc, r2)
        if j == len(coefs) - 2:
            acc = (_add_down(lo, c[0]), _add_up(hi, c[1]))
        else:
            acc = (_down(lo + c[0]), _up(hi + c[1]))
    return acc


def sincos_points(x: np.ndarray):
    """Enclosures ``(sin_lo, sin_hi, cos_lo, cos_hi)`` of sin and cos at the floats ``x`` and a mask of those
    enclosed (``|x| <= 2^19``, finite); the others are left to arb.

    ``x - k pi/2`` with ``k`` the nearest integer to ``2 x / pi``, in interval arithmetic from the three-part
    ``pi/2`` (Cody and Waite), is the reduced argument ``r`` with ``|r| <= pi/4`` up to rounding; sin and cos
    of ``r`` are their Taylor polynomials evaluated in intervals, plus the remainder's bound. Every operation
    is an IEEE double operation moved one ulp outward, the assumption of `IntervalBackend`; the enclosures
    are a few ulps wide, where arb's (128 bits, rounded outward) are one.
    """
    x = np.asarray(x, dtype=np.float64)
    ok = np.isfinite(x) & (np.abs(x) <= 2.0**19)
    xs = np.where(ok, x, 0.0)
    k = np.rint(xs * (2.0 / np.pi))
    kc1, kc2 = k * _C1, k * _C2  # exact
    t = (_add_down(_add_down(xs, -kc1), -kc2), _add_up(_add_up(xs, -kc1), -kc2))
    kc3 = _imul((k, k), (np.full(k.shape, _C3_LO), np.full(k.shape, _C3_HI)))
    r = (_down(t[0] - kc3[1]), _up(t[1] - kc3[0]))
    ok &= np.maximum(np.abs(r[0]), np.abs(r[1])) <= R_MAX
    r2 = _imul(r, r)
    r2 = (np.maximum(r2[0], 0.0), r2[1])  # a square
    sr = _imul(r, _horner(_SIN_C, r2))
    cr = _horner(_COS_C, r2)
    # the remainder scales as |r|^(2 N): (|r| / R_MAX)^(2 N) by products rounded up (all factors are >= 0)
    u = _up(np.maximum(np.abs(r[0]), np.abs(r[1])) / R_MAX)
    u2 = _up(u * u)
    u4 = _up(u2 * u2)
    u16 = _up(_up(u4 * u4) ** 2)
    rem = _up(_REM * _up(u16 * u2))
    sr = (_down(sr[0] - rem), _up(sr[1] + rem))
    cr = (_down(cr[0] - rem), _up(cr[1] + rem))
    # sin(r + q pi/2) and cos(r + q pi/2) by quadrant q = k mod 4: odd q swaps sin and cos, q = 2, 3 negate sin
    # and q = 1, 2 negate cos
    q = np.mod(k, 4.0)
    swap = (q == 1) | (q == 3)
    a_lo, a_hi = np.where(swap, cr[0], sr[0]), np.where(swap, cr[1], sr[1])  # |sin x| before its sign
    b_lo, b_hi = np.where(swap, sr[0], cr[0]), np.where(swap, sr[1], cr[1])  # |cos x| before its sign
    neg_s, neg_c = (q == 2) | (q == 3), (q == 1) | (q == 2)
    s_lo, s_hi = np.where(neg_s, -a_hi, a_lo), np.where(neg_s, -a_lo, a_hi)
    c_lo, c_hi = np.where(neg_c, -b_hi, b_lo), np.where(neg_c, -b_lo, b_hi)
    return np.maximum(s_lo, -1.0), np.minimum(s_hi, 1.0), np.maximum(c_lo, -1.0), np.minimum(c_hi, 1.0), ok


class SoundIntervalBackend(IntervalBackend):
    """`IntervalBackend` with ``sin, cos, exp, log, tanh, asinh`` at the end points proven: ``sin`` and ``cos``
    by `sincos_points`, the others (and ``sin``, ``cos`` of huge arguments) in arb.

    Sound under the assumption stated in `pbctune._rigorous._interval` for the IEEE operations (which
    `sincos_points` shares); arb's elementary functions are proven at the precision in force (`arb_precision`).
    """

    def __init__(self, batch: int):
        super().__init__(batch)
        self._sincos_memo: tuple | None = None  # (the values' bytes, `sincos_points` of them): the last ones

    name = (
        "numpy-interval (IEEE 754 double, outward nextafter rounding) with sin and cos by interval Taylor"
        " polynomials and the other elementary functions from arb"
    )

    def _fn_bounds(self, fn, x):
        name = _ARB_NAME.get(fn)
        if name is None:  # a new rule calling another libm function must add its arb counterpart here
            raise TypeError(f"SoundIntervalBackend has no arb counterpart of {fn!r}")
        x = np.asarray(x, dtype=np.float64)
        flat = x.ravel()
        fin = np.isfinite(flat)
        lo = np.empty(flat.shape)
        hi = np.empty(flat.shape)
        todo = fin.copy()  # the finite values arb encloses
        if name in ("sin", "cos") and fin.any():  # vectorized (`sincos_points`); arb for what it leaves
            # both at once: a program takes sin and cos of the same values (the last ones are kept)
            key = flat.tobytes()
            memo = self._sincos_memo
            if memo is None or memo[0] != key:
                memo = self._sincos_memo = (key, sincos_points(flat))
            s_lo, s_hi, c_lo, c_hi, done = memo[1]
            v_lo, v_hi = (s_lo, s_hi) if name == "sin" else (c_lo, c_hi)
            lo[done], hi[done] = v_lo[done], v_hi[done]
            todo &= ~done
        if todo.any():
            lo[todo], hi[todo] = _arb_values(name, flat[todo])
        if not fin.all():
            # +-inf (the limits of exp, tanh, asinh, log are exact IEEE values; sin and cos give NaN, which the
            # periodic rule replaces by [-1, 1] on an unbounded interval) and NaN (no information: unbounded)
            with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
                y = fn(flat[~fin])
            lo[~fin] = np.where(np.isnan(flat[~fin]), -np.inf, y)
            hi[~fin] = np.where(np.isnan(flat[~fin]), np.inf, y)
        return lo.reshape(x.shape), hi.reshape(x.shape)
