"""Parts of one traced program: `sub_program` keeps the equations that some of its outputs need."""

from __future__ import annotations

from typing import Sequence

__all__ = ["sub_program"]


def _live_uncached(jaxpr, wanted) -> list[int]:
    """Indices of the equations of ``jaxpr`` that the outputs ``wanted`` need (backward liveness)."""
    from jax.extend.core import Var

    need = {v for v in wanted if isinstance(v, Var)}
    keep = []
    for k in range(len(jaxpr.eqns) - 1, -1, -1):
        e = jaxpr.eqns[k]
        if e.effects or any(o in need for o in e.outvars):
            keep.append(k)
            need.update(v for v in e.invars if isinstance(v, Var))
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
