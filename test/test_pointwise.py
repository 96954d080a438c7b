"""Pointwise certificate quantities: autodiff pipeline vs an independent numpy implementation.

The plain-numpy baseline of ``benchmarks/certify.py`` rebuilds (36)-(37), (9)
and (8) for PERA from the formulas with finite differences; it must agree with
`pbctune.pointwise_rates` to the accuracy of its finite differences.
"""

from __future__ import annotations

import importlib.util
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pbctune as pb
from pbctune._certify._canonical import canonical_form
from pbctune._certify._lyapunov import Lyapunov

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_certify", ROOT / "benchmarks" / "certify.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _states(k, seed=0):
    rng = np.random.default_rng(seed)
    arm = pb.models.pera()
    qq = np.array([-1.8, 1.57, 0.78]) + rng.uniform(-0.1, 0.1, size=(k, 3))
    M = np.asarray(jax.vmap(arm.M)(jnp.asarray(qq)))
    pp = np.einsum("kij,kj->ki", M, rng.uniform(-0.5, 0.5, size=(k, 3)))
    return arm, np.concatenate([qq, pp], axis=1)


def test_pointwise_rates_match_independent_numpy(bench):
    arm, X = _states(2000)
    cl = pb.pid_pbc(arm, bench.KP, bench.KI, q_star=bench.Q_STAR)
    lam, rate = pb.pointwise_rates(cl, X, bench.EPS, chunk=1024)
    lam_np, rate_np = bench.baseline(X, arm.params)
    np.testing.assert_allclose(lam, lam_np, rtol=0, atol=1e-8 * np.abs(lam).max())
    np.testing.assert_allclose(rate, rate_np, rtol=1e-7)


def test_pointwise_rates_match_lyapunov_definitions():
    arm, X = _states(300, seed=1)
    cl = pb.pid_pbc(
        arm, [5, 15, 20], [200, 250, 350], [[0.3, 0.1, 0], [0.1, 1, 0], [0, 0, 2]], q_star=[-1.8, 1.57, 0.78]
    )
    eps = 2e-3
    lam, rate = pb.pointwise_rates(cl, X, eps, chunk=128)
    cf = canonical_form(cl)
    lyap = Lyapunov(cf, eps, "AT")
    # the reference: LAPACK eigenvalues and autodiff Sdot, one jitted program (eager vmap dispatches op by op)
    xc = jax.jit(jax.vmap(cf.to_canonical))(jnp.asarray(X))
    lam2 = np.asarray(jax.jit(jax.vmap(lambda x: jnp.linalg.eigvalsh(lyap.Upsilon_sym(x))[0]))(xc))
    r2 = np.asarray(jax.jit(jax.vmap(lambda x: -lyap.Sdot_autodiff(x) / (2 * lyap.S(x))))(xc))
    np.testing.assert_allclose(lam, lam2, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(rate, r2, rtol=1e-9)
    # canonical input gives the same numbers
    lam3, r3 = pb.pointwise_rates(cl, np.asarray(xc), eps, coordinates="canonical", chunk=128)
    np.testing.assert_allclose(r3, rate, rtol=1e-12)
    with pytest.raises(ValueError, match="coordinates"):
        pb.pointwise_rates(cl, X, eps, coordinates="polar")


def test_pointwise_on_threads_equals_one_thread_and_reports_progress_in_order(monkeypatch):
    """Chunks after the first run on one thread per core: the same numbers, bit for bit, as on one thread."""
    import pbctune._certify._pointwise as pw
    from conftest import pera_loop, random_states

    cl = pera_loop("S1")
    X = random_states(cl, k=1000, radius=0.3, seed=4)
    seen = []
    lam, rate = pb.pointwise_rates(cl, X, 1e-3, chunk=128, progress=lambda d, t: seen.append((d, t)))
    assert pw._workers(7) >= 1 and pw._workers(1) == 1
    monkeypatch.setattr(pw, "_workers", lambda n: 1)
    lam1, rate1 = pb.pointwise_rates(cl, X, 1e-3, chunk=128)
    assert np.array_equal(lam, lam1) and np.array_equal(rate, rate1)
    assert [d for d, _ in seen] == [0, *range(128, 1000, 128), 1000] and all(t == 1000 for _, t in seen)
