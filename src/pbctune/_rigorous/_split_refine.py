"""Second chances of the q-split prover's tests (`pbctune._rigorous._split`), for the boxes that fail with the
forms `SplitProver.enclose` takes: the far test's forms around the worst momentum ``p0`` (`shift_forms`), and
``Sd``'s p-Hessians on ``B x [-P, P]`` met with their centered form (`center_pp`).

Each is computed once per box, only where the screen asks for it (most boxes pass without), with the screen's
interval arithmetic; where that arithmetic is sound (`SoundIntervalBackend`) the enclosures are kept for the
arb re-proof of the leaves (``E["raw_*"]``, `pbctune._rigorous._split_forms.keep_raw`).
"""

from __future__ import annotations

import time

import numpy as np

from ._interval_sound import SoundIntervalBackend
from ._jaxpr import evaluate, make_closed_jaxpr
from ._split_forms import centered_pp, meet, mv_pgrad, mv_value, outward_radius
from ._subprogram import shared_program, sub_program

__all__ = [
    "center_hull",
    "center_pp",
    "centered_hessians",
    "centered_hull",
    "is_traced",
    "program",
    "shift_forms",
    "third_p_bounds",
]


def shift_forms(pr, E, idx, bk_cls):
    """The far test's forms around ``p0`` instead of ``p = 0`` for the boxes ``idx`` (in place, once each):
    ``E["ph"]``, ``E["s0h"]``, ``E["bSh"]``, ``E["sd0h"]``, ``E["bSdh"]``, ``E["bad_h"]``.

    ``p0`` is the maximizer of the midpoint model of ``Sd`` in ``p`` (clipped to ``[-P, P]``). Where ``Sd``
    is strongly concave in ``p`` and ``grad_p Sd`` varies fast with ``e``, the value and gradient at
    ``p = 0`` are large terms that cancel at the maximum, and their enclosures, each of the width of a
    large term, cannot show it; around ``p0`` the gradient is small and the value is the maximum's.
    Any ``p0`` in ``[-P, P]`` is sound: the expansion holds on the segment to every ``p`` there.
    """
    n = pr.n
    need = np.asarray(idx)[~E["h_done"][idx] & ~E["drop"][idx] & ~E["bad"][idx]]
    E["h_done"][idx] = True
    if not len(need):
        return
    Hm = 0.5 * (E["CSd"][0][need] + E["CSd"][1][need])
    bm = 0.5 * (E["bSd"][0][need] + E["bSd"][1][need])
    fin = np.all(np.isfinite(Hm), axis=(1, 2)) & np.all(np.isfinite(bm), axis=1)
    Hm, bm = np.where(fin[:, None, None], Hm, -np.eye(n)), np.where(fin[:, None], bm, 0.0)
    w, U = np.linalg.eigh(0.5 * (Hm + np.swapaxes(Hm, 1, 2)))
    neg = w < -1e-12 * np.max(np.abs(w), axis=1, keepdims=True)
    inv = np.where(neg, 1.0 / np.where(neg, w, -1.0), 0.0)  # the concave directions only
    p0 = -np.einsum("kij,kj,klj,kl->ki", U, inv, U, bm)
    P = E["P"][need]
    p0 = np.clip(np.where(np.isfinite(p0), p0, 0.0), -P, P)
    E["ph"][need] = p0
    ln, hn = E["lo"][need], E["hi"][need]
    m, r = E["m"][need], E["r"][need]
    L, H = pr._full(np.vstack([ln, m]), np.vstack([hn, m]), np.vstack([p0, p0]), np.vstack([p0, p0]))
    (S, Sd, gS, gSd, HS, HSd), bad = pr._eval_all(L, H, bk_cls)  # one pass; the Hessians of the box rows
    k = len(need)
    HS, HSd = (HS[0][:k], HS[1][:k]), (HSd[0][:k], HSd[1][:k])
    E["bad_h"][need] = bad[:k] | bad[k:] | ~fin
    for key, v in (("s0h", mv_value(S, gS, r, n, HS)), ("sd0h", mv_value(Sd, gSd, r, n, HSd))):
        E[key][0][need], E[key][1][need] = v
    for key, v in (("bSh", mv_pgrad(gS, HS, r, n)), ("bSdh", mv_pgrad(gSd, HSd, r, n))):
        E[key][0][need], E[key][1][need] = v
    if "raw_hS" in E and issubclass(bk_cls, SoundIntervalBackend):  # kept for arb: rows (box, midpoint)
        for key, v in (("S", S), ("Sd", Sd), ("gS", gS), ("gSd", gSd), ("HS", HS), ("HSd", HSd)):
            for b, a in enumerate(v):
                E["raw_h" + key][b][need] = a if key[0] == "H" else np.stack([a[:k], a[k:]], axis=1)


#: the centered form is taken where the natural enclosure of ``Hess_pp Sd`` on ``B x [-P, P]`` is this many times
#: wider than on ``B x {0}`` (its base: no centered form can be narrower); elsewhere it cannot gain (the Pelican's
#: boxes: 1.0-1.1x; the ball and beam's: up to 800x)
WRAP_RATIO = 2.0

#: the slopes' mean-value form in ``e`` (`program` "fourth": ``n^4`` outputs) is used up to this ``n``: per box it
#: costs 3x (n = 1), 6.5x (n = 2) and 42x (n = 3, PERA) an evaluation of the Hessians (measured, 512 boxes)
FOURTH_MAX_N = 2


def program(base, kind: str, n: int):
    """The jaxpr of a higher derivative of ``S`` or ``Sd`` (traced once, cached on ``base``; seconds in
    ``base.trace_s``).

    ``"third"``: ``(z, theta) -> d/dp_l Hess_pp Sd`` (n, n, n), ``p = z[n:]``, the last axis ``l``;
    ``"fourth"``: its derivative in ``e = z[:n]`` (n, n, n, n), the last axis ``e``'s; ``"third_e"``: ``d/de_k``
    of the Hessians' ``e`` columns, ``d^3 S / dz_i de_j de_k`` and the same of ``Sd`` (two outputs, (2n, n, n)
    each, the last axis ``k``); ``"slopes_pp"``: ``d/de_k`` of the p-p blocks of both Hessians, ``d^3 S / dp_i dp_j
    de_k`` and the same of ``Sd`` ((n, n, n) each, the last axis ``k``).

    The third derivatives are traced by forward mode through the flat Hessian program with each common
    subexpression once (`shared_program`), which traces fastest (the ball and beam's third: 1.1 s against 2.2 s
    through the model's code) but runs slowest (0.51 s against 0.34 s on 256 boxes; the same enclosures). Where
    the fourth is needed (many boxes centered), the third is traced again through the model (it then replaces
    the flat one) and the fourth through its shared program: 2.2 s to trace, 1.35 s on 256 boxes, against 2.4 s
    and 2.65 s through the flat third. Traced when a box first
    needs them (`pbctune._certify._proof` counts them as setup).
    """
    key = (kind, n)
    if kind == "third" and ("third via the model", n) in base.higher:  # traced for the fourth: faster to run
        return base.higher[("third via the model", n)]
    if key not in base.higher:
        base.higher[key] = _trace(base, kind, n)
        if kind in _PAIRED:  # the screen's second chances use both: traced together, a bisection step loses its
            program(base, _PAIRED[kind], n)  # time to tracing once
    return base.higher[key]


_PAIRED = {"third": "third_e", "third_e": "third"}


def is_traced(base, kind: str, n: int) -> bool:
    """Whether `program` ``kind`` is traced already (a caller may wait to need it enough before tracing it)."""
    return (kind, n) in base.higher


def _trace(base, kind: str, n: int):
    """`program`'s tracing (seconds added to ``base.trace_s``)."""
    import jax
    import jax.numpy as jnp
    from jax.extend.core import jaxpr_as_fun

    t = time.perf_counter()
    if kind == "third":  # through the flat Hessian program (Sd's part), each common subexpression once
        hess_sd = jaxpr_as_fun(shared_program(sub_program(base.J2, [1])))

        def fn(z, th):
            return jax.jacfwd(lambda p: hess_sd(jnp.concatenate([z[:n], p]), th)[0][n:, n:])(z[n:])

    elif kind == "third_e":
        if "shared J2" not in base.higher:
            base.higher["shared J2"] = shared_program(base.J2)
        hess = jaxpr_as_fun(base.higher["shared J2"])

        def fn(z, th):
            def cols(e):  # the e columns (2n, n) of both Hessians
                return tuple(h[:, :n] for h in hess(jnp.concatenate([e, z[n:]]), th))

            return jax.jacfwd(cols)(z[:n])

    elif kind == "slopes_pp":  # d/de_k of both p-p Hessians (`pbctune._rigorous._split_slopes`), through the model:
        fs = (base.S, base.Sd)  # 3x faster to run than through the flat Hessian program (ball and beam, 512 boxes:
        # 0.75 s against 2.1 s, the same enclosures), 0.9 s slower to trace

        def fn(z, th):
            def pp(e):
                return tuple(jax.jacfwd(jax.grad(lambda p, f=f: f(jnp.concatenate([e, p]), th)))(z[n:]) for f in fs)

            return jax.jacfwd(pp)(z[:n])

    elif kind == "third via the model":
        Sd = base.Sd

        def fn(z, th):
            return jax.jacfwd(jax.jacfwd(jax.grad(lambda p: Sd(jnp.concatenate([z[:n], p]), th))))(z[n:])

    else:  # the fourth, through the flat program of the third via the model, shared
        third = program(base, "third via the model", n)
        t = time.perf_counter()  # (the third's own tracing is counted once)
        third_fn = jaxpr_as_fun(shared_program(third))

        def fn(z, th):
            return jax.jacfwd(lambda e: third_fn(jnp.concatenate([e, z[n:]]), th)[0])(z[:n])

    out = make_closed_jaxpr(fn, jnp.zeros(base.d), jnp.asarray(base.theta))
    base.trace_s += time.perf_counter() - t
    return out


def _program_bounds_all(pr, J, L, H, bk_cls, shape) -> list:
    """Float bounds ``[(lo, hi), ...]`` of each output of ``J`` (each of ``shape`` per box) on the boxes
    ``[L, H]``, NaN on the rows the arithmetic flagged invalid."""
    bk = bk_cls(len(L))
    outs = evaluate(J, bk, [bk.from_bounds(L, H), bk.exact(pr.theta)])
    bad = np.asarray(bk.invalid).reshape((-1,) + (1,) * len(shape))
    return [
        tuple(np.where(bad, np.nan, np.broadcast_to(np.asarray(a, float), (len(L),) + shape)) for a in bk.bounds(T))
        for T in outs
    ]


def _program_bounds(pr, J, L, H, bk_cls, shape) -> tuple:
    """`_program_bounds_all` of a program with one output."""
    return _program_bounds_all(pr, J, L, H, bk_cls, shape)[0]


def third_p_bounds(pr, L, H, bk_cls, fourth=False):
    """Float bounds (lo, hi) (K, n, n, n) of ``d/dp_l Hess_pp Sd`` on the boxes ``[L, H]`` (K, 2n), NaN where the
    arithmetic flagged a row invalid (then the centered form is not used there); sound where ``bk_cls`` is.

    ``fourth`` (a mask (K,), or True for all): met with their mean-value form in ``e`` around the boxes'
    midpoints, with the slopes of ``program(..., "fourth")`` on the box. The slopes' own natural enclosure keeps
    the same first-order loss in ``e`` (ball and beam: 0.07 on a box 1e-3 wide, true range below 1e-5); the
    mean-value form's is 3e-5 there.
    """
    n = pr.n
    T = _program_bounds(pr, program(pr.base, "third", n), L, H, bk_cls, (n, n, n))
    k = np.nonzero(np.broadcast_to(np.asarray(fourth, bool), (len(L),)))[0]
    if not len(k):
        return T
    L, H = L[k], H[k]
    m = 0.5 * (L[:, :n] + H[:, :n])
    r = np.nextafter(np.maximum(H[:, :n] - m, m - L[:, :n]), np.inf)
    Tm = _program_bounds(
        pr, program(pr.base, "third", n), np.hstack([m, L[:, n:]]), np.hstack([m, H[:, n:]]), bk_cls, (n, n, n)
    )
    F4 = _program_bounds(pr, program(pr.base, "fourth", n), L, H, bk_cls, (n, n, n, n))
    rad = outward_radius(F4, r)
    mv = meet((T[0][k], T[1][k]), (np.nextafter(Tm[0] - rad, -np.inf), np.nextafter(Tm[1] + rad, np.inf)))
    out = (T[0].copy(), T[1].copy())
    out[0][k], out[1][k] = mv
    return out


def _radius(v):
    return np.max(0.5 * (v[1] - v[0]), axis=(-1, -2))


def centered_hessians(pr, lo, hi, P, H0, nat, bk_cls):
    """``Hess_pp Sd`` on ``B x [-P, P]`` (K, n, n): ``nat`` (its natural enclosure) met with the centered form
    around ``B x {0}`` (base ``H0``) where ``nat`` is `WRAP_RATIO` times wider than the base; the slopes'
    mean-value form in ``e`` where the first try is still that much wider (``n <= FOURTH_MAX_N``). The screen
    (`center_pp`) and the arb re-proof's fallback evaluation take it from here, so they agree."""
    n = pr.n
    base_rad = _radius(H0)
    k = np.nonzero(_radius(nat) > WRAP_RATIO * base_rad)[0]
    out = (np.array(nat[0]), np.array(nat[1]))
    if not len(k):
        return out
    Pk, H0k = P[k], (H0[0][k], H0[1][k])
    L, H = np.hstack([lo[k], -Pk]), np.hstack([hi[k], Pk])
    c = meet(centered_pp(H0k, third_p_bounds(pr, L, H, bk_cls), Pk), (out[0][k], out[1][k]))
    more = (_radius(c) > WRAP_RATIO * base_rad[k]) if n <= FOURTH_MAX_N else np.zeros(len(k), bool)
    if more.any():
        j = np.nonzero(more)[0]
        T4 = third_p_bounds(pr, L[j], H[j], bk_cls, True)
        c4 = meet(centered_pp((H0k[0][j], H0k[1][j]), T4, Pk[j]), (c[0][j], c[1][j]))
        c[0][j], c[1][j] = c4
    out[0][k], out[1][k] = c
    return out


def center_pp(pr, E, idx, bk_cls):
    """Meet ``Sd``'s p-Hessians on ``B x [-P, P]`` (``E["CSd"]``, and the kept ``raw_HSd`` row 2) with the
    centered form around ``B x {0}`` (`centered_pp`) for the boxes ``idx``, in place, once each (``E["c_done"]``),
    where the natural form is `WRAP_RATIO` times wider than its base; the slopes' mean-value form in ``e`` where
    the first try is still that much wider (``n <= FOURTH_MAX_N``).

    Exactly cancelling terms of ``Sd`` (``v^T J v`` with ``J`` skew and ``p``-dependent, as the ball and beam's
    IDA-PBC; the Coriolis terms of ``grad_q H^T qdot - qdot^T grad_q H``) are enclosed as products of intervals
    that do not cancel: over ``[-P, P]`` their width stays of order ``P`` however small the box of ``e``. The
    centered form's is of order ``|B| P`` (with the slopes' mean-value form, ``|B|^2 P``): on a ball-and-beam box
    1e-3 wide the pp block's radius went from 0.032 to 0.010 (0.0011 with both; its true range: 4e-6). Only
    boxes that fail without it get it.
    """
    n = pr.n
    need = np.asarray(idx)[~E["c_done"][idx] & ~E["drop"][idx] & ~E["bad"][idx]]
    E["c_done"][idx] = True
    if not len(need):
        return
    H0, nat = (tuple(a[need] for a in E[key]) for key in ("H0pp", "CSd"))
    c = centered_hessians(pr, E["lo"][need], E["hi"][need], E["P"][need], H0, nat, bk_cls)
    E["CSd"][0][need], E["CSd"][1][need] = c
    if "raw_HSd" in E and issubclass(bk_cls, SoundIntervalBackend):  # row 2 (B x [-P, P]), its pp block
        for b in range(2):
            E["raw_HSd"][b][need, 2, n:, n:] = c[b]


def _hess0_cols(pr):
    """Sound enclosures ``[(lo, hi), (lo, hi)]`` (2n, n) of ``S``'s and ``Sd``'s Hessians' ``e`` columns at
    ``z = 0`` (once per prover; NaN where the arithmetic flagged the point)."""
    if pr._h0_cols is None:
        z = np.zeros((1, 2 * pr.n))
        outs, bad = pr._eval(pr.base.J2, z, z, SoundIntervalBackend)
        pr._h0_cols = [tuple(np.full((2 * pr.n, pr.n), np.nan) if bad[0] else a[0][:, : pr.n] for a in v) for v in outs]
    return pr._h0_cols


def _averaged(h0, T, lo, hi, wt):
    """``h0 + sum_k wt T_k [lo_k, hi_k]`` (interval products, rounded outward; infinite where not finite)."""
    n = lo.shape[1]
    a, b = lo[:, None, None, :], hi[:, None, None, :]
    prods = np.stack([T[0] * a, T[0] * b, T[1] * a, T[1] * b])
    plo, phi = np.min(prods, axis=0) * wt, np.max(prods, axis=0) * wt  # NaN T: NaN
    slo, shi = h0[0] + np.sum(plo, axis=-1), h0[1] + np.sum(phi, axis=-1)
    mag = np.abs(h0[0]) + np.abs(h0[1]) + np.sum(np.maximum(np.abs(plo), np.abs(phi)), axis=-1)
    err = mag * (2.0 * (n + 4) * 2.0**-52) + 2 * (n + 1) * 2.0**-1074
    c = (np.nextafter(slo - err, -np.inf), np.nextafter(shi + err, np.inf))
    ok = np.isfinite(c[0]) & np.isfinite(c[1])
    return np.where(ok, c[0], -np.inf), np.where(ok, c[1], np.inf)


def centered_hull(pr, lo, hi, nat, bk_cls):
    """The near test's blocks of ``S`` and ``Sd`` (each (K, 2n, n), rows ``[ee; pe]``): ``nat`` (their natural
    enclosures, the Hessians' ``e`` columns on the hull of ``B`` and 0 at ``p = 0``) met with their averaged
    Taylor form around ``z = 0``.

    The near test writes ``V(e, 0) = e^T Q_ee e`` with ``2 Q_ee = 2 int_0^1 (1 - t) Hess_ee(t e) dt`` and
    ``grad_p V(e, 0) = G e`` with ``G = int_0^1 Hess_pe(t e) dt``. With ``Hess(t e) = Hess(0) + t sum_k T_k e_k``,
    ``T_k`` the derivatives ``d/de_k`` of the columns somewhere on the segment (in their enclosure on the hull,
    `program` "third_e"), the weights integrate to ``1/3`` and ``1/2``: ``2 Q_ee in Hess_ee(0) + (1/3) sum_k
    T_k e_k`` and ``G in Hess_pe(0) + (1/2) sum_k T_k e_k``, with ``e_k`` in the box itself (not the hull), as
    interval products. Only the near test reads these blocks (`SplitProver._tests`, arb's `_near_leaf`).

    Why: the natural enclosure over the hull takes the Hessian's whole range between 0 and the box, and loses
    the model's dependencies on it (the Pelican's near boxes 0.013 rad from ``q*``: ``Hess_ee Sd`` radius 8.5
    against a true range of 2.2 over the hull, so the near test failed at 0.95 of the rate); here the blocks'
    radius is of order ``|T| |B| + |dT| |e|^2`` (0.15 there). Rounded outward: each of the ``n + 1`` terms is
    within one unit (and a subnormal unit) of its exact value (``1/3`` rounded included), their float sum within
    ``gamma_n`` of its value.
    """
    n = pr.n
    xl, xh = np.minimum(lo, 0.0), np.maximum(hi, 0.0)
    Ts = _program_bounds_all(
        pr, program(pr.base, "third_e", n), np.hstack([xl, 0 * xl]), np.hstack([xh, 0 * xh]), bk_cls, (2 * n, n, n)
    )
    wt = np.r_[np.full(n, 1.0 / 3.0), np.full(n, 0.5)][None, :, None, None]
    return [meet(_averaged(h0, T, lo, hi, wt), v) for h0, T, v in zip(_hess0_cols(pr), Ts, nat)]


def center_hull(pr, E, idx, bk_cls):
    """Meet the near test's blocks on the hull (``E["HS_ee"]``, ``E["HS_pe"]``, the same of ``Sd``, and the kept
    ``raw_HS``, ``raw_HSd`` row 3) with `centered_hull` for the near boxes among ``idx`` (in place, once each:
    ``E["hull_done"]``)."""
    n = pr.n
    idx = np.asarray(idx)
    need = idx[E["near"][idx] & ~E["bad_hull"][idx] & ~E["drop"][idx] & ~E["bad"][idx] & ~E["hull_done"][idx]]
    E["hull_done"][need] = True
    if not len(need):
        return
    nat = [
        tuple(np.concatenate([E[f + "_ee"][b][need], E[f + "_pe"][b][need]], axis=1) for b in range(2))
        for f in ("HS", "HSd")
    ]
    cs = centered_hull(pr, E["lo"][need], E["hi"][need], nat, bk_cls)
    keep = issubclass(bk_cls, SoundIntervalBackend)
    for f, c in zip(("HS", "HSd"), cs):
        for b in range(2):
            E[f + "_ee"][b][need], E[f + "_pe"][b][need] = c[b][:, :n], c[b][:, n:]
            if "raw_" + f in E and keep:  # row 3 (the hull), its e columns
                E["raw_" + f][b][need, 3, :, :n] = c[b]
