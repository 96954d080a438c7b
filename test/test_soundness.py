"""Adversarial soundness of certificates (property-based, hypothesis).

Over random fully actuated systems (configuration-dependent positive definite
M(q), potentials with gravity-like terms, random PID-PBC gains including
non-diagonal K_P and K_D != 0, random q*):

* no certified rate (corrected, sharp, optimized) exceeds the true local rate;
* trajectories started inside the certified sublevel set satisfy the envelope
  ``||x(t) - x*|| <= sqrt(S(x0)/k1) exp(-alpha t)`` at every saved time.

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
    return cert


@pytest.mark.parametrize("k", [0])
def test_soundness_fixed_examples(k):
    cert = _check(k, seed=10 + k, full=True, with_kd=True, n_structures=N_STRUCTURES)
    assert cert is not None and np.isfinite(cert.optimized.rate)
    assert cert.envelope_check  # the envelope was exercised


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(k=st.just(0), seed=st.integers(0, 2**31 - 1), full=st.booleans(), with_kd=st.booleans())
def test_soundness_random_gains(k, seed, full, with_kd):
    _check(k, seed, full, with_kd, N_STRUCTURES)


@pytest.mark.slow
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(k=st.integers(0, N_STRUCTURES - 1), seed=st.integers(0, 2**31 - 1), full=st.booleans(), with_kd=st.booleans())
def test_soundness_random_systems_slow(k, seed, full, with_kd):
    _check(k, seed, full, with_kd, N_STRUCTURES)
