"""Arb re-proof of the leaves of `SplitProver` (issue 10): each leaf's screen test, redone in ball arithmetic.

The float screen only proposes; this module decides. For a leaf it proves in arb: the p bounds
(``A <= Hess_pp S`` with ``A`` positive definite, then the ellipsoid bound), and the leaf's own test (drop,
near or far, see `pbctune._rigorous._split`), every matrix test by a Cholesky factorization with certainly
positive pivots after an exact power-of-two scaling.

The programs (values, gradients, Hessians of ``S`` and ``Sd`` on the leaves) are enclosed by
`SoundIntervalBackend`: numpy intervals with outward rounding whose elementary functions are proven, all
boxes at once; the screen runs on it and keeps them, and they are taken into arb balls for the tests. Measured on PERA S1
(2 cores): whole programs in arb were wider (midpoint-radius products about 0 compound), so that 240 of
the 408 decrease leaves the screen passed failed there and were split again, and a leaf cost about 30 ms.
"""

from __future__ import annotations

import time
from types import SimpleNamespace
from typing import Any

import numpy as np

from ._arb import arb_bounds, to_arb
from ._bnb import _prove_lower
from ._interval_sound import SoundIntervalBackend
from ._jaxpr import evaluate
from ._psd import eig_lower_arb, psd_scaled_arb
from ._split_forms import face_reach
from ._split_refine import centered_hessians, centered_hull
from ._split_slopes import slope_balls, sloped_arb

__all__ = ["confirm_chunk", "screen_enclosures", "LAM_SHARE"]

#: share of the float ``lambda_min(A)`` that arb is asked to prove (the p bounds use the same)
LAM_SHARE = 0.999


def _sym(lo, hi):
    lo2 = np.maximum(lo, np.swapaxes(lo, -1, -2))
    hi2 = np.minimum(hi, np.swapaxes(hi, -1, -2))
    return lo2, hi2


def _lower_matrix(lo, hi):
    """A float symmetric ``A`` (K, m, m) and ``lam`` with every matrix of ``[lo, hi]`` ``>= A`` and ``lambda_min(A) ~ lam``.

    ``A = C - s I``, ``C`` the midpoint and ``s`` slightly above the spectral radius bound of the radius matrix.
    """
    lo, hi = _sym(lo, hi)
    fin = np.all(np.isfinite(lo) & np.isfinite(hi), axis=(-1, -2))
    lo = np.where(fin[..., None, None], lo, 0.0)
    hi = np.where(fin[..., None, None], hi, 0.0)
    C = 0.5 * (lo + hi)
    C = 0.5 * (C + np.swapaxes(C, -1, -2))
    R = np.maximum(hi - C, C - lo)
    x = np.ones(R.shape[:-1])
    for _ in range(8):
        y = np.einsum("...ij,...j->...i", R, x)
        mx = y.max(axis=-1, keepdims=True)
        x = np.maximum(np.where(mx > 0, y / np.where(mx > 0, mx, 1.0), 1.0), 1e-3)
    rho = np.max(np.einsum("...ij,...j->...i", R, x) / x, axis=-1)
    scale = np.abs(C).max(axis=(-1, -2))
    s = 1.001 * rho + 1e-12 * scale + 1e-300
    m = C.shape[-1]
    A = C - s[..., None, None] * np.eye(m)
    lam = np.linalg.eigvalsh(A)[..., 0] if m else np.zeros(len(A))
    return A, np.where(fin, lam, -np.inf)


def _mask_value(hi, free):
    """The diagonal put on fixed coordinates: the sum of the free diagonal's upper bounds (at least 1)."""
    d = np.where(free, np.abs(np.diagonal(hi, axis1=1, axis2=2)), 0.0)
    return np.maximum(np.nan_to_num(d.sum(axis=1), nan=1.0, posinf=1.0), 1.0)


def _meet(a, b):
    """The intersection of two arb enclosures of one number (None if they do not overlap: an invalid box)."""
    if not (a.is_finite() and b.is_finite()):
        return a if a.is_finite() else (b if b.is_finite() else None)
    if not a.overlaps(b):
        return None
    return a.intersection(b)


def _mat(H, row, i0, j0, n):
    return np.array([[H[row, i0 + i, j0 + j] for j in range(n)] for i in range(n)], dtype=object)


def _block_arb(Vee, Vpe, Vpp, half):
    top = np.hstack([half * Vee, half * Vpe.T])
    bot = np.hstack([half * Vpe, half * Vpp])
    return np.vstack([top, bot])


def _one_p_arb(a, b, Cpp, half):
    n = len(b)
    M = np.empty((n + 1, n + 1), dtype=object)
    M[0, 0] = a
    for i in range(n):
        M[0, i + 1] = M[i + 1, 0] = half * b[i]
        for j in range(n):
            M[i + 1, j + 1] = half * Cpp[i, j]
    return M


def _box_lower_arb(s0, babs, lam, h):
    """`_box_lower` in arb: the edge value only where ``|b_i| > lam h_i`` is certain (else the global minimum)."""
    from flint import arb

    out = s0
    for i, b in enumerate(babs):
        hi_ = arb(float(h[i]))
        if bool(b > lam * hi_):
            out = out + arb(0.5) * lam * hi_ * hi_ - b * hi_
        else:
            out = out - b * b / (arb(2) * lam)
    return out


def confirm_chunk(pr, tree, idx, kinds, A2, C, k1_floor, deadline=np.inf):
    """Re-prove the leaves ``idx`` of ``tree`` in arb: ``(ok, k1s, k2s)``; leaves left at ``deadline`` fail."""
    from flint import arb

    n = pr.n
    lo, hi = tree.lo[idx], tree.hi[idx]
    K = len(idx)
    faces = tree.faces
    hp = np.broadcast_to(pr.hp, (K, n))
    if faces:
        p_hat, free = pr._faces_setup(K, tree.E["fj"][idx], tree.E["fs"][idx], tree.E["p_hat"][idx])
        P = hp
    else:
        p_hat, free = pr._faces_setup(K, None, None)
        P = tree.E["P"][idx]
    Ulo, Uhi = np.where(free, -hp, p_hat), np.where(free, hp, p_hat)
    near = kinds == "near"
    m = 0.5 * (lo + hi)
    r = np.nextafter(np.maximum(hi - m, m - lo), np.inf)

    # faces and dropped leaves need S alone: Sd, most of every program's cost in arb (J2: 6x), is not evaluated
    s_only = faces or bool(np.all(kinds == "drop"))

    # the forms around p0 (`_shifted_arb`, few leaves) in arb balls, from the same float enclosures
    def ev(J, L, H, s_alone) -> tuple[list[Any], Any]:
        outs, bad_ = _ev_float(pr, J, L, H, s_alone)
        return [None if o is None else to_arb(*o) for o in outs], bad_

    # S's and Sd's outputs, or S's alone (Sd: None): enclosed by numpy intervals with proven elementary functions
    # (`SoundIntervalBackend`), then taken into arb balls for the leaf's tests. The screen runs on that backend
    # and keeps its enclosures (`keep_raw`), so they are read, not evaluated again (a tree from another
    # backend is evaluated here)
    if "raw_S" in tree.E:  # the screen's own enclosures were sound: nothing to evaluate again
        F = screen_enclosures(tree.E, idx, near, s_only)
    else:
        centered = tree.E["c_done"][idx] if "c_done" in tree.E and not s_only else None
        hulled = tree.E["hull_done"][idx] if "hull_done" in tree.E and not s_only else None
        F = _leaf_enclosures(pr, lo, hi, m, near, p_hat, Ulo, Uhi, P, s_only, centered, hulled)
    S, gS = (to_arb(*_rows(F["S"])), to_arb(*_rows(F["gS"])))
    Sd, gSd = (None, None) if s_only else (to_arb(*_rows(F["Sd"])), to_arb(*_rows(F["gSd"])))
    HS = to_arb(*_rows(F["HS"], 2 if s_only else 4))
    HSd = None if s_only else to_arb(*_rows(F["HSd"]))
    bad = F["bad"]
    shifted = None
    if not s_only:
        sh = np.asarray(tree.E["shifted"][idx]) & (kinds == "far")
        if np.any(sh):  # the far test's forms around p0 (`SplitProver._shift`), for the leaves proven with them
            if "raw_hS" in tree.E and not np.isnan(tree.E["raw_hS"][0][idx[sh]]).any():  # kept by the screen
                shifted, bad_h = _shifted_from_screen(tree.E, idx, sh)
            else:
                shifted, bad_h = _shifted_arb(pr, ev, lo, hi, m, tree.E["ph"][idx], sh)
            bad = bad | bad_h
    slopes: Any = None
    if not s_only and "sloped" in tree.E:  # leaves the screen proved with the far test's e-slopes
        sl = np.asarray(tree.E["sloped"][idx]) & (kinds == "far")
        if np.any(sl):
            slopes = [None] * K
            for j, b in zip(np.nonzero(sl)[0], slope_balls(tree.E, idx[sl], n)):
                slopes[j] = b
            bad = bad | (sl & tree.E["bad_sl"][idx])
    ok = np.zeros(K, bool)
    k1s, k2s = [], []
    half = arb(0.5)
    D = SimpleNamespace(
        S=S,
        Sd=Sd,
        gS=gS,
        gSd=gSd,
        HS=HS,
        HSd=HSd,
        r=r,
        lo=lo,
        hi=hi,
        P=P,
        hp=hp,
        reach=face_reach(p_hat, free, pr.hp) if faces else hp,  # |p - p_hat| over the region: the drop test's range
        free=free,
        K=K,
        n=n,
        faces=faces,
        s_only=s_only,
        half=half,
        tau=None if faces else tree.E.get("tau"),
        shifted=shifted,
        slopes=slopes,
        idx=idx,
    )
    for t in range(K):
        if bad[t]:
            continue
        if time.perf_counter() > deadline:  # a hard deadline: the leaves not reached stay unproven
            break
        res = _leaf(D, t, kinds[t], A2, C, k1_floor)
        if res is None:
            continue
        ok[t] = res[0]
        if res[1] is not None:
            k1s.append(res[1])
            k2s.append(res[2])
    return ok, k1s, k2s


def _ev_float(pr, J, L, H, s_alone):
    """Float bounds ``[(lo, hi), ...]`` of ``J``'s outputs (S's and Sd's, or S's and None) on the rows of ``[L, H]``
    by `SoundIntervalBackend`, and the rows flagged invalid."""
    bk = SoundIntervalBackend(len(L))
    outs = evaluate(J, bk, [bk.from_bounds(L, H), bk.exact(pr.theta)], outputs=[0] if s_alone else None)
    res: list = []
    for o in outs:
        sh = (len(L),) + o.lo.shape[1:]  # an output constant in the box has a batch of 1
        res.append((np.broadcast_to(o.lo, sh), np.broadcast_to(o.hi, sh)))
    return (res + [None]) if s_alone else res, np.asarray(bk.invalid)


def _leaf_enclosures(pr, lo, hi, m, near, p_hat, Ulo, Uhi, P, s_only, centered=None, hulled=None):
    """Per-leaf float bounds (leading axis: the leaf) of what `_leaf` reads: ``S``, ``Sd`` at the box and the
    midpoint (K, 2); their gradients (K, 2, 2n); ``HS`` on the box (near 0: the hull with 0) at ``p_hat``, on
    B x P0, on B x [-P, P], and for the mean-value forms of the p-gradients on the box at ``p_hat`` (K, 4, 2n, 2n;
    faces and drops: B x P0 for the first two, and no others); ``HSd`` on the first, third and fourth (the second
    repeats the first: not read), on the third met with its centered form (`center_pp`) where ``centered``, and
    for near leaves the first's ``e`` columns with their averaged form (`center_hull`) where ``hulled``;
    ``bad`` (K,)."""
    K = len(lo)
    elo = np.where(near[:, None], np.minimum(lo, 0.0), lo)
    ehi = np.where(near[:, None], np.maximum(hi, 0.0), hi)
    Z2 = np.vstack([p_hat, p_hat])
    L01, H01 = np.hstack([np.vstack([lo, m]), Z2]), np.hstack([np.vstack([hi, m]), Z2])
    (S, Sd), b0 = _ev_float(pr, pr.base.J0, L01, H01, s_only)
    (gS, gSd), b1 = _ev_float(pr, pr.base.J1, L01, H01, s_only)
    (HSr, _), b2 = _ev_float(pr, pr.base.J2, np.hstack([lo, Ulo]), np.hstack([hi, Uhi]), True)

    def per_leaf(v, rows):  # (rows * K, ...) -> (K, rows, ...)
        return tuple(np.ascontiguousarray(np.swapaxes(a.reshape((rows, K) + a.shape[1:]), 0, 1)) for a in v)

    out: dict[str, Any] = {"S": per_leaf(S, 2), "gS": per_leaf(gS, 2)}
    if s_only:
        out["HS"] = tuple(np.stack([a, a], axis=1) for a in HSr)
    else:
        ni = np.nonzero(near)[0]  # and the box itself for near leaves (the p-gradients' mean-value forms)
        L2 = np.hstack([np.vstack([elo, lo, lo[ni]]), np.vstack([p_hat, -P, p_hat[ni]])])
        H2 = np.hstack([np.vstack([ehi, hi, hi[ni]]), np.vstack([p_hat, P, p_hat[ni]])])
        (HSb, HSdb), b2b = _ev_float(pr, pr.base.J2, L2, H2, False)

        def box_rows(b):
            out = np.array(b[:K])
            out[ni] = b[2 * K :]
            return out

        HSb, HSdb = tuple(np.array(a) for a in HSb), tuple(np.array(a) for a in HSdb)
        h = np.nonzero(hulled & near & ~b2b[:K])[0] if hulled is not None else np.zeros(0, int)
        if len(h):  # the near blocks on the hull as the screen took them (`center_hull`)
            nat = [tuple(a[h][:, :, : pr.n] for a in v) for v in (HSb, HSdb)]
            for v, c in zip((HSb, HSdb), centered_hull(pr, lo[h], hi[h], nat, SoundIntervalBackend)):
                for a, x in zip(v, c):
                    a[h, :, : pr.n] = x
        if centered is not None and np.any(centered):  # as the screen took it (`center_pp`), from the same rows
            k, pp = np.nonzero(centered)[0], (slice(pr.n, None), slice(pr.n, None))
            H0 = tuple(box_rows(a)[k][(slice(None),) + pp] for a in HSdb)
            nat = tuple(a[K + k][(slice(None),) + pp] for a in HSdb)
            c = centered_hessians(pr, lo[k], hi[k], P[k], H0, nat, SoundIntervalBackend)
            for a, v in zip(HSdb, c):
                a[(K + k,) + pp] = v
        out["Sd"], out["gSd"] = per_leaf(Sd, 2), per_leaf(gSd, 2)
        out["HS"] = tuple(np.stack([b[:K], a, b[K : 2 * K], box_rows(b)], axis=1) for a, b in zip(HSr, HSb))
        out["HSd"] = tuple(np.stack([b[:K], b[:K], b[K : 2 * K], box_rows(b)], axis=1) for b in HSdb)
        b2 = b2 | b2b[:K] | b2b[K : 2 * K] | box_rows(b2b)
    out["bad"] = b0[:K] | b0[K:] | b1[:K] | b1[K:] | b2
    return out


def screen_enclosures(E, idx, near, s_only):
    """`_leaf_enclosures` of the leaves ``idx`` from a sound screen's (`pbctune._rigorous._split_forms.keep_raw`):
    the Hessians' first row is the hull's for near leaves and the box's otherwise (faces and drops: the box's at
    ``p_hat``, and B x P0), the fourth the box's (the p-gradients' mean-value forms: the hull's is wider, and near
    leaves failed arb's p bounds by it); ``bad`` adds the hull's flag where it is read."""
    out: dict[str, Any] = {"S": _take2(E["raw_S"], idx), "gS": _take2(E["raw_gS"], idx)}
    first = np.where(near, 3, 0)

    def hess(v):
        lo, hi = (a[idx] for a in v)
        k = np.arange(len(idx))
        sel = np.stack([first, np.ones_like(first), np.full_like(first, 2), np.zeros_like(first)], axis=1)
        return tuple(a[k[:, None], sel] for a in (lo, hi))

    out["HS"] = hess(E["raw_HS"])
    if not s_only:
        out["Sd"], out["gSd"] = _take2(E["raw_Sd"], idx), _take2(E["raw_gSd"], idx)
        out["HSd"] = hess(E["raw_HSd"])
    out["bad"] = E["bad"][idx] | (near & E["bad_hull"][idx])
    return out


def _take2(v, idx):
    return tuple(a[idx] for a in v)


def _rows(v, rows=None):
    """(K, R, ...) per-leaf bounds -> the (R * K, ...) row layout `_leaf` indexes (``t``, ``K + t``, ``2K + t``)."""
    out = []
    for a in v:
        a = a if rows is None else a[:, :rows]
        out.append(np.swapaxes(a, 0, 1).reshape((-1,) + a.shape[2:]))
    return tuple(out)


def _shifted_from_screen(E, idx, sh):
    """`_shifted_arb`'s rows from the enclosures a sound screen kept (`SplitProver.shift`)."""
    k = np.nonzero(sh)[0]
    rows = idx[k]
    S, Sd, gS, gSd, HS, HSd = (to_arb(*(a[rows] for a in E["raw_h" + key])) for key in _H_KEYS)
    out: list = [None] * len(idx)
    bad = np.zeros(len(idx), bool)
    bad[k] = E["bad_h"][rows]
    for j, t in enumerate(k):
        out[t] = SimpleNamespace(S=S[j], Sd=Sd[j], gS=gS[j], gSd=gSd[j], HS=HS[j : j + 1], HSd=HSd[j : j + 1])
    return out, bad


_H_KEYS = ("S", "Sd", "gS", "gSd", "HS", "HSd")


def _shifted_arb(pr, ev, lo, hi, m, ph, sh):
    """Arb rows ``(S, Sd, grad S, grad Sd, Hess S, Hess Sd)`` at ``p = p0`` for the leaves ``sh`` (None elsewhere)."""
    k = np.nonzero(sh)[0]
    p0 = ph[k]
    Z = np.vstack([p0, p0])
    L, H = np.hstack([np.vstack([lo[k], m[k]]), Z]), np.hstack([np.vstack([hi[k], m[k]]), Z])
    (S, Sd), b0 = ev(pr.base.J0, L, H, False)
    (gS, gSd), b1 = ev(pr.base.J1, L, H, False)
    (HS, HSd), b2 = ev(pr.base.J2, np.hstack([lo[k], p0]), np.hstack([hi[k], p0]), False)
    K, nk = len(lo), len(k)
    out: list = [None] * K
    bad = np.zeros(K, bool)
    bad[k] = b0[:nk] | b0[nk:] | b1[:nk] | b1[nk:] | b2
    for j, t in enumerate(k):
        rows = [j, nk + j]
        out[t] = SimpleNamespace(
            S=S[rows], Sd=Sd[rows], gS=gS[rows], gSd=gSd[rows], HS=HS[j : j + 1], HSd=HSd[j : j + 1]
        )
    return out, bad


def _leaf(D, t, kind, A2, C, k1_floor):
    """One leaf's test in arb: ``(ok, k1, k2)`` (k1, k2 None for dropped leaves), or None if not proven."""
    from flint import arb, arb_mat

    S, Sd, gS, gSd, HS, HSd, r, P, hp, free, K, n, faces = (
        D.S,
        D.Sd,
        D.gS,
        D.gSd,
        D.HS,
        D.HSd,
        D.r,
        D.P,
        D.hp,
        D.free,
        D.K,
        D.n,
        D.faces,
    )
    R = [arb(0, float(x)) for x in r[t]]

    box = 0 if D.s_only else 3 * K  # the rows of the Hessians on the box at p_hat (near leaves: not the hull's)

    def val(v, g, H):  # natural, mean-value and second-order forms (`mv_value`)
        mv = v[K + t] + sum((g[t, j] * R[j] for j in range(n)), arb(0))
        so = v[K + t] + sum((g[K + t, j] * R[j] for j in range(n)), arb(0)) + _quad(H[box + t], R, n)
        out = _meet(v[t], mv)
        return None if out is None else _meet(out, so)

    def pg(g, H) -> list:
        out = []
        for i in range(n):
            if not free[t, i]:
                out.append(arb(0))
                continue
            mv = g[K + t, n + i] + sum((H[box + t, n + i, j] * R[j] for j in range(n)), arb(0))
            out.append(_meet(g[t, n + i], mv))
        return out

    s0, bS = val(S, gS, HS), pg(gS, HS)
    sd0, bSd = (None, []) if D.s_only else (val(Sd, gSd, HSd), pg(gSd, HSd))  # faces and drops: S alone, no Sd
    if s0 is None or (sd0 is None and not D.s_only) or any(x is None for x in [*bS, *bSd]):
        return None
    babs = [arb(abs(x).upper()) for x in bS]
    beta2 = sum((x * x for x in babs), arb(0))
    # A <= every Hess_pp S on B x P0, A positive definite
    dg = arb_bounds(np.array([HS[K + t, n + i, n + i] for i in range(n)], dtype=object))[1]
    mv_ = float(_mask_value(np.diag(dg)[None], free[t][None])[0]) if not free[t].all() else 1.0
    CSreg = np.array(
        [
            [HS[K + t, n + i, n + j] if free[t, i] and free[t, j] else arb(mv_ * (i == j)) for j in range(n)]
            for i in range(n)
        ],
        dtype=object,
    )
    Af, lamf = _lower_matrix(*(x[None] for x in arb_bounds(CSreg)))
    Af, lamf = Af[0], float(lamf[0])
    if not (np.isfinite(lamf) and lamf > 0):
        return None
    lamA = LAM_SHARE * lamf
    Aarb = np.array([[arb(float(Af[i, j])) for j in range(n)] for i in range(n)], dtype=object)
    if not (eig_lower_arb(CSreg - Aarb, 0.0) and eig_lower_arb(Aarb, lamA)):
        return None
    radic = arb(2) * (C - s0) + beta2 / arb(lamA)
    if kind == "drop" or faces:
        return (bool(_box_lower_arb(s0, babs, arb(lamA), D.reach[t]) > C), None, None)
    assert not D.s_only  # a decrease test: Sd was evaluated
    if not (radic.upper() >= 0):  # the p bound's ellipsoid is empty: no point of {S <= c} over B
        return (bool(radic < 0), None, None)
    Ainv = arb_mat([[float(Af[i, j]) for j in range(n)] for i in range(n)]).inv()
    rq = arb(radic.upper())
    p_ok = True
    for i in range(n):
        pb = sum((abs(Ainv[i, j]) * babs[j] for j in range(n)), arb(0)) + (rq * Ainv[i, i]).sqrt()
        # a bound at the region's own (P = h_p) needs no proof
        p_ok = p_ok and (float(P[t, i]) >= float(hp[t, i]) or bool(pb < arb(float(P[t, i]))))
    if not p_ok:
        return None
    CS = _mat(HS, 2 * K + t, n, n, n)
    CV = _mat(HSd, 2 * K + t, n, n, n) + A2 * CS
    if kind == "near":
        return _near_leaf(D, t, CS, CV, A2, k1_floor)
    assert sd0 is not None  # not a face: evaluated and checked above
    around = None
    if D.shifted is not None and D.shifted[t] is not None:  # forms around p0: rows 0 (box) and 1 (midpoint)
        X = D.shifted[t]
        Rr = [arb(0, float(x)) for x in r[t]]
        vals = []
        for v, g, Hm in ((X.S, X.gS, X.HS), (X.Sd, X.gSd, X.HSd)):
            mv = v[1] + sum((g[0, j] * Rr[j] for j in range(n)), arb(0))
            so = v[1] + sum((g[1, j] * Rr[j] for j in range(n)), arb(0)) + _quad(Hm[0], Rr, n)
            mv = _meet(mv, so)
            if mv is None:
                return None
            grads = [
                _meet(g[0, n + i], g[1, n + i] + sum((Hm[0, n + i, j] * Rr[j] for j in range(n)), arb(0)))
                for i in range(n)
            ]
            vals.append((_meet(v[0], mv), grads))
        if any(x is None for x in (vals[0][0], vals[1][0], *vals[0][1], *vals[1][1])):
            return None
        around = (vals[0][0], vals[1][0], vals[0][1], vals[1][1])
    return _far_leaf(D, t, s0, sd0, bS, bSd, beta2, CS, CV, A2, C, k1_floor, around)


def _quad(H, R, n):
    """``d^T H_ee d / 2`` for ``d`` in the balls ``R`` about 0 (the second-order form's remainder)."""
    from flint import arb

    return arb(0.5) * sum((H[i, j] * R[i] * R[j] for i in range(n) for j in range(n)), arb(0))


def _near_leaf(D, t, CS, CV, A2, k1_floor):
    """The near test (quadratic form in (e, p) on the hull with 0) and the envelope, in arb."""

    HS, HSd, n, half = D.HS, D.HSd, D.n, D.half
    Vee = _mat(HSd, t, 0, 0, n) + A2 * _mat(HS, t, 0, 0, n)
    Vpe = _mat(HSd, t, n, 0, n) + A2 * _mat(HS, t, n, 0, n)
    F = _block_arb(Vee, Vpe, CV, half)
    if not psd_scaled_arb(-F):
        return None
    FS = _block_arb(_mat(HS, t, 0, 0, n), _mat(HS, t, n, 0, n), CS, half)
    if not psd_scaled_arb(FS, k1_floor):
        return None
    s1, s2 = _prove_lower(FS), _prove_lower(-FS)  # S >= k1 |z|^2: the best k1 proven, at least the floor
    if s2 is None:
        return None
    return (True, max(s1, float(k1_floor)) if s1 is not None else float(k1_floor), -s2)


def _far_leaf(D, t, s0, sd0, bS, bSd, beta2, CS, CV, A2, C, k1_floor, around=None):
    """The far test ((1, p) form with the S-procedure, or the scalar bound) and the envelope, in arb.

    ``around``: ``(S, Sd, grad_p S, grad_p Sd)`` at ``p0`` (the screen's shifted forms), for the S-procedure in
    ``u = p - p0``; the envelope keeps the forms around ``p = 0``.
    """
    from flint import arb

    lo, hi, P, n, half = D.lo, D.hi, D.P, D.n, D.half
    s0v, sd0v, bSv, bSdv = (s0, sd0, bS, bSd) if around is None else around
    a = sd0v + A2 * s0v
    bV = [bSdv[i] + A2 * bSv[i] for i in range(n)]
    tau = float(D.tau[D.idx[t]]) if D.tau is not None else float("nan")
    far_v = False
    if np.isfinite(tau) and D.slopes is not None and D.slopes[t] is not None:  # the e-slopes' vertex forms
        far_v = sloped_arb(D, t, A2, C, tau)
    elif np.isfinite(tau):  # the screen's multiplier (exact float >= 0)
        Mv = _one_p_arb(a, bV, CV, half) - arb(tau) * _one_p_arb(s0v - C, bSv, CS, half)
        far_v = psd_scaled_arb(-Mv)
    if not far_v and around is None:
        nu = _prove_lower(-(half * CV))
        if nu is not None:
            lmax = max(-nu, 0.0)
            Pa = [arb(float(x)) for x in P[t]]
            scal = a + sum((arb(abs(bV[i]).upper()) * Pa[i] for i in range(n)), arb(0))
            scal = scal + arb(lmax) * sum((x * x for x in Pa), arb(0))
            far_v = bool(scal < 0)
    if not far_v:
        return None
    e2max = sum((arb(max(abs(float(lo[t, j])), abs(float(hi[t, j])))) ** 2 for j in range(n)), arb(0))
    kf = arb(float(k1_floor))
    MS = _one_p_arb(s0 - kf * e2max, bS, CS - arb(2) * kf * np.eye(n, dtype=object), half)
    if not psd_scaled_arb(MS):
        return None

    nuS = _prove_lower(-(half * CS))
    if nuS is None:
        return None
    nu = arb(max(-nuS, 1e-300))
    e2min = sum(
        (
            arb(0) if lo[t, j] <= 0 <= hi[t, j] else arb(min(abs(float(lo[t, j])), abs(float(hi[t, j])))) ** 2
            for j in range(n)
        ),
        arb(0),
    )
    if not (e2min > 0):
        return None
    k2 = ((s0 + beta2 / (arb(4) * nu)) / e2min).upper()
    return (True, float(k1_floor), max(float(arb(k2).upper()), float((arb(2) * nu).upper())))
