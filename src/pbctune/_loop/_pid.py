"""PID passivity-based control, (21)-(24), and its gravity-compensated form (35)."""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import GainError, InputError
from .._util._checks import as_gain, check_flag, is_concrete, real_array
from .._util._linalg import mm, spd_inverse, spd_solve
from .._util._program_cache import host_evaluated
from ._closed_loop import ClosedLoop
from ._controller import Controller
from ._system import MechanicalSystem

__all__ = ["PIDPBC", "pid_pbc"]


class PIDPBC(Controller):
    r"""PID-PBC controller (21) with the closed-loop quantities (24).

    ``u = -K_P y - K_I (G^T q + kappa) - K_D ydot`` with
    ``kappa = -G^T q* - K_I^-1 G^+ grad U(q*)`` (22 as corrected in ERRATA E1;
    ``G^+ = G^T`` for ``G`` of the form (15)). With ``gravity_compensation``
    it is the law (35): ``u = G^-1 grad U(q) - K_P y - K_I (G^T q - G^T q*) - K_D ydot``.
    Construct it with `pid_pbc`.

    ``kd_zero`` (static) is set by `pid_pbc` when ``K_D`` is given as a
    concrete zero: (24) then reduces to ``M_d = M``, ``E = I``, ``J = 0``,
    ``D_d = D + G K_P G^T``, which the methods use instead of evaluating the
    general formulas with a zero gain (the PI-PBC loops of Section 5 run
    about twice as fast through the certificate).

    ``compensator`` (optional) is the model the gravity compensation of (35)
    uses when it is not the plant's own (a nominal model of an uncertain plant,
    `mismatched_loop`): the law adds ``G^-1 grad U_c(q)`` of that model, and
    ``U_d = (G^T q + kappa)^T K_I (G^T q + kappa) / 2 + U(q) - U_c(q)`` keeps
    the closed loop in the form (16)-(17).
    """

    system: Any
    KP: jax.Array
    KI: jax.Array
    KD: jax.Array
    kappa: jax.Array
    q_star: jax.Array
    gravity_compensation: bool = eqx.field(static=True)
    kd_zero: bool = eqx.field(static=True, default=False)
    compensator: Any = None

    # ---------------------------------------------------------- (24)
    def Ud(self, q):
        """``U_d = (G^T q + kappa)^T K_I (G^T q + kappa) / 2 + U(q)`` (24); no ``U`` for (35).

        The quadratic form is the sum of ``K_I[i, j] e_i e_j`` with ``e_i e_i`` written as a square, so that an
        enclosure of ``U_d`` over a box (the prover's) is never below 0 where ``K_I`` is diagonal: ``e^T (K_I e)``
        over ``|e_i| <= r`` reaches ``-sum K_I[i, i] r^2`` (UR5: ``-12`` on ``|q - q*| <= 0.1``, its true minimum 0).
        """
        e = self.system.G.T @ q + self.kappa
        m = e.shape[0]
        W = jnp.asarray(jnp.where(jnp.eye(m, dtype=bool), (e * e)[:, None], jnp.outer(e, e)))
        Ui = 0.5 * jnp.sum(jnp.multiply(self.KI, W))
        if not self.gravity_compensation:
            return Ui + self.system.U(q)
        if self.compensator is not None:
            return Ui + (self.system.U(q) - self.compensator.U(q))
        return Ui

    def _S(self, q):
        G = self.system.G
        return self.system.M(q) + mm(mm(G, self.KD), G.T)

    def Md(self, q):
        """``M_d = M (M + G K_D G^T)^-1 M`` (24)."""
        M = self.system.M(q)
        if self.kd_zero:
            return M
        return mm(mm(M, spd_inverse(self._S(q))), M)

    def Md_inv(self, q):
        """``M_d^-1 = M^-1 + M^-1 G K_D G^T M^-1`` (no extra inversion)."""
        Minv = self.system.Minv(q)
        if self.kd_zero:
            return Minv
        G = self.system.G
        return Minv + mm(mm(Minv, mm(mm(G, self.KD), G.T)), Minv)

    def E_inv(self, q):
        """``E^-1 = M_d M^-1 = M (M + G K_D G^T)^-1`` with ``E = M M_d^-1`` of (24)."""
        if self.kd_zero:
            return jnp.eye(self.system.n)
        return mm(self.system.M(q), spd_inverse(self._S(q)))

    def B(self, q, p):
        """``B = G K_D (grad_q y)^T``; ``(grad_q y)^T`` is the usual m x n Jacobian dy/dq (ERRATA E2)."""
        dy_dq = jax.jacfwd(self.system.y, argnums=0)(q, p)
        return mm(mm(self.system.G, self.KD), dy_dq)

    def J(self, q, p):
        """``J = E^-1 (B^T - B) E^-T`` (24)."""
        if self.kd_zero:
            return jnp.zeros((self.system.n, self.system.n), dtype=jnp.result_type(q, p, float))
        Ei = self.E_inv(q)
        B = self.B(q, p)
        return mm(mm(Ei, B.T - B), Ei.T)

    def Dd(self, q, p):
        """``D_d = E^-1 (D + G K_P G^T) E^-T`` (24)."""
        G = self.system.G
        if self.kd_zero:
            return self.system.D(q, p) + mm(mm(G, self.KP), G.T)
        Ei = self.E_inv(q)
        return mm(mm(Ei, self.system.D(q, p) + mm(mm(G, self.KP), G.T)), Ei.T)

    # --------------------------------------------------------- control law
    def law(self, q, y, grad_U=None, compensate=True):
        """``u_0 = -K_P y - K_I (G^T q + kappa)`` (+ ``G^-1 grad U(q)`` for (35)): (21)/(35) without ``K_D``.

        ``grad_U`` may be passed when the caller has it already (it is only used for (35)).
        ``compensate=False`` leaves out the compensation term of (35) (the fast field adds it
        back where it does not cancel).
        """
        u0 = -self.KP @ y - self.KI @ (self.system.G.T @ q + self.kappa)
        if self.gravity_compensation and compensate:
            if self.compensator is not None:
                gU = self.compensator.grad_U(q)
            else:
                gU = self.system.grad_U(q) if grad_U is None else grad_U
            u0 = u0 + jnp.linalg.solve(self.system.G, gU)
        return u0

    def close_derivative_loop(self, u0, ydot0, N):
        """Solve the algebraic loop ``u = u0 - K_D (ydot0 + N u)`` of (21) exactly.

        ``ydot = ydot0 + N u`` with ``N = G^T M^-1 G``; with both ``N^-1`` and
        ``N^-1 + K_D`` symmetric positive definite,
        ``u = (I + K_D N)^-1 (u0 - K_D ydot0) = N^-1 (N^-1 + K_D)^-1 (u0 - K_D ydot0)``.
        """
        Ninv = spd_inverse(N)
        return Ninv @ spd_solve(Ninv + self.KD, u0 - self.KD @ ydot0)

    def control(self, q, p):
        """The law (21)/(35) as state feedback.

        ``ydot`` depends on ``u`` (for ``K_D != 0``): ``ydot = a(q, p) + G^T M^-1 G u``.
        The algebraic loop is linear in ``u`` and solved exactly:
        ``(I + K_D G^T M^-1 G) u = u0 - K_D a``.
        """
        sysm = self.system
        G = sysm.G
        Minv = sysm.Minv(q)
        u0 = self.law(q, G.T @ (Minv @ p))
        if self.kd_zero:
            return u0
        qdot = Minv @ p
        gq, gp = sysm.grad_H(q, p)
        pdot0 = -gq - sysm.D(q, p) @ gp
        dy_dq = jax.jacfwd(sysm.y, argnums=0)(q, p)
        a = dy_dq @ qdot + G.T @ (Minv @ pdot0)
        return self.close_derivative_loop(u0, a, G.T @ Minv @ G)

    def describe(self) -> dict:
        return {
            "controller": "PID-PBC (35)" if self.gravity_compensation else "PID-PBC (21)",
            "kp": np.asarray(self.KP).tolist(),
            "ki": np.asarray(self.KI).tolist(),
            "kd": np.asarray(self.KD).tolist(),
            "kappa": np.asarray(self.kappa).tolist(),
        }


@host_evaluated  # one compiled program instead of op-by-op dispatch
def _integral_offset(system, q_star, KI):
    """``kappa`` of law (21): ``-G^T q* - K_I^-1 G^+ grad U(q*)``."""
    return -system.G.T @ q_star - jnp.linalg.solve(KI, system.G_pinv @ system.grad_U(q_star))


def pid_pbc(system, kp, ki, kd=None, q_star=None, *, gravity_compensation=False) -> ClosedLoop:
    r"""Close the loop of a mechanical system with PID-PBC, Proposition 2.

    Parameters
    ----------
    system : MechanicalSystem
    kp, ki, kd : array_like
        Gains: a scalar, a length-m vector (diagonal) or a symmetric m x m
        matrix. ``K_I`` positive definite; ``K_P``, ``K_D`` positive
        semidefinite. ``kd`` defaults to zero (PI-PBC).
    q_star : array_like, shape (n,)
        Desired configuration; must be assignable (``G_perp grad U(q*) = 0``).
    gravity_compensation : bool
        Use the law (35) of Remark 3 (fully actuated systems only).

    Returns
    -------
    ClosedLoop
        In the target form (16)-(17) with ``M_d, U_d, J, D_d`` of (24).

    Raises
    ------
    GainError
        Wrong shapes, ``K_I`` not positive definite, ``K_P``/``K_D`` not
        positive semidefinite, or (23) violated (as corrected in ERRATA E1:
        ``grad^2 U(q*) + G K_I G^T > 0``).
    EquilibriumError
        ``q*`` not assignable.

    Notes
    -----
    Checks run only on concrete inputs, so the function can be used inside
    `jax.vmap`/`jax.grad` over the gains (checks are then skipped).
    """
    if not isinstance(system, MechanicalSystem):
        raise InputError(
            f"system must be a MechanicalSystem (pbctune.models, from_urdf, or MechanicalSystem(...)); "
            f"got {type(system).__name__}."
        )
    check_flag(gravity_compensation, "gravity_compensation")
    m, n = system.m, system.n
    if q_star is None:
        q_star = np.zeros(n)
    elif is_concrete(q_star):
        q_star = real_array(q_star, "q_star", f"give the {n} joint coordinates of the equilibrium")
    KP = as_gain(kp, m, "K_P", definite="psd")
    KI = as_gain(ki, m, "K_I", definite="pd")
    KD = as_gain(np.zeros(m) if kd is None else kd, m, "K_D", definite="psd")
    concrete = is_concrete(KP, KI, KD, q_star)
    if concrete:
        system.check_assignable(q_star)
    q_star = jnp.asarray(q_star, dtype=jnp.float64)
    G = system.G
    if gravity_compensation:
        if m != n:
            raise GainError(
                "the gravity-compensated law (35) needs a fully actuated system (m = n); "
                f"this one has m = {m} < n = {n}. Use gravity_compensation=False."
            )
        kappa = -G.T @ q_star
    else:
        kappa = _integral_offset(system, q_star, jnp.asarray(KI))
    if concrete:
        hess = np.asarray(system.hess_U(q_star)) if not gravity_compensation else np.zeros((n, n))
        Gn = np.asarray(G)
        cond = hess + Gn @ np.asarray(KI) @ Gn.T
        lam = np.linalg.eigvalsh(0.5 * (cond + cond.T)).min()
        if lam <= 0:
            which = "G K_I G^T" if gravity_compensation else "grad^2 U(q*) + G K_I G^T"
            raise GainError(
                f"condition (23) fails: {which} has smallest eigenvalue {lam:.3g} <= 0, so q* is not a "
                "strict minimum of U_d. Increase K_I (or, for an underactuated system, choose q* where "
                "the unactuated part of grad^2 U is positive definite)."
            )
    kd_zero = is_concrete(KD) and not np.any(np.asarray(KD))
    ctrl = PIDPBC(
        system=system,
        KP=jnp.asarray(KP),
        KI=jnp.asarray(KI),
        KD=jnp.asarray(KD),
        kappa=kappa,
        q_star=q_star,
        gravity_compensation=bool(gravity_compensation),
        kd_zero=bool(kd_zero),
    )
    return ClosedLoop(system=system, controller=ctrl, q_star=q_star)
