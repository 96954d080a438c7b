"""The change of coordinates (36) and the closed loop in form (1), eq. (37).

``q = qq - q*``, ``p = T_d(qq)^T pp`` with ``T_d`` the upper triangular factor
``M_d^-1 = T_d T_d^T`` (here ``qq, pp`` are the coordinates of (16)-(17)).
In the new coordinates the closed loop is

    qdot = A(q) p,   pdot = -A(q)^T grad U(q) + (J(q, p) - D(q, p)) p,
    H = p^T p / 2 + U(q)                                                 (1)

with, as corrected in ERRATA E3-E5,

    A   = Mbar^-1 Tbar^-T
    D   = Tbar^T Dbar_d Tbar                      (printed: Tbar^-T Dbar_d Tbar)
    J   = J3 + Tbar^T Jbar Tbar                    (printed: J3 + Tbar^-T Jbar Tbar)
    J3  = sum_i [w_i (A^T e_i)^T - (A^T e_i) w_i^T],   w_i = (dTbar/dq_i)^T Tbar^-T p
    U   = U_d(q + q*) - U_d(q*)                    (printed: U_d(q + q*))
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from .._util._linalg import cholesky_upper_reversed, mm, tri_lower_inverse
from .._util._options import VARIANT_CHOICES, check_choice

__all__ = ["CanonicalForm", "canonical_form"]


class CanonicalForm(eqx.Module):
    r"""A closed loop (16)-(17) written in the form (1) of Theorem 1.

    Attributes
    ----------
    closed_loop : ClosedLoop
    variant : str
        ``"corrected"`` (default; ERRATA E3-E5) or ``"printed"`` (the paper's (37)
        as printed: ``D = T^-T D_d T``, ``J = J3 + T^-T J T``, unshifted ``U``;
        kept for comparison only, its field is wrong).

    Notes
    -----
    ``T_d`` is the reversed Cholesky factor ``P chol(P N P) P`` of
    ``N = M_d^-1`` (``P`` the exchange matrix): upper triangular, positive
    diagonal, ``T_d T_d^T = M_d^-1``. Its derivatives come from autodiff.
    """

    closed_loop: Any
    variant: str = eqx.field(static=True, default="corrected")

    @property
    def n(self):
        return self.closed_loop.n

    @property
    def q_star(self):
        return self.closed_loop.q_star

    # ---------------------------------------------------------- factors
    def T_orig(self, qq):
        """``T_d(qq)``: upper triangular, ``T_d T_d^T = M_d^-1(qq)``."""
        return cholesky_upper_reversed(self.closed_loop.Md_inv(qq))

    def T(self, q):
        """``Tbar_d(q) = T_d(q + q*)``."""
        return self.T_orig(q + self.q_star)

    def T_inv_T(self, q):
        """``Tbar_d(q)^-T`` (lower triangular inverse of ``Tbar^T``)."""
        return tri_lower_inverse(self.T(q).T)

    def A(self, q):
        """``A(q) = Mbar^-1(q) Tbar_d(q)^-T`` (37)."""
        return mm(self.closed_loop.system.Minv(q + self.q_star), self.T_inv_T(q))

    def geometry(self, q) -> dict:
        """``T, T^-T, M^-1, A`` and ``dT`` at ``q``, computed once for the functions that need several of them.

        Passing the result as ``geo=`` to `dT`, `A_dot` and `J3` lets one
        evaluation of (9) share a single Cholesky factorization and a single
        derivative of it.
        """
        qq = q + self.q_star
        T = self.T(q)
        TiT = tri_lower_inverse(T.T)
        Minv = self.closed_loop.system.Minv(qq)
        geo = {"T": T, "TiT": TiT, "Minv": Minv, "A": mm(Minv, TiT)}
        geo["dT"] = self.dT(q, geo=geo)
        return geo

    def U(self, q):
        """``U(q) = U_d(q + q*) - U_d(q*)`` (ERRATA E5), evaluated without cancellation.

        For small ``||q||`` the difference is computed from a fourth-order
        Taylor expansion along the segment (nested JVPs), elsewhere directly.
        The printed variant returns ``U_d(q + q*)`` unshifted.
        """
        Ud = self.closed_loop.Ud
        qs = self.q_star
        if self.variant == "printed":
            return Ud(q + qs)
        # directional derivatives D^k U_d(q*)[q, ..., q] with the primal at the constant q*: under vmap
        # only the tangent parts are batched (about 4x cheaper than differentiating s -> U_d(q* + s q))
        d1 = lambda y: jax.jvp(Ud, (y,), (q,))[1]  # noqa: E731
        d2 = lambda y: jax.jvp(d1, (y,), (q,))[1]  # noqa: E731
        d3 = lambda y: jax.jvp(d2, (y,), (q,))[1]  # noqa: E731
        d4 = lambda y: jax.jvp(d3, (y,), (q,))[1]  # noqa: E731
        taylor = d1(qs) + d2(qs) / 2.0 + d3(qs) / 6.0 + d4(qs) / 24.0
        small = jnp.sum(q * q) < 1e-6
        qsafe = jnp.where(small, jnp.zeros_like(q), q)
        direct = Ud(qs + qsafe) - Ud(qs)
        return jnp.where(small, taylor, direct)

    def grad_U(self, q):
        """``grad U(q) = grad U_d(q + q*)``."""
        return jax.grad(self.closed_loop.Ud)(q + self.q_star)

    def hess_U(self, q):
        """``grad^2 U(q)``."""
        return jax.hessian(self.closed_loop.Ud)(q + self.q_star)

    def _pp(self, q, p):
        """Original momenta ``pp = Tbar^-T p``."""
        return self.T_inv_T(q) @ p

    def dT(self, q, geo=None):
        r"""``dT[a, b, i] = d Tbar_ab / d q_i`` without differentiating through the factorization.

        From ``T T^T = N`` (``N = M_d^-1``): ``T^-1 dT = up(T^-1 dN T^-T)`` with
        ``up`` the strictly upper part plus half the diagonal (ERRATA, numerical
        notes); ``dN`` by autodiff of ``M_d^-1``. Equal to ``jax.jacfwd(self.T)``
        and several times cheaper under `jax.vmap`.
        """
        if geo is not None and "dT" in geo:
            return geo["dT"]
        qq = q + self.q_star
        T = self.T(q) if geo is None else geo["T"]
        Ti = (self.T_inv_T(q) if geo is None else geo["TiT"]).T  # T^-1 (upper)
        dN = jax.jacfwd(self.closed_loop.Md_inv)(qq)  # (n, n, n), last axis: q_i
        n = self.n
        # Y_i = T^-1 dN_i T^-T for every i, by broadcasting (no batched dot_general under vmap)
        Y = jnp.sum(Ti[:, :, None, None] * dN[None, :, :, :], axis=1)  # (a, c, i)
        Y = jnp.sum(Y[:, :, None, :] * Ti.T[None, :, :, None], axis=1)  # (a, d, i)
        up = jnp.triu(jnp.ones((n, n)), 1) + 0.5 * jnp.eye(n)
        return jnp.sum(T[:, :, None, None] * (Y * up[:, :, None])[None, :, :, :], axis=1)

    def A_dot(self, q, v, geo=None):
        """Directional derivative ``dA/dq . v`` of ``A = Mbar^-1 Tbar^-T`` (e.g. ``Adot`` with ``v = qdot``)."""
        qq = q + self.q_star
        Minv = self.closed_loop.system.Minv(qq) if geo is None else geo["Minv"]
        TiT = self.T_inv_T(q) if geo is None else geo["TiT"]
        dM = jax.jvp(self.closed_loop.system.M, (qq,), (v,))[1]
        dT = jnp.sum(self.dT(q, geo=geo) * v[None, None, :], axis=-1)
        A = mm(Minv, TiT)
        return -mm(mm(Minv, dM), A) - mm(mm(A, dT.T), TiT)

    def J3(self, q, p, geo=None):
        """``J3(q, p) = W A - A^T W^T`` with ``W[:, i] = w_i`` (ERRATA E4); skew-symmetric."""
        dT = self.dT(q, geo=geo)  # dT[a, b, i] = d T_ab / d q_i
        TiT = self.T_inv_T(q) if geo is None else geo["TiT"]
        W = jnp.sum(dT * mm(TiT, p)[:, None, None], axis=0)
        A = self.A(q) if geo is None else geo["A"]
        WA = mm(W, A)
        return WA - WA.T

    def D(self, q, p, geo=None):
        """Damping of (1): ``Tbar^T Dbar_d Tbar`` (E3); printed: ``Tbar^-T Dbar_d Tbar``."""
        T = self.T(q) if geo is None else geo["T"]
        TiT = self.T_inv_T(q) if geo is None else geo["TiT"]
        Dd = self.closed_loop.Dd(q + self.q_star, mm(TiT, p))
        L = T.T if self.variant == "corrected" else TiT
        return mm(mm(L, Dd), T)

    def J(self, q, p, geo=None):
        """Interconnection of (1): ``J3 + Tbar^T Jbar Tbar`` (E3); printed: ``J3 + Tbar^-T Jbar Tbar``."""
        T = self.T(q) if geo is None else geo["T"]
        TiT = self.T_inv_T(q) if geo is None else geo["TiT"]
        Jc = self.closed_loop.J(q + self.q_star, mm(TiT, p))
        L = T.T if self.variant == "corrected" else TiT
        return self.J3(q, p, geo=geo) + mm(mm(L, Jc), T)

    # ------------------------------------------------------------ (1)
    def H(self, x):
        """``H = p^T p / 2 + U(q)`` of (1)."""
        q, p = x[: self.n], x[self.n :]
        return 0.5 * p @ p + self.U(q)

    def field(self, x):
        """Right-hand side of (1) at ``x = (q, p)``."""
        q, p = x[: self.n], x[self.n :]
        A = self.A(q)
        qdot = A @ p
        pdot = -A.T @ self.grad_U(q) + (self.J(q, p) - self.D(q, p)) @ p
        return jnp.concatenate([qdot, pdot])

    # ------------------------------------------------------ coordinate maps
    def to_canonical(self, x_orig):
        """Map ``(qq, pp)`` of (16) to ``(q, p)`` of (1), eq. (36)."""
        qq, pp = x_orig[: self.n], x_orig[self.n :]
        return jnp.concatenate([qq - self.q_star, self.T_orig(qq).T @ pp])

    def from_canonical(self, x):
        """Inverse of (36): ``(q, p) -> (q + q*, Tbar^-T p)``."""
        q, p = x[: self.n], x[self.n :]
        return jnp.concatenate([q + self.q_star, self._pp(q, p)])


def canonical_form(closed_loop, variant: str = "corrected") -> CanonicalForm:
    """Write a closed loop (16)-(17) in the form (1) via (36)-(37).

    Parameters
    ----------
    closed_loop : ClosedLoop
    variant : {"corrected", "printed"}
        ``"printed"`` reproduces (37) exactly as printed (wrong, ERRATA E3-E5).

    Returns
    -------
    CanonicalForm
    """
    check_choice(variant, VARIANT_CHOICES, "variant")
    return CanonicalForm(closed_loop=closed_loop, variant=variant)
