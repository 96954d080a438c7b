"""Rules of the control-flow primitives ``cond`` and ``platform_index`` (registered on import of the package).

``jnp.diagonal``, ``jnp.trace`` and ``jnp.diag`` of a matrix are written with ``lax.platform_dependent``: a
``platform_index`` picks one ``cond`` branch per backend (a mask-and-sum for TPU kernels, a ``gather`` for
the others). The branches are implementations of one function; the interpreter evaluates the one it covers
(that of the CPU first), so a model that takes a diagonal is proven without a rule for ``gather``.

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


def _cond(ctx, eqn, ins):
    index, ops = ins[0], ins[1:]
    branches = eqn.params["branches"]
    if eqn.params.get("branches_platforms") is not None:  # lax.platform_dependent: one function, per platform
        first = _platform_branch(eqn.params["branches_platforms"])
        order = [first] + [k for k in range(len(branches)) if k != first]
        k = next((k for k in order if _covered(branches[k].jaxpr)), first)
        return _branch(ctx, branches[k], ops)
    if np.isscalar(index):  # a literal
        index = np.asarray(index)
    if not _concrete(index):
        raise UnsupportedPrimitiveError(
            "cond on an index that an enclosure leaves undecided is not covered; write the branches with "
            "jnp.where (select_n), whose undecided boxes get the hull of both"
        )
    idx = np.clip(np.asarray(index).astype(np.int64), 0, len(branches) - 1)  # lax.switch clamps its index
    if idx.ndim == 0:
        return _branch(ctx, branches[int(idx)], ops)
    # an index decided box by box (leading batch axis): each branch that occurs, then each box's own output
    outs = {int(k): _branch(ctx, branches[int(k)], ops) for k in np.unique(idx)}
    res = []
    for j, v in enumerate(eqn.outvars):
        nd = len(v.aval.shape)
        vals = {k: o[j] for k, o in outs.items()}
        if all(_concrete(x) and not _is_float(x) for x in vals.values()):
            raise UnsupportedPrimitiveError("cond with integer outputs on a box-by-box index is not covered")
        lifted = {k: ctx.lift(x, nd) for k, x in vals.items()}
        out = None
        for k, x in lifted.items():
            mask = (idx == k).reshape((-1,) + (1,) * nd)
            out = x if out is None else ctx.bk.where(mask, x, out)
        res.append(out)
    return res


register("platform_index", _platform_index)
register("cond", _cond)
