"""Rules of the control-flow primitives ``cond`` and ``platform_index`` (registered on import of the package).

``jnp.diagonal``, ``jnp.trace`` and ``jnp.diag`` of a matrix are written with ``lax.platform_dependent``: a
``platform_index`` picks one ``cond`` branch per backend (a mask-and-sum for TPU kernels, a ``gather`` for
the others). The interpreter evaluates the CPU's branch; for that pattern of JAX's own (``mosaic`` against the
default), whose branches are one function, it evaluates the covered one, so a model that takes a diagonal is
proven without a rule for ``gather``. A user's ``platform_dependent`` is proven for its CPU branch.

A ``cond`` whose index is an exact number runs its branch; one whose index is decided box by box (an integer
computed from comparisons that every box decides) runs each branch that occurs and takes, per box, its own.
"""

from __future__ import annotations

import numpy as np

from ._jaxpr import _RULES, UnsupportedPrimitiveError, _concrete, _is_float, _run, register

__all__: list = []

#: The platform whose branch a ``platform_dependent`` program runs first (the provers run on the CPU).
PLATFORM = "cpu"


def _platform_branch(platforms) -> int:
    """The index ``platform_index`` gives on the CPU: its group's, else the default's (``None``), else 0."""
    groups = list(platforms)
    for k, g in enumerate(groups):
        if g is not None and PLATFORM in tuple(g):
            return k
    return next((k for k, g in enumerate(groups) if g is None), 0)


def _platform_index(ctx, eqn, ins):
    return np.asarray(_platform_branch(eqn.params["platforms"]), dtype=np.int32)


def _subjaxprs(jaxpr):
    for e in jaxpr.eqns:
        for v in e.params.values():
            for s in v if isinstance(v, (tuple, list)) else (v,):
                if hasattr(s, "jaxpr") and hasattr(s.jaxpr, "eqns"):
                    yield e, s.jaxpr
                elif hasattr(s, "eqns"):
                    yield e, s


def _covered(jaxpr) -> bool:
    """Every primitive of ``jaxpr`` (and of the programs inside it) has a rule."""
    return all(e.primitive.name in _RULES for e in jaxpr.eqns) and all(_covered(j) for _, j in _subjaxprs(jaxpr))


def _branch(ctx, branch, ops):
    return _run(ctx, branch.jaxpr, list(branch.consts), list(ops))


#: The ``branches_platforms`` of JAX's own lowerings with a TPU-kernel alternative (``jnp.diagonal``: a mask and
#: a sum under ``mosaic``, a ``gather`` elsewhere): the same function, so the covered branch may stand in.
_INTERCHANGEABLE = ((("mosaic",), None),)


def _platforms(eqn):
    bp = eqn.params.get("branches_platforms")
    return None if bp is None else tuple(None if g is None else tuple(g) for g in bp)


def _cond(ctx, eqn, ins):
    index, ops = ins[0], ins[1:]
    branches = eqn.params["branches"]
    platforms = _platforms(eqn)
    if platforms is not None:  # lax.platform_dependent: the CPU's branch; JAX's mosaic pattern: the covered one
        first = _platform_branch(platforms)
        if platforms in _INTERCHANGEABLE and not _covered(branches[first].jaxpr):
            first = next((k for k in range(len(branches)) if _covered(branches[k].jaxpr)), first)
        return _branch(ctx, branches[first], ops)
    if np.isscalar(index):  # a literal
        index = np.asarray(index)
    if not _concrete(index):
        raise UnsupportedPrimitiveError("cond on an enclosed (not exact) index is not covered")
    idx = np.asarray(index).astype(np.int64)
    if np.any((idx < 0) | (idx >= len(branches))):  # lax.cond and lax.switch never give one; XLA would wrap it
        raise UnsupportedPrimitiveError(f"cond with an index outside 0..{len(branches) - 1} is not covered")
    if idx.ndim == 0:
        return _branch(ctx, branches[int(idx)], ops)
    # an index decided box by box (leading batch axis): each branch that occurs, then each box's own output; a
    # branch's domain flags (bk.invalid) count only on the boxes that take it
    bk = ctx.bk
    before, outs = bk.invalid.copy(), {}
    for k in np.unique(idx):
        bk.invalid = np.zeros_like(before)
        outs[int(k)] = _branch(ctx, branches[int(k)], ops)
        before |= bk.invalid & np.broadcast_to(idx == k, before.shape)
    bk.invalid = before
    res = []
    for j, v in enumerate(eqn.outvars):
        nd = len(v.aval.shape)
        vals = {k: o[j] for k, o in outs.items()}
        if all(_concrete(x) and not _is_float(x) for x in vals.values()):
            raise UnsupportedPrimitiveError("cond with integer outputs on a box-by-box index is not covered")
        out = None
        for k, x in vals.items():
            x = ctx.lift(x, nd)
            out = x if out is None else bk.where((idx == k).reshape((-1,) + (1,) * nd), x, out)
        res.append(out)
    return res


register("platform_index", _platform_index)
register("cond", _cond)
