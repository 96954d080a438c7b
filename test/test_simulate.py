"""Simulation: the fast PID-PBC field, batched diffrax against scipy, H_d along trajectories, the result API, errors.

The default suite compiles the integrator once (PERA, K_D = 0, 16 trajectories, 256 saved
times: `conftest.pera_sims`); tolerances, gains and initial states are traced, so S1-S3 and the
tolerance variants reuse that program. Tests that need another program are marked slow.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from conftest import (
    GAINS,
    KD_DIAG,
    KD_FULL,
    N_POINTS,
    PELICAN_KD_FULL,
    PERA_Q_STAR,
    batch,
    batch_loop_quantities,
    flex_loop,
    pelican_loop,
    pera_loop,
    random_states,
    rel_rows,
)
from pbctune import InputError, MechanicalSystem, ModelError, PbcError, pid_pbc, simulate
from pbctune._simulate._field import PIDPlantField, closed_loop_field, describe_field


# ------------------------------------------------------------------ fast path
def _fast_parts(fn, x):
    return fn.parts(x)


_batch_fast = batch(_fast_parts)

FAST_CASES = {
    "pera-21": lambda kd: pera_loop("S2", kd=kd),
    "pera-35": lambda kd: pera_loop("S3", kd=kd, gravity_compensation=True),
    "pelican-21": lambda kd: pelican_loop(kd=kd),
    "pelican-35": lambda kd: pelican_loop(kd=kd, gravity_compensation=True),
    "flex-21": lambda kd: flex_loop(kd=kd),
}


#: Cases of the default suite (one per model and law family); the others run in the slow job.
_FAST_DEFAULT = ("pera-21", "pelican-35", "flex-21")


@pytest.mark.parametrize(
    "case", [c if c in _FAST_DEFAULT else pytest.param(c, marks=pytest.mark.slow) for c in FAST_CASES]
)
def test_fast_field_equals_plant_field_and_target_form(case):
    kds = {"pera": [None, KD_DIAG, KD_FULL], "pelican": [None, [0.2, 0.5], PELICAN_KD_FULL], "flex": [None, 0.7]}
    for kd in kds[case.split("-")[0]]:
        cl = FAST_CASES[case](kd)
        fn = closed_loop_field(cl)
        assert isinstance(fn, PIDPlantField) and fn.kd_zero == (kd is None)
        X = random_states(cl, k=24, seed=5)
        xdot, u = _batch_fast(fn, X)
        ref = batch_loop_quantities(cl, X)
        assert rel_rows(xdot, ref["plant"]).max() <= 1e-12, (case, kd)
        assert rel_rows(xdot, ref["field"]).max() <= 1e-12, (case, kd)
        assert rel_rows(u, ref["u"]).max() <= 1e-12, (case, kd)
        assert np.abs(xdot).max() > 1e-2


def test_fast_field_jacobian_and_gravity_cancellation():
    """The Jacobian the Rosenbrock solvers take of the fast field (custom JVP of ``M^-1 p``, ``grad U``
    cancelled in (35)) equals autodiff of `ClosedLoop.plant_field`; with a `compensator` (another
    model's ``U``) nothing cancels, and the field and ``u`` still equal the plant's."""
    from pbctune import mismatched_loop
    from pbctune.models import pelican

    nominal = pelican_loop(kd=[0.2, 0.5], gravity_compensation=True)
    mismatched, _ = mismatched_loop(nominal, pelican(m2=2.4))
    loops = {"(21)": pelican_loop(), "(35)": nominal, "(35) K_D=0": pelican_loop(gravity_compensation=True)}
    loops["(35) compensator"] = mismatched
    for name, cl in loops.items():
        fn = closed_loop_field(cl)
        assert isinstance(fn, PIDPlantField)
        assert fn.cancels_gravity == (name in ("(35)", "(35) K_D=0")), name
        X = random_states(cl, k=8, seed=3)
        J_fast = jax.vmap(jax.jacfwd(fn))(X)
        J_ref = jax.vmap(jax.jacfwd(cl.plant_field))(X)
        err = np.abs(np.asarray(J_fast - J_ref)).max() / np.abs(np.asarray(J_ref)).max()
        assert err < 1e-11, (name, err)
        xdot, u = _batch_fast(fn, X)
        ref = batch_loop_quantities(cl, X)
        assert rel_rows(xdot, ref["plant"]).max() <= 1e-12 and rel_rows(u, ref["u"]).max() <= 1e-12, name


def test_field_selection():
    cl = pera_loop("S1")
    assert isinstance(closed_loop_field(cl), PIDPlantField)
    assert "fast path" in describe_field(closed_loop_field(cl))
    generic = closed_loop_field(cl, fast=False)
    assert not isinstance(generic, PIDPlantField) and "plant_field" in describe_field(generic)
    assert "ClosedLoop.field" in describe_field(closed_loop_field(cl, "target"))
    with pytest.raises(ValueError, match="field must be 'plant' or 'target'"):
        closed_loop_field(cl, "canonical")


# ---------------------------------------------------------- diffrax vs scipy
# jax.jit with the field module as an argument: S1-S3 share one compilation, and the dispatch
# is cheap enough for scipy's per-call loop (the fast field equals ClosedLoop.plant_field to 1e-12,
# tested above)
_f_one = jax.jit(lambda fn, x: fn(x))
_jac_one = jax.jit(lambda fn, x: jax.jacfwd(fn)(x))


def _scipy_reference(cl, x0, ts, method="LSODA", rtol=1e-11, atol=1e-13):
    """scipy ``solve_ivp`` (LSODA with the autodiff Jacobian, tight tolerances), one trajectory."""
    fn = closed_loop_field(cl)
    rhs = lambda t, y: np.asarray(_f_one(fn, y))  # noqa: E731
    jac = lambda t, y: np.asarray(_jac_one(fn, y))  # noqa: E731
    sol = solve_ivp(rhs, (ts[0], ts[-1]), x0, method=method, t_eval=ts, rtol=rtol, atol=atol, jac=jac)
    assert sol.success, sol.message
    return sol.y.T


@pytest.mark.parametrize("name", list(GAINS))
def test_batched_diffrax_agrees_with_scipy(pera_sims, name):
    cl, sim = pera_sims[name]
    assert sim.x.shape == (6, N_POINTS, 6) and sim.stats["field_impl"].startswith("PID-PBC plant fast path")
    for i in (0, 3):
        ref = _scipy_reference(cl, sim.x[i, 0], sim.t)
        err = np.abs(sim.x[i] - ref).max()
        assert err <= 2e-8, (name, i, err)
    # the default tolerances (same compiled program, traced rtol/atol) are accurate to ~1e-7
    dflt = simulate(cl, sim.x[:, 0], t_eval=sim.t)
    assert dflt.stats["rtol"] == 1e-6 and dflt.stats["solver"] == "Rodas5"
    assert np.abs(dflt.x - sim.x).max() <= 2e-6
    assert dflt.stats["steps_max"] < sim.stats["steps_max"]


@pytest.mark.parametrize("name", list(GAINS))
def test_Hd_nonincreasing_along_trajectories(pera_sims, name):
    cl, sim = pera_sims[name]
    Hd = sim.Hd
    Hd_star = float(batch_loop_quantities(cl, np.asarray(cl.x_star))["Hd"][0])
    dH = np.diff(Hd, axis=1)
    assert np.all(dH <= 1e-9 * np.abs(Hd).max()), dH.max()
    # strictly dissipative overall, and converging to the minimum H_d(q*, 0)
    assert np.all(Hd[:, 0] - Hd[:, -1] > 1e-2)
    np.testing.assert_allclose(Hd[:, -1], Hd_star, atol=1e-8)
    assert np.all(Hd >= Hd_star - 1e-9)
    # the result's energy is H_d of the saved states
    ref = batch_loop_quantities(cl, sim.x[0])
    np.testing.assert_allclose(Hd[0], ref["Hd"], rtol=1e-13)


def test_result_api(pera_sims):
    cl, sim = pera_sims["S1"]
    k, T, n2 = sim.x.shape
    n = n2 // 2
    assert sim.t.shape == (T,) and sim.t[0] == 0.0 and sim.t[-1] == pytest.approx(3.0)
    assert sim.q.shape == sim.p.shape == (k, T, n) and sim.u.shape == (k, T, 3) and sim.Hd.shape == (k, T)
    np.testing.assert_array_equal(sim.x_star, np.asarray(cl.x_star))
    np.testing.assert_allclose(sim.error_norm(), np.linalg.norm(sim.x - sim.x_star, axis=-1))
    np.testing.assert_allclose(sim.joint_errors(), sim.q - PERA_Q_STAR)
    # the inputs are the law evaluated on the saved states
    ref = batch_loop_quantities(cl, sim.x[2])
    np.testing.assert_allclose(sim.u[2], ref["u"], rtol=1e-12, atol=1e-12 * np.abs(ref["u"]).max())
    # the trajectories converge (S1: true rate 17.6 1/s)
    assert np.all(sim.error_norm()[:, -1] < 1e-6 * sim.error_norm()[:, 0])
    # settling times against a direct loop
    st = sim.settling_times()
    e = np.abs(sim.joint_errors())
    for kk in range(k):
        for i in range(n):
            above = np.nonzero(e[kk, :, i] > 0.02 * e[kk, 0, i])[0]
            exp = 0.0 if len(above) == 0 else (sim.t[above[-1] + 1] if above[-1] < T - 1 else np.nan)
            assert st[kk, i] == exp or (np.isnan(exp) and np.isnan(st[kk, i]))
    assert np.all((st > 0) & (st < 3.0))
    # an unsettled joint gives NaN
    assert np.isnan(sim.settling_times(tol=1e-30)).any()
    s = sim.stats
    for key in (
        "solver",
        "rtol",
        "atol",
        "pcoeff",
        "icoeff",
        "max_steps",
        "field",
        "field_impl",
        "steps_max",
        "steps_mean",
        "wall_s",
        "trajectories",
    ):
        assert key in s
    assert s["trajectories"] == k == 6 and s["batch"] == 8  # the smallest compiled batch


def test_batch_padding_does_not_change_trajectories(pera_sims):
    cl, sim = pera_sims["S2"]
    sub = simulate(cl, sim.x[1:4, 0], t_eval=sim.t, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(sub.x, sim.x[1:4])
    one = simulate(cl, sim.x[5, 0], t_eval=sim.t, rtol=1e-10, atol=1e-12)  # a single (2n,) state
    np.testing.assert_array_equal(one.x[0], sim.x[5])


def test_stiff_mode_of_pera_s1():
    """The reason for the implicit default: PERA S1 has a mode near -3300 1/s (ERRATA numerical notes)."""
    cl = pera_loop("S1")
    fn = closed_loop_field(cl)
    lam = np.linalg.eigvals(np.asarray(eqx.filter_jit(lambda f, x: jax.jacfwd(f)(x))(fn, cl.x_star)))
    assert lam.real.max() < 0
    assert lam.real.min() < -3000
    assert -lam.real.max() == pytest.approx(17.59, abs=0.02)  # ERRATA E11: S1, I = defaults


# ------------------------------------------------------------------- errors
def test_bad_inputs_raise_clear_errors():
    cl = pera_loop("S1")
    x0 = np.hstack([PERA_Q_STAR, np.zeros(3)])
    with pytest.raises(PbcError, match=r"2n = 6 entries"):
        simulate(cl, np.zeros(5))
    with pytest.raises(PbcError, match=r"NaN or inf"):
        simulate(cl, np.where(np.arange(6) == 2, np.nan, x0))
    with pytest.raises(ValueError, match="field must be 'plant' or 'target'"):
        simulate(cl, x0, field="canonical")
    with pytest.raises(ValueError, match="unknown solver"):
        simulate(cl, x0, solver="rk4")
    with pytest.raises(ValueError, match="t_eval must hold"):
        simulate(cl, x0, t_eval=[0.0, 1.0, 0.5])
    with pytest.raises(InputError, match="t_final .*expected a positive number of seconds"):
        simulate(cl, x0, t_final=-1.0)
    with pytest.raises(InputError, match=r"n_points .*expected a whole number >= 2, got 1"):
        simulate(cl, x0, n_points=1)


#: (keyword arguments of simulate, the message they must raise): each refused before anything is compiled
_BAD_SIMULATE_ARGUMENTS = [
    ({"t_final": np.linspace(0, 1, 5)}, r"t_final .*expected a number"),  # t_eval passed as t_final
    ({"t_final": "abc"}, r"t_final .*expected a number, got 'abc'"),
    ({"t_final": None, "t_eval": [0.0, 1.0], "n_points": 7}, "either t_eval .* or t_final and n_points"),
    ({"t_final": 3.0, "t_eval": [0.0, 1.0]}, "either t_eval .* or t_final and n_points"),
    ({"t_eval": [[0.0, 1.0], [2.0, 3.0]]}, r"t_eval must be one-dimensional; got shape \(2, 2\)"),
    ({"t_eval": [0.0, 1 + 1j]}, "t_eval must hold real numbers"),
    ({"n_points": 10.7}, r"n_points .*whole number >= 2, got 10.7"),
    ({"n_points": 10**12}, "more than 10,000,000"),
    ({"rtol": -1e-6}, r"rtol: expected a positive number"),
    ({"rtol": 0.0}, r"rtol: expected a positive number"),
    ({"rtol": float("nan")}, r"rtol: expected a finite number"),
    ({"rtol": 5.0}, r"rtol: expected a tolerance below 1"),
    ({"rtol": "x"}, r"rtol: expected a number, got 'x'"),
    ({"atol": None}, r"atol: expected a number, got None"),
    ({"dtmax": 0.0}, r"dtmax .*expected a positive number"),
    ({"dt0": [0.1]}, r"dt0 .*expected a number"),
    ({"icoeff": -1.0}, r"icoeff: expected a number >= 0"),
    ({"pcoeff": float("nan")}, r"pcoeff: expected a finite number"),
    ({"pcoeff": 0.0, "icoeff": 0.0}, "both 0"),
    ({"max_steps": 0}, r"max_steps .*whole number >= 1, got 0"),
    ({"max_steps": 2.5}, r"max_steps .*whole number >= 1, got 2.5"),
    ({"chunk": 0}, r"chunk .*whole number >= 1, got 0"),
    ({"fast": "no"}, "fast must be True or False; got 'no'"),
    ({"progress": "yes"}, "progress must be True, False or a callable"),
]


@pytest.mark.parametrize("kwargs, message", _BAD_SIMULATE_ARGUMENTS)
def test_bad_simulate_arguments_are_refused_by_name(kwargs, message):
    cl = pera_loop("S1")
    x0 = np.hstack([PERA_Q_STAR, np.zeros(3)])
    with pytest.raises(InputError, match=message):
        simulate(cl, x0, **kwargs)


@pytest.mark.parametrize(
    "x0, message",
    [
        ("ab", "x0 must hold real numbers; got 'ab'"),
        ([[0.1, 0, 0, 0, 0, 0], [0.1]], "x0 has rows of different lengths"),
        ([0.1 + 1j, 0, 0, 0, 0, 0], "x0 must hold real numbers"),
        (["0.5", "0", "0", "0", "0", "0"], "x0 must hold real numbers; got '0.5'"),
        (None, "x0 is None"),
    ],
)
def test_bad_initial_states_are_refused(x0, message):
    with pytest.raises(InputError, match=message):
        simulate(pera_loop("S1"), x0)


def test_simulate_refuses_what_is_not_a_closed_loop():
    from pbctune.models import pera

    with pytest.raises(InputError, match="closed_loop must be a ClosedLoop .*got MechanicalSystem"):
        simulate(pera(), np.zeros(6))


@pytest.fixture(scope="module")
def sqrt_loop():
    """1-DoF loop whose potential has no real gradient for |q| > 1.2 (NaN from the model)."""
    sysm = MechanicalSystem(
        M=lambda q: jnp.eye(1) * 0.5, U=lambda q: 1.2 - jnp.sqrt(1.44 - q[0] ** 2), n=1, q_check=[[0.0], [0.5]]
    )
    return pid_pbc(sysm, kp=1.0, ki=1.0, q_star=[0.0])


def test_nan_from_model_at_the_initial_state(sqrt_loop):
    with pytest.raises(ModelError, match=r"NaN or inf at the initial state x0\[1\]"):
        simulate(sqrt_loop, [[0.0, 0.1], [1.3, 0.0]])


@pytest.mark.slow
def test_nan_from_model_along_a_trajectory(sqrt_loop):
    # finite at x0, but the trajectory runs into |q| > 1.2 where grad U is NaN
    with pytest.raises(ModelError, match="step size collapsed"):
        simulate(sqrt_loop, [[0.0, 0.1], [1.1, 5.0]], max_steps=5000)


@pytest.mark.slow
def test_max_steps_reached_names_the_remedy(sqrt_loop):
    with pytest.raises(PbcError, match="reached max_steps=10.*Raise max_steps"):
        simulate(sqrt_loop, [[0.0, 0.1]], 50.0, max_steps=10)


# --------------------------------------------------------------- slow paths
@pytest.mark.slow
def test_generic_field_and_target_field_integrate_to_the_same_trajectories(pera_sims):
    cl, sim = pera_sims["S1"]
    x0 = sim.x[:2, 0]
    for kw in ({"fast": False}, {"field": "target"}):
        other = simulate(cl, x0, t_eval=sim.t, rtol=1e-10, atol=1e-12, **kw)
        assert np.abs(other.x - sim.x[:2]).max() <= 1e-8, kw


@pytest.mark.slow
def test_kd_nonzero_Hd_nonincreasing_and_scipy():
    cl = pera_loop("S1", kd=KD_FULL)
    x0 = random_states(cl, k=4, radius=0.4, seed=2)
    sim = simulate(cl, x0, 3.0, n_points=N_POINTS, rtol=1e-10, atol=1e-12)
    assert np.all(np.diff(sim.Hd, axis=1) <= 1e-9 * np.abs(sim.Hd).max())
    ref = _scipy_reference(cl, x0[0], sim.t)
    assert np.abs(sim.x[0] - ref).max() <= 2e-8


@pytest.mark.slow
def test_explicit_solver_pays_for_the_stiffness(pera_sims):
    cl, sim = pera_sims["S1"]
    ex = simulate(cl, sim.x[:2, 0], t_eval=sim.t, solver="tsit5")
    im = simulate(cl, sim.x[:2, 0], t_eval=sim.t)
    assert ex.stats["steps_max"] > 5 * im.stats["steps_max"]
    assert np.abs(ex.x - sim.x[:2]).max() <= 1e-5


@pytest.mark.slow
def test_chunks_and_diffrax_solver_instance(pera_sims):
    cl, sim = pera_sims["S3"]
    ch = simulate(cl, sim.x[:, 0], t_eval=sim.t, rtol=1e-10, atol=1e-12, chunk=4)
    assert ch.stats["batch"] == 4
    # other batch sizes vectorize differently, so rounding differs; the adaptive steps amplify it to ~1e-12
    np.testing.assert_allclose(ch.x, sim.x, rtol=0, atol=1e-10)
    k5 = simulate(cl, sim.x[:2, 0], t_eval=sim.t, solver=diffrax.Kvaerno5(), rtol=1e-10, atol=1e-12)
    assert k5.stats["solver"] == "Kvaerno5" and np.abs(k5.x - sim.x[:2]).max() <= 1e-8


@pytest.mark.slow
def test_ida_pbc_loop_simulates_with_the_generic_field():
    from pbctune.models import inertia_wheel_pendulum, iwp_ida_pbc

    cl = iwp_ida_pbc(inertia_wheel_pendulum())
    x0 = np.asarray(cl.x_star) + np.array([0.2, 0.0, 0.0, 0.0])
    sim = simulate(cl, x0, 20.0, n_points=N_POINTS)
    assert "plant_field" in sim.stats["field_impl"]
    assert np.all(np.diff(sim.Hd[0]) <= 1e-7 * np.abs(sim.Hd).max())
    assert sim.error_norm()[0, -1] < 0.05 * sim.error_norm()[0, 0]
