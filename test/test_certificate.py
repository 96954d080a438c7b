"""Certificates (Theorem 1, Prop. 3, ERRATA E6-E8): values, identities, soundness against the truth.

The PERA S1-S3 certificates are computed once per module with the default
settings (the issue's acceptance criterion: optimized >= 95 % of the true
local rate over the default region).
"""

from __future__ import annotations

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pbctune as pb
from pbctune._certify._canonical import canonical_form
from pbctune._certify._lyapunov import Lyapunov, LyapunovFamily
from pbctune._certify._pointwise import hessians_at_origin
from pbctune._paper._section5 import PERA_GAIN_SETS, PERA_Q_STAR

JSON_KEYS = [
    "true_local_rate",
    "empirical_rate",
    "paper_rate",
    "corrected_rate",
    "sharp_rate",
    "optimized_rate",
    "epsilon",
    "envelope_constant",
    "region",
    "samples_checked",
    "model_parameters",
]


@pytest.fixture(scope="module")
def pera():
    return pb.models.pera()


@pytest.fixture(scope="module")
def certs(pera):
    out = {}
    for name, g in PERA_GAIN_SETS.items():
        cl = pb.pid_pbc(pera, g["kp"], g["ki"], g["kd"], q_star=PERA_Q_STAR)
        out[name] = pb.certify(cl)
    return out


# ------------------------------------------------------------------ acceptance on PERA
@pytest.mark.parametrize("name", ["S1", "S2", "S3"])
def test_pera_optimized_close_to_truth_and_all_valid_rates_below_it(certs, name):
    c = certs[name]
    tr = c.true_local_rate
    assert c.optimized.rate >= 0.95 * tr
    for rc in (c.corrected, c.sharp, c.optimized):
        assert rc.valid
        assert rc.rate <= tr * (1 + 1e-9), rc.name
    # the paper's and the corrected rates are reported and far smaller (ERRATA E7)
    assert np.isfinite(c.paper.rate) and not c.paper.valid
    assert 0 < c.corrected.rate < 1e-3 * tr
    assert c.corrected.rate < c.sharp.rate < c.optimized.rate
    # the corrected eps respects k1 > 0 (E6) and k1 computed from (6) is positive
    assert c.corrected.epsilon < c.epsilon_k1_max
    assert c.corrected.k1 > 0
    # the empirical decay matches the linearization
    assert abs(c.empirical_rate - tr) < 0.05 * tr
    # envelopes hold on every saved state of the simulated trajectories
    for w in ("sharp", "optimized"):
        assert c.envelope_check[w]["holds"] and c.envelope_check[w]["trajectories"] > 0


def test_pera_true_rate_order(certs):
    r = {k: c.true_local_rate for k, c in certs.items()}
    assert r["S1"] > r["S2"] and r["S1"] > r["S3"]


def test_pera_conditions_and_bounds(certs):
    c = certs["S1"]
    assert all(c.conditions[k]["holds"] for k in ("C1", "C2", "C3"))
    # beta_max includes the Hessian of U_d: K_I + grad^2 U (ERRATA E9), here max K_I = 350 dominates
    assert 349.0 < c.beta_max < 352.0
    assert c.beta_min == 1.0
    assert c.epsilon_range[1] > c.epsilon_k1_max > 0


def test_json_contract(certs):
    d = json.loads(certs["S1"].to_json())
    for k in JSON_KEYS:
        assert k in d, k
    assert d["model_parameters"]["I1"] == pytest.approx(0.03)
    assert d["samples_checked"] == len(certs["S1"].samples) + len(certs["S1"].verify_samples)
    assert "not a valid bound" in d["certificates"]["paper"]["note"]
    s = certs["S1"].summary()
    assert "NOT a bound" in s and "optimized" in s


# ------------------------------------------------------------------ identities
def test_sharp_rate_is_min_of_minus_Sdot_over_2S_on_the_sublevel_set(certs):
    """Recompute the sharp rate from `Lyapunov` (8) on the design samples, independently of the family."""
    c = certs["S2"]
    lyap = Lyapunov(c.canonical, c.sharp.epsilon, "AT")
    X = jnp.asarray(c.samples.x)
    S = np.asarray(jax.jit(jax.vmap(lyap.S))(X))
    Sd = np.asarray(jax.jit(jax.vmap(lyap.Sdot))(X))
    # the level is at most min S over the sampled faces (it is lowered further to min S near each face's
    # quadratic-model minimizer, so that {S <= c} stays inside the box)
    level = c.sharp.level
    assert 0 < level <= S[c.samples.on_boundary].min() * (1 + 1e-12)
    inside = (S < level) & ~c.samples.on_boundary
    assert inside.sum() > 100
    r = (-Sd[inside] / (2 * S[inside])).min()
    assert c.sharp.rate <= r * (1 + 1e-9)
    # and the sharp rate is attained either on the samples or by the exact local limit at x*
    fam = LyapunovFamily(c.canonical, "phi", "AT")
    HH, HC, HHd, HCd = hessians_at_origin(fam)
    HS = HH + c.sharp.epsilon * HC[0]
    HSd = HHd + c.sharp.epsilon * HCd[0]
    import scipy.linalg

    loc = 0.5 * scipy.linalg.eigh(-HSd, HS, eigvals_only=True)[0]
    # ... or, lower still, at a state of the set that the falsifier found (it never raises a rate)
    found = c.falsifier["sharp"]["min_rate_found"]
    attained = min(r, loc) if found is None else min(r, loc, found)
    assert c.sharp.rate == pytest.approx(attained, rel=1e-9)


@pytest.mark.parametrize(
    "kind", ["phi", pytest.param("constant", marks=pytest.mark.slow), pytest.param("ATK", marks=pytest.mark.slow)]
)
def test_local_hessians_equal_autodiff(pera, kind):
    """The exact local quadratic forms (from the linearization) equal 4th-order autodiff of S, Sdot."""
    cl = pb.pid_pbc(pera, [5, 15, 20], [200, 250, 350], [[0.3, 0.1, 0], [0.1, 1, 0], [0, 0, 2]], q_star=PERA_Q_STAR)
    fam = LyapunovFamily(canonical_form(cl), kind)
    fast = hessians_at_origin(fam)
    # 4th-order autodiff through the Cholesky factor, as one compiled program (the family is its argument)
    slow = [np.asarray(h) for h in eqx.filter_jit(lambda f: f.hessians_at_origin())(fam)]
    for a, b in zip(fast, slow):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * max(1.0, np.abs(b).max()))


def test_optimized_certificate_rechecked_independently(certs):
    """Rebuild S from the optimized theta as a constant Phi in `Lyapunov` and recheck on fresh random states."""
    c = certs["S1"]
    theta = np.asarray(c.optimized.theta)
    lyap = Lyapunov(c.canonical, 1.0, theta)
    rng = np.random.default_rng(12345)
    h = c.region.half_widths(3)
    scale = rng.uniform(0.0, 0.6, size=(20000, 1))  # the sublevel set is a thin part of the 6-D box
    xo = np.asarray(c.closed_loop.x_star) + rng.uniform(-1, 1, size=(20000, 6)) * h * scale
    xc = jax.jit(jax.vmap(c.canonical.to_canonical))(jnp.asarray(xo))
    S = np.asarray(jax.jit(jax.vmap(lyap.S))(xc))
    Sd = np.asarray(jax.jit(jax.vmap(lyap.Sdot))(xc))
    # the family's S equals Lyapunov's S for this constant Phi
    np.testing.assert_allclose(c.S(xo[:50], "optimized"), S[:50], rtol=1e-10, atol=1e-14)
    inside = S < c.optimized.level
    assert inside.sum() > 100
    assert np.min(-Sd[inside] / (2 * S[inside])) >= c.optimized.rate * (1 - 1e-6)
    # contains() agrees with the level set
    np.testing.assert_array_equal(c.contains(xo[:200], "optimized"), inside[:200])


def test_envelope_bounds_a_fresh_trajectory(certs):
    c = certs["S3"]
    rng = np.random.default_rng(7)
    h = c.region.half_widths(3)
    xo = np.asarray(c.closed_loop.x_star) + rng.uniform(-1, 1, size=(4000, 6)) * h * rng.uniform(0, 0.6, (4000, 1))
    ok = c.contains(xo)
    S = c.S(xo)
    x0 = xo[np.nonzero(ok)[0][np.argsort(-S[ok])][:3]]  # the largest S inside: near the edge of the set
    assert len(x0) == 3
    sim = pb.simulate(c.closed_loop, x0, 2.0, n_points=401, rtol=1e-10, atol=1e-13)
    for i in range(len(x0)):
        env = c.envelope(sim.t, x0[i])
        assert np.all(sim.error_norm()[i] <= env * (1 + 1e-6) + 1e-12)


# ------------------------------------------------------------------ the paper's (13) is not a bound (E7)
def test_paper_rate_exceeds_truth_where_errata_says():
    """ERRATA E7: PERA S1 with K_I1 = 1 (inertias 0.05, 0.03, 0.01): (13) claims more than the true rate."""
    arm = pb.models.pera(I1=0.05, I2=0.03, I3=0.01)
    cl = pb.pid_pbc(arm, [5, 15, 20], [1, 250, 350], q_star=PERA_Q_STAR)
    c = pb.certify(cl, n_samples=1024, n_boundary=512, n_verify=2048, empirical=False)
    assert c.true_local_rate == pytest.approx(0.201, abs=0.005)
    assert c.paper.rate > c.true_local_rate
    for rc in (c.corrected, c.sharp, c.optimized):
        assert rc.rate <= c.true_local_rate * (1 + 1e-9)


# ------------------------------------------------------------------ conditions and errors
def test_C1_failure_names_condition_and_point():
    pend = pb.models.pendulum()
    mgl = pend.params["m"] * pend.params["g"] * pend.params["l"]
    # at q* = 2.2 rad the gravity stiffness is mgl cos(2.2) < 0: (23) holds with ki = 1.3 |.|, but a 0.6 rad box
    # reaches configurations where U_d is concave
    ki = 1.3 * mgl * abs(np.cos(2.2))
    cl = pb.pid_pbc(pend, [1.0], [ki], q_star=[2.2])
    with pytest.raises(pb.CertificateError, match="C1"):
        pb.certify(cl, pb.Box(q_radius=0.6, p_radius=0.5), n_samples=256, n_boundary=128, empirical=False)


def test_unstable_closed_loop_is_refused():
    pend = pb.models.pendulum()
    cl = pb.pid_pbc(pend, [0.0], [10.0], q_star=[0.5])  # no damping injection: not exponentially stable
    with pytest.raises(pb.CertificateError, match="not locally exponentially stable"):
        pb.certify(cl, n_samples=256, n_boundary=128, empirical=False)


def test_region_type_checked(pera):
    cl = pb.pid_pbc(pera, [5, 15, 20], [200, 250, 350], q_star=PERA_Q_STAR)
    with pytest.raises(TypeError, match="Box or Ball"):
        pb.certify(cl, region=(0.1, 0.5))


# ------------------------------------------------------------------ IDA-PBC (Prop. 3, Section 3.4)
@pytest.mark.parametrize("which", ["iwp", pytest.param("ball_and_beam", marks=pytest.mark.slow)])
def test_ida_pbc_with_natural_damping_is_certified(which):
    from pbctune.models import ball_and_beam, ball_and_beam_ida_pbc, inertia_wheel_pendulum, iwp_ida_pbc

    if which == "iwp":
        cl = iwp_ida_pbc(inertia_wheel_pendulum(damping=[1e-3, 1e-3]))
    else:
        cl = ball_and_beam_ida_pbc(ball_and_beam(damping=[0.2, 0.1]))
    c = pb.certify(cl, n_samples=1024, n_boundary=512, n_verify=2048, empirical=False)
    assert all(c.conditions[k]["holds"] for k in ("C1", "C2", "C3"))
    tr = c.true_local_rate
    for rc in (c.corrected, c.sharp, c.optimized):
        assert 0 < rc.rate <= tr * (1 + 1e-9)
    assert c.optimized.rate > c.sharp.rate


def test_ida_pbc_without_natural_damping_fails_C3():
    from pbctune.models import inertia_wheel_pendulum, iwp_ida_pbc

    cl = iwp_ida_pbc(inertia_wheel_pendulum())
    assert cl.local_rate() > 0  # locally exponentially stable, but Theorem 1 cannot show it: D_d has rank 1
    with pytest.raises(pb.CertificateError, match="C3"):
        pb.certify(cl, n_samples=256, n_boundary=128, empirical=False)


def test_certified_sublevel_set_lies_inside_the_region(certs):
    """The level c is at most min S over the region's faces (dense independent face samples)."""
    c = certs["S3"]
    h = c.region.half_widths(3)
    xs = np.asarray(c.closed_loop.x_star)
    rng = np.random.default_rng(99)
    for w in ("sharp", "optimized"):
        m = np.inf
        for j in range(6):
            for s in (-1.0, 1.0):
                P = rng.uniform(-1, 1, (3000, 6)) * h * rng.uniform(0, 1, (3000, 1))
                P[:, j] = s * h[j]
                m = min(m, float(c.S(xs + P, w).min()))
        assert getattr(c, w).level <= m * (1 + 1e-9), w
