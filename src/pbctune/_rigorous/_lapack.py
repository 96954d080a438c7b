"""Rules of the jaxpr interpreter for dense linear algebra: ``cholesky`` and ``triangular_solve``.

The models of more than 4 degrees of freedom compute ``M^-1`` and ``M_d^-1`` by
Cholesky factorization and triangular solves. Both rules run the textbook
recurrences in the backend's arithmetic (numpy intervals, arb or mpmath iv), so
each entry encloses the exact result for every matrix of the box; a pivot whose
enclosure reaches 0 or below flags the box invalid (sqrt, division).
"""

from __future__ import annotations

import numpy as np

from ._jaxpr import UnsupportedPrimitiveError, _batch_len, register


def _entry(bk, A, i, j):
    return bk.struct(A, lambda a: a[..., i, j])


def _assemble(ctx, entries, rows, cols, ref_shape):
    """A ``(batch, ..., rows, cols)`` value from ``entries[(i, j)]`` (missing entries are exact zeros)."""
    zero = ctx.lift(np.zeros(ref_shape), len(ref_shape))
    vals = [entries.get((i, j), zero) for i in range(rows) for j in range(cols)]
    b = max(_batch_len(v) for v in vals)

    def f(arrs):
        st = np.stack([np.broadcast_to(a, (b,) + a.shape[1:]) for a in arrs], axis=-1)
        return st.reshape(st.shape[:-1] + (rows, cols))

    return ctx.bk.struct_many(vals, f)


def _cholesky(ctx, eqn, ins):
    """``L`` with ``L L^T = A`` from ``A``'s lower triangle (the primitive's convention), zeros above.

    The Cholesky recurrences in the backend's arithmetic: each entry encloses the
    exact factor of every matrix of the box (a box whose pivot may be <= 0 is flagged invalid).
    """
    shape = eqn.outvars[0].aval.shape
    nd, n = len(shape), int(shape[-1])
    A = ctx.lift(ins[0], nd)
    bk = ctx.bk
    L = {}
    for j in range(n):
        s = _entry(bk, A, j, j)
        for k in range(j):
            s = bk.sub(s, bk.sqr(L[j, k]))
        L[j, j] = bk.sqrt(s)
        for i in range(j + 1, n):
            s = _entry(bk, A, i, j)
            for k in range(j):
                s = bk.sub(s, bk.mul(L[i, k], L[j, k]))
            L[i, j] = bk.div(s, L[j, j])
    return _assemble(ctx, L, n, n, shape[:-2])


def _triangular_solve(ctx, eqn, ins):
    """``X`` with ``op(A) X = B`` (``left_side``) or ``X op(A) = B``: substitution in the backend's arithmetic."""
    prm = eqn.params
    if prm.get("conjugate_a", False) and np.iscomplexobj(np.zeros((), eqn.invars[0].aval.dtype)):
        raise UnsupportedPrimitiveError("triangular_solve of complex matrices is not covered")
    ashape, bshape = eqn.invars[0].aval.shape, eqn.invars[1].aval.shape
    A = ctx.lift(ins[0], len(ashape))
    B = ctx.lift(ins[1], len(bshape))
    bk = ctx.bk
    n = int(ashape[-1])
    left, lower, trans, unit = (bool(prm[k]) for k in ("left_side", "lower", "transpose_a", "unit_diagonal"))

    def T(i, j):  # op(A)_ij
        return _entry(bk, A, j, i) if trans else _entry(bk, A, i, j)

    low = lower != trans  # op(A) is lower triangular
    rows, cols = int(bshape[-2]), int(bshape[-1])
    X = {}
    if left:  # op(A) X = B, column by column
        order = range(n) if low else range(n - 1, -1, -1)
        for c in range(cols):
            for i in order:
                s = _entry(bk, B, i, c)
                for j in range(i) if low else range(i + 1, n):
                    s = bk.sub(s, bk.mul(T(i, j), X[j, c]))
                X[i, c] = s if unit else bk.div(s, T(i, i))
    else:  # X op(A) = B, row by row: x_r op(A) = b_r, i.e. op(A)^T x_r^T = b_r^T
        order = range(n - 1, -1, -1) if low else range(n)
        for r in range(rows):
            for i in order:
                s = _entry(bk, B, r, i)
                for j in range(i + 1, n) if low else range(i):
                    s = bk.sub(s, bk.mul(X[r, j], T(j, i)))
                X[r, i] = s if unit else bk.div(s, T(i, i))
    return _assemble(ctx, X, rows, cols, bshape[:-2])


register("cholesky", _cholesky)
register("triangular_solve", _triangular_solve)
