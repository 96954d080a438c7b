"""Adversarial soundness of certificates (property-based, hypothesis).

Over random fully actuated systems (configuration-dependent positive definite
M(q), potentials with gravity-like terms, random PID-PBC gains including
non-diagonal K_P and K_D != 0, random q*):

* no certified rate (corrected, sharp, optimized) exceeds the true local rate;
* trajectories started inside the certified sublevel set satisfy the envelope
  ``||x(t) - x*|| <= sqrt(S(x0)/k1) exp(-alpha t)`` at every saved time;
* every sampled claim (after the falsifier) survives a dense random search of its set
  (no state with ``-Sdot/(2S)`` below the rate, no face state with ``S`` below the level);
* proven claims (issue 10) survive the same search, ``proven_rate <= sampled <= true``,
  and false claims are refuted with a witness re-checked with the package's own formulas
  (a rate above the true rate, a level whose set leaves the region, the paper's (13) above
  the true rate).

A few random *structures* (M, U) are built once each and shared by many
examples: gains and q* are array leaves of the closed loop, so the compiled
certificate programs are reused. The default run draws a handful of
examples; ``pytest -m slow`` runs hundreds.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import pbctune as pb
from pbctune._certify._falsify import _Fn
from pbctune._certify._proof import prove_claim
from pbctune._certify._proof_rate import prove_rate

N_STRUCTURES = 6


@functools.lru_cache(maxsize=None)
def structure(k: int) -> pb.MechanicalSystem:
    """Random 2-DoF system number ``k``: M(q) = M0 + PSD terms varying with q, U with gravity-like terms."""
    rng = np.random.default_rng(1000 + k)
    L0 = rng.normal(size=(2, 2))
    M0 = L0 @ L0.T + 0.2 * np.eye(2)
    v, w = rng.normal(size=2), rng.normal(size=2)
    a, b = rng.uniform(0.05, 0.6, size=2)
    g1, g2 = rng.uniform(-3, 3, size=2)
    c = rng.normal(size=2)
    M0j, vv, ww = jnp.asarray(M0), jnp.outer(v, v), jnp.outer(w, w)

    def M(q):
        return M0j + a * (1 + jnp.sin(q[0] + q[1])) * vv + b * (1 + jnp.cos(q[1])) * ww

    def U(q):
        return g1 * (1 - jnp.cos(q[0])) + g2 * (1 - jnp.cos(q[0] + q[1])) + c @ q

    return pb.MechanicalSystem(M, U, 2, name=f"random{k}", params={"seed": 1000 + k})


def _spd(rng, lo, hi, full):
    if not full:
        return np.diag(rng.uniform(lo, hi, size=2))
    Q, _ = np.linalg.qr(rng.normal(size=(2, 2)))
    return Q @ np.diag(rng.uniform(lo, hi, size=2)) @ Q.T


def _check(k, seed, full, with_kd, n_structures):
    sysm = structure(k % n_structures)
    rng = np.random.default_rng(seed)
    q_star = rng.uniform(-1.0, 1.0, size=2)
    KP = _spd(rng, 0.3, 8.0, full)
    KD = _spd(rng, 0.0, 0.5, full) if with_kd else np.zeros((2, 2))
    # K_I large enough for (23) whatever the potential's curvature at q*
    KI = _spd(rng, 8.0, 60.0, full)
    cl = pb.pid_pbc(sysm, KP, KI, KD, q_star=q_star)
    truth = cl.local_rate()
    region = pb.default_region(cl, q_radius=0.1, v_radius=0.3)
    try:
        cert = pb.certify(cl, region, n_samples=512, n_boundary=256, n_verify=1024, n_traj=3, seed=seed % 1000)
    except pb.CertificateError:
        return None  # refusing to certify is always sound
    for rc in (cert.corrected, cert.sharp, cert.optimized):
        if rc.valid and np.isfinite(rc.rate):
            assert rc.rate <= truth * (1 + 1e-8), (rc.name, rc.rate, truth)
    for w, chk in cert.envelope_check.items():
        assert chk["holds"], (w, chk)
    for rc in (cert.corrected, cert.sharp, cert.optimized):
        if rc.valid and np.isfinite(rc.rate):
            _dense_search(cert, rc, rc.rate, rc.level, seed)
    return cert


def _fn(cert, rc_or_lyap):
    if isinstance(rc_or_lyap, tuple):
        return _Fn(*rc_or_lyap, cert.region)
    rc = rc_or_lyap
    if rc.structure in ("constant", "ATK"):
        return _Fn(cert.families[1], np.asarray(rc.theta).reshape(-1), cert.region)
    return _Fn(cert.families[0], np.atleast_1d(rc.epsilon), cert.region)


def _dense_search(cert, rc, alpha, level, seed, k=20_000):
    """Random states of the region (and of its faces), at several scales: none refutes (rate, level)."""
    fn = _fn(cert, rc)
    h = cert.region.half_widths(cert.canonical.n)
    rng = np.random.default_rng(seed + 7)
    Z = rng.uniform(-1, 1, (k, len(h))) * h * rng.choice([1.0, 0.6, 0.3, 0.1], size=(k, 1))
    S, Sd, _ = fn.batch(Z)
    inside = (S <= level) & (np.max(np.abs(Z) / h, axis=1) > 1e-5)
    assert np.all(S > 0)
    if np.any(inside):
        r = -Sd[inside] / (2 * S[inside])
        assert r.min() >= alpha * (1 - 1e-9), (rc if not isinstance(rc, tuple) else "proof", r.min(), alpha)
    F = rng.uniform(-1, 1, (k // 4, len(h))) * h
    j = rng.integers(0, len(h), size=len(F))
    F[np.arange(len(F)), j] = rng.choice([-1.0, 1.0], size=len(F)) * h[j]
    assert fn.batch(F)[0].min() >= level, "a face state lies in the certified set"


def _proof_checks(cert, budget_s, seed, method="full"):
    """Prove the sharp claim; refute false claims with witnesses (with the prover ``method``)."""
    cl, fam = cert.closed_loop, cert.families[0]
    sharp, truth = cert.sharp, cert.true_local_rate
    pf = prove_rate(cert, "sharp", budget_s=budget_s, seed=seed, method=method)
    if pf.status == "proven":
        assert pf.proven_rate <= sharp.rate * (1 + 1e-12) <= truth * (1 + 1e-8)
        assert pf.level <= sharp.level * (1 + 1e-12) and pf.k1 > 0
        _dense_search(cert, (fam, np.atleast_1d(sharp.epsilon)), pf.proven_rate, pf.level, seed)
    lyap = (fam, np.atleast_1d(sharp.epsilon))
    small = 0.25 * sharp.level  # a set well inside the region: (a) holds, (c) is what is tested
    for alpha in [1.05 * truth] + ([cert.paper.rate] if cert.paper.rate > truth else []):
        L = lyap if alpha != cert.paper.rate else (fam, np.atleast_1d(cert.paper.epsilon))
        lev = small if L is lyap else 1e-3 * sharp.level
        w = prove_claim(cl, L, cert.region, alpha, lev, budget_s=60, seed=seed, method=method)
        assert w.status == "refuted", (method, alpha, w.to_dict())
        _witness_holds(cert, L, w, alpha, lev, "(c)")
    w = prove_claim(cl, lyap, cert.region, 0.5 * sharp.rate, 3.0 * sharp.level, budget_s=60, seed=seed, method=method)
    assert w.status == "refuted", (method, w.to_dict())
    _witness_holds(cert, lyap, w, 0.5 * sharp.rate, 3.0 * sharp.level, "(a)")
    return pf


def _witness_holds(cert, lyap, w, alpha, level, part):
    assert w.witness["part"].startswith(part), w.witness
    z = np.asarray(w.witness["state"]) - np.asarray(cert.closed_loop.x_star)
    S, Sd, _ = _Fn(*lyap, cert.region).batch(z[None])
    assert S[0] <= level * (1 + 1e-12)
    if part == "(c)":
        assert Sd[0] + 2 * alpha * S[0] > 0
    else:
        # on a face of the region, up to the rounding of state = x* + z and back
        assert np.any(np.isclose(np.abs(z), cert.region.half_widths(cert.canonical.n), rtol=1e-12, atol=0))


@pytest.mark.parametrize("k", [0])
def test_soundness_fixed_examples(k):
    cert = _check(k, seed=10 + k, full=True, with_kd=True, n_structures=N_STRUCTURES)
    assert cert is not None and np.isfinite(cert.optimized.rate)
    assert cert.envelope_check  # the envelope was exercised
    assert cert.falsifier["sharp"]["rate_searches"] > 0


def test_soundness_regression_basin_the_samples_miss():
    """Found by the slow job: with 512 design samples the optimized certificate claimed 0.319508 1/s, and a
    state at 0.6 of its level decays at 0.319174. The falsifier's uniform starts find that basin (and a
    deeper one); the dense search inside `_check` attacks what is left."""
    cert = _check(2, 1099128568, True, True, N_STRUCTURES)
    assert cert is not None
    info = cert.falsifier["optimized"]
    assert info["rate_lowered"] and cert.optimized.rate < 0.319174 < info["claimed_rate"]


@pytest.mark.slow
@pytest.mark.parametrize("method", ["full", "split"])
def test_proof_fixed_example_slow(method):
    """The fixed example's sharp claim proven (or inconclusive), false claims refuted (minutes on 2 cores)."""
    cert = _check(0, seed=10, full=True, with_kd=True, n_structures=N_STRUCTURES)
    _proof_checks(cert, budget_s=300, seed=10, method=method)


@pytest.mark.slow
@settings(max_examples=3, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(k=st.just(0), seed=st.integers(0, 2**31 - 1), full=st.booleans(), with_kd=st.booleans())
def test_soundness_random_gains(k, seed, full, with_kd):
    _check(k, seed, full, with_kd, N_STRUCTURES)


@pytest.mark.slow
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(k=st.integers(0, N_STRUCTURES - 1), seed=st.integers(0, 2**31 - 1), full=st.booleans(), with_kd=st.booleans())
def test_soundness_random_systems_slow(k, seed, full, with_kd):
    _check(k, seed, full, with_kd, N_STRUCTURES)


@pytest.mark.slow
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    k=st.integers(0, N_STRUCTURES - 1),
    seed=st.integers(0, 2**31 - 1),
    full=st.booleans(),
    with_kd=st.booleans(),
    method=st.sampled_from(["full", "split"]),
)
def test_proofs_random_systems_slow(k, seed, full, with_kd, method):
    cert = _check(k, seed, full, with_kd, N_STRUCTURES)
    if cert is not None:
        _proof_checks(cert, budget_s=120, seed=seed % 1000, method=method)
