"""Underactuated models (inertia-wheel pendulum, ball and beam) and their IDA-PBC designs.

Checks, with and without natural damping: the matching PDEs (18), Proposition 1
(plant under (19) = target form (16)), the minimum of H_d, local exponential
stability under (38), dissipation along trajectories, and the errors for bad
designs and inadmissible damping.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pbctune import GainError, MatchingError, ModelError, ida_pbc, local_rate, matching_residuals
from pbctune.models._underactuated import (
    IWP_DEFAULTS,
    IWP_DESIGN_DEFAULTS,
    ball_and_beam,
    ball_and_beam_ida_pbc,
    inertia_wheel_pendulum,
    iwp_ida_pbc,
)

# name -> (model builder, design, damping); the damping satisfies (38) in both damped cases
CASES = {
    "iwp": (inertia_wheel_pendulum, iwp_ida_pbc, None),
    "iwp_damped": (inertia_wheel_pendulum, iwp_ida_pbc, [1e-3, 1e-3]),  # pivot and wheel friction
    "bb": (ball_and_beam, ball_and_beam_ida_pbc, None),
    "bb_damped": (ball_and_beam, ball_and_beam_ida_pbc, [[0.2, 0.1], [0.1, 0.3]]),
}
_CACHE: dict = {}
_JIT_TESTS = {"test_Hd_nonincreasing_along_trajectory"}


@pytest.fixture(autouse=True)
def _eager(request):
    """Run eagerly: the graphs here are small, and XLA compiles per closed loop cost more than op-by-op
    execution (whose kernels are compiled once and shared by all cases). Trajectories keep `jax.jit`."""
    if request.node.originalname in _JIT_TESTS:
        yield
    else:
        with jax.disable_jit():
            yield


def closed_loop(name):
    """``(system, closed loop)`` of a case, built once (``ida_pbc(check=True)`` inside the design)."""
    if name not in _CACHE:
        model, design, damping = CASES[name]
        system = model(damping=damping)
        _CACHE[name] = (system, design(system))
    return _CACHE[name]


def _states(k=64, radius=0.5, seed=3):  # 64 = n_check of ida_pbc: same shapes, shared kernels
    rng = np.random.default_rng(seed)
    return rng.uniform(-radius, radius, size=(k, 2)), rng.uniform(-radius, radius, size=(k, 2))


# ---------------------------------------------------------------- matching, Prop. 1
@pytest.mark.parametrize("name", list(CASES))
def test_matching_pdes_vanish(name):
    _, cl = closed_loop(name)
    q, p = _states()
    r = matching_residuals(cl, q, p)
    assert r["potential"] <= 1e-10 and r["kinetic"] <= 1e-10, r


@pytest.mark.parametrize("name", list(CASES))
def test_proposition1_Hd_minimum_and_structure(name):
    _, cl = closed_loop(name)
    ctrl = cl.controller
    q, p = _states(seed=4)
    x = jnp.asarray(np.hstack([q, p]))

    plant, target, J, Db = (
        np.asarray(a)
        for a in jax.vmap(lambda y: (cl.plant_field(y), cl.field(y), ctrl.J(y[:2], y[2:]), ctrl.Dbar(y[:2], y[2:])))(x)
    )
    # gradient of H_d at (q*, 0) and its Hessian by central differences of the (autodiff) gradient
    h = 1e-5
    xs = np.asarray(cl.x_star)
    pts = jnp.asarray(np.vstack([xs, xs + h * np.eye(4), xs - h * np.eye(4)]))
    grads = np.asarray(jax.vmap(jax.grad(cl.Hd_x))(pts))
    g, Hh = grads[0], (grads[1:5] - grads[5:]) / (2 * h)
    H0 = float(cl.Hd_x(cl.x_star))
    Hexact = np.zeros((4, 4))  # = blockdiag(grad^2 U_d(q*), M_d^-1(q*)) at p = 0
    Hexact[:2, :2] = np.asarray(jax.hessian(cl.Ud)(cl.q_star))
    Hexact[2:, 2:] = np.asarray(cl.Md_inv(cl.q_star))
    # Proposition 1: the plant (14) under the law (19) is the target system (16)
    rel = np.linalg.norm(plant - target, axis=1) / np.linalg.norm(target, axis=1)
    assert rel.max() <= 1e-10, rel.max()
    # (q*, 0) = 0 is a strict minimum of H_d, with H_d(q*, 0) = U_d(q*) = 0
    assert np.allclose(np.asarray(cl.q_star), 0.0)
    assert np.abs(g).max() <= 1e-12
    assert np.allclose(Hh, Hexact, rtol=1e-6, atol=1e-6 * np.abs(Hexact).max())
    assert np.linalg.eigvalsh(Hexact).min() > 0 and np.linalg.eigvalsh(0.5 * (Hh + Hh.T)).min() > 0
    assert abs(float(H0)) <= 1e-14
    # J skew, Dbar symmetric positive semidefinite
    assert np.allclose(J, -np.swapaxes(J, 1, 2), atol=1e-14)
    assert np.allclose(Db, np.swapaxes(Db, 1, 2), atol=1e-14)
    assert np.linalg.eigvalsh(Db).min() >= -1e-14
    if CASES[name][2] is None:  # Remark 2: no natural damping -> Dbar = 0
        assert np.abs(Db).max() == 0.0
        if name == "iwp":  # constant M, M_d: J = 0 too
            assert np.abs(J).max() == 0.0


# -------------------------------------------------------------- local exponential stability
@pytest.mark.parametrize("name", list(CASES))
def test_local_exponential_stability(name):
    system, cl = closed_loop(name)
    rate = local_rate(cl)
    if CASES[name][2] is None:
        # D_d = G K_v G^T is singular, so Proposition 3 does not apply; the defaults are ES nevertheless
        assert rate == pytest.approx({"iwp": 1.4667, "bb": 0.3481}[name], rel=1e-3)
        return
    Gp = np.asarray(system.G_perp)
    Dbar0 = np.asarray(cl.controller.Dbar(cl.q_star, jnp.zeros(2)))
    assert (Gp @ Dbar0 @ Gp.T).item() > 0  # (38)
    assert np.linalg.eigvalsh(np.asarray(cl.Dd(cl.q_star, jnp.zeros(2)))).min() > 0  # D_d > 0
    assert rate > 0


# ------------------------------------------------------------------- trajectories
@pytest.mark.parametrize("name", ["iwp_damped", "bb"])
def test_Hd_nonincreasing_along_trajectory(name):
    _, cl = closed_loop(name)

    @jax.jit
    def f(x):  # field, dissipation rate p~^T D_d p~ (p~ = grad_p H_d), H_d
        gp = cl.grad_Hd(x[:2], x[2:])[1]
        return cl.field(x), gp @ cl.Dd(x[:2], x[2:]) @ gp, cl.Hd_x(x)

    def rhs(t, y):  # the state and the dissipated energy
        fx, d, _ = f(jnp.asarray(y[:4]))
        return np.append(np.asarray(fx), float(d))

    x0 = np.array([0.3, -0.2, 0.01, -0.02]) if name.startswith("iwp") else np.array([0.3, -0.2, 0.1, -0.1])
    sol = solve_ivp(
        rhs, (0.0, 3.0), np.append(x0, 0.0), method="DOP853", rtol=1e-10, atol=1e-12, t_eval=np.linspace(0.0, 3.0, 151)
    )
    assert sol.success
    H = np.array([float(f(jnp.asarray(y))[2]) for y in sol.y[:4].T])
    assert np.all(np.diff(H) <= 1e-9 * H[0])
    assert H[-1] < 0.9 * H[0]
    # energy balance H_d(t) + dissipated(t) = H_d(0): the closed loop has the structure (16)
    assert np.abs(H + sol.y[4] - H[0]).max() <= 1e-8 * H[0]


# ---------------------------------------------------------------------- bad designs
def test_wrong_Ud_raises_matching_error_iwp():
    system, cl = closed_loop("iwp")
    d, P = IWP_DESIGN_DEFAULTS, IWP_DEFAULTS
    gamma = -P["I1"] * (d["a2"] + d["a3"]) / (P["I2"] * (d["a1"] + d["a2"]))
    kc = P["I1"] * P["m3"] / (d["a1"] + d["a2"])

    def Ud_bad(q):  # gamma of the wrong sign: still a strict minimum at 0, but (18) fails
        return kc * (jnp.cos(q[0]) - 1.0) + 0.5 * d["kp"] * (q[1] - gamma * q[0]) ** 2

    def Ud_good(q):
        return kc * (jnp.cos(q[0]) - 1.0) + 0.5 * d["kp"] * (q[1] + gamma * q[0]) ** 2

    q, _ = _states(k=5)
    assert np.allclose(jax.vmap(Ud_good)(q), jax.vmap(cl.Ud)(q), rtol=1e-12, atol=1e-15)  # the documented U_d
    with pytest.raises(MatchingError, match="potential"):
        ida_pbc(system, cl.controller.Md_fn, Ud_bad, np.zeros(2), d["kv"])


def test_bad_designs_raise_matching_error_ball_and_beam():
    system, cl = closed_loop("bb")
    c = cl.controller
    with pytest.raises(MatchingError, match="kinetic"):  # without the J2 of the design
        ida_pbc(system, c.Md_fn, c.Ud_fn, np.zeros(2), 1.0)


def test_inadmissible_damping_raises():
    # pendulum-pivot friction alone: G_perp Dbar G_perp^T would be b1 (a1 + a2) / (2 I1) < 0
    with pytest.raises(MatchingError, match="pendulum pivot"):
        iwp_ida_pbc(inertia_wheel_pendulum(damping=[1e-3, 0.0]))
    with pytest.raises(MatchingError, match="not admissible"):
        iwp_ida_pbc(inertia_wheel_pendulum(damping=[1e-2, 1e-4]))
    # ball and beam: needs sqrt2 L d11 + d12 >= 0
    with pytest.raises(MatchingError, match="sqrt2 L d11"):
        ball_and_beam_ida_pbc(ball_and_beam(damping=[[0.1, -0.2], [-0.2, 1.0]]))
    # bypassing the design's check: the same Dbar is indefinite
    system = inertia_wheel_pendulum(damping=[1e-3, 0.0])
    from pbctune.models._underactuated import _damping_match

    _, Dbar, c = _damping_match(system, closed_loop("iwp")[1].controller.Md_fn)
    d, P = IWP_DESIGN_DEFAULTS, IWP_DEFAULTS
    assert float(c(jnp.zeros(2), jnp.zeros(2))) == pytest.approx(1e-3 * (d["a1"] + d["a2"]) / (2 * P["I1"]))


def test_damping_formulas():
    d, P = IWP_DESIGN_DEFAULTS, IWP_DEFAULTS
    b1, b2 = 1e-3, 1e-3
    system, cl = closed_loop("iwp_damped")
    assert CASES["iwp_damped"][2] == [b1, b2]
    Gp = np.asarray(system.G_perp)
    got = (Gp @ np.asarray(cl.controller.Dbar(jnp.zeros(2), jnp.zeros(2))) @ Gp.T).item() / (Gp @ Gp.T).item()
    assert got == pytest.approx(0.5 * (b1 * (d["a1"] + d["a2"]) / P["I1"] + b2 * (d["a2"] + d["a3"]) / P["I2"]))
    D = np.array([[0.2, 0.1], [0.1, 0.3]])
    bb = ball_and_beam(L=0.7, damping=D)
    cl = ball_and_beam_ida_pbc(bb, K=2.0, check=False)
    for q1 in (0.0, 0.4, -1.3):
        q = jnp.array([q1, 0.2])
        m = 0.7**2 + q1**2
        Db = np.asarray(cl.controller.Dbar(q, jnp.array([0.3, -0.1])))
        assert Db[0, 0] == pytest.approx(2.0 * (np.sqrt(2) * D[0, 0] * np.sqrt(m) + D[0, 1]))
        assert np.abs(Db.ravel()[1:]).max() == 0.0


def test_model_definitions():
    iwp = inertia_wheel_pendulum(I1=0.05)
    assert iwp.params["I1"] == 0.05 and iwp.params["I2"] == IWP_DEFAULTS["I2"]
    assert np.allclose(np.asarray(iwp.M(jnp.array([0.3, 1.0]))), np.diag([0.05, IWP_DEFAULTS["I2"]]))
    assert float(iwp.U(jnp.zeros(2))) == 0.0
    assert np.allclose(np.asarray(iwp.G).ravel(), [-1.0, 1.0])
    iwp.check_assignable(np.zeros(2))
    bb = ball_and_beam(L=0.5, damping=[0.1, 0.0])
    assert np.allclose(np.asarray(bb.M(jnp.array([0.3, 1.0]))), np.diag([1.0, 0.25 + 0.09]))
    assert float(bb.U(jnp.array([0.3, 0.2]))) == pytest.approx(9.81 * 0.3 * np.sin(0.2))
    assert bb.params["damping"] == [[0.1, 0.0], [0.0, 0.0]]
    bb.check_assignable(np.zeros(2))


def test_invalid_inputs():
    with pytest.raises(ModelError):
        inertia_wheel_pendulum(I1=-1.0)
    with pytest.raises(ModelError):
        ball_and_beam(damping=[[0.1, 1.0], [1.0, 0.1]])  # not PSD
    with pytest.raises(ModelError):
        ball_and_beam(damping=[0.1, 0.2, 0.3])
    with pytest.raises(GainError, match="a1 \\+ a2"):
        iwp_ida_pbc(inertia_wheel_pendulum(), a1=1.0, a2=-0.5, a3=3.0)
    with pytest.raises(GainError, match="positive definite"):
        iwp_ida_pbc(inertia_wheel_pendulum(), a1=1.0, a2=-2.0, a3=3.0)
    with pytest.raises(GainError):
        ball_and_beam_ida_pbc(ball_and_beam(), K=-1.0)
    with pytest.raises(ModelError, match="ball_and_beam"):
        ball_and_beam_ida_pbc(inertia_wheel_pendulum())
