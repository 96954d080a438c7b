"""Shared models, gain sets, batched evaluation helpers and trajectories for the core tests.

Compilation dominates the cost of these tests on a small CPU, so:

* every model is built once per session (its ``M``/``U`` closures are the
  static part of the compiled programs);
* functions of a state are evaluated with `batch`: ``eqx.filter_jit`` of a
  ``jax.vmap`` that takes the closed loop (or canonical form, or Lyapunov
  function) as an argument, so the gains are traced values and one
  compilation serves every gain set of a model;
* the PERA trajectories are simulated once (`pera_sims`) and reused.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pbctune
from pbctune import MechanicalSystem, pid_pbc
from pbctune._certify._pointwise import pointwise

#: Table 1 of the paper (K_D = 0 in all three).
GAINS = {
    "S1": {"kp": [5.0, 15.0, 20.0], "ki": [200.0, 250.0, 350.0]},
    "S2": {"kp": [5.0, 15.0, 20.0], "ki": [200.0, 250.0, 200.0]},
    "S3": {"kp": [5.0, 1.0, 20.0], "ki": [200.0, 250.0, 350.0]},
}
PERA_Q_STAR = np.array([-1.8, 1.57, 0.78])
PELICAN_Q_STAR = np.array([0.6, -0.4])
KD_DIAG = [0.3, 1.0, 2.0]  # ERRATA: K_D = diag(0.3, 1, 2)
KD_FULL = [[0.5, 0.1, 0.0], [0.1, 0.4, 0.05], [0.0, 0.05, 0.3]]  # symmetric PD, not diagonal

#: Common simulation grid of the default suite (one compiled program: 16 trajectories, 256 saved times).
N_POINTS = 201

# Flexible-joint arm (link q1 unactuated, motor q2 actuated, spring k between them): an underactuated
# m = 1 < n = 2 system for PID-PBC. q* is assignable iff mgl sin q1* + k (q1* - q2*) = 0.
FLEX = {"Il": 0.05, "Jm": 0.02, "c": 0.01, "mgl": 1.0, "k": 5.0}
FLEX_Q1 = 0.5
FLEX_Q_STAR = np.array([FLEX_Q1, FLEX_Q1 + FLEX["mgl"] * np.sin(FLEX_Q1) / FLEX["k"]])


@functools.lru_cache(maxsize=None)
def pera():
    return pbctune.models.pera()


@functools.lru_cache(maxsize=None)
def pelican():
    return pbctune.models.pelican()


@functools.lru_cache(maxsize=None)
def flexible_joint(gear: float = 1.0):
    """Flexible-joint arm with ``G = [0; gear]`` (``gear != 1``: a G with non-orthonormal columns)."""
    P = FLEX

    def M(q):
        c1 = jnp.cos(q[0])
        return jnp.array([[P["Il"] + 0.02 * jnp.sin(q[0]) ** 2, P["c"] * c1], [P["c"] * c1, P["Jm"] + 0.0 * c1]])

    def U(q):
        return P["mgl"] * (1.0 - jnp.cos(q[0])) + 0.5 * P["k"] * (q[0] - q[1]) ** 2

    return MechanicalSystem(M, U, 2, G=np.array([[0.0], [float(gear)]]), name=f"flexible-joint(G2={gear:g})")


def pera_loop(name="S1", kd=None, gravity_compensation=False):
    """PERA under PID-PBC with a gain set of Table 1."""
    return pid_pbc(
        pera(),
        GAINS[name]["kp"],
        GAINS[name]["ki"],
        kd=kd,
        q_star=PERA_Q_STAR,
        gravity_compensation=gravity_compensation,
    )


PELICAN_KD_DIAG = [0.2, 0.5]
PELICAN_KD_FULL = [[0.3, 0.1], [0.1, 0.2]]


def pelican_loop(kd=None, gravity_compensation=False):
    return pid_pbc(
        pelican(), [3.0, 1.0], [40.0, 20.0], kd=kd, q_star=PELICAN_Q_STAR, gravity_compensation=gravity_compensation
    )


def flex_loop(kd=None, gear=1.0):
    return pid_pbc(flexible_joint(gear), 0.5, 4.0, kd=kd, q_star=FLEX_Q_STAR)


def random_states(cl, k=32, radius=0.6, seed=0):
    """``k`` states ``(q* + dq, p)`` with ``dq, p`` uniform in ``[-radius, radius]``."""
    rng = np.random.default_rng(seed)
    n = cl.n
    return np.hstack(
        [np.asarray(cl.q_star) + rng.uniform(-radius, radius, (k, n)), rng.uniform(-radius, radius, (k, n))]
    )


#: Rows per compiled call of `batch` (inputs are padded to it, so every call has one shape).
BATCH_ROWS = 32


def batch(f):
    """``f(obj, x)`` -> ``g(obj, X)`` evaluating ``f`` over the rows of ``X`` in one compiled program.

    ``obj`` is an equinox module (closed loop, canonical form, Lyapunov function): its arrays are
    traced, so other gains of the same model reuse the compilation. `pbctune._pointwise.pointwise`
    processes ``X`` in blocks of `BATCH_ROWS` rows (the last one padded), so any number of rows
    reuses it too.
    """

    def f3(obj, x, extra):
        return f(obj, x)

    def call(obj, X):
        return pointwise(f3, obj, np.atleast_2d(np.asarray(X, dtype=np.float64)), chunk=BATCH_ROWS)

    return call


def rel_rows(a, b):
    """Per-row relative difference ``max|a - b| / max|b|`` (rows: states), as an array."""
    a = np.asarray(a).reshape(len(a), -1)
    b = np.asarray(b).reshape(len(b), -1)
    return np.abs(a - b).max(axis=1) / np.maximum(np.abs(b).max(axis=1), 1e-300)


def loop_quantities(cl, x):
    """The closed-loop quantities several test files check at a state ``x`` (PID-PBC loops).

    One function, so that one compiled program per model and law serves test_closed_loop,
    test_pid and test_simulate.
    """
    n = cl.n
    q, p = x[:n], x[n:]
    sysm, ctrl = cl.system, cl.controller
    G = sysm.G
    M = sysm.M(q)
    Minv = sysm.Minv(q)
    E = M @ cl.Md_inv(q)
    # (27): grad H_d = Gamma^T grad Hbar, Hbar = U_d + p^T M^-1 p / 2, Gamma = [[I, 0], [B, E]]
    Hbar = lambda qq, pp: ctrl.Ud(qq) + 0.5 * pp @ sysm.Minv(qq) @ pp  # noqa: E731
    gbq, gbp = jax.grad(Hbar, argnums=(0, 1))(q, p)
    gq, gp = cl.grad_Hd(q, p)
    B = ctrl.B(q, p)
    grad_Hd = jnp.concatenate([gq, gp])
    # ERRATA E2: reading grad_q y as the usual m x n Jacobian dy/dq gives B' = G K_D (dy/dq)^T (m = n only)
    dy_dq = jax.jacfwd(sysm.y, argnums=0)(q, p)
    B_wrong = G @ ctrl.KD @ dy_dq.T if sysm.m == n else B
    plant = cl.plant_field(x)
    field = cl.field(x)
    Dd = cl.Dd(q, p)
    u = cl.control(x)
    # the law (21)/(35) itself, with ydot the time derivative of y along the closed loop
    ydot = jax.jvp(lambda xx: sysm.y(xx[:n], xx[n:]), (x,), (plant,))[1]
    e = G.T @ q + ctrl.kappa
    law = -ctrl.KP @ sysm.y(q, p) - ctrl.KI @ e - ctrl.KD @ ydot
    if ctrl.gravity_compensation:
        law = law + jnp.linalg.solve(G, sysm.grad_U(q))
    return {
        "plant": plant,
        "field": field,
        "u": u,
        "law": law,
        "Md": cl.Md(q),
        "J": cl.J(q, p),
        "Dd": Dd,
        "E": E,
        "E_formula": jnp.eye(n) + G @ ctrl.KD @ G.T @ Minv,
        "Fd": cl.Fd(q, p),
        "grad_Hd": grad_Hd,
        "gamma_T_grad": jnp.concatenate([gbq + B.T @ gbp, E.T @ gbp]),
        "gamma_T_grad_wrong": jnp.concatenate([gbq + B_wrong.T @ gbp, E.T @ gbp]),
        "Hd": cl.Hd(q, p),
        "Hdot": grad_Hd @ field,
        "minus_pDp": -gp @ Dd @ gp,
    }


batch_loop_quantities = batch(loop_quantities)


@pytest.fixture(scope="session")
def pera_sims():
    """PERA S1-S3 (plant field, tight tolerances) from 6 initial errors each, 3 s, 201 saved times."""
    rng = np.random.default_rng(11)
    x0 = np.hstack([PERA_Q_STAR + rng.uniform(-0.5, 0.5, (6, 3)), rng.uniform(-0.3, 0.3, (6, 3))])
    out = {}
    for name in GAINS:
        cl = pera_loop(name)
        out[name] = (cl, pbctune.simulate(cl, x0, 3.0, n_points=N_POINTS, rtol=1e-10, atol=1e-12))
    return out


#: The sharp certificate of the pendulum loop of issue 10 (default region): eps, level and claimed rate,
#: shared by the two provers' tests (test_proof.py, test_split_proof.py).
PEND_EPS, PEND_LEVEL, PEND_SHARP = 0.03501824303010746, 0.029053176077638597, 1.9885593234432575


def pendulum_proof_setup():
    """``(closed loop, LyapunovFamily, default region)`` of the issue-10 pendulum."""
    cl = pid_pbc(pbctune.models.pendulum(), kp=[1], ki=[10], q_star=[0.5])
    fam = pbctune.LyapunovFamily(pbctune.canonical_form(cl), "phi", "AT")
    return cl, fam, pbctune.default_region(cl)


def package_S_Sdot(fam, theta, X_orig):
    """S and Sdot from the package's own formulas (LyapunovFamily.terms, (8)), independent of the provers'."""
    cf = fam.cf

    def one(xo):
        H, C, Hd, Cd, _ = fam.terms(cf.to_canonical(xo))
        return H + C @ theta, Hd + Cd @ theta

    return (np.asarray(a) for a in jax.jit(jax.vmap(one))(jnp.asarray(X_orig)))


def dense_grid_agrees(cl, fam, region, pf, alpha, level, points):
    """A ``points x points`` grid of a 2-state region with the package's own S and Sdot (formula (8)): no
    state of {S <= c} violates the proven rate ``alpha`` or the envelope ``k1 |z|^2 <= S <= k2 |z|^2``."""
    assert pf.k1 > 0 and pf.k2 >= pf.k1
    h = region.half_widths(1)
    g = np.linspace(-1, 1, points)
    Z = np.stack(np.meshgrid(g * h[0], g * h[1]), -1).reshape(-1, 2)
    S, Sd = package_S_Sdot(fam, np.array([PEND_EPS]), np.asarray(cl.x_star) + Z)
    inside = S <= level
    assert inside.sum() > 1000
    assert np.all(Sd[inside] + 2 * alpha * S[inside] <= 1e-15)
    r2 = np.sum(Z**2, axis=1)
    nz = inside & (r2 > 0)
    assert np.all(S[nz] >= pf.k1 * r2[nz] * (1 - 1e-9)) and np.all(S[nz] <= pf.k2 * r2[nz] * (1 + 1e-9))
