"""The Lyapunov function S = H + eps p^T Phi(q) grad U(q) of (2), its derivative (8), Upsilon (9)-(10).

`Lyapunov` evaluates S for one choice of ``Phi`` and ``eps``. For certificates
and their optimization, `LyapunovFamily` writes S and its time derivative as
affine functions of a parameter vector ``theta``:

    S(x; theta)    = H(x)    + sum_j theta_j C_j(x)
    Sdot(x; theta) = Hdot(x) + sum_j theta_j Cdot_j(x)

For ``Phi = A^T`` (or ``A^-1``, or any given ``Phi(q)``) there is one basis
term (``theta = eps``); for a constant ``Phi`` there are ``n^2``
(``theta = vec(eps Phi)``); for ``Phi = A^T K`` with constant ``K`` there are
``n^2`` too (``theta = vec(eps K)``).
"""

from __future__ import annotations

from typing import Any, Callable, Union

import equinox as eqx
import jax
import jax.numpy as jnp

from .._errors import InputError
from .._util._linalg import mm, sym
from .._util._options import FAMILY_KINDS, PHI_CHOICES, check_choice

__all__ = ["Lyapunov", "LyapunovFamily", "phi_function"]


def phi_function(cf, phi) -> Callable:
    """Resolve a ``Phi`` specification to a function ``Phi(q)``.

    Parameters
    ----------
    cf : CanonicalForm
    phi : {"AT", "Ainv"} or array_like (constant) or callable ``Phi(q)``
        ``"AT"``: ``Phi = A^T`` (Theorem 1's choice); ``"Ainv"``: ``A^-1``
        (Remark 1); a constant matrix; or any function of ``q``.
    """
    if isinstance(phi, str):
        if phi == "AT":
            return lambda q: cf.A(q).T
        if phi == "Ainv":
            return lambda q: jnp.linalg.inv(cf.A(q))
        check_choice(phi, PHI_CHOICES, "phi", hint="phi may also be a constant n x n matrix or a callable Phi(q).")
    if callable(phi):
        return phi
    P = jnp.asarray(phi, dtype=jnp.float64)
    if P.shape != (cf.n, cf.n):
        raise InputError(f"a constant phi must be {cf.n}x{cf.n}; got shape {P.shape}. Give an n x n matrix.")
    return lambda q: P


def _split_phi(cf, phi):
    """``(static spec, array)``: strings and callables are static, a constant Phi is an array leaf.

    Keeping a constant ``Phi`` (and the closed loop's gains) as array leaves lets
    one compiled program serve many Lyapunov functions of the same structure.
    """
    if isinstance(phi, str) or callable(phi):
        phi_function(cf, phi)  # validate
        return phi, None
    P = jnp.asarray(phi, dtype=jnp.float64)
    phi_function(cf, P)
    return None, P


class Lyapunov(eqx.Module):
    r"""``S = H + eps p^T Phi(q) grad U(q)`` (2) on the form (1) given by ``cf``.

    Parameters
    ----------
    cf : CanonicalForm
    eps : float
    phi : see `phi_function`
    """

    cf: Any
    eps: Any
    phi_spec: Any = eqx.field(static=True)
    phi_const: Any

    def __init__(self, cf, eps, phi="AT"):
        self.cf = cf
        self.eps = eps
        self.phi_spec, self.phi_const = _split_phi(cf, phi)

    @property
    def phi_fn(self) -> Callable:
        """``Phi(q)``."""
        return phi_function(self.cf, self.phi_const if self.phi_spec is None else self.phi_spec)

    def _split(self, x):
        n = self.cf.n
        return x[:n], x[n:]

    def _phi_at(self, q, geo):
        if self.phi_spec == "AT":
            return (self.cf.A(q) if geo is None else geo["A"]).T
        return self.phi_fn(q)

    def C(self, x, geo=None):
        """Cross term ``C = eps p^T Phi grad U`` of (5); ``geo`` from `CanonicalForm.geometry`, optional."""
        q, p = self._split(x)
        return self.eps * p @ mm(self._phi_at(q, geo), self.cf.grad_U(q))

    def S(self, x, geo=None):
        """``S(x)`` of (2)."""
        return self.cf.H(x) + self.C(x, geo=geo)

    def grad_H(self, x):
        """``grad H = (grad U(q), p)`` of (1)."""
        q, p = self._split(x)
        return jnp.concatenate([self.cf.grad_U(q), p])

    def Phi_dot(self, x, geo=None):
        """``dPhi/dt = (dPhi/dq) qdot`` with ``qdot = A p``."""
        q, p = self._split(x)
        A = self.cf.A(q) if geo is None else geo["A"]
        if self.phi_spec == "AT":  # closed form of d(A^T)/dt, cheaper than differentiating A
            return self.cf.A_dot(q, mm(A, p), geo=geo).T
        return jax.jvp(self.phi_fn, (q,), (mm(A, p),))[1]

    def Upsilon(self, x, geo=None):
        r"""``Upsilon(q, p)`` of (9) (not symmetric); ``geo`` from `CanonicalForm.geometry`, optional."""
        cf, e = self.cf, self.eps
        q, p = self._split(x)
        geo = cf.geometry(q) if geo is None else geo
        A = geo["A"]
        Phi = self._phi_at(q, geo)
        D = cf.D(q, p, geo=geo)
        J = cf.J(q, p, geo=geo)
        n = cf.n
        top = jnp.hstack([e * mm(A, Phi), jnp.zeros((n, n))])
        bot = jnp.hstack([e * mm(J + D, Phi) - e * self.Phi_dot(x, geo=geo), D - e * mm(mm(Phi, cf.hess_U(q)), A)])
        return jnp.vstack([top, bot])

    def Upsilon_sym(self, x):
        """Symmetric part of (9); equals (10) for ``Phi = A^T``."""
        return sym(self.Upsilon(x))

    def Upsilon_sym_paper(self, x):
        """(10) written out as in the paper (``Phi = A^T`` only), for comparison with `Upsilon_sym`."""
        cf, e = self.cf, self.eps
        q, p = self._split(x)
        A = cf.A(q)
        Adot = jax.jvp(cf.A, (q,), (A @ p,))[1]
        D, J = cf.D(q, p), cf.J(q, p)
        U11 = e * A @ A.T
        U12 = 0.5 * e * (A @ (D - J) - Adot)
        U22 = D - e * A.T @ cf.hess_U(q) @ A
        return jnp.block([[U11, U12], [U12.T, U22]])

    def Sdot(self, x):
        """``Sdot = -grad H^T Upsilon grad H`` (8)."""
        g = self.grad_H(x)
        return -g @ self.Upsilon(x) @ g

    def Sdot_autodiff(self, x):
        """``Sdot = grad S . f`` by autodiff along the field of (1) (for cross-checks)."""
        return jax.jvp(self.S, (x,), (self.cf.field(x),))[1]


class LyapunovFamily(eqx.Module):
    """S and Sdot as affine functions of a parameter vector ``theta`` (see module docstring).

    Parameters
    ----------
    cf : CanonicalForm
    kind : {"phi", "constant", "ATK"}
        ``"phi"``: one parameter ``eps`` for a given ``Phi(q)``; ``"constant"``:
        ``theta = vec(eps Phi)`` with ``Phi`` constant; ``"ATK"``:
        ``theta = vec(eps K)`` with ``Phi = A^T K``.
    phi : Phi specification for ``kind="phi"``.
    """

    cf: Any
    kind: str = eqx.field(static=True)
    phi_spec: Any = eqx.field(static=True)
    phi_const: Any

    def __init__(self, cf, kind="phi", phi="AT"):
        check_choice(kind, FAMILY_KINDS, "kind")
        self.cf = cf
        self.kind = kind
        if kind == "phi":
            self.phi_spec, self.phi_const = _split_phi(cf, phi)
        else:
            self.phi_spec, self.phi_const = None, None

    @property
    def phi_fn(self) -> Union[Callable, None]:
        """``Phi(q)`` for ``kind="phi"``, else None."""
        if self.kind != "phi":
            return None
        return phi_function(self.cf, self.phi_const if self.phi_spec is None else self.phi_spec)

    @property
    def n_params(self) -> int:
        return 1 if self.kind == "phi" else self.cf.n**2

    def terms(self, x):
        """Return ``(H, C, Hdot, Cdot, |x|^2)`` at ``x``; ``C`` and ``Cdot`` are length ``n_params``.

        ``S = H + C . theta`` and ``Sdot = Hdot + Cdot . theta``.
        """
        cf = self.cf
        n = cf.n
        q, p = x[:n], x[n:]
        geo = cf.geometry(q)
        A = geo["A"]
        g = cf.grad_U(q)
        Hu = cf.hess_U(q)
        D = cf.D(q, p, geo=geo)
        J = cf.J(q, p, geo=geo)
        qdot = mm(A, p)
        pdot = -mm(A.T, g) + mm(J - D, p)
        H = 0.5 * p @ p + cf.U(q)
        Hdot = -p @ mm(D, p)
        gdot = mm(Hu, qdot)
        if self.kind == "phi":
            if self.phi_spec == "AT":
                Phi = A.T
                Phid = cf.A_dot(q, qdot, geo=geo).T
            else:
                phi_fn = self.phi_fn
                assert phi_fn is not None  # kind "phi" always has one
                Phi = phi_fn(q)
                Phid = jax.jvp(phi_fn, (q,), (qdot,))[1]
            Pg = mm(Phi, g)
            C = jnp.atleast_1d(p @ Pg)
            Cdot = jnp.atleast_1d(pdot @ Pg + p @ mm(Phid, g) + p @ mm(Phi, gdot))
        elif self.kind == "constant":
            # C = p^T Psi g = <p g^T, Psi>
            C = jnp.outer(p, g).reshape(-1)
            Cdot = (jnp.outer(pdot, g) + jnp.outer(p, gdot)).reshape(-1)
        else:  # ATK: C = p^T A^T K g = <(A p) g^T, K>
            Adot = cf.A_dot(q, qdot, geo=geo)
            Ap = mm(A, p)
            C = jnp.outer(Ap, g).reshape(-1)
            Cdot = (jnp.outer(mm(Adot, p) + mm(A, pdot), g) + jnp.outer(Ap, gdot)).reshape(-1)
        return H, C, Hdot, Cdot, x @ x

    def S(self, x, theta):
        H, C, *_ = self.terms(x)
        return H + C @ theta

    def Sdot(self, x, theta):
        _, _, Hdot, Cdot, _ = self.terms(x)
        return Hdot + Cdot @ theta

    def hessians_at_origin(self):
        """Hessians at ``x = 0`` of ``H, C_j, Hdot, Cdot_j`` (autodiff), for the exact local analysis."""
        z = jnp.zeros(2 * self.cf.n)
        hess = jax.hessian(lambda x: self.terms(x)[:4])(z)
        return tuple(hess)

    def theta_matrix(self, theta):
        """The ``Phi``-side matrix of ``theta`` (``eps Phi`` or ``eps K``) for reports."""
        if self.kind == "phi":
            return theta
        return jnp.asarray(theta).reshape(self.cf.n, self.cf.n)
