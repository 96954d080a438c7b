"""Small-matrix kernels of `_linalg`: products, the SPD inverse and its custom derivative, lambda_min."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pbctune._util import _linalg as la


def _spd(rng, n, cond=10.0):
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return Q @ np.diag(np.geomspace(1.0, cond, n)) @ Q.T


@pytest.mark.parametrize("shape", [((3, 3), (3, 3)), ((3, 4), (4, 2)), ((5, 5), (5,)), ((20, 20), (20, 3))])
def test_mm_is_the_matrix_product(shape):
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=shape[0]), rng.normal(size=shape[1])
    np.testing.assert_allclose(np.asarray(la.mm(jnp.asarray(a), jnp.asarray(b))), a @ b, rtol=1e-13, atol=1e-13)
    # under vmap too
    A, B = rng.normal(size=(7,) + shape[0]), rng.normal(size=(7,) + shape[1])
    np.testing.assert_allclose(
        np.asarray(jax.vmap(la.mm)(A, B)), np.einsum("kij,kj...->ki...", A, B), rtol=1e-13, atol=1e-13
    )


@pytest.mark.parametrize("n", [1, 3, 4, 6])
def test_spd_inverse_value_and_custom_derivatives(n):
    rng = np.random.default_rng(n)
    N0, dN = _spd(rng, n), rng.normal(size=(n, n))
    dN = dN + dN.T
    X = np.asarray(la.spd_inverse(jnp.asarray(N0)))
    np.testing.assert_allclose(X @ N0, np.eye(n), atol=1e-12)
    f = lambda t: la.spd_inverse(jnp.asarray(N0) + t * jnp.asarray(dN))  # noqa: E731
    g = lambda t: jnp.linalg.inv(jnp.asarray(N0) + t * jnp.asarray(dN))  # noqa: E731
    d1 = np.asarray(jax.jacfwd(f)(0.0))
    np.testing.assert_allclose(d1, np.asarray(jax.jacfwd(g)(0.0)), rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(d1, -X @ dN @ X, rtol=1e-11, atol=1e-12)
    # reverse mode and second order (the custom JVP is itself differentiable)
    np.testing.assert_allclose(np.asarray(jax.jacrev(f)(0.0)), d1, rtol=1e-11, atol=1e-12)
    d2 = np.asarray(jax.jacfwd(jax.jacfwd(f))(0.0))
    np.testing.assert_allclose(d2, 2 * X @ dN @ X @ dN @ X, rtol=1e-10, atol=1e-11)
    # and it matches a central finite difference of the function itself
    h = 1e-6
    fd = (np.asarray(f(h)) - np.asarray(f(-h))) / (2 * h)
    np.testing.assert_allclose(d1, fd, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("n", [1, 3, 6, 7])
def test_spd_solve_value_and_custom_derivatives(n):
    """``dx = N^-1 (db - dN x)`` (the custom JVP) equals autodiff of LAPACK's solve, to second order."""
    rng = np.random.default_rng(10 + n)
    N0, dN = _spd(rng, n), rng.normal(size=(n, n))
    dN = dN + dN.T
    b0, db = rng.normal(size=n), rng.normal(size=n)
    x = np.asarray(la.spd_solve(jnp.asarray(N0), jnp.asarray(b0)))
    np.testing.assert_allclose(N0 @ x, b0, rtol=1e-12, atol=1e-12)
    f = lambda t: la.spd_solve(jnp.asarray(N0) + t * dN, jnp.asarray(b0) + t * db)  # noqa: E731
    g = lambda t: jnp.linalg.solve(jnp.asarray(N0) + t * dN, jnp.asarray(b0) + t * db)  # noqa: E731
    d1 = np.asarray(jax.jacfwd(f)(0.0))
    np.testing.assert_allclose(d1, np.asarray(jax.jacfwd(g)(0.0)), rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(d1, np.linalg.solve(N0, db - dN @ x), rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(np.asarray(jax.jacrev(f)(0.0)), d1, rtol=1e-11, atol=1e-12)
    d2 = np.asarray(jax.jacfwd(jax.jacfwd(f))(0.0))
    np.testing.assert_allclose(d2, np.asarray(jax.jacfwd(jax.jacfwd(g))(0.0)), rtol=1e-10, atol=1e-11)
    # a matrix right-hand side, and the derivative in N alone (b fixed)
    B0 = rng.normal(size=(n, 2))
    fm = lambda t: la.spd_solve(jnp.asarray(N0) + t * dN, jnp.asarray(B0))  # noqa: E731
    gm = lambda t: jnp.linalg.solve(jnp.asarray(N0) + t * dN, jnp.asarray(B0))  # noqa: E731
    np.testing.assert_allclose(np.asarray(jax.jacfwd(fm)(0.0)), np.asarray(jax.jacfwd(gm)(0.0)), rtol=1e-11, atol=1e-12)


def _cases(rng, n):
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    X = rng.normal(size=(400, n, n))
    mats = list(X + np.swapaxes(X, 1, 2))  # random indefinite
    mats += [Q @ np.diag(np.r_[[1.0, 1.0], np.arange(2, n)]) @ Q.T]  # repeated lambda_min
    mats += [Q @ np.diag(np.r_[[1.0, 1.0 + 1e-10], np.arange(2, n)]) @ Q.T]  # tight cluster
    mats += [np.diag(np.arange(n, 0, -1.0))]  # diagonal (already tridiagonal)
    mats += [np.zeros((n, n)), 1e-8 * np.eye(n), -3.0 * np.eye(n), 1e8 * _spd(rng, n, 1e6)]
    T = np.diag(np.full(n, 2.0)) - np.diag(np.ones(n - 1), 1) - np.diag(np.ones(n - 1), -1)
    mats += [T]  # tridiagonal Laplacian
    # extreme norms: the Sturm sequence's leading minors grow like ||A||^n; unscaled, 1e150 would overflow them
    # and 1e-150 underflow them (the kernel scales T by a power of two first)
    mats += [1e150 * (X[0] + X[0].T), 1e-150 * (X[1] + X[1].T), 1e300 * np.eye(n)]
    # beyond 1e+-154 the Householder reduction's norms would under- or overflow unless A is scaled first (1e-290,
    # not smaller: XLA on a CPU flushes subnormal inputs to zero)
    mats += [1e-200 * (X[2] + X[2].T), 1e200 * (X[3] + X[3].T), 1e-290 * (X[4] + X[4].T)]
    return np.asarray(mats)


@pytest.mark.parametrize("n", [2, 3, 6, 8, 9, 12, 14, 16, 20])
def test_sym_eig_min_equals_lapack(n):
    rng = np.random.default_rng(10 + n)
    A = _cases(rng, n)
    lam = np.asarray(jax.jit(jax.vmap(la.sym_eig_min))(jnp.asarray(A)))
    ref = np.linalg.eigvalsh(A)
    scale = np.maximum(np.abs(ref).max(axis=1), 1e-300)
    err = np.abs(lam - ref[:, 0]) / scale
    assert err.max() <= 2e-14, (err.max(), int(err.argmax()))
    assert np.all(np.abs(lam[np.all(A == 0, axis=(1, 2))]) <= 1e-300)


def test_sym_eig_min_small_cases_and_nan():
    assert float(la.sym_eig_min(jnp.array([[-2.5]]))) == -2.5
    np.testing.assert_allclose(float(la.sym_eig_min(jnp.array([[2.0, 1.0], [1.0, 2.0]]))), 1.0, rtol=1e-15)
    # only the symmetric part counts
    np.testing.assert_allclose(float(la.sym_eig_min(jnp.array([[2.0, 3.0], [-1.0, 2.0]]))), 1.0, rtol=1e-15)
    A = np.eye(4)
    A[1, 2] = A[2, 1] = np.nan
    assert np.isnan(float(la.sym_eig_min(jnp.asarray(A))))


def test_reversed_cholesky_is_the_upper_factor_of_36():
    rng = np.random.default_rng(3)
    for n in (2, 3, 6):
        N = _spd(rng, n)
        T = np.asarray(la.cholesky_upper_reversed(jnp.asarray(N)))
        assert np.allclose(np.tril(T, -1), 0.0) and np.all(np.diag(T) > 0)
        np.testing.assert_allclose(T @ T.T, N, rtol=1e-12, atol=1e-12)
