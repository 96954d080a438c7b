"""Mechanical systems in port-Hamiltonian form (14).

The user gives the mass matrix ``M(q)`` and the potential ``U(q)`` as plain
JAX-traceable functions of ``q``; every derivative is taken by automatic
differentiation.
"""

from __future__ import annotations

import string
from typing import Callable, Optional

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import EquilibriumError, ModelError
from .._util._linalg import mm, spd_inverse, sym
from .._util._program_cache import host_evaluated

__all__ = ["MechanicalSystem"]


class _NamedFields(string.Formatter):
    """`str.format` whose field names are whole parameter names (``{panda_link3.mass:g}`` names one key)."""

    def get_field(self, field_name, args, kwargs):
        return kwargs[field_name], field_name


def _left_annihilator(G: np.ndarray) -> np.ndarray:
    """Full-rank ``(n-m) x n`` matrix ``G_perp`` with ``G_perp G = 0``.

    For ``G`` of the form (15), ``[0; I_m]``, this is exactly ``[I_l 0]``.
    """
    n, m = G.shape
    if m == n:
        return np.zeros((0, n))
    if np.allclose(G[: n - m], 0.0) and np.allclose(G[n - m :], np.eye(m)):
        return np.hstack([np.eye(n - m), np.zeros((n - m, m))])
    u, s, vt = np.linalg.svd(G)
    return u[:, m:].T


@host_evaluated
def _values_at(system, Q):
    """``M(q)`` (unsymmetrized) and ``U(q)`` at the rows of ``Q`` (the model check)."""
    return jax.vmap(system._M)(Q), jax.vmap(system.U)(Q)


class MechanicalSystem(eqx.Module):
    r"""A mechanical system in port-Hamiltonian form, eq. (14).

    .. math::
        \dot q = \nabla_p H,\quad \dot p = -\nabla_q H - D(q,p)\nabla_p H + G u,\quad
        H = \tfrac12 p^\top M^{-1}(q) p + U(q),\quad y = G^\top M^{-1}(q) p.

    Parameters
    ----------
    M : callable
        ``M(q) -> (n, n)`` symmetric positive definite mass matrix, JAX-traceable.
    U : callable
        ``U(q) -> scalar`` potential energy, JAX-traceable.
    n : int
        Number of degrees of freedom.
    D : callable, optional
        Natural damping ``D(q, p) -> (n, n)``, positive semidefinite. Default zero.
    G : array_like, optional
        ``(n, m)`` full-rank input matrix. Default the identity (fully actuated).
        Underactuated systems use the form (15), ``[0; I_m]``, or any full-rank
        ``G`` (a left annihilator ``G_perp`` is computed).
    name : str, optional
        Name used in reports.
    params : dict, optional
        Physical parameters (for reports; the functions close over their values).
    theta : dict of str to float, optional
        Parameters that the functions take as an argument instead of closing
        over them: then ``M(q, theta)``, ``U(q, theta)`` (and ``D(q, p, theta)``
        when ``D`` is given), with ``theta`` the array of the values in the
        dict's order. Two systems that differ only in ``theta`` (same function
        objects) share every compiled program: a parameter sweep or a robust
        certificate compiles once. They are reported in `params` with the
        others.
    assumptions : tuple of str, optional
        Modelling assumptions a report must state (e.g. estimated inertias).
        With ``theta``, each is a `str.format` template of the parameters
        (``"I1 = {I1} kg m^2 is assumed"``), filled in by `assumptions`.
    q_check : array_like, optional
        ``(k, n)`` configurations at which ``M`` is checked to be symmetric
        positive definite and ``M``, ``U`` finite. Default: the origin and eight
        random configurations in ``[-pi, pi]^n``.
    kinetic_terms : callable, optional
        Fast ``(q, qdot) -> (b, Mdot qdot)`` with ``b_i = qdot^T (dM/dq_i) qdot / 2``
        (so ``grad_q H = grad U - b`` at ``qdot = M^-1 p``), e.g. by recursive
        Newton-Euler (`from_urdf` provides one). It must equal what autodiff of
        ``M`` gives; default: a forward-mode Jacobian of ``M``. With ``theta``,
        ``kinetic_terms(q, qdot, theta)``.

    Raises
    ------
    ModelError
        Wrong shapes, ``M(q)`` not symmetric positive definite at a checked
        configuration, NaN/inf from the model, or ``G`` not of full column rank.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> pend = MechanicalSystem(M=lambda q: jnp.eye(1) * 0.5, U=lambda q: 9.81 * (1 - jnp.cos(q[0])), n=1)
    """

    M_fn: Callable = eqx.field(static=True)
    U_fn: Callable = eqx.field(static=True)
    D_fn: Optional[Callable] = eqx.field(static=True)
    KT_fn: Optional[Callable] = eqx.field(static=True)
    G: jax.Array
    G_perp: jax.Array
    G_pinv: jax.Array
    theta: jax.Array
    n: int = eqx.field(static=True)
    m: int = eqx.field(static=True)
    name: str = eqx.field(static=True)
    static_params: dict = eqx.field(static=True)
    theta_names: tuple = eqx.field(static=True)
    assumption_templates: tuple = eqx.field(static=True)

    def __init__(
        self,
        M,
        U,
        n,
        D=None,
        G=None,
        *,
        name="system",
        params=None,
        assumptions=(),
        q_check=None,
        kinetic_terms=None,
        theta=None,
    ):
        if not callable(M) or not callable(U):
            raise ModelError("M and U must be callables of q (JAX-traceable functions), e.g. M=lambda q: ...")
        n = int(n)
        if n < 1:
            raise ModelError(f"n must be a positive number of degrees of freedom; got {n}.")
        G = np.eye(n) if G is None else np.asarray(G, dtype=np.float64)
        if G.ndim == 1:
            G = G[:, None]
        if G.ndim != 2 or G.shape[0] != n or G.shape[1] < 1 or G.shape[1] > n:
            raise ModelError(f"G must be an n x m matrix with n = {n} and 1 <= m <= n; got shape {G.shape}.")
        if not np.all(np.isfinite(G)):
            raise ModelError("G contains NaN or inf.")
        m = G.shape[1]
        if np.linalg.matrix_rank(G) < m:
            raise ModelError(
                f"G must have full column rank m = {m}; its rank is {np.linalg.matrix_rank(G)}. "
                "Remove dependent input columns."
            )
        self.M_fn = M
        self.U_fn = U
        self.D_fn = D
        if kinetic_terms is not None and not callable(kinetic_terms):
            raise ModelError("kinetic_terms must be a callable (q, qdot) -> (b, Mdot qdot), or None.")
        self.KT_fn = kinetic_terms
        self.G = jnp.asarray(G)
        self.G_perp = jnp.asarray(_left_annihilator(G))
        self.G_pinv = jnp.asarray(np.linalg.pinv(G))
        self.n = n
        self.m = m
        self.name = str(name)
        theta = dict(theta or {})
        values = np.array([float(v) for v in theta.values()], dtype=np.float64)
        if not np.all(np.isfinite(values)):
            raise ModelError(f"theta must hold finite numbers; got {theta}.")
        self.theta = jnp.asarray(values)
        self.theta_names = tuple(str(k) for k in theta)
        self.static_params = {k: v for k, v in dict(params or {}).items() if k not in theta}
        self.assumption_templates = tuple(str(a) for a in assumptions)
        if q_check is None:
            rng = np.random.default_rng(0)
            q_check = np.vstack([np.zeros(n), rng.uniform(-np.pi, np.pi, size=(8, n))])
        self.check(np.atleast_2d(np.asarray(q_check, dtype=np.float64)))

    # ------------------------------------------------------------------ checks
    def check(self, q_samples) -> None:
        """Check shapes, finiteness and ``M(q) = M(q)^T > 0`` at configurations.

        Parameters
        ----------
        q_samples : array_like, shape (k, n)

        Raises
        ------
        ModelError
            Naming the first failing configuration and what failed.
        """
        q_samples = np.atleast_2d(np.asarray(q_samples, dtype=np.float64))
        if q_samples.shape[1] != self.n:
            raise ModelError(f"configurations must have n = {self.n} entries; got shape {q_samples.shape}.")
        try:
            Ms, Us = (np.asarray(a) for a in _values_at(self, jnp.asarray(q_samples)))
        except (TypeError, ValueError, IndexError, KeyError, AttributeError, ArithmeticError) as exc:
            raise ModelError(
                f"evaluating M(q) or U(q) failed ({type(exc).__name__}: {exc}). "
                "M and U must be JAX-traceable functions of a length-n array q."
            ) from exc
        if Ms.shape[1:] != (self.n, self.n):
            raise ModelError(f"M(q) must return an {self.n}x{self.n} matrix; got shape {Ms.shape[1:]}.")
        if Us.shape[1:] != ():
            raise ModelError(f"U(q) must return a scalar; got shape {Us.shape[1:]}.")
        for q, Mq, Uq in zip(q_samples, Ms, Us):
            if not np.all(np.isfinite(Mq)) or not np.isfinite(Uq):
                raise ModelError(f"the model returned NaN or inf at q = {q.tolist()}: check M(q) and U(q) there.")
            scale = max(1.0, np.abs(Mq).max())
            if not np.allclose(Mq, Mq.T, rtol=0, atol=1e-10 * scale):
                raise ModelError(
                    f"M(q) is not symmetric at q = {q.tolist()} (max |M - M^T| = "
                    f"{np.abs(Mq - Mq.T).max():.3g}); the mass matrix must be symmetric."
                )
            lam = np.linalg.eigvalsh(0.5 * (Mq + Mq.T)).min()
            if lam <= 0:
                raise ModelError(
                    f"M(q) is not positive definite at q = {q.tolist()} (smallest eigenvalue "
                    f"{lam:.3g}); check the inertia parameters, which must give M(q) > 0."
                )

    # ------------------------------------------------------------- parameters
    @property
    def params(self) -> dict:
        """Physical parameters: the ``theta`` values (by name, first) and the fixed ones (for reports)."""
        if not self.theta_names:
            return self.static_params
        values = np.asarray(self.theta, dtype=np.float64)
        return {**{k: float(v) for k, v in zip(self.theta_names, values)}, **self.static_params}

    @property
    def assumptions(self) -> tuple:
        """Modelling assumptions a report must state (templates filled in with `params` for a ``theta`` system)."""
        if not self.theta_names:
            return self.assumption_templates
        fill = _NamedFields()
        return tuple(fill.format(a, **self.params) for a in self.assumption_templates)

    def _M(self, q):
        return self.M_fn(q, self.theta) if self.theta_names else self.M_fn(q)

    # --------------------------------------------------------------- energies
    # On concrete inputs each of these runs as one compiled program (`host_evaluated`), not op by op.
    @host_evaluated
    def M(self, q):
        """Mass matrix ``M(q)`` (symmetrized)."""
        return sym(self._M(q))

    @host_evaluated
    def Minv(self, q):
        """Inverse mass matrix (Cholesky-based small-matrix kernel)."""
        return spd_inverse(self.M(q))

    @host_evaluated
    def U(self, q):
        """Potential energy ``U(q)``."""
        return self.U_fn(q, self.theta) if self.theta_names else self.U_fn(q)

    @host_evaluated
    def grad_U(self, q):
        """Gradient of the potential (autodiff)."""
        return jax.grad(self.U)(q)

    @host_evaluated
    def hess_U(self, q):
        """Hessian of the potential (autodiff)."""
        return jax.hessian(self.U)(q)

    def D(self, q, p):
        """Natural damping ``D(q, p)`` (zero if none was given)."""
        if self.D_fn is None:
            return jnp.zeros((self.n, self.n), dtype=jnp.result_type(q, p, float))
        return self.D_fn(q, p, self.theta) if self.theta_names else self.D_fn(q, p)

    def kinetic_terms(self, q, qd):
        """``(b, Mdot qd)`` with ``b_i = qd^T (dM/dq_i) qd / 2`` and ``Mdot = sum_i (dM/dq_i) qd_i``.

        By the system's fast rule if it has one (recursive Newton-Euler for URDF
        models), else by one forward-mode Jacobian of ``M``.
        """
        if self.KT_fn is not None:
            return self.KT_fn(q, qd, self.theta) if self.theta_names else self.KT_fn(q, qd)
        dM = jax.jacfwd(self.M)(q)  # dM[a, b, i] = d M_ab / d q_i
        return 0.5 * jnp.einsum("a,abi,b->i", qd, dM, qd), jnp.einsum("abi,i,b->a", dM, qd, qd)

    def H(self, q, p):
        """Hamiltonian ``H = p^T M^-1 p / 2 + U`` of (14)."""
        return 0.5 * p @ self.Minv(q) @ p + self.U(q)

    def grad_H(self, q, p):
        """``(grad_q H, grad_p H)`` by autodiff."""
        return jax.grad(self.H, argnums=(0, 1))(q, p)

    def y(self, q, p):
        """Passive output ``y = G^T M^-1(q) p`` of (14)."""
        return mm(self.G.T, mm(self.Minv(q), p))

    def dynamics(self, q, p, u):
        """Right-hand side of (14): ``(qdot, pdot)`` for input ``u``."""
        gq, gp = self.grad_H(q, p)
        return gp, -gq - self.D(q, p) @ gp + self.G @ u

    # -------------------------------------------------------------- equilibria
    def assignability_residual(self, q_star):
        """``G_perp grad U(q*)``; zero iff ``(q*, 0)`` is in the assignable set E."""
        return self.G_perp @ self.grad_U(jnp.asarray(q_star, dtype=jnp.float64))

    def check_assignable(self, q_star, tol=1e-9) -> None:
        """Raise `EquilibriumError` unless ``G_perp grad U(q*) = 0``.

        Parameters
        ----------
        q_star : array_like, shape (n,)
        tol : float
            Absolute tolerance, relative to ``max(1, |grad U(q*)|)``.
        """
        q_star = np.asarray(q_star, dtype=np.float64)
        if q_star.shape != (self.n,):
            raise EquilibriumError(f"q_star must have shape ({self.n},); got {q_star.shape}.")
        if not np.all(np.isfinite(q_star)):
            raise EquilibriumError("q_star contains NaN or inf.")
        if self.m == self.n:
            return
        r = np.asarray(self.assignability_residual(q_star))
        g = np.asarray(self.grad_U(jnp.asarray(q_star)))
        if np.abs(r).max() > tol * max(1.0, np.abs(g).max()):
            raise EquilibriumError(
                f"q* = {q_star.tolist()} is not an assignable equilibrium: G_perp grad U(q*) = {r.tolist()} != 0. "
                "An underactuated system can only be held where the unactuated coordinates feel no potential "
                "force; choose q* on the set E of Section 3 (e.g. the upright position)."
            )
