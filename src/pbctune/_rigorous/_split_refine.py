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

__all__ = ["center_pp", "centered_hessians", "program", "shift_forms", "third_p_bounds"]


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
    (S, Sd), b0 = pr._eval(pr.base.J0, L, H, bk_cls)
    (gS, gSd), b1 = pr._eval(pr.base.J1, L, H, bk_cls)
    (HS, HSd), b2 = pr._eval(pr.base.J2, *pr._full(ln, hn, p0, p0), bk_cls)
    k = len(need)
    E["bad_h"][need] = b0[:k] | b0[k:] | b1[:k] | b1[k:] | b2 | ~fin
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
    """The jaxpr of a higher derivative of ``base.Sd`` (traced once, cached on ``base``; seconds in ``trace_s``).

    ``"third"``: ``(z, theta) -> d/dp_l Hess_pp Sd`` (n, n, n), ``p = z[n:]``, the last axis ``l``;
    ``"fourth"``: its derivative in ``e = z[:n]`` (n, n, n, n), the last axis ``e``'s. Forward over forward over
    reverse: 1.0 s to trace the third's for the Pelican against 1.35 s for ``jacfwd(hessian)``, a third less to
    evaluate. Traced when a box first needs them: 1-4 s (`pbctune._certify._proof` counts them as setup).
    """
    key = (kind, n)
    if key not in base.higher:
        import jax
        import jax.numpy as jnp
        from jax.extend.core import jaxpr_as_fun

        Sd = base.Sd

        if kind == "third":

            def fn(z, th):
                return jax.jacfwd(jax.jacfwd(jax.grad(lambda p: Sd(jnp.concatenate([z[:n], p]), th))))(z[n:])

        else:  # through the third's flat program: 2.3 s to trace for the ball and beam, 3.9 s through the model
            third = jaxpr_as_fun(program(base, "third", n))

            def fn(z, th):
                return jax.jacfwd(lambda e: third(jnp.concatenate([e, z[n:]]), th)[0])(z[:n])

        t = time.perf_counter()  # (the third's own tracing, above, is counted once)
        base.higher[key] = make_closed_jaxpr(fn, jnp.zeros(base.d), jnp.asarray(base.theta))
        base.trace_s += time.perf_counter() - t
    return base.higher[key]


def _program_bounds(pr, J, L, H, bk_cls, shape):
    bk = bk_cls(len(L))
    (T,) = evaluate(J, bk, [bk.from_bounds(L, H), bk.exact(pr.theta)])
    bad = np.asarray(bk.invalid).reshape((-1,) + (1,) * len(shape))
    return tuple(np.where(bad, np.nan, np.broadcast_to(np.asarray(a, float), (len(L),) + shape)) for a in bk.bounds(T))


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
