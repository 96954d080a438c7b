"""Parts of one traced program: `sub_program` keeps the equations that some of its outputs need; `_live` is the
interpreter's plan (those equations, each common subexpression once)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["sub_program"]


def _live_uncached(jaxpr, wanted, dup=None, canon=None) -> list[int]:
    """Indices of the equations of ``jaxpr`` that the outputs ``wanted`` need (backward liveness); with ``dup``
    (a flag per equation) and ``canon`` (a variable's representative), of the program whose repeated
    equations are dropped and whose variables are read through ``canon`` (`_plan_uncached`)."""
    from jax.extend.core import Var

    def c(v):
        return v if canon is None else canon(v)

    need = {c(v) for v in wanted if isinstance(v, Var)}
    keep = []
    for k in range(len(jaxpr.eqns) - 1, -1, -1):
        e = jaxpr.eqns[k]
        if (dup is None or not dup[k]) and (e.effects or any(o in need for o in e.outvars)):
            keep.append(k)
            need.update(c(v) for v in e.invars if isinstance(v, Var))
    return keep[::-1]


def sub_program(closed_jaxpr, outputs: Sequence[int]):
    """The part of ``closed_jaxpr`` that computes the outputs ``outputs`` (the other equations dropped).

    One traced program of several related functions (values, gradients, Hessians) shares the work of tracing
    them one by one; its parts are then interpreted, or compiled, on their own.
    """
    from jax.extend.core import ClosedJaxpr

    jx = closed_jaxpr.jaxpr
    outvars = [jx.outvars[i] for i in outputs]
    keep = _live_uncached(jx, outvars)
    return ClosedJaxpr(jx.replace(outvars=outvars, eqns=[jx.eqns[k] for k in keep]), closed_jaxpr.consts)


_LIVE: dict = {}


def _param_key(v, depth=0):
    """A hashable stand-in for an equation parameter, equal only for equal parameters; raises TypeError where
    it cannot tell (the equation then stays unshared)."""
    if depth > 8:
        raise TypeError("too deep")
    if isinstance(v, np.ndarray):
        return ("nd", v.dtype.str, v.shape, v.tobytes())
    if isinstance(v, (tuple, list)):
        return (type(v).__name__,) + tuple(_param_key(x, depth + 1) for x in v)
    if isinstance(v, dict):
        return ("dict",) + tuple(sorted((k, _param_key(x, depth + 1)) for k, x in v.items()))
    if isinstance(v, (float, np.generic)):  # by bits: 0.0 and -0.0 compare equal, NaN unequal to itself
        a = np.asarray(v)
        return ("num", a.dtype.str, a.tobytes())
    if isinstance(v, (bool, int, str, type(None), np.dtype)):
        return (type(v).__name__, v)
    hash(v)  # other objects (jaxprs, shardings, functions) by identity: equal objects are the same object
    return ("id", id(v))


def _literal_key(v):  # a jaxpr Literal
    a = np.asarray(v.val)
    return ("lit", a.dtype.str, a.shape, a.tobytes())


def _plan_uncached(jaxpr, wanted, share: bool = True):
    """The equations to run for the outputs ``wanted``: ``(steps, outs)``, ``steps`` a list of ``(eqn, invars)``
    and ``outs`` the variables holding the outputs.

    Equations that repeat an earlier one (the same primitive, parameters and inputs) are not run again: their
    outputs are the earlier one's (common subexpressions). Traced derivatives repeat much (a Pelican program of
    1,838 equations computed ``sin`` of the same angle 24 times), and every equation costs the interpreter
    tens of microseconds whatever the batch. Sound: a primitive is a function of its inputs and parameters, and
    an enclosure of the same computation is as valid once as twice. Equations with effects are never shared.
    Then backward liveness on the shared program. ``share=False``: liveness alone (the tests' reference).
    """
    from jax.extend.core import Literal, Var

    rep: dict = {}
    seen: dict = {}

    def canon(v):
        return rep.get(v, v) if isinstance(v, Var) else v

    dup = [False] * len(jaxpr.eqns)
    for k, e in enumerate(jaxpr.eqns):
        if e.effects or not share:
            continue
        try:
            ins = tuple(_literal_key(v) if isinstance(v, Literal) else ("v", id(canon(v))) for v in e.invars)
            key = (e.primitive.name, ins, _param_key(dict(e.params)))
            hash(key)
        except TypeError:
            continue
        first = seen.get(key)
        if first is None:
            seen[key] = e
            continue
        dup[k] = True
        for a, b in zip(e.outvars, first.outvars):
            rep[a] = canon(b)
    keep = _live_uncached(jaxpr, wanted, dup, canon)
    return [(jaxpr.eqns[k], [canon(v) for v in jaxpr.eqns[k].invars]) for k in keep], [canon(v) for v in wanted]


def _live(jaxpr, wanted):
    """`_plan_uncached`, cached per program and outputs."""
    key = (id(jaxpr), tuple(id(v) for v in wanted))
    hit = _LIVE.get(key)
    if hit is not None and hit[0] is jaxpr:
        return hit[1]
    if len(_LIVE) > 4096:
        _LIVE.clear()
    plan = _plan_uncached(jaxpr, wanted)
    _LIVE[key] = (jaxpr, plan, list(wanted))  # the references keep the ids valid
    return plan


def shared_program(closed_jaxpr):
    """``closed_jaxpr`` with each common subexpression once and dead equations dropped (`_live`'s plan as a
    program): the base to trace higher derivatives through, about twice as fast as through the model's own code
    (ball and beam: the third p-derivatives 1.1 s against 2.2 s; their enclosures are the same)."""
    from jax.extend.core import ClosedJaxpr

    jx = closed_jaxpr.jaxpr
    steps, outs = _plan_uncached(jx, jx.outvars)
    eqns = [e.replace(invars=list(iv)) for e, iv in steps]
    return ClosedJaxpr(jx.replace(eqns=eqns, outvars=list(outs)), closed_jaxpr.consts)
