"""Vectorized interval arithmetic on numpy arrays with outward rounding.

A value is an `Interval`: two float64 arrays ``lo <= hi`` of the same shape
whose leading axis is the batch of boxes (length 1 for constants). Every real
number the represented quantity can take lies in ``[lo, hi]``.

Rounding. numpy's ``+ - * /`` and ``sqrt`` are IEEE 754 operations, correctly
rounded to nearest; every result is moved one ulp outward with
``np.nextafter``, which makes it a rigorous bound (the *assumption* of this
layer: numpy performs these operations as IEEE 754 double operations, without
fast-math contractions). Sums over axes carry the a-priori error bound
``gamma_k sum |x_i|`` of any summation order. ``sin, cos, exp, log, tanh, asinh`` come
from the platform's libm, which is not correctly rounded: their results are
widened by `LIBM_ULPS` ulps; that is *not* proven here, which is why every leaf
a proof accepts is re-confirmed in ball arithmetic (`pbctune._rigorous._arb`).

Operations outside the real domain of a function (``sqrt`` of an interval
reaching below 0, ``log`` at or below 0, division by an interval containing 0)
set the batch entries' ``invalid`` flag in the `IntervalBackend`; a box with
the flag set must be rejected by the caller.

Tried and not kept: the same layer on ``jax.numpy``, with the interpreter traced
once under ``jax.jit``. Its enclosures of the pendulum's programs were bit-identical to
these, but a pass over 1,000 boxes was only 1.7x faster (the arithmetic, not Python,
dominates at that size), and XLA took 9, 22 and 68 s to compile the value, gradient and
Hessian programs (564, 988 and 2,243 equations).
"""

from __future__ import annotations

from decimal import Decimal
from typing import Callable, Sequence

import numpy as np

__all__ = ["Interval", "IntervalBackend", "decimal_enclosure", "LIBM_ULPS"]

#: Ulps added on each side of a libm result (sin, cos, exp, log, tanh, asinh) before arb re-confirms it.
LIBM_ULPS = 4

_INF = np.inf
_U = 2.0**-53  # unit roundoff of float64


def _down(x):
    return np.nextafter(x, -_INF)


def _up(x):
    return np.nextafter(x, _INF)


def _down_k(x, k):
    for _ in range(k):
        x = _down(x)
    return x


def _up_k(x, k):
    for _ in range(k):
        x = _up(x)
    return x


def _decimal_bounds_scalar(f: float):
    if not np.isfinite(f):
        return f, f
    d = Decimal(repr(float(f)))  # the shortest decimal that rounds to f
    e = Decimal(float(f))  # f exactly
    if d == e:
        return f, f
    if d > e:
        return f, float(np.nextafter(f, _INF))
    return float(np.nextafter(f, -_INF)), f


def decimal_enclosure(a) -> tuple:
    """``(lo, hi)``: the tightest float interval containing both ``a`` and its shortest decimal repr.

    A model constant written as ``0.16`` enters a traced program as the float
    nearest to 0.16; the decimal lies within half an ulp of it, so the interval
    is at most one ulp wide. Dyadic constants (``0.5``, ``2.0``) stay points.
    """
    a = np.asarray(a, dtype=np.float64)
    flat = a.ravel()
    lo = np.empty_like(flat)
    hi = np.empty_like(flat)
    for i, f in enumerate(flat.tolist()):
        lo[i], hi[i] = _decimal_bounds_scalar(f)
    return lo.reshape(a.shape), hi.reshape(a.shape)


class Interval:
    """An array of closed intervals ``[lo, hi]`` (leading axis: batch)."""

    __slots__ = ("lo", "hi")

    def __init__(self, lo, hi=None):
        self.lo = np.asarray(lo, dtype=np.float64)
        self.hi = self.lo if hi is None else np.asarray(hi, dtype=np.float64)

    @property
    def shape(self):
        return self.lo.shape

    @property
    def mid(self):
        return 0.5 * (self.lo + self.hi)

    @property
    def width(self):
        return self.hi - self.lo

    def __repr__(self):
        return f"Interval(lo={self.lo!r}, hi={self.hi!r})"


def _clean(lo, hi):
    """Replace NaN endpoints by the whole line (NaN only arises from inf - inf, inf / inf)."""
    bad = np.isnan(lo) | np.isnan(hi)
    if np.any(bad):
        lo = np.where(bad, -_INF, lo)
        hi = np.where(bad, _INF, hi)
    return lo, hi


class IntervalBackend:
    """Operations on `Interval` values for the jaxpr interpreter.

    Parameters
    ----------
    batch : int
        Number of boxes evaluated together (leading axis of every input).
    """

    name = "numpy-interval (IEEE 754 double, outward nextafter rounding; libm widened)"

    def __init__(self, batch: int):
        self.batch = int(batch)
        self.invalid = np.zeros(self.batch, dtype=bool)

    # ------------------------------------------------------------ construction
    def const(self, a) -> Interval:
        lo, hi = decimal_enclosure(a)
        return Interval(lo[None], hi[None])

    def exact(self, a) -> Interval:
        """A float array taken as exact (no decimal widening), with a batch axis of 1."""
        a = np.asarray(a, dtype=np.float64)
        return Interval(a[None], a[None])

    def from_bounds(self, lo, hi) -> Interval:
        return Interval(lo, hi)

    def bounds(self, v: Interval):
        return v.lo, v.hi

    def _flag(self, bad):
        bad = np.asarray(bad)
        if bad.ndim == 0:
            bad = bad[None]
        b = bad.reshape(bad.shape[0], -1).any(axis=1) if bad.size else np.zeros(bad.shape[0], bool)
        self.invalid |= np.broadcast_to(b, self.invalid.shape)

    # ------------------------------------------------------------ structure
    def struct(self, v: Interval, fn: Callable) -> Interval:
        return Interval(fn(v.lo), fn(v.hi))

    def struct_many(self, vs: Sequence[Interval], fn: Callable) -> Interval:
        return Interval(fn([v.lo for v in vs]), fn([v.hi for v in vs]))

    def hull(self, a: Interval, b: Interval) -> Interval:
        return Interval(np.minimum(a.lo, b.lo), np.maximum(a.hi, b.hi))

    def where(self, cond, a: Interval, b: Interval) -> Interval:
        return Interval(np.where(cond, a.lo, b.lo), np.where(cond, a.hi, b.hi))

    # ------------------------------------------------------------ arithmetic
    def add(self, a, b):
        return Interval(*_clean(_down(a.lo + b.lo), _up(a.hi + b.hi)))

    def sub(self, a, b):
        return Interval(*_clean(_down(a.lo - b.hi), _up(a.hi - b.lo)))

    def neg(self, a):
        return Interval(-a.hi, -a.lo)

    def mul(self, a, b):
        with np.errstate(invalid="ignore", over="ignore"):
            p0, p1, p2, p3 = a.lo * b.lo, a.lo * b.hi, a.hi * b.lo, a.hi * b.hi
        # a NaN endpoint product is 0 * inf, which is 0 for real intervals: fmin and fmax skip it, and the product
        # of the other endpoint pair (0 times a finite endpoint, or an infinite one) is among the others, except
        # when all four are 0 * inf ([0, 0] times [-inf, inf]), whose product is 0
        lo = np.fmin(np.fmin(p0, p1), np.fmin(p2, p3))
        hi = np.fmax(np.fmax(p0, p1), np.fmax(p2, p3))
        if np.isnan(lo).any():
            lo, hi = np.where(np.isnan(lo), 0.0, lo), np.where(np.isnan(hi), 0.0, hi)
        return Interval(_down(lo), _up(hi))

    def div(self, a, b):
        zero = (b.lo <= 0) & (b.hi >= 0)
        if np.any(zero):
            self._flag(np.broadcast_to(zero, np.broadcast_shapes(a.shape, b.shape)))
        with np.errstate(divide="ignore", invalid="ignore"):
            blo = np.where(zero, 1.0, b.lo)
            bhi = np.where(zero, 1.0, b.hi)
            q = [a.lo / blo, a.lo / bhi, a.hi / blo, a.hi / bhi]
        q = [np.where(np.isnan(x), 0.0, x) for x in q]
        lo = _down(np.minimum(np.minimum(q[0], q[1]), np.minimum(q[2], q[3])))
        hi = _up(np.maximum(np.maximum(q[0], q[1]), np.maximum(q[2], q[3])))
        return Interval(np.where(zero, -_INF, lo), np.where(zero, _INF, hi))

    def sqr(self, a):
        mig = np.where((a.lo <= 0) & (a.hi >= 0), 0.0, np.minimum(np.abs(a.lo), np.abs(a.hi)))
        mag = np.maximum(np.abs(a.lo), np.abs(a.hi))
        with np.errstate(over="ignore"):
            return Interval(np.maximum(_down(mig * mig), 0.0), _up(mag * mag))

    def integer_pow(self, a, k: int):
        k = int(k)
        if k == 0:
            return Interval(np.ones_like(a.lo), np.ones_like(a.hi))
        if k < 0:
            return self.div(Interval(np.ones_like(a.lo)), self.integer_pow(a, -k))
        if k == 1:
            return a
        if k % 2 == 0:
            return self.integer_pow(self.sqr(a), k // 2)
        # odd: monotone; x^k = x * (x^2)^((k-1)/2) evaluated on each endpoint as a point interval
        lo_pt = Interval(a.lo, a.lo)
        hi_pt = Interval(a.hi, a.hi)
        r_lo = self.mul(lo_pt, self.integer_pow(self.sqr(lo_pt), (k - 1) // 2))
        r_hi = self.mul(hi_pt, self.integer_pow(self.sqr(hi_pt), (k - 1) // 2))
        return Interval(r_lo.lo, r_hi.hi)

    def sqrt(self, a):
        bad = a.lo < 0
        if np.any(bad):
            self._flag(bad)
        lo = np.maximum(_down(np.sqrt(np.maximum(a.lo, 0.0))), 0.0)
        hi = _up(np.sqrt(np.maximum(a.hi, 0.0)))
        return Interval(np.where(bad, -_INF, lo), np.where(bad, _INF, hi))

    def rsqrt(self, a):
        return self.div(Interval(np.ones_like(a.lo)), self.sqrt(a))

    def abs(self, a):
        mig = np.where((a.lo <= 0) & (a.hi >= 0), 0.0, np.minimum(np.abs(a.lo), np.abs(a.hi)))
        return Interval(mig, np.maximum(np.abs(a.lo), np.abs(a.hi)))

    def max(self, a, b):
        return Interval(np.maximum(a.lo, b.lo), np.maximum(a.hi, b.hi))

    def min(self, a, b):
        return Interval(np.minimum(a.lo, b.lo), np.minimum(a.hi, b.hi))

    def sign(self, a):
        return Interval(np.sign(a.lo), np.sign(a.hi))

    # ------------------------------------------------------------ libm (widened, re-confirmed by arb)
    def _fn_bounds(self, fn, x):
        """Lower and upper bounds of the libm function ``fn`` at the floats ``x``: its value widened by
        `LIBM_ULPS` ulps on each side (not proven: `SoundIntervalBackend` replaces this by arb)."""
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            y = fn(x)
        return _down_k(y, LIBM_ULPS), _up_k(y, LIBM_ULPS)

    def _monotone(self, fn, a):
        """An increasing ``fn`` on intervals: its bounds at the two ends."""
        return Interval(*_clean(self._fn_bounds(fn, a.lo)[0], self._fn_bounds(fn, a.hi)[1]))

    def exp(self, a):
        r = self._monotone(np.exp, a)
        return Interval(np.maximum(r.lo, 0.0), r.hi)

    def log(self, a):
        bad = a.lo <= 0
        if np.any(bad):
            self._flag(bad)
        r = self._monotone(np.log, Interval(np.where(bad, 1.0, a.lo), np.where(a.hi <= 0, 1.0, a.hi)))
        return Interval(np.where(bad, -_INF, r.lo), np.where(bad, _INF, r.hi))

    def tanh(self, a):
        r = self._monotone(np.tanh, a)
        return Interval(np.maximum(r.lo, -1.0), np.minimum(r.hi, 1.0))

    def asinh(self, a):
        return self._monotone(np.arcsinh, a)

    def _periodic(self, fn, a, x_max, x_min):
        """``fn`` = sin or cos on intervals; ``x_max``/``x_min`` the phases of its maxima/minima."""
        two_pi = 2.0 * np.pi
        ends = np.stack(np.broadcast_arrays(a.lo, a.hi))  # both ends in one call of the hook
        (l0, l1), (u0, u1) = self._fn_bounds(fn, ends)
        lo, hi = np.minimum(l0, l1), np.maximum(u0, u1)
        # a critical point x0 + 2 k pi inside [lo, hi], decided with a margin (including one too many is safe)
        slack = 1e-9 * (1.0 + np.abs(a.lo) + np.abs(a.hi))
        for x0, which in ((x_max, "max"), (x_min, "min")):
            k = np.ceil((a.lo - slack - x0) / two_pi)
            inside = x0 + k * two_pi <= a.hi + slack
            if which == "max":
                hi = np.where(inside, 1.0, hi)
            else:
                lo = np.where(inside, -1.0, lo)
        wide = ~(np.isfinite(a.lo) & np.isfinite(a.hi)) | (a.hi - a.lo >= 6.0)
        lo = np.where(wide, -1.0, np.maximum(lo, -1.0))
        hi = np.where(wide, 1.0, np.minimum(hi, 1.0))
        return Interval(lo, hi)

    def sin(self, a):
        return self._periodic(np.sin, a, 0.5 * np.pi, -0.5 * np.pi)

    def cos(self, a):
        return self._periodic(np.cos, a, 0.0, np.pi)

    # ------------------------------------------------------------ reductions
    def reduce_sum(self, a, axes):
        axes = tuple(int(x) for x in axes)
        if not axes:
            return a
        k = int(np.prod([a.shape[i] for i in axes])) if a.lo.size else 0
        if k <= 1:
            return Interval(a.lo.sum(axis=axes), a.hi.sum(axis=axes))
        g = 2.0 * k * _U  # >= gamma_k (1 + gamma_k) for k u < 0.01: bound on the error of any summation order
        with np.errstate(invalid="ignore", over="ignore"):
            s_lo, s_hi = a.lo.sum(axis=axes), a.hi.sum(axis=axes)
            e_lo = _up(np.abs(a.lo).sum(axis=axes) * g)
            e_hi = _up(np.abs(a.hi).sum(axis=axes) * g)
            lo, hi = _down(s_lo - e_lo), _up(s_hi + e_hi)
        return Interval(*_clean(lo, hi))

    def reduce_max(self, a, axes):
        axes = tuple(int(x) for x in axes)
        return Interval(a.lo.max(axis=axes), a.hi.max(axis=axes))

    def reduce_min(self, a, axes):
        axes = tuple(int(x) for x in axes)
        return Interval(a.lo.min(axis=axes), a.hi.min(axis=axes))

    # ------------------------------------------------------------ comparisons (tri-state)
    def compare(self, op: str, a, b):
        """``(surely, possibly)``: where ``a op b`` holds for every / for some pair of values."""
        if op == "lt":
            return a.hi < b.lo, a.lo < b.hi
        if op == "le":
            return a.hi <= b.lo, a.lo <= b.hi
        if op == "gt":
            return a.lo > b.hi, a.hi > b.lo
        if op == "ge":
            return a.lo >= b.hi, a.hi >= b.lo
        if op == "eq":
            point = (a.lo == a.hi) & (b.lo == b.hi) & (a.lo == b.lo)
            return point, (a.lo <= b.hi) & (b.lo <= a.hi)
        if op == "ne":
            s, p = self.compare("eq", a, b)
            return ~p, ~s
        raise KeyError(op)
