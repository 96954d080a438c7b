"""Forms of the q-split prover (`pbctune._rigorous._split`), float bounds: the mean-value enclosures of a
value and of its p-gradient on a box, the quadratic forms' matrices, and the bisection's choice of coordinate."""

from __future__ import annotations

import numpy as np

from ._psd import psd_scaled

__all__ = [
    "WIDTH_WEIGHT",
    "block_form",
    "centered_pp",
    "face_reach",
    "keep_raw",
    "meet",
    "mv_pgrad",
    "mv_value",
    "newton_p",
    "one_p_form",
    "outward_radius",
    "split_score",
]


def _absmax(lo, hi):
    return np.maximum(np.abs(lo), np.abs(hi))


def _intersect(a, b):
    return np.maximum(a[0], b[0]), np.minimum(a[1], b[1])


#: weight of the width (in units of ``h``) against the smear in the choice of the coordinate to bisect
WIDTH_WEIGHT = 0.05


def split_score(w, smear):
    """Per coordinate: the smear (``|d/de_j| r_j`` of the value forms, each scaled to its maximum) plus
    `WIDTH_WEIGHT` times the relative width; the widest coordinate alone where the smear is not finite.

    Bisecting where the mean-value forms lose most splits ill-conditioned valleys (a stiff direction
    next to a flat one) across the stiff direction first, instead of cutting square boxes.
    """
    wn = w / np.maximum(np.max(w, axis=1, keepdims=True), 1e-300)
    if smear is None:
        return wn
    sm = np.where(np.isfinite(smear), smear, 0.0)
    sm = sm / np.maximum(np.max(sm, axis=1, keepdims=True), 1e-300)
    ok = np.all(np.isfinite(smear), axis=1, keepdims=True) & (w > 0)
    return np.where(ok, sm + WIDTH_WEIGHT * wn, wn) * (w > 0)


def mv_value(v, g, r, n, H=None):
    """Rows ``[box; midpoint]`` of a value and its gradient: the natural form meets the mean-value form, and
    with ``H`` (the Hessians on the box, (K, 2n, 2n)) the second-order form ``v(m) + g(m)^T d + d^T H d / 2``.

    The second-order form's width is the value's first-order variation over the box plus a second-order term;
    the mean-value form's adds the enclosure's loss in ``g`` on the box: ball-and-beam boxes of width 0.06 h,
    7.1e-5 against 2.3e-5 (true range 2.0e-5)."""
    K = len(r)
    nat = (v[0][:K], v[1][:K])
    dv = np.sum(_absmax(g[0][:K, :n], g[1][:K, :n]) * r, axis=1)
    out = _intersect(nat, (v[0][K:] - dv, v[1][K:] + dv))
    if H is None:
        return out
    d2 = np.sum(_absmax(g[0][K:, :n], g[1][K:, :n]) * r, axis=1)
    d2 = d2 + 0.5 * np.einsum("ki,kij,kj->k", r, _absmax(H[0][:, :n, :n], H[1][:, :n, :n]), r)
    return _intersect(out, (v[0][K:] - d2, v[1][K:] + d2))


def mv_pgrad(g, H, r, n):
    """``grad_p`` on rows ``[box; midpoint]`` of ``g``, with the box's Hessian ``H``: natural meets mean-value."""
    K = len(r)
    nat = (g[0][:K, n:], g[1][:K, n:])
    dv = np.einsum("kij,kj->ki", _absmax(H[0][:, n:, :n], H[1][:, n:, :n]), r)
    return _intersect(nat, (g[0][K:, n:] - dv, g[1][K:, n:] + dv))


def centered_pp(H0, T, P):
    """``Hess_pp`` on ``B x [-P, P]``, sound: ``H0 + sum_l T_l [-P_l, P_l]``, met with nothing (the caller meets it
    with the natural enclosure).

    ``H0`` (lo, hi) (K, n, n): ``Hess_pp`` on ``B x {0}``; ``T`` (lo, hi) (K, n, n, n): ``d/dp_l Hess_pp`` on
    ``B x [-P, P]`` (last axis ``l``); ``P`` (K, n). Valid by the mean-value theorem in ``p`` along the segment
    from ``(e, 0)`` to ``(e, p)``, which stays in the box. Rounded outward: the sum of ``n`` products is within
    ``gamma_n`` of its value (and ``n`` half subnormal units below the normal range), widened by ``2 n`` units,
    ``n`` subnormal units and one ulp. NaN or infinite ``T``: ``(-inf, inf)``.

    Why: terms of ``Sd`` that cancel exactly (``v^T J v`` with ``J`` skew; the Coriolis part of ``grad_q H^T
    qdot - qdot^T grad_q H``) are enclosed as products of intervals that do not cancel, so the natural
    enclosure over ``[-P, P]`` keeps a width of order ``P`` however small ``B`` is (ball and beam: 0.032
    against a true range of 4e-6 on a box 1e-3 wide); here that width is of order ``|B| P``.
    """
    rad = outward_radius(T, np.abs(P))
    return np.nextafter(H0[0] - rad, -np.inf), np.nextafter(H0[1] + rad, np.inf)


def outward_radius(G, r):
    """Upper bounds of ``sum_l |G_..l| r_l`` over the last axis of the enclosures ``G`` (lo, hi) (K, ..., n), with
    ``r`` (K, n) >= 0: within ``gamma_n`` of the float sum (and ``n`` half subnormal units below the normal
    range), so widened by ``2 n`` units, ``n`` subnormal units and one ulp; infinite where not finite."""
    n = r.shape[1]
    rad = np.einsum("k...l,kl->k...", _absmax(*G), r)
    rad = np.nextafter(rad * (1.0 + 2.0 * (n + 1) * 2.0**-52) + n * 2.0**-1074, np.inf)
    return np.where(np.isfinite(rad), rad, np.inf)


def meet(a, b):
    """The intersection of two enclosures ``(lo, hi)``; where it is empty (one of them unsound), NaN."""
    lo, hi = np.maximum(a[0], b[0]), np.minimum(a[1], b[1])
    empty = lo > hi
    return np.where(empty, np.nan, lo), np.where(empty, np.nan, hi)


def block_form(Vee, Vpe, Vpp, idx):
    """Interval bounds of ``[[Vee/2, Vpe^T/2], [Vpe/2, Vpp/2]]`` for the boxes ``idx``."""
    out = []
    for k in range(2):
        ee, pe, pp = Vee[k][idx], Vpe[k][idx], Vpp[k][idx]
        top = np.concatenate([ee, np.swapaxes(pe, 1, 2)], axis=2)
        bot = np.concatenate([pe, pp], axis=2)
        out.append(0.5 * np.concatenate([top, bot], axis=1))
    return out[0], out[1]


def one_p_form(a, b, Cpp, idx):
    """Interval bounds of ``[[a, b^T/2], [b/2, Cpp/2]]`` for the boxes ``idx``."""
    out = []
    for k in range(2):
        K = len(idx)
        n = Cpp[k].shape[-1]
        M = np.empty((K, n + 1, n + 1))
        M[:, 0, 0] = a[k][idx]
        M[:, 0, 1:] = M[:, 1:, 0] = 0.5 * b[k][idx]
        M[:, 1:, 1:] = 0.5 * Cpp[k][idx]
        out.append(M)
    return out[0], out[1]


def _row_scaled(x):
    """Each row of ``x >= 0`` divided by its maximum (rows of zeros stay zero)."""
    return x / np.maximum(np.max(x, axis=1, keepdims=True), 1e-300)


def _box_lower(s0_lo, babs, lam, h):
    """Lower bound of ``s0 + b^T p + (1/2) lam |p|^2`` over ``|p_i| <= h_i``, ``|b_i| <= babs_i`` (float)."""
    inner = babs <= lam[:, None] * h
    g = np.where(inner, -(babs**2) / (2 * lam[:, None]), 0.5 * lam[:, None] * h**2 - babs * h)
    return s0_lo + np.sum(g, axis=1)


def face_reach(p_hat, free, hp):
    """Bounds on ``|p_i - p_hat_i|`` over ``|p_i| <= h_i`` in the free coordinates (rounded up; 0 elsewhere
    does not matter: the p gradient is 0 there)."""
    return np.where(free, np.nextafter(hp + np.abs(p_hat), np.inf), hp)


def newton_p(g_mid, H_mid, p_hat, free, hp):
    """The minimizer in the free p coordinates of the quadratic model of ``S`` at a box's midpoint: the next
    base point of a face's boxes (`SplitProver.split`); the region's p box clips it, and a failed step keeps ``p_hat``.

    ``S`` is quadratic in ``p`` (``H = p^T M_d^-1 p / 2``, ``C`` linear in ``p``), so the step is that
    minimizer for the midpoint itself, and near the least ``S`` of a face the drop test's enclosures,
    taken around it, lose only to second order in the box's width.
    """
    n = p_hat.shape[1]
    both = free[:, :, None] & free[:, None, :]
    A = np.where(both, H_mid, np.eye(n)[None])
    g = np.where(free, g_mid, 0.0)
    ok = np.all(np.isfinite(A), axis=(1, 2)) & np.all(np.isfinite(g), axis=1)
    A, g = np.where(ok[:, None, None], A, np.eye(n)[None]), np.where(ok[:, None], g, 0.0)
    ok &= np.linalg.eigvalsh(0.5 * (A + np.swapaxes(A, 1, 2)))[:, 0] > 0
    step = np.linalg.solve(np.where(ok[:, None, None], A, np.eye(n)[None]), -g[:, :, None])[:, :, 0]
    nxt = np.clip(p_hat + np.where(ok[:, None] & free, step, 0.0), -hp, hp)
    return np.where(free, nxt, p_hat)


def keep_raw(K, ni, outs, faces) -> dict:
    """The screen's sound enclosures of one `SplitProver.enclose` pass, per box, in the layout the arb re-proof
    reads (`pbctune._rigorous._split_arb.screen_enclosures`): ``raw_S``, ``raw_Sd`` (K, 2: box, midpoint),
    ``raw_gS``, ``raw_gSd`` (K, 2, 2n), ``raw_HS``, ``raw_HSd`` (K, 4, 2n, 2n: the box at ``p_hat``, B x P0,
    B x [-P, P] (filled by `enclose` where needed), the hull with 0 (boxes near 0)); NaN where not enclosed;
    ``raw_h*``: the same at ``p0`` (`SplitProver.shift`).

    ``outs`` are ``enclose``'s ``(S, Sd, gS, gSd, HS, HSd)`` with rows ``[box; midpoint]`` and ``[box; B x P0;
    hull of the near boxes ni]``; faces have ``S``'s alone (and only the first two Hessian rows).
    """
    S, Sd, gS, gSd, HS, HSd = outs

    def rows(a, k):  # an output constant on the boxes has a batch of 1
        return np.broadcast_to(a, (k,) + a.shape[1:])

    def two(v):  # (2K, ...) -> (K, 2, ...)
        v = [rows(a, 2 * K) for a in v]
        return tuple(np.ascontiguousarray(np.stack([a[:K], a[K : 2 * K]], axis=1)) for a in v)

    def four(v):
        out = []
        for a in v:
            a = rows(a, 2 * K + len(ni))
            b = np.full((K, 4) + a.shape[1:], np.nan)
            b[:, 0], b[:, 1] = a[:K], a[K : 2 * K]
            b[ni, 3] = a[2 * K :]
            out.append(b)
        return tuple(out)

    raw = {"raw_S": two(S), "raw_gS": two(gS), "raw_HS": four(HS)}
    if not faces:
        raw.update({"raw_Sd": two(Sd), "raw_gSd": two(gSd), "raw_HSd": four(HSd)})
        # the far test's forms around p0, filled by `SplitProver.shift` where it takes them (rows as above)
        d = gS[0].shape[1]
        for key, shape in (("S", (2,)), ("Sd", (2,)), ("gS", (2, d)), ("gSd", (2, d)), ("HS", (d, d)), ("HSd", (d, d))):
            raw["raw_h" + key] = (np.full((K,) + shape, np.nan), np.full((K,) + shape, np.nan))
    return raw


def tau_search(M, Mc, scale, grid):
    """Per box, the first multiplier ``tau = f scale`` (``f`` in ``grid``) with ``-(M + tau Mc)`` proven PSD
    (the far test's S-procedure, screen only), or NaN."""
    tau = np.full(len(scale), np.nan)
    for f in grid:
        t_ = f * scale
        todo = np.isnan(tau)
        if not np.any(todo):
            break
        lo, hi = M[0] + t_[:, None, None] * Mc[0], M[1] + t_[:, None, None] * Mc[1]
        tau = np.where(todo & psd_scaled(-hi, -lo), t_, tau)
    return tau
