"""pbctune's Rosenbrock integrators (Rodas4, Rodas5): order, continuous extension, stiffness, failures, batching."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

import pbctune
from pbctune._errors import ModelError, PbcError
from pbctune._simulate._rosenbrock import FAILURE, MAX_STEPS, RODAS4, RODAS5, SUCCESS, _dense, _step, rosenbrock_solve


def _vdp(x):
    """Van der Pol, mu = 1: smooth, nonlinear, non-stiff (the order tests)."""
    return jnp.array([x[1], (1.0 - x[0] ** 2) * x[1] - x[0]])


_fb = jax.vmap(_vdp)
_jb = jax.vmap(jax.jacfwd(_vdp))
_STEP = {tab.name: jax.jit(lambda y, h, tab=tab: _step(tab, _fb, _jb(y), y, _fb(y), h)) for tab in (RODAS4, RODAS5)}
_TABS = pytest.mark.parametrize("tab", [RODAS4, RODAS5], ids=lambda t: t.name)


def _vdp_exact(t1, y0=(2.0, 0.0)):
    sol = solve_ivp(
        lambda t, y: np.asarray(_vdp(jnp.asarray(y))), (0.0, t1), list(y0), method="DOP853", rtol=1e-13, atol=1e-15
    )
    return sol.y[:, -1]


@_TABS
def test_fixed_step_global_order(tab):
    ref = _vdp_exact(1.0)
    errs = []
    for n in (5, 10, 20, 40):
        y = jnp.array([[2.0, 0.0]])
        for _ in range(n):
            y = _STEP[tab.name](y, jnp.array([1.0 / n]))[0]
        errs.append(np.abs(np.asarray(y)[0] - ref).max())
    orders = np.log2(np.asarray(errs[:-1]) / np.asarray(errs[1:]))
    assert np.all((orders > tab.order - 0.2) & (orders < tab.order + 0.5)), orders


@_TABS
def test_error_estimate_is_of_the_embedded_order_and_bounds_the_local_error(tab):
    est, loc = [], []
    for h in (0.1, 0.05, 0.025, 0.0125):
        y0 = jnp.array([[2.0, 0.0]])
        y1, e, _ = _STEP[tab.name](y0, jnp.array([h]))
        est.append(np.abs(np.asarray(e)).max())
        loc.append(np.abs(np.asarray(y1)[0] - _vdp_exact(h)).max())
    # the estimate is the local error of the embedded solution of order p - 1 (O(h^p)); the order-p
    # solution's local error is O(h^(p+1)) and smaller (local extrapolation)
    assert np.all(np.asarray(loc) < np.asarray(est))
    r_est = np.log2(est[-2] / est[-1])
    assert tab.order - 0.5 < r_est < tab.order + 0.5, r_est
    if tab.order == 4:  # Rodas5's local errors reach the reference's accuracy before their asymptotic range
        r_loc = np.log2(loc[-2] / loc[-1])
        assert 4.5 < r_loc < 5.5, r_loc


@_TABS
def test_continuous_extension_interpolates_to_its_order(tab):
    errs = []
    for h in (0.1, 0.05, 0.025, 0.0125):
        y0 = jnp.array([[2.0, 0.0]])
        y1, _, Ks = _STEP[tab.name](y0, jnp.array([h]))
        # its ends are the step's ends, exactly
        np.testing.assert_array_equal(_dense(y0, y1, Ks, jnp.array([0.0])), y0)
        np.testing.assert_allclose(_dense(y0, y1, Ks, jnp.array([1.0])), y1, rtol=0, atol=1e-15)
        ym = _dense(y0, y1, Ks, jnp.array([0.37]))
        errs.append(np.abs(np.asarray(ym)[0] - _vdp_exact(0.37 * h)).max())
    # local interpolation error O(h^order) (extension of order - 1): Rodas4 ratios approach 16, Rodas5's 32
    assert np.log2(errs[-2] / errs[-1]) > tab.order - 0.5, errs


def _linear_stiff():
    lam = np.array([-1.0, -1e6, -2.0])
    Q = np.array([[1.0, 0.3, 0.0], [0.0, 1.0, 0.2], [0.1, 0.0, 1.0]])
    A = Q @ np.diag(lam) @ np.linalg.inv(Q)
    return A


@_TABS
def test_stiff_linear_system_matches_expm_with_few_steps(tab):
    A = _linear_stiff()
    Aj = jnp.asarray(A)
    ts = np.linspace(0.0, 2.0, 21)
    x0 = np.array([[1.0, -0.5, 2.0], [0.0, 1.0, 0.0]])
    ys, ns, nr, code = jax.jit(
        lambda x: rosenbrock_solve(lambda y: Aj @ y, x, jnp.asarray(ts), 1e-8, 1e-10, tableau=tab)
    )(x0)
    exact = np.stack([[expm(A * t) @ xi for t in ts] for xi in x0])
    assert np.all(np.asarray(code) == SUCCESS)
    assert np.abs(np.asarray(ys) - exact).max() < 1e-7
    # L-stable: the -1e6 mode limits the step only while its transient lasts (an explicit method needs
    # over 1e6 steps here; Rodas4 took 338 and 385)
    assert np.asarray(ns).max() < 1000, ns


def test_batch_rows_are_independent_and_duplicate_saved_times_are_filled():
    ts = jnp.asarray(np.r_[0.0, 0.0, np.linspace(0.1, 3.0, 12), 3.0, 3.0])
    x0 = jnp.array([[2.0, 0.0], [0.5, -1.0], [1.0, 1.0]])
    solve = jax.jit(lambda x: rosenbrock_solve(_vdp, x, ts, 1e-9, 1e-11))
    ys, ns, nr, code = solve(x0)
    assert np.all(np.asarray(code) == SUCCESS) and np.all(np.isfinite(np.asarray(ys)))
    np.testing.assert_array_equal(np.asarray(ys)[:, 0], np.asarray(x0))
    np.testing.assert_array_equal(np.asarray(ys)[:, 1], np.asarray(x0))
    np.testing.assert_array_equal(np.asarray(ys)[:, -1], np.asarray(ys)[:, -2])
    for i in range(3):  # each row alone takes the same steps to the same states
        yi, ni, _, _ = solve(jnp.repeat(x0[i : i + 1], 3, axis=0))
        assert int(ni[0]) == int(ns[i])
        np.testing.assert_allclose(np.asarray(yi)[0], np.asarray(ys)[i], rtol=1e-12, atol=1e-14)
    exact = solve_ivp(
        lambda t, y: np.asarray(_vdp(jnp.asarray(y))),
        (0.0, 3.0),
        [0.5, -1.0],
        t_eval=np.unique(np.asarray(ts))[1:],
        method="DOP853",
        rtol=1e-13,
        atol=1e-15,
    ).y.T
    assert np.abs(np.asarray(ys)[1, 2:-2] - exact).max() < 1e-8


@_TABS
def test_blow_up_is_a_failure_and_a_small_budget_is_max_steps(tab):
    ts = jnp.linspace(0.0, 2.0, 5)
    x0 = jnp.array([[1.0], [-1.0]])  # x' = x^2: the first row blows up at t = 1, the second decays
    ys, ns, nr, code = jax.jit(lambda x: rosenbrock_solve(lambda y: y * y, x, ts, 1e-6, 1e-9, tableau=tab))(x0)
    code = np.asarray(code)
    assert code[0] == FAILURE and code[1] == SUCCESS
    ys = np.asarray(ys)
    assert np.all(np.isinf(ys[0, 3:])) and np.all(np.isfinite(ys[0, :2]))  # states past the failure are inf
    np.testing.assert_allclose(ys[1, :, 0], -1.0 / (1.0 + np.asarray(ts)), rtol=1e-6)
    _, ns2, _, code2 = jax.jit(lambda x: rosenbrock_solve(lambda y: -y, x, ts, 1e-10, 1e-12, max_steps=5, tableau=tab))(
        x0
    )
    assert np.all(np.asarray(code2) == MAX_STEPS) and np.all(np.asarray(ns2) == 5)


@pytest.fixture(scope="module")
def pera_s1():
    return pbctune.pid_pbc(pbctune.models.pera(), [5.0, 15.0, 20.0], [200.0, 250.0, 350.0], q_star=[-1.8, 1.57, 0.78])


def test_simulate_with_rodas_matches_kvaerno5_on_pera(pera_s1):
    x0 = np.array([[-1.3, 1.2, 1.1, 0, 0, 0], [-2.1, 1.9, 0.5, 0.1, -0.2, 0.3]])
    b = pbctune.simulate(pera_s1, x0, 3.0, n_points=61, rtol=1e-10, atol=1e-12, solver="kvaerno5")
    assert b.stats["solver"] == "Kvaerno5"
    for solver, name in ((None, "Rodas5"), ("rodas4", "Rodas4")):
        kw = {} if solver is None else {"solver": solver}
        a = pbctune.simulate(pera_s1, x0, 3.0, n_points=61, rtol=1e-10, atol=1e-12, **kw)
        assert a.stats["solver"] == name  # Rodas5 is the default
        assert np.abs(a.x - b.x).max() < 1e-8
        assert a.stats["steps_mean"] > 0 and np.isfinite(a.Hd).all() and np.isfinite(a.u).all()


def test_the_cli_offers_every_solver_by_name():
    from pbctune._simulate._simulate import _SOLVERS
    from pbctune._util._options import SOLVER_CHOICES

    assert SOLVER_CHOICES == tuple(sorted(_SOLVERS))


def test_simulate_failures_with_rodas_name_the_cause(pera_s1):
    x0 = np.array([-1.3, 1.2, 1.1, 0, 0, 0])
    with pytest.raises(PbcError, match="reached max_steps=3.*Raise max_steps"):
        pbctune.simulate(pera_s1, x0, 3.0, max_steps=3)
    # finite at x0, but the trajectory runs into |q| > 1.2 where grad U is NaN: the step size collapses
    sysm = pbctune.MechanicalSystem(
        M=lambda q: jnp.eye(1) * 0.5, U=lambda q: 1.2 - jnp.sqrt(1.44 - q[0] ** 2), n=1, q_check=[[0.0], [0.5]]
    )
    cl = pbctune.pid_pbc(sysm, kp=1.0, ki=1.0, q_star=[0.0])
    with pytest.raises(ModelError, match="step size collapsed"):
        pbctune.simulate(cl, [[0.0, 0.1], [1.1, 5.0]], max_steps=5000)


def test_long_steps_fill_every_saved_time_they_pass_and_dtmax_bounds_them():
    ts = jnp.linspace(0.0, 5.0, 1001)
    x0 = jnp.array([[1.0, 2.0]])
    decay = lambda y: -jnp.array([1.0, 3.0]) * y  # noqa: E731
    ys, ns, _, code = jax.jit(lambda x: rosenbrock_solve(decay, x, ts, 1e-4, 1e-7))(x0)
    assert int(code[0]) == SUCCESS and int(ns[0]) < 100  # steps span many of the 1,000 saved intervals
    exact = np.asarray(x0)[0] * np.exp(-np.outer(np.asarray(ts), [1.0, 3.0]))
    assert np.abs(np.asarray(ys)[0] - exact).max() < 1e-4
    _, ns2, _, _ = jax.jit(lambda x: rosenbrock_solve(decay, x, ts, 1e-4, 1e-7, dtmax=0.01))(x0)
    assert int(ns2[0]) >= 500


@_TABS
def test_stability_function_is_l_stable(tab):
    """|R(z)| <= 1 on the closed left half plane and R(z) -> 0 as z -> -inf (one step of x' = lambda x)."""
    rng = np.random.default_rng(5)
    r = 10.0 ** rng.uniform(-3, 6, 400)
    phi = rng.uniform(np.pi / 2, 3 * np.pi / 2, 400)
    z = np.r_[r * np.exp(1j * phi), 1j * 10.0 ** np.linspace(-3, 6, 40), -1e8]
    # a complex lambda = a + ib as the real system [[a, -b], [b, a]], one step of length h = 1
    A = np.stack([np.array([[zz.real, -zz.imag], [zz.imag, zz.real]]) for zz in z])
    Aj = jnp.asarray(A)
    y0 = jnp.tile(jnp.array([1.0, 0.0]), (len(z), 1))
    lin = lambda y: jnp.einsum("bij,bj->bi", Aj, y)  # noqa: E731  (each row its own lambda)
    y1, _, _ = _step(tab, lin, Aj, y0, lin(y0), jnp.ones(len(z)))
    R = np.linalg.norm(np.asarray(y1), axis=1)
    assert np.all(R <= 1.0 + 1e-12), (z[np.argmax(R)], R.max())
    assert R[-1] < 1e-6, R[-1]


def test_saved_times_repeated_at_an_odd_end_are_all_written():
    decay = lambda y: -y  # noqa: E731
    for t_end in (0.3, 0.7, 1.1, 2.9, 10.0 / 3.0):
        ts = jnp.asarray(np.r_[np.linspace(0.0, t_end, 7), [t_end] * 4])
        ys, _, _, code = jax.jit(lambda x, ts=ts: rosenbrock_solve(decay, x, ts, 1e-7, 1e-10))(jnp.ones((2, 1)))
        ys = np.asarray(ys)
        assert np.all(np.asarray(code) == SUCCESS) and np.all(np.isfinite(ys)), t_end
        np.testing.assert_array_equal(ys[:, -5:], np.repeat(ys[:, -1:], 5, axis=1))
        np.testing.assert_allclose(ys[:, -1, 0], np.exp(-t_end), rtol=1e-6)
