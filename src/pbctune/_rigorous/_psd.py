"""Lower bounds on the eigenvalues of symmetric interval matrices (positive semidefiniteness tests).

For a symmetric interval matrix ``[A] = [C - R, C + R]`` (midpoint ``C``,
radius ``R >= 0``), every symmetric ``A`` in it is ``C + E`` with
``|E| <= R`` entrywise, hence ``||E||_2 <= rho(R)`` (Perron-Frobenius) and

    lambda_min(A) >= lambda_min(C) - rho(R).

``rho(R) <= max_i (R x)_i / x_i`` for any positive ``x`` (Collatz-Wielandt);
``x`` is a few power-iteration steps on ``R``. The claim ``lambda_min(A) >= s``
for all ``A`` is then proven by a Cholesky factorization of
``C - (rho + s) I`` in arb ball arithmetic whose pivots are all certainly
positive (`eig_lower_arb`). The numpy version (`eig_lower_interval`) is the
fast, vectorized screen that proposes ``s``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "eig_lower_interval",
    "psd_interval",
    "eig_lower_arb",
    "psd_arb",
    "eig_upper_interval",
    "psd_scaled",
    "psd_scaled_arb",
]


def _perron_vector(R, iters=8):
    """Positive approximate Perron vectors of nonnegative symmetric matrices ``R`` (batch, d, d)."""
    d = R.shape[-1]
    x = np.ones(R.shape[:-1])
    for _ in range(iters):
        y = np.einsum("...ij,...j->...i", R, x)
        m = y.max(axis=-1, keepdims=True)
        x = np.where(m > 0, y / np.where(m > 0, m, 1.0), 1.0)
        x = np.maximum(x, 1e-3)
    return x if d else x


def _mid_rad(lo, hi):
    lo = np.maximum(lo, np.swapaxes(lo, -1, -2))  # the true matrix is symmetric: intersect with the transpose
    hi = np.minimum(hi, np.swapaxes(hi, -1, -2))
    C = 0.5 * (lo + hi)
    R = np.nextafter(np.maximum(hi - C, C - lo), np.inf)
    return C, R, np.any(lo > hi, axis=(-1, -2))


def eig_lower_interval(lo, hi):
    """Approximate lower bounds of ``lambda_min`` over symmetric interval matrices (fast screen, float).

    Parameters
    ----------
    lo, hi : ndarray (batch, d, d)

    Returns
    -------
    ndarray (batch,)
        ``lambda_min(C) - rho(R)`` less a relative safety margin; ``-inf``
        where an entry is unbounded. Not rigorous by itself (float
        eigenvalues): confirm with `eig_lower_arb`.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    fin = np.all(np.isfinite(lo) & np.isfinite(hi), axis=(-1, -2))
    lo = np.where(fin[..., None, None], lo, 0.0)
    hi = np.where(fin[..., None, None], hi, 0.0)
    C, R, empty = _mid_rad(lo, hi)
    x = _perron_vector(R)
    rho = np.max(np.einsum("...ij,...j->...i", R, x) / x, axis=-1)
    lam = np.linalg.eigvalsh(C)[..., 0]
    scale = np.abs(C).sum(axis=(-1, -2)) + rho
    out = lam - rho - 1e-12 * scale
    return np.where(fin & ~empty, out, -np.inf)


def eig_upper_interval(lo, hi):
    """Approximate upper bounds of ``lambda_max`` over symmetric interval matrices (fast screen)."""
    return -eig_lower_interval(-np.asarray(hi, float), -np.asarray(lo, float))


def psd_interval(lo, hi, shift=0.0):
    """Fast screen: whether every symmetric matrix in ``[lo, hi]`` appears to have ``lambda_min >= shift``."""
    return eig_lower_interval(lo, hi) >= shift


def _arb_cholesky_positive(Mx):
    """Whether the arb matrix (list of lists) is certainly positive definite: a Cholesky with certain pivots."""
    d = len(Mx)
    L: list[list[Any]] = [[None] * d for _ in range(d)]  # arb entries, each set before it is read
    for j in range(d):
        s = Mx[j][j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        if not (s > 0):
            return False
        r = s.sqrt()
        L[j][j] = r
        for i in range(j + 1, d):
            t = Mx[i][j]
            for k in range(j):
                t = t - L[i][k] * L[j][k]
            L[i][j] = t / r
    return True


def eig_lower_arb(A, s: float) -> bool:
    """Prove ``lambda_min(A) >= s`` for every symmetric ``A`` in a matrix of arb balls.

    Parameters
    ----------
    A : object ndarray (d, d) of ``flint.arb``
        Entry enclosures; ``A_ij`` and ``A_ji`` are intersected (the true matrix is symmetric).
    s : float
        The bound to prove.

    Returns
    -------
    bool
        True only if proven (a Cholesky factorization of ``C - (rho + s) I``
        with certainly positive pivots, ``C`` the ball midpoints and ``rho`` a
        rigorous upper bound on the spectral radius of the radius matrix).
    """
    from flint import arb

    A = np.asarray(A, dtype=object)
    d = A.shape[0]
    if d == 0:
        return True
    C = [[None] * d for _ in range(d)]
    Rf = np.zeros((d, d))
    Ra = [[None] * d for _ in range(d)]
    for i in range(d):
        for j in range(d):
            a, b = A[i, j], A[j, i]
            if not (a.is_finite() and b.is_finite()) or not a.overlaps(b):
                return False
            c = a.intersection(b)
            C[i][j] = c.mid()
            Ra[i][j] = c.rad()
            Rf[i, j] = float(c.rad())
    x = _perron_vector(Rf[None])[0]
    rho = arb(0)
    for i in range(d):
        t = arb(0)
        for j in range(d):
            t = t + Ra[i][j] * arb(float(x[j]))
        rho = rho.max(t / arb(float(x[i])))
    rho = arb(rho.upper())
    shift = rho + arb(float(s))
    Mx = [[C[i][j] - (shift if i == j else 0) for j in range(d)] for i in range(d)]
    return _arb_cholesky_positive(Mx)


def psd_arb(A) -> bool:
    """Prove every symmetric matrix in the arb-ball matrix ``A`` positive definite (hence semidefinite)."""
    return eig_lower_arb(A, 0.0)


def _pow2_scale(d):
    """Powers of two ``s_i ~ |d_i|^(-1/2)`` (exact scalings in float and in arb); 1 where ``d_i`` is 0 or not finite."""
    d = np.abs(np.asarray(d, float))
    ok = np.isfinite(d) & (d > 0)
    return np.where(ok, np.exp2(-np.round(0.5 * np.log2(np.where(ok, d, 1.0)))), 1.0)


def _inverse_root(C):
    """``X = Lambda^(-1/2) Q^T`` with ``X C X^T ~ I`` for the symmetric midpoints ``C`` (batch, d, d), and where it exists.

    Any nonsingular ``X`` makes ``X A X^T`` positive definite exactly when ``A`` is; this one
    whitens the midpoint, so that the radius is measured against ``I`` instead of ``lambda_min(C)``.
    """
    C = 0.5 * (C + np.swapaxes(C, -1, -2))
    w, Q = np.linalg.eigh(C)
    ok = np.all(np.isfinite(w), axis=-1) & (w[..., 0] > 0)
    ws = np.where(ok[..., None], w, 1.0)
    X = np.swapaxes(Q / np.sqrt(ws)[..., None, :], -1, -2)
    return X, ok


def _preconditioned_lower(lo, hi):
    """Screen bound of ``lambda_min`` of ``{X A X^T : A in [lo, hi]}`` with ``X`` the midpoint's inverse root.

    ``X (C + E) X^T = X C X^T + X E X^T`` and ``|X E X^T| <= |X| R |X|^T``: the radius test of
    `eig_lower_interval` on the whitened matrix. Positive where the matrices of ``[lo, hi]`` are proven
    (up to float rounding: a screen) positive definite; ``-inf`` where the midpoint is not.
    """
    fin = np.all(np.isfinite(lo) & np.isfinite(hi), axis=(-1, -2))
    lo = np.where(fin[..., None, None], lo, 0.0)
    hi = np.where(fin[..., None, None], hi, 0.0)
    C, R, empty = _mid_rad(lo, hi)
    X, ok = _inverse_root(C)
    Xa = np.abs(X)
    Cw = X @ C @ np.swapaxes(X, -1, -2)
    Rw = Xa @ R @ np.swapaxes(Xa, -1, -2)
    Cw = 0.5 * (Cw + np.swapaxes(Cw, -1, -2))
    out = eig_lower_interval(Cw - Rw, Cw + Rw) - 1e-9  # the whitened midpoint is I: 1e-9 covers its rounding
    return np.where(fin & ok & ~empty, out, -np.inf)


def psd_scaled(lo, hi, shift=0.0):
    """Screen: every symmetric matrix of ``[lo, hi]`` minus ``shift I`` positive semidefinite, after Jacobi scaling.

    ``M >= 0`` iff ``D M D >= 0`` for a positive diagonal ``D``; scaling by powers of two (the midpoint's diagonal)
    makes the radius test of `eig_lower_interval` work on badly scaled matrices. Where that test fails, the
    scaled matrices are also whitened by their midpoint's inverse root ``X`` (`_preconditioned_lower`): on a
    nearly singular midpoint (a certificate whose ``S`` is ill conditioned) the radius then counts against
    ``X C X^T = I``, not against the small ``lambda_min(C)``. PERA S1's decrease near the equilibrium needs it.
    """
    m = lo.shape[-1]
    lo = lo - shift * np.eye(m)
    hi = hi - shift * np.eye(m)
    s = _pow2_scale(0.5 * (np.diagonal(lo, axis1=-2, axis2=-1) + np.diagonal(hi, axis1=-2, axis2=-1)))
    D = s[..., :, None] * s[..., None, :]
    lo, hi = lo * D, hi * D
    ok = np.array(eig_lower_interval(lo, hi) >= 0)
    retry = ~ok
    if retry.any():  # boolean indexing also selects a single (0-d) matrix
        ok[retry] = _preconditioned_lower(lo[retry], hi[retry]) >= 0
    return ok


def psd_scaled_arb(A, shift: float = 0.0) -> bool:
    """`psd_scaled` proven in arb: the same power-of-two scaling (exact), then, if needed, the whitening.

    The whitening ``X`` is a float matrix (the midpoint's inverse root); ``X A X^T`` is enclosed in arb
    (every product and sum rounded outward), so that proving it positive definite proves ``A`` so. ``X`` is
    nonsingular when it is finite: ``Lambda^(-1/2) Q^T`` with ``Q`` orthogonal in floats, checked below by
    the proof itself (a singular ``X`` would make ``X A X^T`` singular, which the Cholesky cannot pass).
    """
    from flint import arb

    A = np.asarray(A, dtype=object)
    m = A.shape[0]
    if shift:
        A = A - arb(float(shift)) * np.eye(m, dtype=object)
    from ._arb import arb_bounds

    lo, hi = arb_bounds(np.diagonal(A))
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):  # an unbounded diagonal: nothing to prove
        return False
    s = _pow2_scale(0.5 * (lo + hi))
    D = np.array([[arb(float(s[i] * s[j])) for j in range(m)] for i in range(m)], dtype=object)
    AD = A * D
    if eig_lower_arb(AD, 0.0):
        return True
    return _whitened_arb(AD)


def _whitened_arb(A) -> bool:
    """Prove every symmetric matrix of the arb-ball matrix ``A`` positive definite via ``X A X^T``."""
    from flint import arb

    from ._arb import arb_bounds

    m = A.shape[0]
    sym_ok = all(A[i, j].overlaps(A[j, i]) for i in range(m) for j in range(i))
    if not sym_ok or not all(a.is_finite() for a in A.ravel()):
        return False
    As = np.array([[A[i, j].intersection(A[j, i]) for j in range(m)] for i in range(m)], dtype=object)
    lo, hi = arb_bounds(As)
    X, ok = _inverse_root(0.5 * (lo + hi)[None])
    if not (ok[0] and np.all(np.isfinite(X[0]))):
        return False
    Xa = np.array([[arb(float(v)) for v in row] for row in X[0]], dtype=object)
    B = Xa.dot(As).dot(Xa.T)
    return eig_lower_arb(B, 0.0)
