"""Evaluate a closed jaxpr (``jax.make_jaxpr``) over boxes with interval or ball arithmetic.

`evaluate` walks the equations of a jaxpr with one of the backends
(`IntervalBackend`, `ArbBackend`, `MpmathIVBackend`). Every array carries a
leading batch axis (one entry per box). Three kinds of values flow through:

* concrete numpy arrays (unbatched): integer and boolean data (``iota``,
  masks, indices) and float constants *as written* in the program;
* backend values (batched enclosures). A float constant becomes one when it
  enters arithmetic, enclosed by `decimal_enclosure` (the float and its shortest
  decimal repr), so a model constant written ``9.81`` is enclosed as the
  decimal 9.81, not only as its nearest float;
* tri-state booleans ``_Tri(surely, possibly)`` from comparisons of enclosures;
  ``select_n`` on an undecided predicate returns the hull of the branches
  (an enclosure of the program's piecewise value).

Equations whose outputs are not needed are skipped (dead-code elimination), and an equation that repeats
an earlier one (same primitive, parameters and inputs) is not run again (common subexpressions).
A primitive without a rule raises `UnsupportedPrimitiveError`, naming it.
"""

from __future__ import annotations

from typing import Any, Callable, Optional, Sequence

import numpy as np
from jax.extend.core import Literal

from .._errors import PbcError
from ._interval import Interval
from ._subprogram import _live

__all__ = ["evaluate", "UnsupportedPrimitiveError", "supported_primitives", "make_closed_jaxpr"]


class UnsupportedPrimitiveError(PbcError):
    """The interval interpreter has no rule for a primitive of the program."""


class _Tri:
    """Tri-state boolean array (batched): ``surely`` implies ``possibly``."""

    __slots__ = ("surely", "possibly")

    def __init__(self, surely, possibly):
        self.surely, self.possibly = np.asarray(surely), np.asarray(possibly)


def make_closed_jaxpr(fn: Callable, *args):
    """``jax.make_jaxpr(fn)(*args)``."""
    import jax

    return jax.make_jaxpr(fn)(*args)


def _concrete(x):
    """A concrete (unbatched, exact) numpy array, as opposed to an enclosure or an object array of balls."""
    return isinstance(x, np.ndarray) and x.dtype != object


def _is_float(x):
    return _concrete(x) and np.issubdtype(x.dtype, np.floating)


class _Ctx:
    def __init__(self, bk):
        self.bk = bk
        self._consts = {}

    def const(self, x):
        """``bk.const`` memoized on the array's bytes (constants recur in every equation that uses them)."""
        x = np.asarray(x, dtype=np.float64)
        key = (x.shape, x.tobytes())
        v = self._consts.get(key)
        if v is None:
            v = self._consts[key] = self.bk.const(x)
        return v

    def lift(self, x, ndim):
        """A backend value with ``1 + ndim`` axes (concrete floats/ints enclosed as decimals)."""
        bk = self.bk
        if isinstance(x, Interval):  # a backend value with its batch axis already: the fast path
            if x.lo.ndim >= 1 + ndim:
                return x
        elif isinstance(x, np.ndarray) and x.dtype == object and x.ndim >= 1 + ndim:
            return x
        if isinstance(x, _Tri):
            raise UnsupportedPrimitiveError(
                "a comparison result is used as a number; the interpreter only selects on comparisons (select_n)."
            )
        if _concrete(x) or np.isscalar(x):
            x = np.asarray(x)
            if x.dtype == bool:
                x = x.astype(np.float64)
            v = self.const(x)
        else:
            v = x
        have = _batched_ndim(v)
        if have < 1 + ndim:
            v = bk.struct(v, lambda a: a.reshape(a.shape[:1] + (1,) * (1 + ndim - a.ndim) + a.shape[1:]))
        return v


def _batched_ndim(v):
    return np.ndim(v.lo) if hasattr(v, "lo") else np.ndim(v)


def _batch_len(v):
    return (v.lo.shape if hasattr(v, "lo") else np.shape(v))[0]


# --------------------------------------------------------------------------- rules
def _elementwise(name):
    unary = {"neg", "sqrt", "rsqrt", "sin", "cos", "exp", "log", "tanh", "asinh", "abs", "sign", "square"}

    def rule(ctx, eqn, ins):
        bk = ctx.bk
        nd = len(eqn.outvars[0].aval.shape)
        if type(ins[0]) is not Interval and all(_concrete(x) and not _is_float(x) for x in ins):  # integers: exact
            f = {
                "add": np.add,
                "sub": np.subtract,
                "mul": np.multiply,
                "neg": np.negative,
                "max": np.maximum,
                "min": np.minimum,
                "abs": np.abs,
                "sign": np.sign,
                "clamp": lambda lo, x, hi: np.minimum(np.maximum(x, lo), hi),
            }.get(name)
            if f is None:
                raise UnsupportedPrimitiveError(f"integer {name} is not covered")
            return f(*ins)
        vs = [ctx.lift(x, nd) for x in ins]
        if name == "mul" and eqn.invars[0] is eqn.invars[1]:  # x * x: one value, so its square (never < 0)
            return bk.sqr(vs[0])
        if name in unary:
            fn = {"square": bk.sqr}.get(name) or getattr(bk, name)
            return fn(vs[0])
        if name == "add_any":
            return bk.add(*vs)
        if name == "clamp":  # clamp(lo, x, hi)
            return bk.min(bk.max(vs[1], vs[0]), vs[2])
        return getattr(bk, name)(*vs)

    return rule


def _integer_pow(ctx, eqn, ins):
    return ctx.bk.integer_pow(ctx.lift(ins[0], len(eqn.outvars[0].aval.shape)), int(eqn.params["y"]))


def _pow(ctx, eqn, ins):
    nd = len(eqn.outvars[0].aval.shape)
    y = ins[1]
    if _concrete(y) and y.size and np.all(y == np.round(y)) and np.all(y == y.ravel()[0]):
        return ctx.bk.integer_pow(ctx.lift(ins[0], nd), int(y.ravel()[0]))
    bk = ctx.bk
    return bk.exp(bk.mul(ctx.lift(y, nd), bk.log(ctx.lift(ins[0], nd))))


def _struct(fn_of_params):
    """A structural rule: ``fn_of_params(params, ndim_in) -> f(array_with_batch_axis)``."""

    def rule(ctx, eqn, ins):
        x = ins[0]
        f = fn_of_params(eqn.params, len(eqn.invars[0].aval.shape))
        if _concrete(x):
            return f(x[None])[0]
        if isinstance(x, _Tri):
            return _Tri(f(x.surely), f(x.possibly))
        return ctx.bk.struct(x, f)

    return rule


def _bid(params, nd):
    shape, bd = tuple(params["shape"]), tuple(int(d) for d in params["broadcast_dimensions"])

    def f(a):
        tmp = [1] * len(shape)
        for i, d in enumerate(bd):
            tmp[d] = a.shape[1 + i]
        return np.broadcast_to(a.reshape((a.shape[0],) + tuple(tmp)), (a.shape[0],) + shape)

    return f


def _reshape(params, nd):
    ns = tuple(int(s) for s in params["new_sizes"])
    return lambda a: np.reshape(a, (a.shape[0],) + ns)


def _transpose(params, nd):
    perm = (0,) + tuple(int(p) + 1 for p in params["permutation"])
    return lambda a: np.transpose(a, perm)


def _squeeze(params, nd):
    dims = tuple(int(d) + 1 for d in params["dimensions"])
    return lambda a: np.squeeze(a, axis=dims)


def _expand_dims(params, nd):
    dims = tuple(int(d) + 1 for d in params["dimensions"])
    return lambda a: np.expand_dims(a, dims)


def _rev(params, nd):
    dims = tuple(int(d) + 1 for d in params["dimensions"])
    return lambda a: np.flip(a, axis=dims)


def _slice(params, nd):
    st = params["strides"] or (1,) * nd
    idx = (slice(None),) + tuple(
        slice(int(s), int(e), int(k)) for s, e, k in zip(params["start_indices"], params["limit_indices"], st)
    )
    return lambda a: a[idx]


def _reduce(kind):
    def rule(ctx, eqn, ins):
        axes = tuple(int(a) for a in eqn.params["axes"])
        x = ins[0]
        if _concrete(x) and not _is_float(x):
            return {"sum": np.sum, "max": np.max, "min": np.min}[kind](x, axis=axes)
        v = ctx.lift(x, len(eqn.invars[0].aval.shape))
        return getattr(ctx.bk, "reduce_" + kind)(v, tuple(a + 1 for a in axes))

    return rule


def _concatenate(ctx, eqn, ins):
    d = int(eqn.params["dimension"]) + 1
    if all(_concrete(x) for x in ins):
        return np.concatenate(ins, axis=d - 1)
    nd = len(eqn.outvars[0].aval.shape)
    vs = [ctx.lift(x, nd) for x in ins]
    b = max(_batch_len(v) for v in vs)

    def f(arrs):
        return np.concatenate([np.broadcast_to(a, (b,) + a.shape[1:]) for a in arrs], axis=d)

    return ctx.bk.struct_many(vs, f)


def _split(ctx, eqn, ins):
    ax = int(eqn.params["axis"])
    cuts = np.cumsum([int(s) for s in eqn.params["sizes"]])[:-1]
    x = ins[0]
    if _concrete(x):
        return list(np.split(x, cuts, axis=ax))
    return [ctx.bk.struct(x, lambda a, i=i: np.split(a, cuts, axis=ax + 1)[i]) for i in range(len(cuts) + 1)]


def _pad(ctx, eqn, ins):
    cfg = [tuple(int(c) for c in t) for t in eqn.params["padding_config"]]
    nd = len(eqn.outvars[0].aval.shape)
    x = ctx.lift(ins[0], nd)
    pv = ctx.lift(ins[1], nd)
    out_shape = tuple(eqn.outvars[0].aval.shape)

    def f(arrs):
        a, p = arrs
        b = max(a.shape[0], p.shape[0])
        out = np.empty((b,) + out_shape, dtype=a.dtype)
        out[...] = p.reshape((p.shape[0],) + (1,) * nd)
        src: list[Any] = [slice(None)]  # the batch axis, then index arrays
        dst: list[Any] = [slice(None)]
        for k, (lo, hi, interior) in enumerate(cfg):
            n_in = a.shape[1 + k]
            pos = lo + np.arange(n_in) * (interior + 1)  # output position of each input element
            keep = (pos >= 0) & (pos < out_shape[k])
            src.append(np.nonzero(keep)[0])
            dst.append(pos[keep])
        grid_src = np.ix_(*[np.arange(b)] + src[1:]) if nd else (slice(None),)
        grid_dst = np.ix_(*[np.arange(b)] + dst[1:]) if nd else (slice(None),)
        out[grid_dst] = np.broadcast_to(a, (b,) + a.shape[1:])[grid_src]
        return out

    return ctx.bk.struct_many([x, pv], f)


def _iota(ctx, eqn, ins):
    p = eqn.params
    shape, dim = tuple(p["shape"]), int(p["dimension"])
    r = np.arange(shape[dim]).reshape([-1 if i == dim else 1 for i in range(len(shape))])
    return np.broadcast_to(r, shape).astype(np.dtype(p["dtype"]))


def _convert(ctx, eqn, ins):
    x = ins[0]
    dt = np.dtype(eqn.params["new_dtype"])
    if _concrete(x):
        return x.astype(dt)
    if isinstance(x, _Tri):
        if np.all(x.surely == x.possibly):
            return x.surely.astype(dt)  # decided everywhere: becomes a batched concrete value
        raise UnsupportedPrimitiveError("convert_element_type of an undecided comparison is not covered")
    if np.issubdtype(dt, np.floating):
        return x
    raise UnsupportedPrimitiveError(f"convert_element_type of an enclosure to {dt} is not covered")


def _compare(op):
    def rule(ctx, eqn, ins):
        a, b = ins
        if all(_concrete(x) and not _is_float(x) for x in ins):
            return getattr(
                np,
                {
                    "lt": "less",
                    "le": "less_equal",
                    "gt": "greater",
                    "ge": "greater_equal",
                    "eq": "equal",
                    "ne": "not_equal",
                }[op],
            )(a, b)
        nd = len(eqn.outvars[0].aval.shape)
        s, p = ctx.bk.compare(op, ctx.lift(a, nd), ctx.lift(b, nd))
        return _Tri(s, p)

    return rule


def _logic(op):
    def rule(ctx, eqn, ins):
        if all(_concrete(x) for x in ins):
            return (
                {"and": np.logical_and, "or": np.logical_or, "not": np.logical_not}[op](*ins)
                if ins[0].dtype == bool
                else {"and": np.bitwise_and, "or": np.bitwise_or, "not": np.invert}[op](*ins)
            )
        ts = [x if isinstance(x, _Tri) else _Tri(x[None], x[None]) for x in ins]
        if op == "not":
            return _Tri(~ts[0].possibly, ~ts[0].surely)
        f = np.logical_and if op == "and" else np.logical_or
        return _Tri(f(ts[0].surely, ts[1].surely), f(ts[0].possibly, ts[1].possibly))

    return rule


def _select_n(ctx, eqn, ins):
    pred, cases = ins[0], ins[1:]
    nd = len(eqn.outvars[0].aval.shape)
    if all(_concrete(c) for c in cases) and _concrete(pred) and not any(_is_float(c) for c in cases):
        return np.choose(pred.astype(int), cases)
    bk = ctx.bk
    vs = [ctx.lift(c, nd) for c in cases]
    if isinstance(pred, _Tri):
        if len(vs) != 2:
            raise UnsupportedPrimitiveError("select_n with an undecided n-ary predicate is not covered")
        s = pred.surely.reshape(pred.surely.shape + (1,) * (1 + nd - pred.surely.ndim))
        p = pred.possibly.reshape(pred.possibly.shape + (1,) * (1 + nd - pred.possibly.ndim))
        return bk.where(s, vs[1], bk.where(~p, vs[0], bk.hull(vs[0], vs[1])))
    pr = np.asarray(pred).astype(int)
    pr = pr[None] if pr.ndim == nd else pr
    out = vs[0]
    for k in range(1, len(vs)):
        out = bk.where(pr == k, vs[k], out)
    return out


def _dot_general(ctx, eqn, ins):
    (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
    lc, rc, lb, rb = (tuple(int(i) for i in t) for t in (lc, rc, lb, rb))
    la, ra = eqn.invars[0].aval, eqn.invars[1].aval
    lnd, rnd = len(la.shape), len(ra.shape)
    x, y = ctx.lift(ins[0], lnd), ctx.lift(ins[1], rnd)
    lf = tuple(i for i in range(lnd) if i not in lc and i not in lb)
    rf = tuple(i for i in range(rnd) if i not in rc and i not in rb)
    bk = ctx.bk
    xp = bk.struct(x, lambda a: np.transpose(a, (0,) + tuple(i + 1 for i in lb + lf + lc)))
    yp = bk.struct(y, lambda a: np.transpose(a, (0,) + tuple(i + 1 for i in rb + rf + rc)))
    nb, nlf, nrf, nc = len(lb), len(lf), len(rf), len(lc)

    def ex(a, where, count):
        s = a.shape
        return a.reshape(s[:where] + (1,) * count + s[where:])

    xp = bk.struct(xp, lambda a: ex(a, 1 + nb + nlf, nrf))
    yp = bk.struct(yp, lambda a: ex(a, 1 + nb, nlf))
    # x . x (one operand, contracted alike, no free axis): each product is an entry times itself, a square
    same = eqn.invars[0] is eqn.invars[1] and lc == rc and lb == rb and not lf
    prod = bk.sqr(xp) if same else bk.mul(xp, yp)
    if nc == 0:
        return prod
    nd = 1 + nb + nlf + nrf + nc
    return bk.reduce_sum(prod, tuple(range(nd - nc, nd)))


def _dynamic_slice(ctx, eqn, ins):
    x, idx = ins[0], ins[1:]
    if not all(_concrete(i) for i in idx):
        raise UnsupportedPrimitiveError("dynamic_slice with computed (non-constant) indices is not covered")
    sizes = tuple(int(s) for s in eqn.params["slice_sizes"])
    shape = eqn.invars[0].aval.shape
    starts = [int(np.clip(int(i), 0, shape[k] - sizes[k])) for k, i in enumerate(idx)]
    sl = (slice(None),) + tuple(slice(s, s + n) for s, n in zip(starts, sizes))
    if _concrete(x):
        return x[sl[1:]]
    return ctx.bk.struct(x, lambda a: a[sl])


def _call(ctx, eqn, ins):
    p = eqn.params
    inner = p.get("jaxpr", None) or p.get("call_jaxpr", None) or p.get("fun_jaxpr", None)
    if inner is None:
        raise UnsupportedPrimitiveError(f"call primitive {eqn.primitive.name} without an inner jaxpr")
    if hasattr(inner, "jaxpr"):
        jx, consts = inner.jaxpr, inner.consts
    else:
        jx, consts = inner, []
    return _run(ctx, jx, list(consts), list(ins))


def _copy(ctx, eqn, ins):
    return ins[0]


_RULES: dict = {}
for _n in (
    "add",
    "sub",
    "mul",
    "div",
    "neg",
    "max",
    "min",
    "sqrt",
    "rsqrt",
    "sin",
    "cos",
    "exp",
    "log",
    "tanh",
    "asinh",
    "abs",
    "sign",
    "square",
    "add_any",
    "clamp",
):
    _RULES[_n] = _elementwise(_n)
_RULES.update(
    {
        "integer_pow": _integer_pow,
        "pow": _pow,
        "broadcast_in_dim": _struct(_bid),
        "reshape": _struct(_reshape),
        "transpose": _struct(_transpose),
        "squeeze": _struct(_squeeze),
        "expand_dims": _struct(_expand_dims),
        "rev": _struct(_rev),
        "slice": _struct(_slice),
        "concatenate": _concatenate,
        "split": _split,
        "pad": _pad,
        "reduce_sum": _reduce("sum"),
        "reduce_max": _reduce("max"),
        "reduce_min": _reduce("min"),
        "iota": _iota,
        "convert_element_type": _convert,
        "select_n": _select_n,
        "dot_general": _dot_general,
        "dynamic_slice": _dynamic_slice,
        "copy": _copy,
        "copy_p": _copy,
        "eq": _compare("eq"),
        "ne": _compare("ne"),
        "lt": _compare("lt"),
        "le": _compare("le"),
        "gt": _compare("gt"),
        "ge": _compare("ge"),
        "and": _logic("and"),
        "or": _logic("or"),
        "not": _logic("not"),
    }
)


for _n in (
    "pjit",
    "jit",
    "closed_call",
    "core_call",
    "custom_jvp_call",
    "custom_vjp_call",
    "custom_vjp_call_jaxpr",
    "remat",
    "checkpoint",
):
    _RULES[_n] = _call


def supported_primitives() -> tuple:
    """Names of the primitives the interpreter covers."""
    return tuple(sorted(_RULES))


def register(name: str, rule: Callable) -> None:
    """Add a rule ``rule(ctx, eqn, inputs) -> output(s)`` for primitive ``name`` (see `evaluate`)."""
    _RULES[name] = rule


# --------------------------------------------------------------------------- driver
def _read(env, v):
    if isinstance(v, Literal):
        return np.asarray(v.val)
    return env[v]


def _as_input(x):
    if hasattr(x, "lo") or isinstance(x, _Tri) or (isinstance(x, np.ndarray) and x.dtype == object):
        return x
    return np.asarray(x)  # jax arrays (constants of the program)


def _run(ctx, jaxpr, consts, args, wanted=None):
    env = {}
    for v, c in zip(jaxpr.constvars, consts):
        env[v] = _as_input(c)
    for v, a in zip(jaxpr.invars, args):
        env[v] = a
    outvars = jaxpr.outvars if wanted is None else [jaxpr.outvars[i] for i in wanted]
    steps, outs = _live(jaxpr, outvars)
    for eqn, invars in steps:
        name = eqn.primitive.name
        rule = _RULES.get(name)
        if rule is None:
            raise UnsupportedPrimitiveError(
                f"the rigorous interpreter has no rule for the JAX primitive '{name}' (used by the model or its "
                "derivatives). Rewrite that part of the model with covered operations (supported: "
                f"{', '.join(supported_primitives())}), or register a sound enclosure rule with "
                "pbctune._rigorous._jaxpr.register."
            )
        ins = [_read(env, v) for v in invars]
        out = rule(ctx, eqn, ins)
        if eqn.primitive.multiple_results:
            for v, o in zip(eqn.outvars, out):
                env[v] = o
        else:
            env[eqn.outvars[0]] = out
    return [_read(env, v) for v in outs]


def evaluate(closed_jaxpr, backend, args: Sequence[Any], outputs: Optional[Sequence[int]] = None) -> list:
    """Enclosures of the outputs of ``closed_jaxpr`` for inputs enclosed by ``args``.

    Parameters
    ----------
    closed_jaxpr : jax.extend.core.ClosedJaxpr
        From ``jax.make_jaxpr(fn)(*example_args)``.
    backend : IntervalBackend, ArbBackend or MpmathIVBackend
        Its ``invalid`` flags mark boxes on which an operation left its real domain.
    args : sequence
        Backend values (leading batch axis), one per input of the program.
    outputs : sequence of int, optional
        Indices of the outputs wanted (the others are not computed).

    Returns
    -------
    list
        Backend values with a leading batch axis (length 1 when an output does
        not depend on the inputs), or concrete numpy arrays for integer outputs.
    """
    ctx = _Ctx(backend)
    outs = _run(ctx, closed_jaxpr.jaxpr, list(closed_jaxpr.consts), list(args), wanted=outputs)
    res = []
    for o, v in zip(
        outs, closed_jaxpr.jaxpr.outvars if outputs is None else [closed_jaxpr.jaxpr.outvars[i] for i in outputs]
    ):
        if _is_float(o):
            o = ctx.lift(o, len(v.aval.shape))
        res.append(o)
    return res
