"""Vector fields of the closed loop for simulation (the PID-PBC plant field with its fast form)."""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._util._checks import is_concrete
from .._util._linalg import spd_inverse, spd_solve
from .._util._options import FIELD_CHOICES, check_choice

__all__ = ["PIDPlantField", "closed_loop_field"]


class PIDPlantField(eqx.Module):
    r"""Fast evaluation of the plant (14) under the PID-PBC law (21) or (35).

    With ``v = M^{-1} p`` (so ``qdot = v``) and the velocity terms
    ``b_i = v^T (dM/dq_i) v / 2`` and ``Mdot v`` from
    `MechanicalSystem.kinetic_terms` (recursive Newton-Euler for URDF models,
    O(n^2) per state; else one forward-mode Jacobian of ``M``):

    .. math::
        \nabla_q H = \nabla U - b,\quad
        \dot p_0 = -\nabla_q H - D v,\quad
        \dot y_0 = G^\top M^{-1}\big(\dot p_0 - \dot M v\big),

    and the algebraic loop ``u = u_0 - K_D (\dot y_0 + G^\top M^{-1} G u)`` of (21) is
    solved exactly: with ``N = G^\top M^{-1} G``, ``(I + K_D N)^{-1} = N^{-1} (N^{-1} + K_D)^{-1}``
    (both factors symmetric positive definite, small unrolled Cholesky kernels).
    ``u_0 = -K_P y - K_I (G^\top q + \kappa)`` (+ ``G^{-1} \nabla U(q)`` for (35)).

    **Gravity compensated by the plant's own model** ((35) without a `compensator`): the
    term ``G G^{-1} \nabla U`` of the law cancels the plant's ``-\nabla U`` exactly, also
    through the ``K_D`` loop (with ``u = u' + G^{-1} \nabla U``, ``u'`` solves the loop for
    ``\dot p_0 + \nabla U`` and ``u_0 - G^{-1} \nabla U``). The field is then evaluated without
    ``\nabla U``, which saves its kinematics and its derivatives in every Jacobian; the control
    ``u`` that `parts` returns adds the term back.

    Mathematically identical to `ClosedLoop.plant_field` (and, by Proposition 2,
    to `ClosedLoop.field`); the tests check both to 1e-12.

    Parameters
    ----------
    controller : PIDPBC
    kd_zero : bool
        ``K_D = 0`` (PI-PBC): skip the algebraic loop. Static.
    """

    controller: Any
    kd_zero: bool = eqx.field(static=True)

    @property
    def cancels_gravity(self) -> bool:
        """(35) with the plant's own ``U``: the field needs no ``grad U`` (static)."""
        ctrl = self.controller
        return bool(ctrl.gravity_compensation) and ctrl.compensator is None

    def parts(self, x):
        """``(xdot, u)`` at ``x = (q, p)``."""
        ctrl = self.controller
        sysm = ctrl.system
        n = sysm.n
        G = sysm.G
        q, p = x[:n], x[n:]
        M = sysm.M(q)
        v = spd_solve(M, p)
        b, Mdot_v = sysm.kinetic_terms(q, v)
        cancel = self.cancels_gravity
        gU = sysm.grad_U(q)  # for the field only without cancellation; else for the reported u only
        pdot0 = b if cancel else b - gU
        if sysm.D_fn is not None:
            pdot0 = pdot0 - sysm.D(q, p) @ v
        u = ctrl.law(q, G.T @ v, gU, compensate=not cancel)
        if not self.kd_zero:
            Minv = spd_inverse(M)
            ydot0 = G.T @ (Minv @ (pdot0 - Mdot_v))
            u = ctrl.close_derivative_loop(u, ydot0, G.T @ Minv @ G)
        xdot = jnp.concatenate([v, pdot0 + G @ u])
        if cancel:
            u = u + jnp.linalg.solve(G, gU)
        return xdot, u

    def __call__(self, x):
        return self.parts(x)[0]


class _GenericField(eqx.Module):
    """``(field(x), control(x))`` of a `ClosedLoop` by its own (autodiff) methods."""

    closed_loop: Any
    which: str = eqx.field(static=True)

    def parts(self, x):
        cl = self.closed_loop
        f = cl.plant_field(x) if self.which == "plant" else cl.field(x)
        return f, cl.control(x)

    def __call__(self, x):
        return self.parts(x)[0]


def closed_loop_field(closed_loop, field="plant", *, fast=True):
    """The vector field `simulate` integrates, as a callable ``x -> xdot`` (an equinox module).

    Parameters
    ----------
    closed_loop : ClosedLoop
    field : {"plant", "target"}
        ``"plant"``: (14) under the control law; ``"target"``: ``F_d grad H_d`` (16).
    fast : bool
        Use `PIDPlantField` for the plant field of a PID-PBC loop.

    Returns
    -------
    callable
        With a ``parts(x) -> (xdot, u)`` method; `describe_field` names it.
    """
    from .._loop._pid import PIDPBC

    check_choice(field, FIELD_CHOICES, "field")
    ctrl = closed_loop.controller
    if fast and field == "plant" and isinstance(ctrl, PIDPBC):
        kd_zero = is_concrete(ctrl.KD) and bool(np.all(np.asarray(ctrl.KD) == 0.0))
        return PIDPlantField(controller=ctrl, kd_zero=kd_zero)
    return _GenericField(closed_loop=closed_loop, which=field)


def describe_field(fn) -> str:
    """Short name of the implementation behind a field from `closed_loop_field`."""
    if isinstance(fn, PIDPlantField):
        how = "recursive Newton-Euler" if fn.controller.system.KT_fn is not None else "jacfwd of M"
        return f"PID-PBC plant fast path ({how})" + (", K_D = 0" if fn.kd_zero else "")
    return f"ClosedLoop.{'plant_field' if fn.which == 'plant' else 'field'} (autodiff)"
