"""Small dense matrix kernels (n x n, n small) written out for JAX.

For very small matrices (n <= 4) unrolled kernels are faster under
`jax.vmap` than LAPACK calls and differentiate cleanly to any order, which
the change of coordinates (36) needs (derivatives of a Cholesky factor of an
inverse). Their graphs grow like n^3 scalar operations per derivative order,
so above n = 4 (6-7 DoF arms) the LAPACK-backed `jax.numpy.linalg` routines are
used: on the UR5 they cut the compile time of the closed loop's Jacobian from
about 150 s to 17 s.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = [
    "mm",
    "sym_eig_min",
    "cholesky_lower",
    "cholesky_upper_reversed",
    "spd_inverse",
    "spd_solve",
    "tri_lower_inverse",
    "sym",
]

_UNROLL_MAX = 4

#: Largest dimension for which `mm` multiplies by broadcasting instead of ``dot_general``.
_BROADCAST_MAX = 16


def mm(a, b):
    """Matrix product ``a @ b`` of small matrices (or matrix-vector), fast under `jax.vmap`.

    Under `jax.vmap` a product of tiny matrices becomes a batched
    ``dot_general``, which XLA's CPU backend runs as one small GEMM per batch
    element; a broadcast multiply and sum fuses with its neighbours into one
    vectorized loop over the batch instead (about 3x faster for 3x3 factors on
    this machine). Above `_BROADCAST_MAX` it is ``a @ b``.
    """
    if a.ndim != 2 or b.ndim not in (1, 2) or max(a.shape + b.shape) > _BROADCAST_MAX:
        return a @ b
    if b.ndim == 1:
        return jnp.sum(a * b[None, :], axis=1)
    return jnp.sum(a[:, :, None] * b[None, :, :], axis=1)


def sym(A):
    """Symmetric part ``(A + A^T) / 2`` (last two axes)."""
    return 0.5 * (A + jnp.swapaxes(A, -1, -2))


def cholesky_lower(N):
    """Lower Cholesky factor ``L`` with ``L L^T = N`` for a small SPD matrix.

    Unrolled for ``n <= 4``; falls back to `jnp.linalg.cholesky` above.
    A matrix that is not positive definite yields NaN (callers check).
    """
    n = N.shape[-1]
    if n > _UNROLL_MAX:
        return jnp.linalg.cholesky(N)
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = N[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        d = jnp.sqrt(s)
        L[j][j] = d
        for i in range(j + 1, n):
            s = N[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s / d
    zero = jnp.zeros((), N.dtype)
    return jnp.stack([jnp.stack([L[i][j] if j <= i else zero for j in range(n)]) for i in range(n)])


def cholesky_upper_reversed(N):
    """Upper triangular ``T`` with positive diagonal and ``T T^T = N``.

    This is the "upper Cholesky factor" of (36): ``T = P chol(P N P) P`` with
    ``P`` the exchange matrix (ERRATA, numerical notes). It is neither
    numpy's ``L`` (``L L^T``) nor the ``R`` of ``R^T R``.
    """
    Nr = N[::-1, ::-1]
    L = cholesky_lower(Nr)
    return L[::-1, ::-1]


def tri_lower_inverse(L):
    """Inverse of a lower triangular matrix by forward substitution (unrolled)."""
    n = L.shape[-1]
    if n > _UNROLL_MAX:
        import jax.scipy.linalg as jsl

        return jsl.solve_triangular(L, jnp.eye(n, dtype=L.dtype), lower=True)
    X = [[None] * n for _ in range(n)]
    zero = jnp.zeros((), L.dtype)
    for j in range(n):
        X[j][j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            s = zero
            for k in range(j, i):
                s = s + L[i, k] * X[k][j]
            X[i][j] = -s / L[i, i]
    return jnp.stack([jnp.stack([X[i][j] if j <= i else zero for j in range(n)]) for i in range(n)])


@jax.custom_jvp
def spd_inverse(N):
    """Inverse of a small symmetric positive definite matrix via Cholesky.

    Its derivative is the identity ``d(N^-1) = -N^-1 dN N^-1`` (a custom JVP)
    rather than the derivative of the factorization: the same value, several
    times cheaper, and so are all higher derivatives (``dM^-1/dq`` in the
    change of coordinates (36), Hessians of ``H``). ``N`` is taken as
    symmetric: only its lower triangle is read, and the derivative is that of
    ``sym(N)^-1``.
    """
    Li = tri_lower_inverse(cholesky_lower(N))
    return mm(Li.T, Li)


@spd_inverse.defjvp
def _spd_inverse_jvp(primals, tangents):
    (N,), (dN,) = primals, tangents
    X = spd_inverse(N)
    return X, -mm(mm(X, sym(dN)), X)


@jax.custom_jvp
def spd_solve(N, b):
    """Solve ``N x = b`` for small SPD ``N`` (``b`` a vector or matrix).

    Its derivative is ``dx = N^-1 (db - dN x)`` (a custom JVP): one product with the
    inverse per tangent, where differentiating ``N^-1 b`` would form ``N^-1 dN N^-1``,
    two matrix products per tangent (``n`` times the work). It is what makes the
    Jacobian of the fast PID-PBC field cheap (``v = M^-1 p``, 2n tangents).
    """
    return mm(spd_inverse(N), b)


@spd_solve.defjvp
def _spd_solve_jvp(primals, tangents):
    (N, b), (dN, db) = primals, tangents
    X = spd_inverse(N)
    x = mm(X, b)
    return x, mm(X, db - mm(sym(dN), x))


def _householder_tridiagonal(A):
    """Diagonal and squared off-diagonal of a tridiagonal matrix orthogonally similar to symmetric ``A``.

    Householder reflections ``A <- H A H`` for columns ``0 .. n-3``, written
    with broadcast products (no ``dot_general``), each a rank-2 update.
    """
    n = A.shape[-1]
    for k in range(n - 2):
        x = A[k + 1 :, k]
        nx = jnp.sqrt(jnp.sum(x * x))
        alpha = -jnp.where(x[0] >= 0, 1.0, -1.0) * nx
        v = jnp.concatenate([jnp.zeros(k + 1, A.dtype), x.at[0].add(-alpha)])
        vv = jnp.sum(v * v)
        beta = jnp.where(vv > 0, 2.0 / jnp.where(vv > 0, vv, 1.0), 0.0)
        p = beta * jnp.sum(A * v[None, :], axis=1)
        w = p - (0.5 * beta * jnp.sum(v * p)) * v
        A = A - v[:, None] * w[None, :] - w[:, None] * v[None, :]
    d = [A[i, i] for i in range(n)]
    e = [A[i + 1, i] for i in range(n - 1)]
    return d, e


#: Largest n for which `sym_eig_min` unrolls its bisection (its graph grows like 54 n scalar steps; above it, a
#: loop of 54 steps: unrolled, n = 14 compiled in 13 s and ran at half of LAPACK's speed, XLA no longer fusing it)
_EIG_UNROLL_MAX = 8

#: Largest n for which `sym_eig_min` uses its own kernel (the Householder reduction is unrolled too); LAPACK above.
_EIG_KERNEL_MAX = 16

#: Bisection steps of `sym_eig_min`: the Gershgorin bracket (at most 4 ||A|| wide) shrinks by 2**-54, to
#: about 2e-16 ||A||, the rounding level of the Householder reduction.
_BISECT_STEPS = 54


def sym_eig_min(A):
    r"""Smallest eigenvalue of a small symmetric matrix, fast under `jax.vmap`.

    Householder reduction to a tridiagonal ``T`` (orthogonally similar, so
    backward stable; ``A`` is first scaled by a power of two to entries below 1, exactly), then
    bisection on the Sturm sequence of ``T - sigma I`` (the method of LAPACK's
    ``dstebz``) from the Gershgorin bracket ``[min_i(d_i - |e_{i-1}| - |e_i|),
    min_i d_i]``, 54 steps (unrolled up to ``n = 8``, a loop above). Each step evaluates the leading
    minors ``p_i = (d_i - sigma) p_{i-1} - e_{i-1}^2 p_{i-2}`` without a
    division (an eigenvalue lies below ``sigma`` iff one of them is ``<= 0``:
    the LDL^T pivots ``p_i / p_{i-1}`` are their ratios); after the scaling
    they stay within ``(3 n)^n``, far from overflow. Agrees with `jax.numpy.linalg.eigvalsh` to about
    ``1e-15 ||A||`` and, batched, is several times faster on a CPU (6x6: 2.6 M matrices/s; 12x12 and 14x14:
    5.6x and 4.6x LAPACK's ``eigvalsh``): the computation is fused elementwise loops over the batch instead
    of one LAPACK call per matrix.

    Parameters
    ----------
    A : array (n, n)
        Symmetric (only its symmetric part is used). Above ``n = 16`` (the states
        of arms of more than 8 joints) LAPACK's ``eigvalsh`` is used, whose compile
        time does not grow with ``n``.

    Returns
    -------
    scalar
        ``lambda_min(A)``. Not differentiable (bisection): use
        `jax.numpy.linalg.eigvalsh` where a derivative is needed.
    """
    n = A.shape[-1]
    A = sym(A)
    if n == 1:
        return A[0, 0]
    if n > _EIG_KERNEL_MAX:
        return jnp.linalg.eigvalsh(A)[0]
    # A scaled by a power of two (exact) to entries below 1 before the reduction, whose norms would under- or
    # overflow beyond 1e+-154 (exponents clipped to +-1000: the factor stays a normal number); then ||T|| <= n
    # and the leading minors of the bisection stay below (3 n)^n
    s = jnp.max(jnp.abs(A))
    _, ex = jnp.frexp(s)
    sc = jnp.ldexp(jnp.ones((), A.dtype), -jnp.clip(ex, -1000, 1000))
    d, e = _householder_tridiagonal(A * sc)
    e2 = [x * x for x in e]
    ae = [jnp.abs(x) for x in e]
    lo, hi = None, None
    for i in range(n):
        r = (ae[i - 1] if i > 0 else 0.0) + (ae[i] if i < n - 1 else 0.0)
        lo = d[i] - r if lo is None else jnp.minimum(lo, d[i] - r)
        hi = d[i] if hi is None else jnp.minimum(hi, d[i])
    assert lo is not None and hi is not None  # n >= 2: the loop ran
    finfo = jnp.finfo(A.dtype)
    lo = lo - 2.0 * finfo.eps * jnp.maximum(jnp.abs(lo), jnp.abs(hi)) - finfo.tiny

    def step(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        # leading minors p_i of T - mid I: an eigenvalue lies below mid iff one of them is <= 0 (their ratios
        # are the LDL^T pivots; Sylvester). Products instead of the pivots' divisions: 1.4x faster in all.
        p2 = jnp.ones_like(mid)
        p1 = d[0] - mid
        neg = p1 <= 0
        for i in range(1, n):
            p1, p2 = (d[i] - mid) * p1 - e2[i - 1] * p2, p1
            neg = neg | (p1 <= 0)
        return jnp.where(neg, lo, mid), jnp.where(neg, mid, hi)

    bracket = (lo, hi)
    if n <= _EIG_UNROLL_MAX:
        for k in range(_BISECT_STEPS):
            bracket = step(k, bracket)
    else:
        bracket = jax.lax.fori_loop(0, _BISECT_STEPS, step, bracket, unroll=6)
    lam = 0.5 * (jnp.asarray(bracket[0]) + jnp.asarray(bracket[1]))
    return jnp.where(s > 0, lam / sc, 0.0 * s)  # the zero matrix: 0 (NaN stays NaN)
