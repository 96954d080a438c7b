"""Pointwise certificate quantities over many PERA states: pbctune (JAX) versus plain numpy.

Run ``python benchmarks/certify.py [--points 1000000] [--chunk 16384]``.

Both sides compute, end to end from the model, at each state of the PERA S1
closed loop in the coordinates of (16)-(17):

* the smallest eigenvalue of ``Upsilon_sym`` (9)-(10) for ``Phi = A^T``;
* the pointwise rate ``-Sdot / (2 S)`` of ``S = H + eps p^T A grad U`` (2), (8).

pbctune: `pbctune.pointwise_rates` (change of coordinates (36), autodiff for
every derivative, ``jit(vmap)`` in chunks). Baseline: plain numpy, batched over
the states, with central finite differences for ``grad U_d``, its Hessian,
``dT/dq`` and ``dA/dt``, and ``numpy.linalg.eigvalsh`` on the stack of
matrices. The two are compared on a subset (the differences are those of the
finite differences). Both run in this process on the same states; each is
timed after a warm-up on a small batch, best of ``--repeats``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

import pbctune as pb

Q_STAR = np.array([-1.8, 1.57, 0.78])
KP = np.array([5.0, 15.0, 20.0])
KI = np.array([200.0, 250.0, 350.0])
EPS = 1e-3


# ----------------------------------------------------------------------- numpy baseline
def np_M(qq, P):
    s, c = np.sin(qq[:, 1]), np.cos(qq[:, 1])
    k = len(qq)
    M = np.zeros((k, 3, 3))
    M[:, 0, 0] = P["I1"] + P["I2"] + P["I3"] + P["m2"] * P["dc2"] ** 2 * s**2
    M[:, 0, 2] = M[:, 2, 0] = P["I3"] * c
    M[:, 1, 1] = P["I2"] + P["I3"] + P["m2"] * P["dc2"] ** 2
    M[:, 2, 2] = P["I3"]
    return M


def np_Ud(qq, P):
    """U_d of PID-PBC (24): U + (1/2)(q + kappa)^T K_I (q + kappa), kappa = -q* - K_I^-1 grad U(q*) (E1)."""
    mgd = P["m2"] * P["dc2"] * P["g"]
    gU_star = np.array([0.0, mgd * np.sin(Q_STAR[1]), 0.0])
    kappa = -Q_STAR - gU_star / KI
    e = qq + kappa
    return mgd * (1 - np.cos(qq[:, 1])) + 0.5 * np.sum(KI * e * e, axis=1)


def np_T(qq, P):
    """Reversed (upper) Cholesky factor of M^-1: T T^T = M^-1."""
    N = np.linalg.inv(np_M(qq, P))
    R = N[:, ::-1, ::-1]
    L = np.linalg.cholesky(R)
    return L[:, ::-1, ::-1]


def np_A(qq, P):
    T = np_T(qq, P)
    return np.linalg.inv(np_M(qq, P)) @ np.linalg.inv(np.transpose(T, (0, 2, 1)))


def np_grad(f, qq, h=1e-6):
    g = np.zeros_like(qq)
    for i in range(qq.shape[1]):
        e = np.zeros(qq.shape[1])
        e[i] = h
        g[:, i] = (f(qq + e) - f(qq - e)) / (2 * h)
    return g


def baseline(X, P):
    """(lambda_min(Upsilon_sym), -Sdot/(2S)) at original states X (k, 6), plain numpy + finite differences."""
    qq, pp = X[:, :3], X[:, 3:]
    n = 3
    h = 1e-5
    Ud = lambda z: np_Ud(z, P)  # noqa: E731
    gU = np_grad(Ud, qq)
    HU = np.stack([np_grad(lambda z: np_grad(Ud, z)[:, j], qq, h=1e-4) for j in range(n)], axis=2)
    HU = 0.5 * (HU + np.transpose(HU, (0, 2, 1)))
    T = np_T(qq, P)
    TinvT = np.linalg.inv(np.transpose(T, (0, 2, 1)))
    A = np.linalg.inv(np_M(qq, P)) @ TinvT
    p = np.einsum("kji,kj->ki", T, pp)  # p = T^T pp
    # J3 = W A - A^T W^T, W[:, i] = (dT/dq_i)^T pp  (ERRATA E4)
    W = np.zeros((len(X), n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        dT = (np_T(qq + e, P) - np_T(qq - e, P)) / (2 * h)
        W[:, :, i] = np.einsum("kji,kj->ki", dT, pp)
    J = W @ A - np.transpose(A, (0, 2, 1)) @ np.transpose(W, (0, 2, 1))
    D = np.transpose(T, (0, 2, 1)) @ np.diag(KP) @ T  # K_D = 0: J of (24) vanishes, D_d = K_P
    qdot = np.einsum("kij,kj->ki", A, p)
    # Phi = A^T, Phi_dot = (dA/dq qdot)^T by a directional central difference
    Ad = (np_A(qq + h * qdot, P) - np_A(qq - h * qdot, P)) / (2 * h)
    Phi = np.transpose(A, (0, 2, 1))
    Phid = np.transpose(Ad, (0, 2, 1))
    Z = np.zeros((len(X), n, n))
    top = np.concatenate([EPS * A @ Phi, Z], axis=2)
    bot = np.concatenate([EPS * (J + D) @ Phi - EPS * Phid, D - EPS * Phi @ HU @ A], axis=2)
    Ups = np.concatenate([top, bot], axis=1)
    Us = 0.5 * (Ups + np.transpose(Ups, (0, 2, 1)))
    lam = np.linalg.eigvalsh(Us)[:, 0]
    gH = np.concatenate([gU, p], axis=1)
    Sdot = -np.einsum("ki,kij,kj->k", gH, Ups, gH)
    U = Ud(qq) - Ud(np.repeat(Q_STAR[None], len(X), axis=0))
    S = 0.5 * np.sum(p * p, axis=1) + U + EPS * np.einsum("ki,kij,kj->k", p, Phi, gU)
    return lam, -Sdot / (2 * S)


def _best(fn, repeats):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def profile(cl, X, repeats):
    """Points per second of each stage of the kernel (same states, each stage jitted and vmapped on its own)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from pbctune._certify import _pointwise as pw
    from pbctune._certify._canonical import canonical_form
    from pbctune._certify._lyapunov import Lyapunov, LyapunovFamily
    from pbctune._util._linalg import sym_eig_min

    cf = canonical_form(cl)
    fam = LyapunovFamily(cf, "phi", "AT")
    eps = jnp.float64(EPS)
    Xj = jnp.asarray(X)

    def ups(fam, X):
        def one(x):
            return Lyapunov(fam.cf, eps, pw._phi(fam)).Upsilon(x, geo=fam.cf.geometry(x[: fam.cf.n]))

        return jax.vmap(one)(X)

    stages = {
        "whole kernel (36) + rates": eqx.filter_jit(
            lambda f, X: jax.vmap(lambda x: pw._rates_at_original(f, x, eps))(X)
        ),
        "change of coordinates (36)": eqx.filter_jit(lambda f, X: jax.vmap(f.cf.to_canonical)(X)),
        "geometry (T, A, dT)": eqx.filter_jit(lambda f, X: jax.vmap(lambda x: f.cf.geometry(x[: f.cf.n]))(X)),
        "Upsilon (incl. geometry)": eqx.filter_jit(ups),
    }
    Xc = stages["change of coordinates (36)"](fam, Xj)
    args = {"whole kernel (36) + rates": Xj, "change of coordinates (36)": Xj}
    print(f"profile on {len(X)} states (best of {repeats}; each stage compiled alone, so the parts overlap):")
    for label, fn in stages.items():
        a = args.get(label, Xc)
        jax.block_until_ready(fn(fam, a))
        t = _best(lambda: jax.block_until_ready(fn(fam, a)), repeats)
        print(f"  {label:28s} {len(X) / t:12.0f} points/s")
    U = stages["Upsilon (incl. geometry)"](fam, Xc)
    eig = jax.jit(jax.vmap(sym_eig_min))
    jax.block_until_ready(eig(U))
    t = _best(lambda: jax.block_until_ready(eig(U)), repeats)
    print(f"  {'lambda_min (sym_eig_min)':28s} {len(X) / t:12.0f} points/s")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--chunk", type=int, default=16384)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--profile", type=int, default=0, help="also time the kernel's stages on this many states")
    args = ap.parse_args()
    arm = pb.models.pera()
    P = arm.params
    cl = pb.pid_pbc(arm, KP, KI, q_star=Q_STAR)
    rng = np.random.default_rng(0)
    k = args.points
    # states in the default certificate region: |q - q*| <= 0.1, joint speeds <= 0.5 rad/s
    v = rng.uniform(-0.5, 0.5, size=(k, 3))
    qq = Q_STAR + rng.uniform(-0.1, 0.1, size=(k, 3))
    pp = np.einsum("kij,kj->ki", np_M(qq, P), v)
    X = np.concatenate([qq, pp], axis=1)

    t0 = time.perf_counter()
    pb.pointwise_rates(cl, X[: args.chunk], EPS, chunk=args.chunk)
    t_compile = time.perf_counter() - t0
    t_pb = _best(lambda: pb.pointwise_rates(cl, X, EPS, chunk=args.chunk), args.repeats)
    baseline(X[:1000], P)
    t_np = _best(lambda: baseline(X, P), args.repeats)

    m = min(k, 20000)
    lam_pb, r_pb = pb.pointwise_rates(cl, X[:m], EPS, chunk=args.chunk)
    lam_np, r_np = baseline(X[:m], P)
    dl = np.max(np.abs(lam_pb - lam_np)) / np.max(np.abs(lam_pb))
    dr = np.max(np.abs(r_pb - r_np) / np.abs(r_pb))
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, load average "
        f"{os.getloadavg()[0]:.2f}; {k} PERA S1 states"
    )
    print(
        f"pbctune (JAX, jit+vmap, chunk {args.chunk}): {t_pb:8.3f} s  {k / t_pb:12.0f} points/s "
        f"(compile + first chunk {t_compile:.1f} s, not included)"
    )
    print(f"numpy baseline (finite differences)     : {t_np:8.3f} s  {k / t_np:12.0f} points/s")
    print(f"ratio pbctune / baseline: {t_np / t_pb:.2f}x")
    print(
        f"agreement on {m} states: lambda_min max rel. diff {dl:.2e}, rate max rel. diff {dr:.2e} "
        "(finite-difference error of the baseline)"
    )
    if args.profile:
        profile(cl, X[: args.profile], max(args.repeats, 3))


if __name__ == "__main__":
    main()
