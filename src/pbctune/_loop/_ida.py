"""IDA-PBC, Proposition 1: the control law (19), the matching PDEs (18), (20)."""

from __future__ import annotations

from typing import Any, Callable, Optional

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import EquilibriumError, GainError, InputError, MatchingError
from .._util._checks import as_gain, is_concrete
from .._util._linalg import spd_inverse, sym
from ._closed_loop import ClosedLoop
from ._controller import Controller

__all__ = ["IDAPBC", "ida_pbc", "matching_residuals"]


class IDAPBC(Controller):
    r"""IDA-PBC controller of Proposition 1. Construct it with `ida_pbc`.

    Closed loop (16)-(17) with the user's ``M_d``, ``U_d``, ``J`` and
    ``D_d = Dbar + G K_v G^T`` (20).
    """

    system: Any
    Md_fn: Callable = eqx.field(static=True)
    Ud_fn: Callable = eqx.field(static=True)
    J_fn: Optional[Callable] = eqx.field(static=True)
    Dbar_fn: Optional[Callable] = eqx.field(static=True)
    Kv: jax.Array
    q_star: jax.Array

    def Md(self, q):
        return sym(self.Md_fn(q))

    def Md_inv(self, q):
        return spd_inverse(self.Md(q))

    def Ud(self, q):
        return self.Ud_fn(q)

    def J(self, q, p):
        if self.J_fn is None:
            return jnp.zeros((self.system.n, self.system.n))
        return self.J_fn(q, p)

    def Dbar(self, q, p):
        if self.Dbar_fn is None:
            return jnp.zeros((self.system.n, self.system.n))
        return self.Dbar_fn(q, p)

    def Dd(self, q, p):
        """``D_d = Dbar + G K_v G^T`` (20)."""
        G = self.system.G
        return self.Dbar(q, p) + G @ self.Kv @ G.T

    def Hd(self, q, p):
        return 0.5 * p @ self.Md_inv(q) @ p + self.Ud(q)

    def _X(self, q, p):
        """The bracket of (19): ``grad_q H + D grad_p H - M_d M^-1 grad_q H_d + (J - Dbar) grad_p H_d``."""
        sysm = self.system
        gq, gp = sysm.grad_H(q, p)
        gqd, gpd = jax.grad(self.Hd, argnums=(0, 1))(q, p)
        Minv = sysm.Minv(q)
        return gq + sysm.D(q, p) @ gp - self.Md(q) @ (Minv @ gqd) + (self.J(q, p) - self.Dbar(q, p)) @ gpd

    def control(self, q, p):
        """The law (19), with ``G^dagger`` the left inverse ``(G^T G)^-1 G^T`` (= ``[0 I]`` for (15))."""
        sysm = self.system
        gpd = self.Md_inv(q) @ p
        return sysm.G_pinv @ self._X(q, p) - self.Kv @ (sysm.G.T @ gpd)

    def matching(self, q, p, *, printed=False):
        r"""Residuals ``(potential, kinetic)`` of the matching PDEs (18) at ``(q, p)``.

        The exact matching condition is ``G_perp X(q, p) = 0`` with ``X`` the
        bracket of (19). Split into its ``p``-free part (the potential PDE) and
        the rest (times 2, the kinetic PDE), the kinetic PDE reads
        ``G_perp {2 (J - Dbar) grad_p H_d + 2 D grad_p H + grad_q(p^T M^-1 p) -
        M_d M^-1 grad_q(p^T M_d^-1 p)} = 0``. The printed (18) has ``D grad_p H``
        without the factor 2; ``printed=True`` evaluates that form.
        """
        sysm = self.system
        Gp = sysm.G_perp
        Minv = sysm.Minv(q)
        Md = self.Md(q)
        pot = Gp @ (sysm.grad_U(q) - Md @ (Minv @ jax.grad(self.Ud)(q)))
        kin_M = jax.grad(lambda qq: p @ sysm.Minv(qq) @ p)(q)
        kin_Md = jax.grad(lambda qq: p @ self.Md_inv(qq) @ p)(q)
        dfac = 1.0 if printed else 2.0
        kin = Gp @ (
            2.0 * (self.J(q, p) - self.Dbar(q, p)) @ (self.Md_inv(q) @ p)
            + dfac * sysm.D(q, p) @ (Minv @ p)
            + kin_M
            - Md @ (Minv @ kin_Md)
        )
        return pot, kin

    def describe(self) -> dict:
        return {"controller": "IDA-PBC (19)", "kv": np.asarray(self.Kv).tolist()}


def matching_residuals(closed_loop, q_samples, p_samples, *, printed=False):
    """Largest residuals of the matching PDEs (18) over sample states.

    Parameters
    ----------
    closed_loop : ClosedLoop
        An IDA-PBC closed loop (from `ida_pbc`).
    q_samples, p_samples : array_like, shape (k, n)
    printed : bool
        Evaluate the PDEs as printed in the paper (see `IDAPBC.matching`).

    Returns
    -------
    dict
        ``{"potential": float, "kinetic": float}`` maximum absolute residuals.
    """
    ctrl = closed_loop.controller
    if not isinstance(ctrl, IDAPBC):
        raise InputError(
            "matching_residuals needs an IDA-PBC closed loop (made by ida_pbc); got a "
            f"{type(closed_loop.controller).__name__} controller."
        )
    f = jax.jit(jax.vmap(lambda q, p: ctrl.matching(q, p, printed=printed)))
    pot, kin = f(jnp.asarray(q_samples, dtype=jnp.float64), jnp.asarray(p_samples, dtype=jnp.float64))
    return {
        "potential": float(jnp.max(jnp.abs(pot), initial=0.0)),
        "kinetic": float(jnp.max(jnp.abs(kin), initial=0.0)),
    }


def ida_pbc(
    system, Md, Ud, q_star, kv, *, J=None, Dbar=None, check=True, tol=1e-8, n_check=64, check_radius=0.5, seed=0
) -> ClosedLoop:
    r"""Close the loop with IDA-PBC, Proposition 1 (control law (19)).

    Parameters
    ----------
    system : MechanicalSystem
    Md : callable
        ``Md(q) -> (n, n)`` desired inertia, symmetric positive definite.
    Ud : callable
        ``Ud(q) -> scalar`` desired potential with an isolated minimum at ``q*``.
    q_star : array_like, shape (n,)
        Desired configuration, assignable.
    kv : array_like
        ``K_v`` (m x m, positive definite; scalar or diagonal accepted).
    J : callable, optional
        ``J(q, p) -> (n, n)`` skew-symmetric interconnection; default zero.
    Dbar : callable, optional
        ``Dbar(q, p) -> (n, n)`` positive semidefinite; default zero.
    check : bool
        Verify the matching PDEs (18) at ``n_check`` random states within
        ``check_radius`` of ``(q*, 0)``, ``grad U_d(q*) = 0``, ``grad^2 U_d(q*) > 0``
        and ``M_d > 0``.
    tol : float
        Tolerance for the PDE residuals (relative to the size of ``grad U``).

    Returns
    -------
    ClosedLoop

    Raises
    ------
    MatchingError
        The matching PDEs (18) do not vanish (the message gives the residuals and
        the state where the worst one occurs).
    EquilibriumError, GainError
    """
    m = system.m
    Kv = as_gain(kv, m, "K_v", definite="pd")
    if is_concrete(q_star, Kv):
        system.check_assignable(q_star)
    q_star = jnp.asarray(q_star, dtype=jnp.float64)
    ctrl = IDAPBC(system=system, Md_fn=Md, Ud_fn=Ud, J_fn=J, Dbar_fn=Dbar, Kv=jnp.asarray(Kv), q_star=q_star)
    cl = ClosedLoop(system=system, controller=ctrl, q_star=q_star)
    if check and is_concrete(q_star, Kv):
        _check_ida(cl, tol=tol, n_check=n_check, radius=check_radius, seed=seed)
    return cl


def _check_ida(cl, *, tol, n_check, radius, seed):
    ctrl = cl.controller
    sysm = cl.system
    n = sysm.n
    qs = np.asarray(cl.q_star)
    g = np.asarray(jax.grad(ctrl.Ud)(cl.q_star))
    if np.abs(g).max() > 1e-8 * max(1.0, np.abs(np.asarray(sysm.grad_U(cl.q_star))).max()):
        raise EquilibriumError(
            f"grad U_d(q*) = {g.tolist()} != 0: q* is not a critical point of the desired potential."
        )
    Hh = np.asarray(jax.hessian(ctrl.Ud)(cl.q_star))
    lam = np.linalg.eigvalsh(0.5 * (Hh + Hh.T)).min()
    if lam <= 0:
        raise GainError(
            f"grad^2 U_d(q*) has smallest eigenvalue {lam:.3g} <= 0: q* is not an isolated minimum of U_d. "
            "Change the energy-shaping parameters."
        )
    rng = np.random.default_rng(seed)
    q = qs + rng.uniform(-radius, radius, size=(n_check, n))
    p = rng.uniform(-radius, radius, size=(n_check, n))
    Mds = np.asarray(jax.vmap(ctrl.Md)(jnp.asarray(q)))
    for qi, Mi in zip(q, Mds):
        if not np.all(np.isfinite(Mi)) or np.linalg.eigvalsh(Mi).min() <= 0:
            raise GainError(f"M_d(q) is not positive definite at q = {qi.tolist()}.")
    f = jax.jit(jax.vmap(lambda qq, pp: ctrl.matching(qq, pp)))
    pot, kin = (np.asarray(a) for a in f(jnp.asarray(q), jnp.asarray(p)))
    scale = max(1.0, float(np.abs(np.asarray(jax.vmap(sysm.grad_U)(jnp.asarray(q)))).max()))
    for name, r in (("potential", pot), ("kinetic", kin)):
        if r.size and np.abs(r).max() > tol * scale:
            k = int(np.argmax(np.abs(r).max(axis=1)))
            raise MatchingError(
                f"the {name} matching PDE (18) does not vanish: residual {np.abs(r).max():.3g} at q = {q[k].tolist()}, "
                f"p = {p[k].tolist()}. The control law (19) then does not produce the target dynamics (16); "
                "solve (18) for M_d, U_d, J (and Dbar) first."
            )
