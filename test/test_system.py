"""Mechanical systems (14) and PID-PBC (21)-(23): autodiff quantities, equilibria, and clear errors.

* ``H``, ``grad H`` and ``y = G^T M^-1 p`` of a model equal closed-form expressions
  written out for a two-link arm (the only place a derivative is typed by hand is here, as the
  reference);
* ``grad H_d(q*, 0) = 0`` and the Hessian (34) is positive definite when (23) holds,
  and (23) is exactly the condition on ``grad^2 U(q*) + G K_I G^T``;
* every bad input raises an error that names the problem.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import FLEX_Q_STAR, flexible_joint, pelican, pera_loop
from pbctune import EquilibriumError, GainError, MechanicalSystem, ModelError, pid_pbc
from pbctune.models import pendulum


def _two_link():
    a, b, c, g1, g2 = 1.0, 0.3, 0.2, 3.0, 1.0

    def M(q):
        c2 = jnp.cos(q[1])
        return jnp.array([[a + 2 * b * c2, c + b * c2], [c + b * c2, c]])

    def U(q):
        return g1 * jnp.sin(q[0]) + g2 * jnp.sin(q[0] + q[1])

    return MechanicalSystem(M, U, 2, name="two-link"), (a, b, c, g1, g2)


def test_H_gradient_and_passive_output_equal_closed_forms():
    sysm, (a, b, c, g1, g2) = _two_link()
    rng = np.random.default_rng(1)
    for _ in range(5):
        q, p = rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 2)
        c2, s2 = np.cos(q[1]), np.sin(q[1])
        Mq = np.array([[a + 2 * b * c2, c + b * c2], [c + b * c2, c]])
        Mi = np.linalg.inv(Mq)
        v = Mi @ p
        dM1 = np.array([[-2 * b * s2, -b * s2], [-b * s2, 0.0]])  # dM/dq2 (M does not depend on q1)
        gU = np.array([g1 * np.cos(q[0]) + g2 * np.cos(q[0] + q[1]), g2 * np.cos(q[0] + q[1])])
        grad_q = gU - 0.5 * np.array([0.0, v @ dM1 @ v])
        gq, gp = sysm.grad_H(jnp.asarray(q), jnp.asarray(p))
        np.testing.assert_allclose(
            float(sysm.H(q, p)), 0.5 * p @ v + g1 * np.sin(q[0]) + g2 * np.sin(q[0] + q[1]), rtol=1e-13
        )
        np.testing.assert_allclose(np.asarray(gq), grad_q, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(np.asarray(gp), v, rtol=1e-12)
        np.testing.assert_allclose(np.asarray(sysm.y(q, p)), v, rtol=1e-12)


@pytest.mark.parametrize("case", ["pera", "pera-35", "pelican-kd", "flex"])
def test_equilibrium_gradient_vanishes_and_hessian_34_is_positive_definite(case):
    if case == "pera":
        cl = pera_loop("S2")
    elif case == "pera-35":
        cl = pera_loop("S3", gravity_compensation=True)
    elif case == "pelican-kd":
        cl = pid_pbc(pelican(), [3.0, 1.0], [[40.0, 5.0], [5.0, 20.0]], kd=[[0.3, 0.1], [0.1, 0.2]], q_star=[0.3, -0.6])
    else:
        cl = pid_pbc(flexible_joint(), 0.5, 4.0, q_star=FLEX_Q_STAR)
    n = cl.n
    qs, z = cl.q_star, jnp.zeros(n)
    gq, gp = jax.grad(cl.Hd, argnums=(0, 1))(qs, z)
    assert np.abs(np.asarray(gq)).max() <= 1e-10 and np.abs(np.asarray(gp)).max() == 0.0
    Hx = np.asarray(jax.hessian(cl.Hd_x)(cl.x_star))
    # (34): block diagonal, grad^2 U(q*) + G K_I G^T (no grad^2 U for (35)) and M_d^-1(q*)
    ctrl, sysm = cl.controller, cl.system
    Kq = np.asarray(sysm.G @ ctrl.KI @ sysm.G.T)
    if not ctrl.gravity_compensation:
        Kq = Kq + np.asarray(sysm.hess_U(qs))
    np.testing.assert_allclose(Hx[:n, :n], Kq, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(Hx[n:, n:], np.asarray(cl.Md_inv(qs)), rtol=1e-12)
    np.testing.assert_allclose(Hx[:n, n:], 0.0, atol=1e-12)
    assert np.linalg.eigvalsh(Hx).min() > 0


def test_condition_23_is_checked_on_the_full_hessian():
    # a pendulum held upright: grad^2 U(q*) = -m g l, so K_I must exceed m g l (ERRATA E1 form of (23))
    pend = pendulum()
    mgl = float(np.asarray(pend.hess_U(jnp.array([0.0])))[0, 0])
    with pytest.raises(GainError, match=r"condition \(23\) fails.*grad\^2 U\(q\*\) \+ G K_I G\^T"):
        pid_pbc(pend, 1.0, 0.5 * mgl, q_star=[np.pi])
    cl = pid_pbc(pend, 1.0, 2.0 * mgl, q_star=[np.pi])
    assert cl.local_rate() > 0
    # with gravity compensation (35) only K_I > 0 is needed
    pid_pbc(pend, 1.0, 0.5 * mgl, q_star=[np.pi], gravity_compensation=True)


def test_model_errors_name_the_problem():
    ok_U = lambda q: jnp.sum(q**2)  # noqa: E731
    with pytest.raises(ModelError, match="not positive definite at q ="):
        MechanicalSystem(
            lambda q: jnp.array([[1.0, 0.0], [0.0, jnp.cos(q[0])]]), ok_U, 2, q_check=[[0.0, 0.0], [3.0, 0.0]]
        )
    with pytest.raises(ModelError, match="not symmetric"):
        MechanicalSystem(lambda q: jnp.array([[1.0, 0.5], [0.0, 1.0]]), ok_U, 2)
    with pytest.raises(ModelError, match="NaN or inf at q ="):
        MechanicalSystem(lambda q: jnp.eye(1) * jnp.sqrt(q[0]), lambda q: q[0] ** 2, 1, q_check=[[1.0], [-1.0]])
    with pytest.raises(ModelError, match="NaN or inf at q ="):
        MechanicalSystem(lambda q: jnp.eye(1), lambda q: jnp.log(q[0]), 1, q_check=[[-1.0]])
    with pytest.raises(ModelError, match="must return an 2x2 matrix"):
        MechanicalSystem(lambda q: jnp.eye(3), ok_U, 2)
    with pytest.raises(ModelError, match="must return a scalar"):
        MechanicalSystem(lambda q: jnp.eye(2), lambda q: q, 2)
    with pytest.raises(ModelError, match="full column rank"):
        MechanicalSystem(lambda q: jnp.eye(3), ok_U, 3, G=[[1.0, 2.0], [0.0, 0.0], [0.0, 0.0]])
    with pytest.raises(ModelError, match="n x m matrix"):
        MechanicalSystem(lambda q: jnp.eye(2), ok_U, 2, G=np.ones((3, 1)))
    with pytest.raises(ModelError, match="callables"):
        MechanicalSystem(np.eye(2), ok_U, 2)
    with pytest.raises(ModelError, match="positive number of degrees"):
        MechanicalSystem(lambda q: jnp.eye(1), ok_U, 0)


def test_gain_and_equilibrium_errors_name_the_problem():
    cl = pera_loop("S1")
    arm, qs = cl.system, np.asarray(cl.q_star)
    with pytest.raises(GainError, match="K_I must be positive definite"):
        pid_pbc(arm, [5, 15, 20], [200, 0, 350], q_star=qs)
    with pytest.raises(GainError, match="K_I must be positive definite"):
        pid_pbc(arm, [5, 15, 20], [[1, 2, 0], [2, 1, 0], [0, 0, 1]], q_star=qs)
    with pytest.raises(GainError, match="K_P must be positive semidefinite"):
        pid_pbc(arm, [5, -15, 20], [200, 250, 350], q_star=qs)
    with pytest.raises(GainError, match="K_D must be symmetric"):
        pid_pbc(arm, [5, 15, 20], [200, 250, 350], kd=[[0, 1, 0], [0, 0, 0], [0, 0, 0]], q_star=qs)
    with pytest.raises(GainError, match="2 diagonal entries but the system has m = 3"):
        pid_pbc(arm, [5, 15], [200, 250, 350], q_star=qs)
    with pytest.raises(GainError, match="must be 3x3"):
        pid_pbc(arm, np.ones((2, 2)), [200, 250, 350], q_star=qs)
    with pytest.raises(GainError, match="NaN or inf"):
        pid_pbc(arm, [5, np.nan, 20], [200, 250, 350], q_star=qs)
    with pytest.raises(EquilibriumError, match=r"q_star must have shape \(3,\)"):
        pid_pbc(arm, [5, 15, 20], [200, 250, 350], q_star=[0.0, 0.0])
    with pytest.raises(EquilibriumError, match="NaN or inf"):
        pid_pbc(arm, [5, 15, 20], [200, 250, 350], q_star=[0.0, np.nan, 0.0])
    flex = flexible_joint()
    with pytest.raises(EquilibriumError, match="not an assignable equilibrium"):
        pid_pbc(flex, 0.5, 4.0, q_star=[0.5, 0.5])
    with pytest.raises(GainError, match=r"\(35\) needs a fully actuated system"):
        pid_pbc(flex, 0.5, 4.0, q_star=FLEX_Q_STAR, gravity_compensation=True)
    # the assignable set E: G_perp grad U(q*) = 0 at the documented flex equilibrium
    assert abs(float(np.asarray(flex.assignability_residual(FLEX_Q_STAR))[0])) <= 1e-12
