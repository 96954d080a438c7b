"""Uncertain parameters (issue 13): the mismatched loop, its equilibrium, robust certificates, the CLI.

Identities tested:

* the true closed loop of (21) with a nominal ``kappa`` has its equilibrium where
  ``grad U_theta(q) + G K_I (G^T q + kappa_nom) = 0`` (for (35): ``grad U_theta - grad U_nom
  + G K_I G^T (q - q*) = 0``), and the plant, simulated independently of pbctune with the law
  written out by hand, converges there;
* with a degenerate box every robust figure equals the nominal one;
* on a dense grid of the box (not the optimizer's points) no true local rate lies below the
  robust certified rate, and the optimizer's worst is within 1 % of the grid minimum (or below it).
"""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import pbctune
from pbctune import mismatched_loop, pid_pbc
from pbctune.cli import main
from pbctune.models import pendulum, pera

KP, KI, Q_STAR = 1.0, 10.0, 0.5


def _pend_loop(gc=False):
    return pid_pbc(pendulum(), KP, KI, q_star=[Q_STAR], gravity_compensation=gc)


def test_parametric_models_share_compiled_programs_and_report_their_values():
    a, b = pera(), pera(I1=0.05, m2=1.2)
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    assert b.params["I1"] == 0.05 and b.params["m2"] == 1.2 and a.params["I1"] == 0.03
    assert "I1 = 0.05" in b.assumptions[0]
    q = np.array([0.1, 0.7, -0.2])
    # theta as an argument gives the same M and U as the printed formulas of Section 5
    s, c = np.sin(q[1]), np.cos(q[1])
    m11 = 0.05 + 0.016 + 0.006 + 1.2 * 0.16**2 * s**2
    np.testing.assert_allclose(np.asarray(b.M(q))[0], [m11, 0.0, 0.006 * c], rtol=1e-15)
    np.testing.assert_allclose(float(b.U(q)), 1.2 * 0.16 * 9.81 * (1 - c), rtol=1e-15)


@pytest.mark.parametrize("gc", [False, True])
def test_mismatched_equilibrium_solves_its_equation(gc):
    nominal = _pend_loop(gc)
    true = pendulum(m=1.6)
    loop, q_eq = mismatched_loop(nominal, true)
    m, l, g = 1.6, 0.5, 9.81
    kappa = float(np.asarray(nominal.controller.kappa)[0])
    if gc:  # (35): the compensation uses the nominal m = 1
        resid = m * g * l * np.sin(q_eq[0]) - 1.0 * g * l * np.sin(q_eq[0]) + KI * (q_eq[0] - Q_STAR)
    else:  # (21): kappa was computed with the nominal grad U at q*
        resid = m * g * l * np.sin(q_eq[0]) + KI * (q_eq[0] + kappa)
    assert abs(resid) < 1e-12
    assert abs(q_eq[0] - Q_STAR) > 1e-3  # the integral action on y = qdot does not remove the error
    np.testing.assert_allclose(np.asarray(loop.q_star), q_eq, rtol=0, atol=0)
    # the field of the true loop vanishes at its equilibrium
    assert np.abs(np.asarray(loop.field(np.concatenate([q_eq, [0.0]])))).max() < 1e-12


def _simulate_by_hand(m, q0, gc, t=20.0):
    """The pendulum with the true mass ``m`` under the PI law designed for m = 1, written out by hand."""
    l, g, m_nom = 0.5, 9.81, 1.0
    kappa = -Q_STAR - m_nom * g * l * np.sin(Q_STAR) / KI
    inertia = m * l**2

    def f(_, s):
        q, qd = s
        if gc:
            u = m_nom * g * l * np.sin(q) - KP * qd - KI * (q - Q_STAR)
        else:
            u = -KP * qd - KI * (q + kappa)
        return [qd, (u - m * g * l * np.sin(q)) / inertia]

    return solve_ivp(f, (0, t), [q0, 0.0], rtol=1e-11, atol=1e-12).y[0, -1]


@pytest.mark.parametrize("gc", [False, True])
def test_the_true_plant_converges_to_the_predicted_equilibrium(gc):
    _, q_eq = mismatched_loop(_pend_loop(gc), pendulum(m=0.7))
    assert abs(_simulate_by_hand(0.7, Q_STAR + 0.3, gc) - q_eq[0]) < 1e-8


def test_mismatched_loop_at_the_nominal_parameters_is_the_nominal_loop():
    nominal = pid_pbc(pera(), [5, 15, 20], [200, 250, 350], q_star=[-1.8, 1.57, 0.78])
    loop, q_eq = mismatched_loop(nominal, pera())
    np.testing.assert_allclose(q_eq, [-1.8, 1.57, 0.78], rtol=0, atol=1e-14)
    assert abs(pbctune.local_rate(loop) - pbctune.local_rate(nominal)) < 1e-12 * pbctune.local_rate(nominal)


def test_worst_rate_over_a_box_is_the_grid_minimum_or_below():
    nominal = pid_pbc(pera(), [5, 15, 20], [200, 250, 350], q_star=[-1.8, 1.57, 0.78])
    grid = []
    for i2 in np.linspace(0.008, 0.032, 9):
        for i3 in np.linspace(0.003, 0.012, 9):
            grid.append(pbctune.local_rate(mismatched_loop(nominal, pera(I2=i2, I3=i3))[0]))
    from pbctune._certify._robust import _evaluator, _refine
    from pbctune._loop._uncertain import ParameterBox

    box = ParameterBox({"I2": (0.008, 0.032), "I3": (0.003, 0.012)}, {"I2": 0.016, "I3": 0.006})
    at, _ = _evaluator(nominal, box, pera, {k: v for k, v in pera().params.items()})
    starts = sorted((np.array(u) for u in box.vertices()), key=lambda u: at(u).true_local_rate)[:2]
    worst = at(_refine(lambda u: at(u).true_local_rate, starts, 2, 60)).true_local_rate
    assert worst <= min(grid) * 1.01


@pytest.fixture(scope="module")
def robust_pendulum():
    """Robust certificate of the pendulum's PI-PBC over m in [0.7, 1.6] (law (21): q_eq moves with m)."""
    return pbctune.robust_certify(
        _pend_loop(), {"m": (0.7, 1.6)}, builder=pendulum, n_screen=4, max_certified=3, empirical=False
    )


def test_robust_rate_is_below_every_true_rate_of_a_dense_grid(robust_pendulum):
    r = robust_pendulum
    nominal = _pend_loop()
    grid = np.linspace(0.7, 1.6, 41)
    rates = [pbctune.local_rate(mismatched_loop(nominal, pendulum(m=m))[0]) for m in grid]
    errors = [abs(mismatched_loop(nominal, pendulum(m=m))[1][0] - Q_STAR) for m in grid]
    assert 0 < r.certified_rate <= min(rates)
    assert r.worst_true_local_rate <= min(rates) * (1 + 1e-6)
    assert r.worst_steady_state_error >= max(errors) * (1 - 1e-6)
    for p in r.certified:  # each certified point: its own certificate, at its own equilibrium
        assert p.certificate.rate >= r.certified_rate
        np.testing.assert_allclose(np.asarray(p.certificate.closed_loop.q_star), p.q_eq, rtol=0, atol=0)
    d = r.to_dict()
    assert set(d) >= {"parameter_box", "worst_true_local_rate", "worst_parameters", "worst_steady_state_error"}
    assert d["parameter_box"]["m"] == {"lo": 0.7, "hi": 1.6, "nominal": 1.0}


def test_a_false_robust_claim_is_refuted_by_the_grid(robust_pendulum):
    """A rate 1 % above the worst true rate over the box fails at a grid point (the check can fail)."""
    nominal = _pend_loop()
    claim = robust_pendulum.worst_true_local_rate * 1.01
    rates = [pbctune.local_rate(mismatched_loop(nominal, pendulum(m=m))[0]) for m in np.linspace(0.7, 1.6, 41)]
    assert min(rates) < claim


def test_degenerate_box_equals_the_nominal_certificate():
    nominal = _pend_loop()
    msgs = []
    r = pbctune.robust_certify(
        nominal, {"m": (1.0, 1.0)}, builder=pendulum, max_certified=1, empirical=False, progress=msgs.append
    )
    counted = [m for m in msgs if ": 1/1 in" in m or "screen: " in m]
    assert any(m.startswith("robust: certificates at the critical parameter points: 1/1 in") for m in counted), msgs
    assert any(m.startswith("robust: true local rates over the parameter screen:") for m in msgs), msgs
    cert = pbctune.certify(nominal, empirical=False)
    assert abs(r.certified_rate - cert.rate) <= 1e-12 * cert.rate
    assert abs(r.worst_true_local_rate - cert.true_local_rate) <= 1e-12 * cert.true_local_rate
    assert r.worst_steady_state_error <= 1e-14


def test_robust_input_errors():
    nominal = _pend_loop()
    with pytest.raises(pbctune.InputError, match="takes m, l, g, b"):
        pbctune.robust_certify(nominal, {"mass": (1, 2)}, builder=pendulum)
    with pytest.raises(pbctune.InputError, match="lo > hi"):
        pbctune.robust_certify(nominal, {"m": (2, 1)}, builder=pendulum)
    with pytest.raises(pbctune.InputError, match="own equilibrium"):
        pbctune.robust_certify(nominal, {"m": (1, 2)}, builder=pendulum, region=None)


def test_cli_certify_with_a_parameter_range(capsys):
    rc = main(["certify", "--model", "pendulum", "--param", "m=0.7:1.6", "--json", "--no-simulate", "--samples", "512"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert {"true_local_rate", "sharp_rate", "parameter_box", "worst_steady_state_error"} <= set(d)
    assert d["certified_rate"] <= d["worst_true_local_rate"]
    assert d["parameter_box"]["m"]["nominal"] == 1.0
    assert d["model_parameters"]["m"] == pytest.approx(1.0, rel=1e-12)  # the other keys: the nominal certificate


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["certify", "--model", "pendulum", "--param", "mass=1:2"], "has the parameters m, l, g, b"),
        (["certify", "--model", "pendulum", "--param", "m=2:1"], "lo > hi"),
        (["certify", "--model", "pendulum", "--param", "m=a:b"], "neither a number nor a range"),
        (["certify", "--model", "pendulum", "--param", "m"], "NAME=lo:hi"),
        (["certify", "--model", "pera", "--inertia", "0.02:0.05,0.016"], "expected 3 entries"),
        (["certify", "--model", "iwp", "--param", "m=1:2"], "does not apply"),
        (["simulate", "--model", "pendulum", "--param", "m=0.7:1.6"], "supported by pbctune certify"),
        (["certify", "--model", "pendulum", "--param", "m=0.7:1.6", "--prove"], "parameter box"),
    ],
)
def test_cli_refuses_bad_ranges(argv, fragment, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert fragment in err and "Traceback" not in err
