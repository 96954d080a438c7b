"""Recursive Newton-Euler dynamics of URDF trees: identities against autodiff of M, and Pinocchio to 1e-10."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pbctune._errors import ModelError
from pbctune.models._urdf import from_urdf, urdf_dynamics
from test_urdf import _random_tree_urdf

jax.config.update("jax_enable_x64", True)


def _rel(a, b):
    return np.abs(np.asarray(a) - np.asarray(b)).max() / max(1.0, np.abs(np.asarray(b)).max())


@pytest.fixture(scope="module")
def tree():
    urdf = _random_tree_urdf()
    return urdf, urdf_dynamics(urdf, gravity=(0.3, -1.0, -9.0))


def _states(n, k, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.5, 1.5, (k, n)), rng.normal(size=(k, n)), rng.normal(size=(k, n))


def test_momentum_identities_against_autodiff(tree):
    """b = qd^T dM/dq qd / 2 = -(grad_q H|_p - grad U), Mdot qd, and RNEA = M qdd + Mdot qd - b + grad U."""
    urdf, dyn = tree
    system = from_urdf(urdf, gravity=(0.3, -1.0, -9.0))
    n = system.n
    M, U, rnea = dyn["M"], dyn["U"], dyn["rnea"]

    def rel(a, b):
        return jnp.abs(a - b).max() / jnp.maximum(1.0, jnp.abs(b).max())

    def check(q, qd, qdd):
        Mq, Mdot = jax.jvp(M, (q,), (qd,))
        b_ad = jax.grad(lambda qq: 0.5 * qd @ M(qq) @ qd)(q)  # qd^T (dM/dq_i) qd / 2: gradient at fixed qd
        b, mdot = system.kinetic_terms(q, qd)
        p = Mq @ qd
        # the kinetic energy's gradient at fixed p is minus the gradient at fixed qd
        gH_p = jax.grad(lambda qq: 0.5 * p @ jnp.linalg.solve(M(qq), p))(q)
        tau = rnea(q, qd, qdd)
        tau_lagrange = Mq @ qdd + Mdot @ qd - b_ad + jax.grad(U)(q)
        return jnp.stack([rel(b, b_ad), rel(mdot, Mdot @ qd), rel(gH_p, -b_ad), rel(tau, tau_lagrange)])

    Q, V, A = _states(n, 20, 1)
    errs = np.asarray(jax.jit(jax.vmap(check))(jnp.asarray(Q), jnp.asarray(V), jnp.asarray(A)))
    assert errs.max() < 1e-10, errs.max(axis=0)
    # the system's default (no hook) is the jacfwd of M: the same numbers
    plain = type(system)(system.M_fn, system.U_fn, n, q_check=Q[:2])
    b0, m0 = plain.kinetic_terms(jnp.asarray(Q[0]), jnp.asarray(V[0]))
    b1, m1 = system.kinetic_terms(jnp.asarray(Q[0]), jnp.asarray(V[0]))
    assert _rel(b0, b1) < 1e-12 and _rel(m0, m1) < 1e-12


def _pin_q(joints, model, q):
    qp = np.empty(model.nq)
    for jm, qk in zip(joints, q):
        qp[jm.idx_q : jm.idx_q + jm.nq] = [np.cos(qk), np.sin(qk)] if jm.nq == 2 else [qk]
    return qp


def test_branched_tree_rnea_aba_coriolis_vs_pinocchio(tree):
    pin = pytest.importorskip("pinocchio", reason="Pinocchio cross-check: install pbctune[robots]")
    urdf, dyn = tree
    system = from_urdf(urdf, gravity=(0.3, -1.0, -9.0))
    model = pin.buildModelFromXML(urdf)
    model.gravity.linear = np.array([0.3, -1.0, -9.0])
    data = model.createData()
    joints = [model.joints[model.getJointId(j)] for j in system.params["joint_names"]]
    perm = [jm.idx_v for jm in joints]
    Q, V, A = _states(system.n, 30, 2)
    _compare(pin, model, data, dyn, Q, V, A, perm, lambda q: _pin_q(joints, model, q))


def _compare(pin, model, data, dyn, Q, V, A, perm, to_pin):
    def one(q, v, a):
        Mq, Mdot = jax.jvp(dyn["M"], (q,), (v,))
        return dyn["rnea"](q, v, a), dyn["aba"](q, v, a), dyn["coriolis"](q, v), Mq, Mdot

    taus, qdds, Cs, Ms, Mdots = (np.asarray(x) for x in jax.jit(jax.vmap(one))(*map(jnp.asarray, (Q, V, A))))
    inv = np.argsort(perm)
    errs = []
    for q, v, a, tau, qdd, C, Mq, Mdot in zip(Q, V, A, taus, qdds, Cs, Ms, Mdots):
        qp, vp, ap = to_pin(q), v[inv], a[inv]
        errs.append(_rel(tau, pin.rnea(model, data, qp, vp, ap)[perm]))
        errs.append(_rel(qdd, pin.aba(model, data, qp, vp, ap)[perm]))  # a used as the torque here
        Cp = pin.computeCoriolisMatrix(model, data, qp, vp)[np.ix_(perm, perm)]
        errs.append(_rel(C, Cp))
        errs.append(np.abs(Mdot - C - C.T).max() / max(1.0, np.abs(Mq).max()))
    assert max(errs) < 1e-10, max(errs)


@pytest.mark.parametrize("name", ["ur5", pytest.param("panda", marks=pytest.mark.slow)])
def test_robot_rnea_aba_coriolis_vs_pinocchio(name):
    pin = pytest.importorskip("pinocchio", reason="Pinocchio cross-check: install pbctune[robots]")
    pytest.importorskip("example_robot_data", reason="robot URDFs: install pbctune[robots]")
    from pbctune.models._robots import _ROBOTS, pinocchio_model, robot_urdf_path

    model = pinocchio_model(name)
    data = model.createData()
    dyn = urdf_dynamics(robot_urdf_path(name), locked_joints=dict(_ROBOTS[name].locked))
    n = model.nv
    Q, V, A = _states(n, 30, 3)
    _compare(pin, model, data, dyn, Q, 2 * V, 5 * A, list(range(n)), lambda q: q)


def _damped_urdf(d1="0.7", f1="0.2", d2=None):
    dyn2 = "" if d2 is None else f'<dynamics damping="{d2}"/>'
    inertial = '<inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>'
    return (
        f'<robot name="d"><link name="base"/><link name="a">{inertial}</link><link name="b">{inertial}</link>'
        '<joint name="j1" type="continuous"><parent link="base"/><child link="a"/><axis xyz="0 0 1"/>'
        f'<dynamics damping="{d1}" friction="{f1}"/></joint>'
        '<joint name="j2" type="prismatic"><parent link="a"/><child link="b"/><origin xyz="0.3 0 0"/>'
        f'<axis xyz="1 0 0"/><limit lower="-1" upper="1"/>{dyn2}</joint></robot>'
    )


def test_urdf_damping_opt_in():
    plain = from_urdf(_damped_urdf())
    assert plain.D_fn is None and plain.params["damping_in_model"] is False
    assert plain.params["joint_damping"] == [0.7, 0.0] and plain.params["joint_friction"] == [0.2, 0.0]
    damped = from_urdf(_damped_urdf(d2="1.5"), damping=True)
    q, p = jnp.array([0.3, 0.1]), jnp.array([0.5, -0.2])
    np.testing.assert_array_equal(np.asarray(damped.D(q, p)), np.diag([0.7, 1.5]))
    assert damped.params["damping_in_model"] is True
    assert any("D = diag(damping)" in a for a in damped.assumptions)
    # pdot of (14) carries -D qdot
    _, pd0 = jax.jit(lambda q, p: plain.dynamics(q, p, jnp.zeros(2)))(q, p)
    _, pd1 = jax.jit(lambda q, p: damped.dynamics(q, p, jnp.zeros(2)))(q, p)
    qdot = np.linalg.solve(np.asarray(plain.M_fn(q)), np.asarray(p))
    np.testing.assert_allclose(np.asarray(pd0 - pd1), np.diag([0.7, 1.5]) @ qdot, atol=1e-14)
    # equal damping vectors hash equal (one compiled program per damping)
    assert hash(damped.D_fn) == hash(from_urdf(_damped_urdf(d2="1.5"), damping=True).D_fn)
    with pytest.raises(ModelError, match="damping must be True"):
        from_urdf(_damped_urdf(), damping="yes")
    with pytest.raises(ModelError, match="non-negative"):
        from_urdf(_damped_urdf(d1="-1"))


def test_plant_field_by_rnea_equals_autodiff(tree):
    """The simulation's fast PID-PBC field on a URDF tree (RNEA terms, K_D > 0) equals ClosedLoop.plant_field."""
    import pbctune
    from pbctune._simulate._field import closed_loop_field, describe_field

    urdf, _ = tree
    system = from_urdf(urdf, gravity=(0.3, -1.0, -9.0))
    n = system.n
    q_star = np.linspace(-0.4, 0.5, n)
    cl = pbctune.pid_pbc(system, 3.0, 40.0, kd=0.2, q_star=q_star, gravity_compensation=True)
    fast = closed_loop_field(cl)
    assert "recursive Newton-Euler" in describe_field(fast)
    X = jnp.asarray(np.r_[q_star, np.zeros(n)] + np.random.default_rng(5).uniform(-0.5, 0.5, (8, 2 * n)))
    f_fast, f_ref = jax.jit(jax.vmap(lambda x: (fast(x), cl.plant_field(x))))(X)
    assert _rel(f_fast, f_ref) < 1e-12, _rel(f_fast, f_ref)
