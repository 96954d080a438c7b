"""The model a proof encloses: ``S(z, theta)`` and ``Sdot(z, theta)`` of a closed loop as JAX functions of the
region's coordinates centred at ``x*`` (issue 10), with ``U_d`` tilted by its own gradient at ``q*``, and Sdot's
energy part in its dissipation form where ``F_d``'s skew part is skew (`skew_structure`)."""

from __future__ import annotations

import numpy as np

from .._errors import PbcError

__all__ = ["SKEW_RTOL", "_model_functions", "skew_structure"]

#: relative tolerance of `skew_structure` (float programs of a skew J, as E^-1 (B^T - B) E^-T, are skew to rounding)
SKEW_RTOL = 1e-9


def skew_structure(cl, states: int = 8, seed: int = 0) -> bool:
    """Whether ``K = F_d + blockdiag(0, D_d)`` (the blocks ``M^-1 M_d``, ``-M_d M^-1`` and ``J`` of (17)) is
    skew-symmetric at ``x*`` and at ``states`` random states around it, to `SKEW_RTOL` of its largest entry.

    Where it is (``M``, ``M_d`` symmetric and ``J`` skew, as (16) requires), ``grad H_d . F_d grad H_d =
    -grad_p H_d^T D_d grad_p H_d`` exactly, and the proof takes Sdot's energy part in that form (`ASSUMPTIONS`).
    """
    import jax
    import jax.numpy as jnp

    n = cl.n
    rng = np.random.default_rng(seed)
    qs = np.asarray(cl.q_star, dtype=np.float64)
    Q = np.vstack([qs, qs + rng.uniform(-0.5, 0.5, (states, n))])
    P = np.vstack([np.zeros(n), rng.uniform(-1.0, 1.0, (states, n))])

    def residual(q, p):
        K = cl.Fd(q, p).at[n:, n:].add(cl.Dd(q, p))
        return jnp.max(jnp.abs(K + K.T)), jnp.max(jnp.abs(K))

    r, k = (np.asarray(a) for a in jax.jit(jax.vmap(residual))(jnp.asarray(Q), jnp.asarray(P)))
    return bool(np.all(np.isfinite(r)) and np.all(r <= SKEW_RTOL * np.maximum(k, np.finfo(float).tiny)))


def _model_functions(cl, fam, coordinates, dissipation=True):
    """``S(z, theta)``, ``Sdot(z, theta)`` with ``z`` the region's coordinates centred at ``x*``; with
    ``dissipation`` (and `skew_structure`), Sdot's energy part in its dissipation form, else as traced."""
    import jax
    import jax.numpy as jnp

    cf = fam.cf
    n = cl.n
    qs = jnp.asarray(cl.q_star)
    kind = fam.kind
    phi_fn = fam.phi_fn
    at = kind == "phi" and getattr(fam, "phi_spec", None) == "AT"

    def tilt():
        return jax.grad(cl.Ud)(qs)

    def H_orig(w, gs):  # H_d tilted by gs = grad U_d(q*) (traced once per call of S or Sdot: `tilt`)
        e, pp = w[:n], w[n:]
        qq = qs + e
        return 0.5 * pp @ (cl.Md_inv(qq) @ pp) + (cl.Ud(qq) - cl.Ud(qs)) - gs @ e

    def C_orig(w, gs):  # the terms multiplied by theta
        e, pp = w[:n], w[n:]
        qq = qs + e
        g = jax.grad(cl.Ud)(qq) - gs
        if kind == "ATK" or at:
            Ap = cl.system.Minv(qq) @ pp  # A p = M^-1 pp (36)-(37)
        if kind == "phi" and at:
            return jnp.atleast_1d(Ap @ g)
        if kind == "phi":
            p = cf.T_orig(qq).T @ pp
            return jnp.atleast_1d(p @ (phi_fn(e) @ g))
        if kind == "constant":
            p = cf.T_orig(qq).T @ pp
            return jnp.outer(p, g).reshape(-1)
        return jnp.outer(Ap, g).reshape(-1)

    def S_orig(w, th):
        gs = tilt()
        return H_orig(w, gs) + C_orig(w, gs) @ th

    dissipative = dissipation and skew_structure(cl)

    def Sd_orig(w, th):
        gs = tilt()
        gH = jax.grad(H_orig)(w, gs)  # grad H_d, (q, p)
        f = cl.Fd(qs + w[:n], w[n:]) @ gH  # the field of (16)
        if not dissipative:
            return jax.jvp(lambda v: H_orig(v, gs) + C_orig(v, gs) @ th, (w,), (f,))[1]
        # grad H_d . F_d grad H_d = -grad_p H_d^T D_d grad_p H_d: the skew part of F_d (J and the blocks M^-1 M_d,
        # -M_d M^-1) drops out exactly, instead of as terms that cancel (which interval arithmetic cannot see)
        gp, D = gH[n:], cl.Dd(qs + w[:n], w[n:])
        return -gp @ (0.5 * (D + D.T) @ gp) + jax.jvp(lambda v: C_orig(v, gs) @ th, (w,), (f,))[1]

    if coordinates == "original":
        return S_orig, Sd_orig
    if coordinates != "canonical":
        raise PbcError(f"region.coordinates must be 'original' or 'canonical'; got {coordinates!r}")
    xs = jnp.concatenate([qs, jnp.zeros(n)])

    def to_w(z):
        return cf.from_canonical(z) - xs

    return (lambda z, th: S_orig(to_w(z), th)), (lambda z, th: Sd_orig(to_w(z), th))
