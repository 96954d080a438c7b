r"""The far test with e-slopes: a second chance of the q-split prover (`pbctune._rigorous._split`) for boxes whose
far test fails only because its enclosures over the box forget how ``a``, ``b`` and ``Q`` move together in ``e``.

For a box ``B`` of ``e`` (midpoint ``m``, radius ``r``) and ``p`` in ``[-P, P]``, the far test writes
``V(e, p) = (1, p)^T F(e, p) (1, p)`` with ``F = [[a, b^T/2], [b/2, Q]]``, ``a = V(e, 0)``, ``b = grad_p V(e, 0)``
and ``Q = int_0^1 (1 - t) Hess_pp V(e, t p) dt``, and encloses each entry over the box on its own. By the
mean-value theorem in ``e`` around ``m`` (``d = e - m``, the segment in ``B``),

    F(e, p) = F(m, p) + sum_k d_k X_k,

``X_k`` in ``[[d a/de_k (B x 0), d b/de_k (B x 0)^T / 2], [., (1/2) d/de_k Hess_pp V (B x [-P, P])]]`` and
``F(m, p)`` in ``[[a(m), b(m)^T/2], [., (1/2) Hess_pp V (m x [-P, P])]]``. For a fixed ``(e, p)`` the matrix
``F(e, p) + tau (c - F_S(e, p))`` (``F_S`` the same form of ``S``, ``tau >= 0``) is then a convex combination
of the same expression at the ``2^n`` vertices ``d`` in ``{-r, r}^n`` with the same ``X_k``; so
``-(F(v) + tau (c E_00 - F_S(v)))`` positive semidefinite at every vertex, for every matrix of the interval
enclosures, proves ``V + tau (c - S) <= 0`` on ``B x [-P, P]``, hence ``V <= 0`` where ``S <= c`` (the
S-procedure of the far test). The slopes ``X_k`` are of the size of the first derivatives' variation, so the
vertex matrices keep the co-variation the truth has, which independent intervals lose to first order in ``r``.

Why: along the ball and beam's valley (``q2 ~ 0``, ``|q1|`` of 0.03-0.09) ``Hess_pp V`` is nearly singular
(``[[-3.50, 3.86], [3.86, -4.30]]``, weak eigenvalue -0.014) and its entries move by 0.007-0.015 over a box
0.003 wide, coherently; independent intervals of that width contain matrices with a positive weak eigenvalue,
and the far test failed on 550 of 1,474 boxes at 0.45 of the sharp rate, 530 of which pass here.

The screen runs on the float bounds of the screen's sound enclosures (``E["raw_*"]``); `sloped_arb` re-proves
a leaf in arb from the same enclosures.
"""

from __future__ import annotations

import itertools
import time

import numpy as np

from ._interval_sound import SoundIntervalBackend
from ._psd import psd_scaled, psd_scaled_arb
from ._split_forms import meet, one_p_form
from ._split_refine import _program_bounds_all, is_traced, program

__all__ = ["SLOPE_MAX_N", "slope_balls", "slope_forms", "slope_keys", "sloped_arb", "sloped_screen"]

#: the test runs for ``n`` up to this (``2^n`` vertices; the slopes program has ``n^3`` outputs per function)
SLOPE_MAX_N = 3

#: boxes whose slopes are enclosed between two checks of the screen's deadline (ball and beam: 1.5-2.5 ms each)
SLOPE_CHUNK = 256

#: the slopes' program (2.5 s to trace on the ball and beam) is traced once a screen has this many boxes that
#: pass the first pass: the Pelican's had at most 2 (none of which the test settled), the ball and beam's 68-450
SLOPE_TRACE_MIN = 32


def slope_keys(K: int, n: int) -> dict:
    """The per-box entries of `SplitProver.enclose`'s dict the test fills (NaN until `slope_forms` runs)."""
    E: dict = {"slQ_done": np.zeros(K, bool), "sl_done": np.zeros(K, bool), "bad_sl": np.ones(K, bool)}
    E["sloped"] = np.zeros(K, bool)  # proven with this test (its multiplier: ``E["tau"]``)
    if n > SLOPE_MAX_N:
        return E
    for key, shape in (("slQS", (n, n)), ("slQSd", (n, n)), ("slDS", (n, n, n)), ("slDSd", (n, n, n))):
        E[key] = (np.full((K,) + shape, np.nan), np.full((K,) + shape, np.nan))
    return E


def slope_forms(pr, E: dict, idx, slopes: bool = True) -> None:
    """``Hess_pp`` of ``S`` and ``Sd`` on ``m x [-P, P]`` (met with their enclosures on the box) and, with
    ``slopes``, their ``e`` slopes on ``B x [-P, P]`` (`program` "slopes_pp"), for the boxes ``idx`` (in place,
    once each), by the sound interval arithmetic (`SoundIntervalBackend`): the arb re-proof reads them as they are.
    """
    n = pr.n
    idx = np.asarray(idx)
    if n > SLOPE_MAX_N:
        return
    need = idx[~E["slQ_done"][idx] & ~E["drop"][idx] & ~E["bad"][idx]]
    E["slQ_done"][idx] = True
    if len(need):
        P, m = E["P"][need], E["m"][need]
        (HS, HSd), bad = pr._eval(pr.base.J2, np.hstack([m, -P]), np.hstack([m, P]), SoundIntervalBackend)
        fin = ~np.asarray(bad)
        for key, Hm, raw in (("slQS", HS, "raw_HS"), ("slQSd", HSd, "raw_HSd")):
            # the box's B x [-P, P] (raw row 2) contains m x [-P, P]: the two are met
            q = meet((Hm[0][:, n:, n:], Hm[1][:, n:, n:]), (E[raw][0][need, 2, n:, n:], E[raw][1][need, 2, n:, n:]))
            E[key][0][need], E[key][1][need] = q
            fin &= np.all(np.isfinite(q[0]) & np.isfinite(q[1]), axis=(1, 2))
        E["bad_sl"][need] = ~fin
    if not slopes:
        return
    need = idx[~E["sl_done"][idx] & ~E["bad_sl"][idx]]
    E["sl_done"][idx] = True
    if not len(need):
        return
    P = E["P"][need]
    J = program(pr.base, "slopes_pp", n)
    L, H = np.hstack([E["lo"][need], -P]), np.hstack([E["hi"][need], P])
    for key, v in zip(("slDS", "slDSd"), _program_bounds_all(pr, J, L, H, SoundIntervalBackend, (n, n, n))):
        E[key][0][need], E[key][1][need] = v
        E["bad_sl"][need] |= ~np.all(np.isfinite(v[0]) & np.isfinite(v[1]), axis=(1, 2, 3))


def _vertices(n: int) -> list:
    return list(itertools.product((-1.0, 1.0), repeat=n))


def _parts(E, X: str, idx, n: int, slopes: bool = True) -> tuple:
    """Float bounds of ``a(m)``, ``b(m)``, ``Hess_pp (m x P)`` and the slopes of ``X`` ("S" or "Sd"); without
    ``slopes``, those of ``Hess_pp`` 0 (`sloped_screen`'s first pass: they alone need a program evaluated)."""

    def g(key, *ix):
        return tuple(a[(idx,) + ix] for a in E[key])

    a_m, b_m, Q_m = g("raw_" + X, 1), g("raw_g" + X, 1, slice(n, None)), g("slQ" + X)
    a_k, B_k = g("raw_g" + X, 0, slice(0, n)), g("raw_H" + X, 0, slice(n, None), slice(0, n))
    if not slopes:
        zd = np.zeros(Q_m[0].shape + (n,))
        return a_m, b_m, Q_m, a_k, B_k, (zd, zd)
    return a_m, b_m, Q_m, a_k, B_k, g("slD" + X)


def _scaled_sum(x, s):
    """Float bounds of ``sum_k s_k x_k`` over the last axis (``x`` intervals (lo, hi), ``s`` (K, n) exact)."""
    sh = s.reshape(s.shape[:1] + (1,) * (x[0].ndim - 2) + s.shape[1:])
    p, q = x[0] * sh, x[1] * sh
    return np.sum(np.minimum(p, q), axis=-1), np.sum(np.maximum(p, q), axis=-1)


def _vertex(parts, s, shift: float = 0.0) -> tuple:
    """Float bounds of the (1, p) form at the vertex ``d = s`` (K, n) (value shifted by ``-shift``; screen only)."""
    a_m, b_m, Q_m, a_k, B_k, D = parts
    a, b, Q = _scaled_sum(a_k, s), _scaled_sum(B_k, s), _scaled_sum(D, s)
    a = (a_m[0] - shift + a[0], a_m[1] - shift + a[1])
    b = (b_m[0] + b[0], b_m[1] + b[1])
    Q = (Q_m[0] + Q[0], Q_m[1] + Q[1])
    return one_p_form(a, b, Q, np.arange(len(s)))


def _multipliers(pr, E, a2, k, scale, grid, slopes) -> np.ndarray:
    """Per box of ``k``, the first ``tau = f scale`` (``f`` in ``grid``) with which the test passes at every vertex
    (float screen of the enclosures; without ``slopes``: those of ``Hess_pp`` taken as 0), or NaN."""
    n = pr.n
    pS, pSd = _parts(E, "S", k, n, slopes), _parts(E, "Sd", k, n, slopes)
    pV = tuple(tuple(x + a2 * y for x, y in zip(u, w)) for u, w in zip(pSd, pS))  # interval sums (a2 >= 0)
    r = E["r"][k]
    verts = [np.asarray(v) for v in _vertices(n)]
    # every vertex of every box in one batch (vertex-major): one matrix test per multiplier tried
    Mv = tuple(np.concatenate(x) for x in zip(*(_vertex(pV, v * r) for v in verts)))
    Mc = tuple(np.concatenate(x) for x in zip(*(_vertex(pS, v * r, pr.level) for v in verts)))
    tau = np.full(len(k), np.nan)
    for f in grid:
        todo = np.nonzero(np.isnan(tau))[0]
        if not len(todo):
            break
        rows = (np.arange(len(verts))[:, None] * len(k) + todo[None, :]).ravel()
        t_ = np.tile(f * scale[todo], len(verts))[:, None, None]
        # V + tau (c - S) = Mv - tau Mc at each vertex
        ok = psd_scaled(t_ * Mc[0][rows] - Mv[1][rows], t_ * Mc[1][rows] - Mv[0][rows]).reshape(len(verts), -1)
        tau[todo] = np.where(ok.all(axis=0), f * scale[todo], np.nan)
    return tau


def sloped_screen(pr, E: dict, a2: float, idx, scale, grid, deadline: float = np.inf) -> np.ndarray:
    """Per box of ``idx``, the first multiplier ``tau = f scale`` (``f`` in ``grid``) with which the test passes at
    every vertex (float screen of the enclosures), or NaN. Needs the screen's sound enclosures (``E["raw_*"]``)
    and ``n <= SLOPE_MAX_N``.

    A first pass takes the p-p Hessians on ``m x [-P, P]`` (one evaluation of the Hessians) without their slopes
    (no proof: a filter); only the boxes it passes get those slopes (`slope_forms`, a program ``n`` times
    larger, traced once `SLOPE_TRACE_MIN` boxes of a screen need it) and the test. On the Pelican's 10-s proof 7 of 485 boxes tried passed, and
    tracing and enclosing the slopes of all of them took 2.7 s; a first pass at the midpoint alone passed all
    of them. The slopes are enclosed in chunks of `SLOPE_CHUNK` boxes until ``deadline``; the boxes not reached
    fail."""
    n, idx = pr.n, np.asarray(idx)
    tau = np.full(len(idx), np.nan)
    if n > SLOPE_MAX_N or "raw_S" not in E or not len(idx):
        return tau
    g = np.nonzero(~E["bad"][idx] & ~E["drop"][idx])[0]
    slope_forms(pr, E, idx[g], slopes=False)
    g = g[~E["bad_sl"][idx[g]]]
    g = g[~np.isnan(_multipliers(pr, E, a2, idx[g], scale[g], grid, False))]
    if not len(g) or (not is_traced(pr.base, "slopes_pp", n) and len(g) < SLOPE_TRACE_MIN):
        return tau
    for s in range(0, len(g), SLOPE_CHUNK):
        if time.perf_counter() > deadline:
            break
        slope_forms(pr, E, idx[g[s : s + SLOPE_CHUNK]])
    g = g[E["sl_done"][idx[g]] & ~E["bad_sl"][idx[g]]]
    tau[g] = _multipliers(pr, E, a2, idx[g], scale[g], grid, True)
    return tau


def sloped_arb(D, t: int, A2, C, tau: float) -> bool:
    """The test of leaf ``t`` of `pbctune._rigorous._split_arb.confirm_chunk` proven in arb with the screen's
    multiplier ``tau`` (an exact float), ``A2 = 2 alpha`` and the level ``C`` (arb balls), from the same
    enclosures: ``D.slopes[t]`` (arb balls of ``_parts``'s entries of ``S`` and ``Sd``, in that order) and the
    leaf's radius ``D.r[t]``. Each vertex's matrix is built in ball arithmetic (every product and sum rounded
    outward) and proven negative semidefinite by `psd_scaled_arb`."""
    from flint import arb

    n, half = D.n, D.half
    parts_S, parts_Sd = D.slopes[t]
    ta, c = arb(float(tau)), C
    for v in _vertices(n):
        s = [arb(float(v[j] * D.r[t, j])) for j in range(n)]
        M = np.empty((n + 1, n + 1), dtype=object)
        vals = []
        for a_m, b_m, Q_m, a_k, B_k, Dk in (parts_S, parts_Sd):
            a = a_m + sum((s[j] * a_k[j] for j in range(n)), arb(0))
            b = [b_m[i] + sum((s[j] * B_k[i, j] for j in range(n)), arb(0)) for i in range(n)]
            Q = [[Q_m[i, l] + sum((s[j] * Dk[i, l, j] for j in range(n)), arb(0)) for l in range(n)] for i in range(n)]
            vals.append((a, b, Q))
        (aS, bS, QS), (aD, bD, QD) = vals
        M[0, 0] = aD + A2 * aS - ta * (aS - c)
        for i in range(n):
            M[0, i + 1] = M[i + 1, 0] = half * (bD[i] + A2 * bS[i] - ta * bS[i])
            for l in range(n):
                M[i + 1, l + 1] = half * (QD[i][l] + A2 * QS[i][l] - ta * QS[i][l])
        if not psd_scaled_arb(-M):
            return False
    return True


def slope_balls(E: dict, idx, n: int) -> list:
    """Arb balls of ``_parts``'s entries of ``S`` and ``Sd`` for the leaves ``idx`` (`sloped_arb`'s ``D.slopes``)."""
    from ._arb import to_arb

    out = []
    for j in range(len(idx)):
        k = np.asarray(idx[j : j + 1])
        out.append(tuple(tuple(to_arb(x[0][0], x[1][0]) for x in _parts(E, X, k, n)) for X in ("S", "Sd")))
    return out
