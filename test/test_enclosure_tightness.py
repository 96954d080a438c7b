"""Enclosures that do not lose what the program knows: a value times itself is a square, and PID-PBC's U_d
(24) is written so that its enclosure over a box is never below 0 (issue 10: the UR5's faces)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import pbctune as pb
from pbctune._rigorous import ArbBackend, IntervalBackend, MpmathIVBackend, arb_bounds, evaluate, make_closed_jaxpr


@pytest.mark.parametrize("B", [IntervalBackend, ArbBackend, MpmathIVBackend])
def test_a_value_times_itself_is_its_square_and_two_values_are_not(B):
    def f(x):
        a = x[0]  # one value (``x[0] * x[0]`` would take it twice)
        return a * a, a * x[1]

    cj = make_closed_jaxpr(f, jnp.ones(2))
    bk = B(1)
    lo, hi = np.array([[-1.0, -1.0]]), np.array([[2.0, 2.0]])
    sq, prod = evaluate(cj, bk, [bk.from_bounds(lo, hi)])
    (slo, shi), (plo, phi) = (arb_bounds(v) if B is ArbBackend else bk.bounds(v) for v in (sq, prod))
    # x0^2 on [-1, 2] is [0, 4]; arb's hull of 0 and 4 is a ball, whose ends are rounded to its radius's 30 bits
    assert -1e-7 <= slo[0] <= 0.0 and 4.0 <= shi[0] < 4.0 + 1e-7
    assert plo[0] <= -2.0 and phi[0] >= 4.0  # x0 x1: [-2, 4], not a square


@pytest.mark.parametrize("B", [IntervalBackend, ArbBackend, MpmathIVBackend])
def test_a_vector_dotted_with_itself_is_a_sum_of_squares(B):
    def f(x):
        v = x[:2]
        return v @ v, v @ x[1:]  # one operand twice; two different ones

    cj = make_closed_jaxpr(f, jnp.ones(3))
    bk = B(1)
    lo, hi = np.array([[-1.0, -2.0, -1.0]]), np.array([[2.0, 1.0, 2.0]])
    vv, vw = evaluate(cj, bk, [bk.from_bounds(lo, hi)])
    (alo, ahi), (blo, bhi) = (arb_bounds(v) if B is ArbBackend else bk.bounds(v) for v in (vv, vw))
    assert -1e-7 <= alo[0] <= 0.0 and 8.0 <= ahi[0] < 8.0 + 1e-6  # x0^2 + x1^2: [0, 8]
    assert blo[0] <= -6.0  # x0 x1 + x1 x2 is not a square: the plain products' [-4, 2] + [-4, 2] at least


def _loop(ki):
    return pb.pid_pbc(
        pb.models.pera(), kp=[5.0, 15.0, 20.0], ki=ki, q_star=[-1.8, 1.57, 0.78], gravity_compensation=True
    )


def test_pid_Ud_is_the_quadratic_form_24():
    rng = np.random.default_rng(4)
    A = rng.normal(size=(3, 3))
    KI = A @ A.T + 3 * np.eye(3)  # a full symmetric positive definite K_I
    cl = _loop(KI)
    qs = np.asarray(cl.q_star)
    for _ in range(5):
        q = qs + rng.uniform(-1, 1, 3)
        e = q - qs
        np.testing.assert_allclose(float(cl.Ud(jnp.asarray(q))), 0.5 * e @ KI @ e, rtol=1e-13, atol=1e-15)


def test_pid_Ud_enclosure_over_a_box_is_never_below_zero_for_a_diagonal_ki():
    ki = np.array([200.0, 250.0, 350.0])
    cl = _loop(ki)
    qs = np.asarray(cl.q_star)
    cj = make_closed_jaxpr(cl.Ud, jnp.asarray(qs))
    r = 0.3
    for B in (IntervalBackend, ArbBackend):
        bk = B(1)
        (v,) = evaluate(cj, bk, [bk.from_bounds((qs - r)[None], (qs + r)[None])])
        lo, hi = arb_bounds(v) if B is ArbBackend else bk.bounds(v)
        top = 0.5 * ki.sum() * r**2  # the true range is [0, top]
        # the plain form e^T (K_I e) reaches -top; arb's ball hulls of squares round by ~1e-8 relative
        assert -1e-8 * top <= lo[0] <= 0.0 and top <= hi[0] <= top * (1 + 1e-7), (B, lo, hi)
