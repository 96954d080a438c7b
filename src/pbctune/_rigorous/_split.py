r"""Branch and bound over the first half of the state only: boxes of ``q``, bounds on ``p`` (issue 10).

Generic mathematics, no domain knowledge. The state is ``z = (e, p)``, ``e, p``
in ``R^n``, with ``S``, ``Sd`` the JAX functions of a `BoxProver` (same
assumptions: ``z = 0`` is an exact equilibrium and the minimum of ``S``), the
box ``B0 = E0 x P0`` and the level ``c``. Only ``E0`` is partitioned; for a
box ``B`` of ``e`` every statement holds for all ``p`` that ``S <= c`` allows.

With ``V = Sd + 2 alpha S`` (the same forms hold for ``S``), Taylor's formula
in ``p`` around ``p = 0`` with integral remainder gives, for ``e`` in ``B``
and ``p`` in a box ``P`` containing 0,

    V(e, p) = a(e) + b(e)^T p + p^T Q p,   a = V(e, 0),  b = grad_p V(e, 0),
    Q = int_0^1 (1 - t) Hess_pp V(e, t p) dt  in  (1/2) [Hess_pp V](B x P).

*p bounds.* If every matrix of ``[Hess_pp S](B x P0)`` is ``>= A`` (proven)
with ``A`` positive definite, then ``S <= c`` implies
``(1/2) p^T A p + b_S^T p <= c - S(e, 0)``, an ellipsoid, so
``|p_i| <= |A^-1| |b_S| _i + sqrt((2 (c - S_lo) + |b_S|^2 / lambda_min(A)) (A^-1)_ii) =: P_i``.
The bounds are clipped to the region's ``h_p``. *drop*: ``S > c`` on ``B x P0``,
from ``S >= S_lo + sum_i min_{|p_i| <= h_i} (lambda_min(A) p_i^2 / 2 - |b_S|_i |p_i|)``.

*near* (``B`` close to 0): with ``H`` the hull of ``B`` and 0, ``a(e) = e^T Q_ee e``,
``Q_ee`` in ``(1/2) [Hess_ee V](H x 0)``, and ``b(e) = G e``, ``G`` in
``[d_e grad_p V](H x 0)``, hence ``V = z^T F z`` with
``F in [[Q_ee, G^T/2], [G/2, Q]]``: ``-F`` positive semidefinite proves
``V <= 0`` on ``B x P`` (no hole around the equilibrium), and ``lambda_min(F_S)``
bounds ``S / |z|^2``.

*far*: ``V = (1, p)^T [[a, b^T/2], [b/2, Q]] (1, p)`` with ``a``, ``b``
enclosed on ``B`` (natural form intersected with the mean-value form). With the
same form ``M_S`` of ``S``, ``-(M_V + tau M_{c-S})`` positive semidefinite for a
``tau >= 0`` (the S-procedure) proves ``V <= 0`` where ``S <= c``; or the scalar bound
``a + |b|^T P + max(lambda_max(Q), 0) |P|^2 < 0``. The envelope is
``S - k1 (|e|_max^2 + |p|^2) >= 0`` in the same form.

*faces of B0*: boxes of each face, ``e_j = +-h_j`` (``p`` free in ``P0``) or ``p_i = +-h_i``
(``e`` in the box, the other ``p`` free), must be dropped, with the lower bound above taken around the
face's base point ``p_hat``: the face's value in its fixed coordinate, and in the free ones the minimizer of
``S``'s quadratic model in ``p`` at the parent box's midpoint (`newton_p`), over ``|p_i - p_hat_i| <= h_i +
|p_hat_i|`` (`face_reach`). A certificate's set touches a face (its level is the least ``S`` there), and around
``p = 0`` the bound lost to first order in the box's width where ``p`` of the touching point is not 0: the
inertia-wheel pendulum's faces 1 % below that level took 7,802 boxes to depth 28 around ``p = 0``, 464 around
the minimizer, and 1e-6 below it 1,340. Every matrix test is Jacobi-scaled by powers of two (`psd_scaled`).

The screen runs on float bounds of numpy intervals (`SCREEN_BACKEND`);
`SplitProver.confirm_tree` re-proves every leaf (`pbctune._rigorous._split_arb`), which alone decides.
"""

from __future__ import annotations

import time
from typing import Any, Optional

import numpy as np

from ._arb import arb_precision
from ._interval_sound import SoundIntervalBackend
from ._jaxpr import evaluate
from ._psd import eig_upper_interval, psd_scaled
from ._split_arb import LAM_SHARE, _lower_matrix, _mask_value, confirm_chunk
from ._split_forms import (
    _box_lower,
    _row_scaled,
    block_form,
    face_reach,
    keep_raw,
    mv_pgrad,
    mv_value,
    newton_p,
    one_p_form,
    split_score,
    tau_search,
)
from ._split_refine import center_hull, center_pp, shift_forms
from ._split_slopes import slope_keys, sloped_screen
from ._split_tree import _OutOfTime, _STree, _Unsplittable

__all__ = ["SplitProver"]

#: the screen's interval arithmetic: numpy intervals with proven elementary functions, 1.01-1.10 times the cost of
#: libm's (`IntervalBackend`), so that the arb re-proof takes each leaf's enclosures from the screen instead of
#: evaluating its programs again
SCREEN_BACKEND = SoundIntervalBackend

#: boxes this close to 0 (inf-norm, in units of h) also get the near test, whatever their width
NEAR_REACH = 0.25

#: multiples of ``|Hess_pp V| / |Hess_pp S|`` tried as the S-procedure's multiplier in the far test
TAU_GRID = (0.0, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)

#: relative room left between the screen's p bounds and the bound arb must prove below them
P_ROOM = 1e-4

#: a round's children are enclosed in chunks of at most 1,024 boxes and of about this many seconds by the last
#: chunk's seconds per box (faces and decrease apart), so that a deadline is overrun by one such chunk at most:
#: the UR5's face boxes (12 states) take 34 ms each, and one chunk of 384 took a 60-s proof to 85 s
CHUNK_S = 2.0


def _bounds(bk, v):
    lo, hi = bk.bounds(v)
    return np.asarray(lo, float), np.asarray(hi, float)


def _neg(lo, hi):
    return -hi, -lo


def _comb(a, b, s):
    """Float bounds of ``a + s b`` for intervals ``a = (lo, hi)``, ``b``, and ``s >= 0`` (screen only)."""
    return a[0] + s * b[0], a[1] + s * b[1]


def _absmax(lo, hi):
    return np.maximum(np.abs(lo), np.abs(hi))


class SplitProver:
    """Branch and bound over ``e`` (the first ``n`` coordinates) with ``p`` bounded by ``S <= c``.

    Parameters
    ----------
    base : BoxProver
        Its compiled jaxprs ``J0, J1, J2`` (values, gradients, Hessians of ``S``, ``Sd``), float
        evaluation and point checks are used; its box has ``2 n`` coordinates.
    n : int
        Number of coordinates branched (the first ``n``).
    level : float
        ``c``: the p bounds depend on it.
    """

    def __init__(self, base, n: int, level: float, near_factor: float = 4.0):
        self.base, self.n, self.level, self.theta, self.d = base, int(n), float(level), base.theta, base.d
        self.h = base.h  # the full box (2 n): used by the sampled falsifier and the point checks
        self.hq, self.hp = base.h[: self.n], base.h[self.n :]
        self.hess0 = base.hess0
        self.near_factor = float(near_factor)
        self.levels = 3 if self.n == 1 else 2  # bisections of each failing box per round
        self.point = base.point
        self.check_point = base.check_point
        self.last_ok: Optional[tuple] = None  # (depths, passed) of the last screen: `grow`'s inconclusive end
        self.per_box = 0.0  # seconds per box split in `grow`'s last round
        self.enclose_s = {False: 0.0, True: 0.0}  # seconds per box of the last chunk `split` enclosed (faces: True)
        self._h0_cols: Optional[list] = None  # S's and Sd's Hessians' e columns at 0, enclosed (`center_hull`)

    # ------------------------------------------------------------ enclosures (any backend; float bounds out)
    def _eval(self, J, lo, hi, bk_cls, s_only=False) -> tuple[list[Any], np.ndarray]:
        """Float bounds of ``J``'s outputs (``S``'s and ``Sd``'s, or ``S``'s alone: ``(S, None)``) and the flags."""
        bk = bk_cls(len(lo))
        outs = evaluate(J, bk, [bk.from_bounds(lo, hi), bk.exact(self.theta)], outputs=[0] if s_only else None)
        res = [_bounds(bk, v) for v in outs]
        return (res + [None]) if s_only else res, np.asarray(bk.invalid)

    def _eval_all(self, L, H, bk_cls, s_only=False) -> tuple[list[Any], np.ndarray]:
        """Float bounds of ``S``, ``Sd``, their gradients and Hessians (Sd's None with ``s_only``) on every row of
        ``[L, H]``, by one pass of the whole program ``base.J``, and the flags.

        One pass instead of one per part: the interpreter's cost per pass is mostly per equation whatever the
        batch (the Pelican's value program: 24 ms for 16 boxes, 38 ms for 128), and the value and gradient
        programs repeat the Hessians' primal work; the screen's first enclosure takes one pass instead of four.
        """
        bk = bk_cls(len(L))
        want = [0, 2, 4] if s_only else None
        outs = evaluate(self.base.J, bk, [bk.from_bounds(L, H), bk.exact(self.theta)], outputs=want)
        res: list[Any] = []
        for o in outs:
            lo, hi = _bounds(bk, o)
            sh = (len(L),) + lo.shape[1:]  # an output constant on the boxes has a batch of 1
            res.append((np.broadcast_to(lo, sh).copy(), np.broadcast_to(hi, sh).copy()))
        if s_only:
            res = [res[0], None, res[1], None, res[2], None]
        return res, np.asarray(bk.invalid)

    def is_near(self, lo, hi):
        w = np.max((hi - lo) / self.hq, axis=1)
        dist = np.max(np.maximum(0.0, np.maximum(lo, -hi)) / self.hq, axis=1)
        return dist <= np.maximum(self.near_factor * w, NEAR_REACH)

    def _full(self, elo, ehi, plo, phi):
        return np.hstack([elo, plo]), np.hstack([ehi, phi])

    def _faces_setup(self, K, fj, fs, p_start=None):
        """``p_hat`` (each box's base point in p: ``p_start`` or 0 where free), ``free`` (not fixed by a face)."""
        n = self.n
        p_hat = np.zeros((K, n)) if p_start is None else np.array(p_start, float)
        free = np.ones((K, n), bool)
        if fj is not None:
            k = np.nonzero(fj >= n)[0]
            i = fj[k] - n
            p_hat[k, i] = fs[k] * self.hp[i]
            free[k, i] = False
        return p_hat, free

    def enclose(self, lo, hi, fj=None, fs=None, *, bk_cls=None, P=None, p_start=None) -> dict:
        """Enclosures of the forms on boxes ``[lo, hi]`` (K, n) of ``e`` (float bounds; the screen's data).

        ``fj``, ``fs`` (K,): for boxes of faces of ``B0``, the fixed coordinate (``0..2n-1``) and its sign;
        a ``p`` face fixes ``p_{fj-n} = fs h``; their forms are taken around ``p_start`` (K, n) in the free
        p coordinates (0 if not given). ``P`` (K, n), if given, replaces the p bounds derived here.
        ``bk_cls``: the interval arithmetic (default `SCREEN_BACKEND`); a sound one's enclosures are kept
        (``E["raw_*"]``) for the arb re-proof of the leaves.
        """
        bk_cls = bk_cls or SCREEN_BACKEND
        n, K = self.n, len(lo)
        faces = fj is not None
        m = 0.5 * (lo + hi)
        r = np.nextafter(np.maximum(hi - m, m - lo), np.inf)
        near = np.zeros(K, bool) if faces else self.is_near(lo, hi)
        hp = np.broadcast_to(self.hp, (K, n))
        p_hat, free = self._faces_setup(K, fj, fs, p_start if faces else None)
        Ulo, Uhi = np.where(free, -hp, p_hat), np.where(free, hp, p_hat)
        # one pass on: the box (p = p_hat), its midpoint, the box x P0 (or the face's p) and, for boxes near 0, the
        # hull with 0; the faces' test (drop) needs S alone: Sd, the costlier half of every program, is not evaluated
        ni = np.nonzero(near)[0]
        L, H = self._full(
            np.vstack([lo, m, lo, np.minimum(lo[ni], 0.0)]),
            np.vstack([hi, m, hi, np.maximum(hi[ni], 0.0)]),
            np.vstack([p_hat, p_hat, Ulo, p_hat[ni]]),
            np.vstack([p_hat, p_hat, Uhi, p_hat[ni]]),
        )
        outs, flags = self._eval_all(L, H, bk_cls, faces)
        vrows, hrows = np.r_[0 : 2 * K], np.r_[0:K, 2 * K : len(L)]

        def take(v, rows):
            return v[0][rows], v[1][rows]

        S, gS, HS = take(outs[0], vrows), take(outs[2], vrows), take(outs[4], hrows)
        Sd, gSd, HSd = (
            (None, None, None) if faces else (take(outs[1], vrows), take(outs[3], vrows), take(outs[5], hrows))
        )
        bad0, bad2 = flags[vrows], flags[hrows]
        bad = bad0[:K] | bad0[K:] | bad2[:K] | bad2[K : 2 * K]
        bad_hull = np.zeros(K, bool)
        bad_hull[ni] = bad2[2 * K :]
        keep = issubclass(bk_cls, SoundIntervalBackend)
        raw = keep_raw(K, ni, (S, Sd, gS, gSd, HS, HSd), faces) if keep else {}

        def sl(v, *ix):
            return v[0][ix], v[1][ix]

        box, e_rows, reg = slice(0, K), slice(0, K), slice(K, 2 * K)
        E: dict = {"m": m, "r": r, "near": near, "bad": bad, "bad_hull": bad_hull, **raw}
        if faces:
            E["fj"], E["fs"] = fj, fs

        def value(v, g, Hm):  # natural form on the box met with the mean-value and second-order forms
            return mv_value(v, g, r, n, sl(Hm, e_rows))

        def pgrad(g, Hm):  # grad_p at p_hat, the same (Hessian on e's rows); 0 in the face's fixed coordinate
            out = mv_pgrad(g, sl(Hm, e_rows), r, n)
            return np.where(free, out[0], 0.0), np.where(free, out[1], 0.0)

        E["s0"], E["bS"] = value(S, gS, HS), pgrad(gS, HS)
        # the bisection's choice (`split`): how much each e coordinate adds to the mean-value forms' width
        E["smear"] = _row_scaled(_absmax(*sl(gS, box, slice(0, n))) * r)
        if not faces:
            E["sd0"], E["bSd"] = value(Sd, gSd, HSd), pgrad(gSd, HSd)
            E["smear"] = E["smear"] + _row_scaled(_absmax(*sl(gSd, box, slice(0, n))) * r)
        # the near test's blocks, on the hull (NaN where not near; none on faces)
        for key, Hm in () if HSd is None else (("HS", HS), ("HSd", HSd)):
            for part, ix in (("_ee", (slice(0, n), slice(0, n))), ("_pe", (slice(n, 2 * n), slice(0, n)))):
                lo_, hi_ = np.full((K, n, n), np.nan), np.full((K, n, n), np.nan)
                lo_[ni], hi_[ni] = Hm[0][(slice(2 * K, None),) + ix], Hm[1][(slice(2 * K, None),) + ix]
                E[key + part] = (lo_, hi_)
        A, lam = _lower_matrix(*_mask_free(sl(HS, reg, slice(n, 2 * n), slice(n, 2 * n)), free))
        beta2 = np.sum(_absmax(*E["bS"]) ** 2, axis=1)
        ok_A = np.isfinite(lam) & (lam > 0)
        lam_s = np.where(ok_A, LAM_SHARE * lam, 1.0)  # the share arb proves
        radic = 2 * (self.level - E["s0"][0]) + beta2 / lam_s
        reach = face_reach(p_hat, free, self.hp) if faces else hp
        E["S_lower"] = np.where(ok_A, _box_lower(E["s0"][0], _absmax(*E["bS"]), lam_s, reach), -np.inf)
        drop = (E["S_lower"] > self.level) & ~bad
        E["drop"] = drop
        E["lamA"] = lam
        if faces:
            g_mid = 0.5 * (gS[0][K:, n:] + gS[1][K:, n:])
            H_mid = 0.5 * (HS[0][reg, n:, n:] + HS[1][reg, n:, n:])
            E["p_hat"], E["p_next"] = p_hat, newton_p(g_mid, H_mid, p_hat, free, self.hp)
            return E
        if P is None:
            Ainv = np.linalg.inv(np.where(ok_A[:, None, None], A, np.eye(n)))
            Pb = np.einsum("kij,kj->ki", np.abs(Ainv), _absmax(*E["bS"]))
            Pb = Pb + np.sqrt(np.maximum(radic, 0.0)[:, None] * np.diagonal(Ainv, axis1=1, axis2=2).clip(0))
            P = np.minimum(Pb * (1 + P_ROOM) + 1e-300, hp)
            P = np.where((ok_A & ~drop)[:, None], P, hp)
        E["P"] = P
        E["tau"] = np.full(K, np.nan)  # the far test's S-procedure multiplier, set by each screen
        E["shifted"] = np.zeros(K, bool)  # whether that multiplier is for the forms around p0 (`_shift`)
        E["e2max"] = np.sum(np.maximum(lo**2, hi**2), axis=1)
        # Hessians in p on B x [-P, P] (not needed for dropped boxes)
        need = np.nonzero(~drop & ~bad)[0]
        CS = (np.full((K, n, n), np.nan), np.full((K, n, n), np.nan))
        CSd = (np.full((K, n, n), np.nan), np.full((K, n, n), np.nan))
        if len(need):
            Lp, Hp = self._full(lo[need], hi[need], -P[need], P[need])
            (HSp, HSdp), badp = self._eval(self.base.J2, Lp, Hp, bk_cls)
            for dst, src in ((CS, HSp), (CSd, HSdp)):
                dst[0][need], dst[1][need] = src[0][:, n:, n:], src[1][:, n:, n:]
            E["bad"][need] |= badp
            if keep:  # row 2 of the kept Hessians: B x [-P, P]
                for key, src in (("raw_HS", HSp), ("raw_HSd", HSdp)):
                    E[key][0][need, 2], E[key][1][need, 2] = src
        E["CS"], E["CSd"] = CS, CSd
        # the far test's forms around p0 (`shift`): computed by the screen for the boxes that need them
        E["lo"], E["hi"] = lo, hi
        E["ph"] = np.zeros((K, n))
        E["bad_h"] = np.ones(K, bool)  # no valid shifted forms (yet); the box's own forms stay usable
        E.update({key: (np.full(K, np.nan), np.full(K, np.nan)) for key in ("s0h", "sd0h")})
        E.update({key: (np.full((K, n), np.nan), np.full((K, n), np.nan)) for key in ("bSh", "bSdh")})
        E["h_done"] = np.zeros(K, bool)
        E["c_done"] = np.zeros(K, bool)  # Sd's p-Hessians met with their centered form (`center`)
        E["hull_done"] = np.zeros(K, bool)  # the near test's e blocks with their averaged form (`center_hull`)
        E["H0pp"] = sl(HSd, box, slice(n, 2 * n), slice(n, 2 * n))  # ... around B x {0}: its base
        E.update(slope_keys(K, n))  # the far test with e-slopes (`sloped_screen`), filled where it is tried
        return E

    def shift(self, E, idx, bk_cls=None):
        """The far test's forms around ``p0`` for the boxes ``idx`` (in place, once each): `shift_forms`."""
        shift_forms(self, E, idx, bk_cls or SCREEN_BACKEND)

    def center(self, E, idx, bk_cls=None, deadline=np.inf, hull=False):
        """Sd's p-Hessians on ``B x [-P, P]`` met with their centered form for the boxes ``idx`` (once each), in
        chunks of 512 until ``deadline``: `center_pp`; with ``hull``, the near test's blocks on the hull with 0
        by their averaged form instead (`center_hull`)."""
        idx = np.asarray(idx)
        for s in range(0, len(idx), 512):
            if time.perf_counter() > deadline:
                return
            (center_hull if hull else center_pp)(self, E, idx[s : s + 512], bk_cls or SCREEN_BACKEND)

    # ------------------------------------------------------------ tests (float screen of the enclosures)
    def screen(self, E: dict, alpha: float, k1_floor: float, faces: bool = False, bk_cls=None, deadline=np.inf) -> dict:
        """Which boxes each test settles; ``kinds`` per box in {"drop", "near", "far", ""} (the last: failed).

        Boxes that fail get second chances, enclosed here with ``bk_cls`` (most boxes never need them): the
        far test's forms around ``p0`` (`shift`), Sd's p-Hessians met with their centered form (`center`), and
        for near boxes the averaged form of the near test's blocks (`center_hull`); then both tests run again
        on those boxes; those not reached by ``deadline`` fail.
        """
        drop = E["drop"]
        if faces:
            return {"ok": drop, "kinds": np.where(drop, "drop", "")}
        valid = ~E["bad"] & ~drop
        near_ok, far_ok = self._tests(E, alpha, k1_floor, valid, bk_cls, deadline)
        failed = valid & ~near_ok & ~far_ok
        again = failed & ~E["c_done"]
        if again.any():
            self.center(E, np.nonzero(again)[0], bk_cls, deadline)
        hull = np.nonzero(failed & E["near"] & ~E["bad_hull"] & ~E["hull_done"])[0]
        if len(hull):
            self.center(E, hull, bk_cls, deadline, hull=True)
            again[hull] = True
        if again.any():
            n2, f2 = self._tests(E, alpha, k1_floor, again, bk_cls, deadline)
            near_ok, far_ok = near_ok | n2, far_ok | f2
        ok = drop | near_ok | far_ok
        far_ok &= ~near_ok
        kinds = np.where(drop, "drop", np.where(near_ok, "near", np.where(far_ok, "far", "")))
        return {"ok": ok, "kinds": kinds}

    def _near(self, E, alpha, k1_floor, ni):
        """The near test (with the envelope) on the boxes ``ni`` (indices): a mask over ``ni``."""
        a2 = 2.0 * alpha
        CV = _comb(E["CSd"], E["CS"], a2)
        Vee, Vpe = _comb(E["HSd_ee"], E["HS_ee"], a2), _comb(E["HSd_pe"], E["HS_pe"], a2)
        ok_v = psd_scaled(*_neg(*block_form(Vee, Vpe, CV, ni)))
        ok_s = psd_scaled(*block_form(E["HS_ee"], E["HS_pe"], E["CS"], ni), shift=k1_floor)
        return ok_v & ok_s

    def _tests(self, E: dict, alpha: float, k1_floor: float, sel, bk_cls, deadline=np.inf) -> tuple:
        """The near and far tests (with the envelope) on the boxes ``sel`` (a mask): ``(near_ok, far_ok)``; the
        e-slopes' second chance only until ``deadline``."""
        K, n = len(E["m"]), self.n
        a2 = 2.0 * alpha
        CV = _comb(E["CSd"], E["CS"], a2)
        near_ok = np.zeros(K, bool)
        far_ok = np.zeros(K, bool)
        near, idx = E["near"] & ~E["bad_hull"], np.nonzero(sel)[0]
        ni, fi = idx[near[idx]], idx  # the far test on every box: it settles the near ones the hull test cannot
        if len(ni):
            near_ok[ni] = self._near(E, alpha, k1_floor, ni)
        if len(fi):
            a = _comb(E["sd0"], E["s0"], a2)
            b = _comb(E["bSd"], E["bS"], a2)
            M = one_p_form(a, b, CV, fi)
            # S-procedure: V + tau (c - S) <= 0 for all p in P implies V <= 0 where S <= c (tau >= 0)
            Mc = _neg(*one_p_form((E["s0"][0] - self.level, E["s0"][1] - self.level), E["bS"], E["CS"], fi))
            nv = np.linalg.norm(0.5 * (CV[0][fi] + CV[1][fi]), axis=(1, 2))
            ns = np.linalg.norm(0.5 * (E["CS"][0][fi] + E["CS"][1][fi]), axis=(1, 2))
            scale = np.where(np.isfinite(nv / ns) & (ns > 0), nv / np.where(ns > 0, ns, 1.0), 0.0)
            tau = tau_search(M, Mc, scale, TAU_GRID)
            P = E["P"][fi]
            lmax = eig_upper_interval(0.5 * CV[0][fi], 0.5 * CV[1][fi])
            scal = a[1][fi] + np.sum(_absmax(b[0][fi], b[1][fi]) * P, axis=1) + np.maximum(lmax, 0) * np.sum(P**2, 1)
            ok_v = ~np.isnan(tau) | (scal < 0)
            # the same S-procedure around p0 (`_shift`) where the forms around 0 fail
            E["shifted"][fi] = False
            self.shift(E, fi[~ok_v], bk_cls)
            sh = np.nonzero(~ok_v & np.isfinite(E["sd0h"][0][fi]) & ~E["bad_h"][fi])[0]
            if len(sh):
                g = fi[sh]
                ah = _comb(E["sd0h"], E["s0h"], a2)
                bh = _comb(E["bSdh"], E["bSh"], a2)
                Mh = one_p_form(ah, bh, CV, g)
                Mch = _neg(*one_p_form((E["s0h"][0] - self.level, E["s0h"][1] - self.level), E["bSh"], E["CS"], g))
                tau_h = tau_search(Mh, Mch, scale[sh], TAU_GRID)
                okh = ~np.isnan(tau_h)
                tau[sh] = np.where(okh, tau_h, tau[sh])
                E["shifted"][g] = okh
                ok_v[sh] |= okh
            # the far test with e-slopes where both fail (`pbctune._rigorous._split_slopes`)
            E["sloped"][fi] = False
            st = np.nonzero(~ok_v)[0]
            tau_s = sloped_screen(self, E, a2, fi[st], scale[st], TAU_GRID, deadline)
            oks = ~np.isnan(tau_s)
            tau[st[oks]], E["sloped"][fi[st[oks]]], ok_v[st[oks]] = tau_s[oks], True, True
            E["tau"][fi] = tau
            s0 = (E["s0"][0] - k1_floor * E["e2max"], E["s0"][1])
            CSk = (E["CS"][0] - 2 * k1_floor * np.eye(n), E["CS"][1] - 2 * k1_floor * np.eye(n))
            MS = one_p_form(s0, E["bS"], CSk, fi)
            ok_s = psd_scaled(*MS)
            far_ok[fi] = ok_v & ok_s
        return near_ok, far_ok

    # ------------------------------------------------------------ the partition
    def root(self, faces: bool):
        """The initial partition of ``E0`` (one box), or the ``4 n`` faces of ``B0`` (q faces, then p faces)."""
        h, n = self.hq, self.n
        if not faces:
            lo, hi = -h[None].copy(), h[None].copy()
            return _STree(lo, hi, np.zeros(1, int), self.enclose(lo, hi), False)
        lo = np.repeat(-h[None], 4 * n, axis=0)
        hi = np.repeat(h[None], 4 * n, axis=0)
        fj = np.repeat(np.arange(2 * n), 2)
        fs = np.tile([-1.0, 1.0], 2 * n)
        for j in range(n):
            lo[2 * j, j] = hi[2 * j, j] = -h[j]
            lo[2 * j + 1, j] = hi[2 * j + 1, j] = h[j]
        return _STree(lo, hi, np.zeros(len(lo), int), self.enclose(lo, hi, fj, fs), True)

    def split(self, tree: "_STree", levels: int = 1, deadline: float = np.inf) -> "_STree":
        """Bisect every box of ``tree`` ``levels`` times, along the coordinate of largest `split_score`.

        Only the ``2^levels`` children of each box are enclosed: an interpreter pass costs about the same
        for one box as for thousands, so fewer, wider rounds are cheaper.
        """
        lo2, hi2, d2 = tree.lo, tree.hi, tree.depth
        parent = np.arange(len(lo2))
        smear = tree.E.get("smear")
        for _ in range(levels):
            w = (hi2 - lo2) / self.hq
            if np.any(np.max(w, axis=1) <= 0):
                raise _Unsplittable()
            # the parent's smear, halved along each coordinate already bisected in this round
            w0 = (tree.hi - tree.lo)[parent] / self.hq
            sm = None if smear is None else smear[parent] * np.where(w0 > 0, w / np.where(w0 > 0, w0, 1.0), 0.0)
            dim = np.argmax(split_score(w, sm), axis=1)
            K = len(lo2)
            mid = 0.5 * (lo2[np.arange(K), dim] + hi2[np.arange(K), dim])
            lo2, hi2 = np.vstack([lo2, lo2]), np.vstack([hi2, hi2])
            hi2[np.arange(K), dim] = mid
            lo2[K + np.arange(K), dim] = mid
            d2 = np.concatenate([d2, d2]) + 1
            parent = np.concatenate([parent, parent])
        parts, s = [], 0
        while s < len(lo2):
            t = time.perf_counter()
            if t > deadline:  # a hard deadline: the caller reports "inconclusive"
                raise _OutOfTime()
            per = self.enclose_s[tree.faces]
            sl = slice(s, s + (int(np.clip(CHUNK_S / per, 8, 1024)) if per > 0 else 1024))
            if tree.faces:
                fj = tree.E["fj"][parent][sl]
                fs = tree.E["fs"][parent][sl]
                E = self.enclose(lo2[sl], hi2[sl], fj, fs, p_start=tree.E["p_next"][parent][sl])
            else:
                E = self.enclose(lo2[sl], hi2[sl])
            parts.append(_STree(lo2[sl], hi2[sl], d2[sl], E, tree.faces))
            s += len(lo2[sl])
            self.enclose_s[tree.faces] = (time.perf_counter() - t) / len(lo2[sl])
        out = _STree.join(parts, tree.faces)
        assert out is not None
        return out

    def _candidates(self, tree, bad):
        """States to check as witnesses: each failing box's centre with ``p = 0`` and with the model's worst ``p``."""
        E = tree.E
        m = E["m"][bad]
        if tree.faces:  # on the face: p_hat, and the minimizer of S's model in the free p coordinates
            return np.vstack([np.hstack([m, E["p_hat"][bad]]), np.hstack([m, E["p_next"][bad]])])
        P = E["P"][bad]
        b = 0.5 * (E["bSd"][0][bad] + E["bSd"][1][bad])
        pts = [np.hstack([m, np.zeros_like(m)])]
        for sgn in (1.0, -1.0):
            pts.append(np.hstack([m, sgn * np.sign(b) * P]))
        return np.vstack(pts)

    def grow(self, tree, alpha, level, k1_floor, *, deadline, max_boxes, faces=False, witness_fn=None, last=False):
        """Split failing boxes until all pass (``"proven"``), a witness is confirmed, or the budget ends.

        Same contract as `BoxProver.grow`: ``(status, tree, kinds, witness, boxes_examined)``. The tree is
        screened once, then each round's children only (a box's tests do not depend on the others). With
        ``last`` (``deadline`` is the proof's own), a round is not started where the last one's seconds per box
        (of any call) say it would end past it.
        """
        examined = 0
        sc = self.screen(tree.E, alpha, k1_floor, faces, deadline=deadline)
        ok, kinds = sc["ok"], sc["kinds"]
        while True:
            if np.all(ok):
                return "proven", tree, kinds, None, examined
            bad = np.nonzero(~ok)[0]
            if witness_fn is not None:
                Z = self._candidates(tree, bad[:64])
                Z = np.clip(Z, -self.h, self.h)
                S_m, Sd_m = (np.asarray(a) for a in self.point(Z, self.theta))
                cand = (S_m <= level) if faces else ((S_m <= level) & (Sd_m + 2 * alpha * S_m > 0))
                if faces:
                    cand &= np.any(np.abs(Z) == self.h, axis=1)
                if np.any(cand):
                    w = witness_fn(Z[cand][:8])
                    if w is not None:
                        return "refuted", tree, None, w, examined
            self.last_ok = (tree.depth, ok)  # what an inconclusive end leaves settled (`settled_fraction`)
            t_round = time.perf_counter()
            if t_round + last * self.per_box * len(bad) > deadline or len(tree.lo) + len(bad) > max_boxes:
                return "inconclusive", tree, None, None, examined
            good, traced = np.nonzero(ok)[0], self.base.trace_s  # tracing on first use is not a round's cost
            keep = tree.take(good)
            try:
                child = self.split(tree.take(bad), self.levels, deadline)
            except (_Unsplittable, _OutOfTime):  # a failing point (a 1-dof face), or the budget is spent
                return "inconclusive", tree, None, None, examined
            examined += len(child.lo)
            sc = self.screen(child.E, alpha, k1_floor, faces, deadline=deadline)
            self.per_box = (time.perf_counter() - t_round - (self.base.trace_s - traced)) / len(bad)
            joined = _STree.join([keep, child], faces)
            assert joined is not None
            tree = joined
            ok = np.concatenate([np.ones(len(good), bool), sc["ok"]])
            kinds = np.concatenate([kinds[good], sc["kinds"]])

    def refine(self, tree, faces=None):  # ``faces``: carried by the tree
        """Children of leaves that failed their arb confirmation (the same bisection)."""
        return self.split(tree)

    # ------------------------------------------------------------ arb confirmation
    def confirm_tree(self, tree, kinds, alpha, level, k1_floor, *, prec=64, chunk=256, deadline=np.inf) -> dict:
        """Re-prove every leaf in arb with its screen's kind and p bounds; same contract as `BoxProver.confirm`."""
        from flint import arb

        K = len(tree.lo)
        ok = np.zeros(K, bool)
        k1s: list = []
        k2s: list = []
        with arb_precision(prec):
            A2, C = arb(2) * arb(float(alpha)), arb(float(level))
            # dropped leaves in chunks of their own: they need S alone, a sixth of the cost of S and Sd in arb
            drop = kinds == "drop"
            chunks = [
                g[s : s + chunk] for g in (np.nonzero(drop)[0], np.nonzero(~drop)[0]) for s in range(0, len(g), chunk)
            ]
            for idx in chunks:
                if time.perf_counter() > deadline:
                    break
                res = self._confirm_chunk(tree, idx, kinds[idx], A2, C, k1_floor, deadline)
                ok[idx] = res[0]
                k1s += res[1]
                k2s += res[2]
                # ball arithmetic is wider than the screen's endpoints on wide hulls: near leaves it fails get the far test
                retry = idx[~res[0] & (kinds[idx] == "near")]
                if len(retry):
                    res = self._confirm_chunk(tree, retry, np.full(len(retry), "far"), A2, C, k1_floor, deadline)
                    ok[retry] = res[0]
                    k1s += res[1]
                    k2s += res[2]
        return {"ok": ok, "k1": float(min(k1s)) if k1s else float("inf"), "k2": float(max(k2s)) if k2s else 0.0}

    def _confirm_chunk(self, tree, idx, kinds, A2, C, k1_floor, deadline=np.inf):
        return confirm_chunk(self, tree, idx, kinds, A2, C, k1_floor, deadline)


def _mask_free(M, free):
    """Bounds of the p-p Hessian with the fixed coordinates' rows and columns replaced by the identity's."""
    keep = free[:, :, None] & free[:, None, :]
    eye = np.eye(free.shape[1])[None] * _mask_value(M[1], free)[:, None, None]
    return np.where(keep, M[0], eye), np.where(keep, M[1], eye)
