r"""Recursive Newton-Euler dynamics of a fixed-base kinematic tree, in JAX (world frame).

Spatial vectors are Plücker coordinates at the world origin, split into an
angular and a linear part: a motion ``V = (w, v)`` (``v`` the velocity of the
body point at the origin), a force ``f = (n, f)`` (``n`` the moment about the
origin). Body ``k`` with mass ``m``, first moment ``h = m c`` and inertia
``I_O`` about the origin has momentum ``I V = (I_O w + h x v, m v - h x w)``.
Joint ``i`` has motion subspace ``S_i`` (world frame); ``anc[i, k] = 1`` when
body ``i`` is an ancestor of (or is) body ``k``. Then, with ``qd`` the joint
velocities and ``qdd`` the accelerations,

* body velocities ``V_k = sum_i anc[i, k] S_i qd_i``; ``Sdot_i = V_i x S_i``
  (motion cross product: ``S_i`` is fixed in body ``i``);
* body accelerations ``A_k = sum_i anc[i, k] (S_i qdd_i + Sdot_i qd_i) - (0, g)``
  (gravity as an acceleration of the base);
* net body forces ``f_k = I_k A_k + V_k x* I_k V_k`` and joint torques
  ``tau_i = S_i^T sum_k anc[i, k] f_k`` (RNEA: ``tau = M qdd + C(q, qd) qd + grad U``).

The sums over ancestors and subtrees are dense ``n x n`` contractions (the
trees here have n <= ~10 joints; vectorised, they beat a sequential
recursion under `jax.vmap`). The cost per state is O(n^2) multiply-adds, no
derivative of ``M`` is formed.

**Momentum form.** The plant (14) is written in ``p = M(q) qd``. The joint
momenta are ``p_i = S_i^T h^c_i`` with ``h^c_i = sum_k anc[i, k] I_k V_k`` the
spatial momentum of the subtree of joint ``i``. Differentiating in time, and
using ``d/dt h^c_i = (net external force on the subtree)`` whose projection on
``S_i`` is the joint torque plus the gravity force,

.. math::
    \dot p_i = \tau_i - \partial_i U + \dot S_i^\top h^c_i,\qquad
    \dot S_i^\top h^c_i = \tfrac12\, \dot q^\top \frac{\partial M}{\partial q_i} \dot q
    = -\Big(\frac{\partial H}{\partial q_i}\Big|_p - \partial_i U\Big),

the identity between the gradient of the kinetic energy at fixed momentum and
at fixed velocity, ``d/dq (p^T M^-1 p / 2)|_p = -d/dq (qd^T M qd / 2)|_qd``,
in RNEA quantities (`kinetic_terms`). With ``c = C(q, qd) qd`` from RNEA at
zero acceleration and gravity, ``Mdot qd = b + c`` (Lagrange's equations:
``d/dt(M qd) - b + grad U = tau``). The tests check every identity against
autodiff of the CRBA mass matrix and against Pinocchio.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

__all__ = ["make_rnea"]


def _anc_t(anc, X):
    """``sum_i anc[i, k] X_i`` (propagate from ancestors to body ``k``), as a broadcast sum."""
    return (anc[:, :, None] * X[:, None, :]).sum(0)


def _anc(anc, X):
    """``sum_k anc[i, k] X_k`` (accumulate over the subtree of ``i``)."""
    return (anc[:, :, None] * X[None, :, :]).sum(1)


def make_rnea(fk, bodies, tree, gravity, anc, is_rev, mv):
    """Return ``(kinematics, rnea, kinetic_terms)`` for the static tree, as functions of ``(..., theta)``.

    Parameters
    ----------
    fk : callable
        ``q -> (R (n,3,3), p (n,3))`` world poses of the body frames.
    bodies : callable
        ``(R, p, theta) -> (m (n,), h (n,3), I_O (n,3,3))``: body masses, first
        moments and inertias about the world origin (world axes); ``theta`` holds
        the model's varying parameters (a payload mass), possibly none.
    tree : _Tree
    gravity : ndarray (3,)
    anc : ndarray (n, n)
        Ancestor-or-self indicator.
    is_rev : ndarray (n,) of bool
    mv : callable
        Batched matrix-vector product over the last axes.
    """
    g = np.asarray(gravity, dtype=np.float64)

    def kinematics(q, theta):
        """Motion subspaces ``(w, s)`` and body inertias ``(m, h, I_O)`` in the world frame."""
        R, p = fk(q)
        a = mv(R, tree.axis)
        w = a * is_rev[:, None]
        s = jnp.where(is_rev[:, None], jnp.cross(p, a), a)
        m, h, Io = bodies(R, p, theta)
        return w, s, m, h, Io

    def _momentum(m, h, Io, Vw, Vv):
        """Spatial momenta ``I_k V_k`` (angular about the origin, linear)."""
        return mv(Io, Vw) + jnp.cross(h, Vv), m[:, None] * Vv - jnp.cross(h, Vw)

    def _velocities(w, s, qd):
        Vw, Vv = _anc_t(anc, w * qd[:, None]), _anc_t(anc, s * qd[:, None])
        # Sdot_i = V_i x S_i (motion cross product)
        dw = jnp.cross(Vw, w)
        ds = jnp.cross(Vw, s) + jnp.cross(Vv, w)
        return Vw, Vv, dw, ds

    def _torques(w, s, m, h, Io, Vw, Vv, Aw, Av):
        Lw, Lv = _momentum(m, h, Io, Vw, Vv)
        Fw, Fv = _momentum(m, h, Io, Aw, Av)
        # f = I A + V x* (I V), with (w, v) x* (n, f) = (w x n + v x f, w x f)
        Fw = Fw + jnp.cross(Vw, Lw) + jnp.cross(Vv, Lv)
        Fv = Fv + jnp.cross(Vw, Lv)
        Cw, Cv = _anc(anc, Fw), _anc(anc, Fv)
        return (w * Cw).sum(-1) + (s * Cv).sum(-1)

    def rnea(q, qd, qdd, theta, with_gravity=True):
        """Inverse dynamics ``tau = M(q) qdd + C(q, qd) qd (+ grad U(q))``."""
        w, s, m, h, Io = kinematics(q, theta)
        Vw, Vv, dw, ds = _velocities(w, s, qd)
        Aw = _anc_t(anc, w * qdd[:, None] + dw * qd[:, None])
        Av = _anc_t(anc, s * qdd[:, None] + ds * qd[:, None])
        if with_gravity:
            Av = Av - g
        return _torques(w, s, m, h, Io, Vw, Vv, Aw, Av)

    def kinetic_terms(q, qd, theta):
        """``(b, Mdot qd)``: ``b_i = qd^T (dM/dq_i) qd / 2`` and ``Mdot qd``, by one RNEA pass."""
        w, s, m, h, Io = kinematics(q, theta)
        Vw, Vv, dw, ds = _velocities(w, s, qd)
        Lw, Lv = _momentum(m, h, Io, Vw, Vv)
        b = (dw * _anc(anc, Lw)).sum(-1) + (ds * _anc(anc, Lv)).sum(-1)
        Aw = _anc_t(anc, dw * qd[:, None])
        Av = _anc_t(anc, ds * qd[:, None])
        c = _torques(w, s, m, h, Io, Vw, Vv, Aw, Av)
        return b, b + c

    return kinematics, rnea, kinetic_terms
