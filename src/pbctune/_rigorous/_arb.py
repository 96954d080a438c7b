"""Ball arithmetic backends for the jaxpr interpreter: python-flint's ``arb`` and mpmath's ``iv``.

A value is a numpy object array (leading axis: batch) of scalar enclosures:
``flint.arb`` balls (`ArbBackend`) or ``mpmath.iv.mpf`` intervals
(`MpmathIVBackend`). Both libraries are rigorous for ``+ - * /``, ``sqrt`` and
the elementary functions used here (``sin, cos, exp, log, tanh, asinh``), so this
layer assumes nothing about the platform's floating point: it is the arithmetic
that confirms every leaf a proof accepts.

Integer powers are evaluated by repeated multiplication (with ``|x|`` for even
powers); ``min``/``max`` from the endpoints; constants enclose both the float
and its shortest decimal repr (see `pbctune._rigorous._interval.decimal_enclosure`).
"""

from __future__ import annotations

import contextlib
from typing import Any, Callable, Sequence

import numpy as np

from .._errors import PbcError

__all__ = ["ArbBackend", "MpmathIVBackend", "arb_precision", "to_arb", "arb_bounds"]


def _need_flint():
    try:
        import flint
    except ImportError as exc:  # pragma: no cover - dependency missing
        raise PbcError("rigorous proofs need python-flint (arb ball arithmetic): pip install python-flint") from exc
    return flint


@contextlib.contextmanager
def arb_precision(bits: int):
    """Temporarily set flint's working precision (bits)."""
    flint = _need_flint()
    old = flint.ctx.prec
    flint.ctx.prec = int(bits)
    try:
        yield
    finally:
        flint.ctx.prec = old


def to_arb(lo, hi):
    """Object array of arb balls containing ``[lo, hi]`` elementwise."""
    arb = _need_flint().arb
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    out = np.empty(lo.shape, dtype=object)
    fl, fh, fo = lo.ravel(), hi.ravel(), out.reshape(-1)
    for i in range(fl.size):
        a, b = float(fl[i]), float(fh[i])
        fo[i] = arb(a) if a == b else arb(a).union(arb(b))
    return out


def arb_bounds(v):
    """``(lo, hi)`` float arrays enclosing an object array of arb balls (outward)."""
    arb = _need_flint().arb
    v = np.asarray(v, dtype=object)
    lo = np.empty(v.shape)
    hi = np.empty(v.shape)
    for idx, b in np.ndenumerate(v):
        if not b.is_finite():
            lo[idx], hi[idx] = -np.inf, np.inf
            continue
        L, U = b.lower(), b.upper()
        a = float(L)
        while not (arb(a) <= L):
            a = float(np.nextafter(a, -np.inf))
        c = float(U)
        while not (arb(c) >= U):
            c = float(np.nextafter(c, np.inf))
        lo[idx], hi[idx] = a, c
    return lo, hi


class _ObjectBackend:
    """Shared structure of the scalar-enclosure backends (numpy object arrays)."""

    name = "object"

    # provided by each subclass (declared here for the type checker only; no runtime attributes)
    _scalar_const: Callable[[float], Any]
    _exact: Callable[[float], Any]
    _lo: Callable[[Any], float]
    _hi: Callable[[Any], float]
    _from: Callable[[float, float], Any]
    _contains_zero: Callable[[Any], bool]
    _maybe_negative: Callable[[Any], bool]
    _maybe_nonpositive: Callable[[Any], bool]
    _sqrt: Callable[[Any], Any]
    _log: Callable[[Any], Any]
    _exp: Callable[[Any], Any]
    _sin: Callable[[Any], Any]
    _cos: Callable[[Any], Any]
    _tanh: Callable[[Any], Any]
    _asinh: Callable[[Any], Any]
    _abs: Callable[[Any], Any]

    def __init__(self, batch: int):
        self.batch = int(batch)
        self.invalid = np.zeros(self.batch, dtype=bool)

    # to be provided: _scalar_const(f), _exact(f), _lo(x), _hi(x) (floats, outward), _from(lo, hi), _fn table
    def _vec(self, f: Callable, *args):
        return np.frompyfunc(f, len(args), 1)(*args)

    def const(self, a):
        a = np.asarray(a, dtype=np.float64)
        return (
            self._vec(self._scalar_const, a)[None] if a.ndim else np.array([self._scalar_const(float(a))], dtype=object)
        )

    def exact(self, a):
        a = np.asarray(a, dtype=np.float64)
        out = np.empty(a.shape, dtype=object)
        for idx, f in np.ndenumerate(a):
            out[idx] = self._exact(float(f))
        return out[None]

    def struct(self, v, fn):
        return fn(v)

    def struct_many(self, vs: Sequence, fn):
        return fn(list(vs))

    def where(self, cond, a, b):
        return np.where(cond, a, b)

    def _flag(self, bad):
        bad = np.asarray(bad, dtype=bool)
        if bad.ndim == 0:
            bad = bad[None]
        b = bad.reshape(bad.shape[0], -1).any(axis=1)
        self.invalid |= np.broadcast_to(b, self.invalid.shape)

    # ------------------------------------------------------------ arithmetic
    def add(self, a, b):
        return np.add(a, b)

    def sub(self, a, b):
        return np.subtract(a, b)

    def neg(self, a):
        return np.negative(a)

    def mul(self, a, b):
        return np.multiply(a, b)

    def div(self, a, b):
        zero = self._vec(self._contains_zero, b).astype(bool)
        if np.any(zero):
            self._flag(np.broadcast_to(zero, np.broadcast_shapes(np.shape(a), np.shape(b))))
        return np.true_divide(a, b)

    def sqr(self, a):
        m = self.abs(a)
        return np.multiply(m, m)

    def integer_pow(self, a, k: int):
        k = int(k)
        if k < 0:
            return self.div(self.const(np.ones(np.shape(a)[1:])), self.integer_pow(a, -k))
        if k == 0:
            return self._vec(lambda x: self._exact(1.0), a)
        if k % 2 == 0:
            a = self.abs(a)
        r = a
        for _ in range(k - 1):
            r = np.multiply(r, a)
        return r

    def sqrt(self, a):
        bad = self._vec(self._maybe_negative, a).astype(bool)
        if np.any(bad):
            self._flag(bad)
        return self._vec(self._sqrt, a)

    def rsqrt(self, a):
        return self.div(self._vec(lambda x: self._exact(1.0), a), self.sqrt(a))

    def log(self, a):
        bad = self._vec(self._maybe_nonpositive, a).astype(bool)
        if np.any(bad):
            self._flag(bad)
        return self._vec(self._log, a)

    def exp(self, a):
        return self._vec(self._exp, a)

    def sin(self, a):
        return self._vec(self._sin, a)

    def cos(self, a):
        return self._vec(self._cos, a)

    def tanh(self, a):
        return self._vec(self._tanh, a)

    def asinh(self, a):
        return self._vec(self._asinh, a)

    def abs(self, a):
        return self._vec(self._abs, a)

    def max(self, a, b):
        return self._vec(lambda x, y: self._from(max(self._lo(x), self._lo(y)), max(self._hi(x), self._hi(y))), a, b)

    def min(self, a, b):
        return self._vec(lambda x, y: self._from(min(self._lo(x), self._lo(y)), min(self._hi(x), self._hi(y))), a, b)

    def sign(self, a):
        return self._vec(lambda x: self._from(float(np.sign(self._lo(x))), float(np.sign(self._hi(x)))), a)

    def hull(self, a, b):
        return self._vec(lambda x, y: self._from(min(self._lo(x), self._lo(y)), max(self._hi(x), self._hi(y))), a, b)

    def reduce_sum(self, a, axes):
        axes = tuple(int(x) for x in axes)
        if not axes:
            return a
        return np.sum(a, axis=axes)

    def reduce_max(self, a, axes):
        out = a
        for ax in sorted((int(x) for x in axes), reverse=True):
            parts = [np.take(out, i, axis=ax) for i in range(out.shape[ax])]
            r = parts[0]
            for p in parts[1:]:
                r = self.max(r, p)
            out = r
        return out

    def reduce_min(self, a, axes):
        out = a
        for ax in sorted((int(x) for x in axes), reverse=True):
            parts = [np.take(out, i, axis=ax) for i in range(out.shape[ax])]
            r = parts[0]
            for p in parts[1:]:
                r = self.min(r, p)
            out = r
        return out

    def compare(self, op: str, a, b):
        lo_a, hi_a = self._vec(self._lo, a).astype(float), self._vec(self._hi, a).astype(float)
        lo_b, hi_b = self._vec(self._lo, b).astype(float), self._vec(self._hi, b).astype(float)
        from ._interval import Interval, IntervalBackend

        return IntervalBackend(self.batch).compare(op, Interval(lo_a, hi_a), Interval(lo_b, hi_b))

    def bounds(self, v):
        return self._vec(self._lo, v).astype(float), self._vec(self._hi, v).astype(float)


class ArbBackend(_ObjectBackend):
    """python-flint ``arb`` balls (rigorous, including the elementary functions); precision: `arb_precision`."""

    name = "arb (python-flint ball arithmetic)"

    def __init__(self, batch: int):
        super().__init__(batch)
        self._arb = _need_flint().arb

    def _scalar_const(self, f):
        f = float(f)
        b = self._arb(f)
        if not np.isfinite(f):
            return b
        return b.union(self._arb(repr(f)))

    def _exact(self, f):
        return self._arb(float(f))

    def _from(self, lo, hi):
        return self._arb(lo) if lo == hi else self._arb(lo).union(self._arb(hi))

    def from_bounds(self, lo, hi):
        return to_arb(lo, hi)

    def bounds(self, v):
        return arb_bounds(v)

    def _lo(self, x):
        return arb_bounds(np.array([x], dtype=object))[0][0]

    def _hi(self, x):
        return arb_bounds(np.array([x], dtype=object))[1][0]

    def _contains_zero(self, x):
        return (not x.is_finite()) or x.contains(0)

    def _maybe_negative(self, x):
        return not (x >= 0)

    def _maybe_nonpositive(self, x):
        return not (x > 0)

    def _sqrt(self, x):
        return x.sqrt()

    def _log(self, x):
        return x.log()

    def _exp(self, x):
        return x.exp()

    def _sin(self, x):
        return x.sin()

    def _cos(self, x):
        return x.cos()

    def _tanh(self, x):
        return x.tanh()

    def _asinh(self, x):
        return x.asinh()

    def _abs(self, x):
        # a ball about 0 has |x| in [0, mag]: the ball of that hull, not |mid| +- rad (whose lower end is < 0)
        if x.is_finite() and x.contains(0):
            return self._arb(0).union(x.abs_upper())
        return abs(x)

    def _pow_tight(self, x, k: int):
        """``x^k`` (``k >= 2``) as the hull of its values at the ends (at ``|x|``'s ends for even ``k``): the
        ball product ``x * x`` of a ball about 0 has a negative lower end, the power's hull does not."""
        if not x.is_finite():
            return x**k
        if k % 2 == 0:
            return (x.abs_lower() ** k).union(x.abs_upper() ** k)
        return (x.lower() ** k).union(x.upper() ** k)

    def sqr(self, a):
        return self._vec(lambda x: self._pow_tight(x, 2), a)

    def integer_pow(self, a, k: int):
        k = int(k)
        if k >= 2:
            return self._vec(lambda x: self._pow_tight(x, k), a)
        return super().integer_pow(a, k)


class MpmathIVBackend(_ObjectBackend):
    """mpmath's interval arithmetic ``mpmath.iv`` (a second, independent rigorous arithmetic for cross-checks)."""

    name = "mpmath iv (interval arithmetic)"

    def __init__(self, batch: int):
        super().__init__(batch)
        import mpmath

        # mpmath's bundled stubs mistype the iv context (its mpf takes [lo, hi], it has log, ...): keep it untyped
        self._iv: Any = mpmath.iv

    def _scalar_const(self, f):
        f = float(f)
        if not np.isfinite(f):
            return self._iv.mpf([f, f])
        a, b = self._iv.mpf(f), self._iv.mpf(repr(f))
        return self._iv.mpf([min(a.a, b.a), max(a.b, b.b)])

    def _exact(self, f):
        return self._iv.mpf(float(f))

    def _from(self, lo, hi):
        return self._iv.mpf([lo, hi])

    def from_bounds(self, lo, hi):
        lo = np.asarray(lo, dtype=float)
        hi = np.asarray(hi, dtype=float)
        out = np.empty(lo.shape, dtype=object)
        for idx in np.ndindex(lo.shape):
            out[idx] = self._iv.mpf([float(lo[idx]), float(hi[idx])])
        return out

    def _lo(self, x):
        import mpmath

        e = mpmath.mpf(x._mpi_[0])
        f = float(e)
        return f if mpmath.mpf(f) <= e else float(np.nextafter(f, -np.inf))

    def _hi(self, x):
        import mpmath

        e = mpmath.mpf(x._mpi_[1])
        f = float(e)
        return f if mpmath.mpf(f) >= e else float(np.nextafter(f, np.inf))

    def _contains_zero(self, x):
        return self._lo(x) <= 0 <= self._hi(x)

    def _maybe_negative(self, x):
        return self._lo(x) < 0

    def _maybe_nonpositive(self, x):
        return self._lo(x) <= 0

    def _sqrt(self, x):
        return self._iv.sqrt(x)

    def _log(self, x):
        return self._iv.log(x)

    def _exp(self, x):
        return self._iv.exp(x)

    def _sin(self, x):
        return self._iv.sin(x)

    def _cos(self, x):
        return self._iv.cos(x)

    def _tanh(self, x):
        # mpmath.iv has no tanh: it is increasing, so enclose it from its endpoints, each as a point interval
        def t(v):
            e = self._iv.exp(2 * self._iv.mpf(v))
            return (e - 1) / (e + 1)

        return self._iv.mpf([t(self._lo(x)).a, t(self._hi(x)).b])

    def _asinh(self, x):
        # increasing: asinh(v) = log(v + sqrt(v^2 + 1)) at each endpoint, as a point interval
        def s(v):
            v = self._iv.mpf(v)
            return self._iv.log(v + self._iv.sqrt(v * v + 1))

        return self._iv.mpf([s(self._lo(x)).a, s(self._hi(x)).b])

    def _abs(self, x):
        return abs(x)
