r"""Branch and bound on boxes: ``Sdot + 2 alpha S <= 0`` and ``S >= k1 |z|^2`` on ``{S <= c}`` in a box.

Generic mathematics, no domain knowledge. Given two JAX functions of
``(z, theta)``, ``S`` and ``Sd``, with ``S(0) = 0``, ``grad S(0) = 0``,
``Sd(0) = 0``, ``grad Sd(0) = 0`` (*assumed*: ``z = 0`` is an exact
equilibrium and the minimum of ``S``), a box ``B0 = {|z_i| <= h_i}``, a level
``c`` and a rate ``alpha``, `BoxProver` proves

* (faces) ``S > c`` on every face of ``B0``;
* (decrease) ``V = Sd + 2 alpha S <= 0`` on ``{z in B0 : S(z) <= c}``;
* (envelope) ``k1 |z|^2 <= S(z) <= k2 |z|^2`` there, with ``k1 > 0`` and ``k2`` computed.

Each leaf box ``B`` of the partition of ``B0`` is settled by one of:

* *outside*: ``S > c`` on ``B`` (natural or mean-value enclosure);
* *near* (``B`` close to 0): with ``H`` the hull of ``B`` and 0, Taylor's formula
  with integral remainder gives ``V(z) = z^T Q z``, ``Q = int_0^1 (1-t) Hess V(t z) dt``
  in ``(1/2) [Hess V](H)``, so ``-[Hess V](H)`` positive semidefinite proves ``V <= 0`` on ``B``
  (no excluded hole around the equilibrium); likewise ``S(z) >= lambda_min([Hess S](H)) |z|^2 / 2``;
* *far*: the mean-value form ``V(z) in V(m) + [grad V](B) (z - m)`` has upper bound ``< 0``.

The screen runs in numpy interval arithmetic (`IntervalBackend`); every leaf is
then re-confirmed in arb ball arithmetic (`confirm`), which alone decides.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from ._arb import ArbBackend, arb_precision
from ._interval import Interval, IntervalBackend
from ._jaxpr import evaluate, make_closed_jaxpr
from ._psd import eig_lower_arb, eig_lower_interval
from ._subprogram import sub_program

__all__ = ["BoxProver", "BnbResult"]


@dataclass
class BnbResult:
    """Outcome of one branch-and-bound run (screen) or its arb confirmation."""

    status: str  # "proven", "refuted", "inconclusive"
    boxes: int = 0
    max_depth: int = 0
    seconds: float = 0.0
    witness: Optional[np.ndarray] = None
    k1: float = float("nan")
    k2: float = float("nan")
    info: dict = field(default_factory=dict)


class BoxProver:
    """Interval branch and bound for one ``S``, ``Sd`` (functions of ``(z, theta)``) on a box.

    Parameters
    ----------
    S, Sd : callable ``(z, theta) -> scalar`` (JAX)
    theta : ndarray
        Exact parameters of ``S`` (taken as exact floats, not widened).
    half_widths : ndarray (d,)
        ``B0 = {|z_i| <= h_i}``.
    near_factor : float
        A box is *near* when its distance to 0 (inf-norm, in units of ``h``) is at
        most ``near_factor`` times its width.
    """

    # methods defined as module functions below and attached to the class after it (`_grow`, ...)
    grow: Callable[..., tuple]
    refine: Callable[..., "_Tree"]
    _split_dims: Callable[..., np.ndarray]
    root: Callable[..., _Tree]
    check_point: Callable[..., Optional[dict]]

    def __init__(self, S: Callable, Sd: Callable, theta, half_widths, *, near_factor: float = 1.0):
        import jax
        import jax.numpy as jnp
        from jax.extend.core import jaxpr_as_fun

        self.theta = np.asarray(theta, dtype=np.float64).reshape(-1)
        self.h = np.asarray(half_widths, dtype=np.float64)
        self.d = d = len(self.h)
        self.near_factor = float(near_factor)
        self.splits_per_level = 2  # bisections of each failing box per level of the tree
        self.last_ok: Optional[tuple] = None  # (depths, passed) of the last screen: `grow`'s inconclusive end
        z0, th0 = jnp.zeros(d), jnp.asarray(self.theta)

        def derivatives(z, th):  # values, gradients and Hessians of S and Sd, traced together
            out = []
            for f in (S, Sd):

                def vg(z, f=f):
                    v, g = jax.value_and_grad(f)(z, th)
                    return g, (v, g)

                H, (v, g) = jax.jacfwd(vg, has_aux=True)(z)
                out.append((v, g, H))
            (vS, gS, HS), (vSd, gSd, HSd) = out
            return vS, vSd, gS, gSd, HS, HSd

        # one trace (the value and gradient passes are shared with the Hessian's), then its three parts: measured
        # on PERA S1, 2.6 s against 4.0 s for three traces, and programs a fifth smaller (Hessians 3,032 against
        # 3,739 equations)
        J = make_closed_jaxpr(derivatives, z0, th0)
        self.J = J  # all six outputs: the split prover's one pass per set of boxes (`SplitProver._eval_all`)
        self.J0, self.J1, self.J2 = (sub_program(J, outs) for outs in ((0, 1), (2, 3), (4, 5)))
        # and the programs of their higher derivatives, traced on first use (`_split_refine.program`)
        self.S, self.Sd = S, Sd
        self.higher: dict = {}
        self.trace_s = 0.0  # seconds spent tracing those
        self._point = jax.jit(jax.vmap(jaxpr_as_fun(self.J0), in_axes=(0, None)))
        bk = IntervalBackend(1)  # the Hessians at x* by the interpreter (a compilation costs seconds)
        z0n = np.zeros((1, d))
        self.hess0 = [
            np.asarray(a.mid)[0] for a in evaluate(self.J2, bk, [bk.from_bounds(z0n, z0n), bk.exact(self.theta)])
        ]
        if not all(np.all(np.isfinite(h)) for h in self.hess0):  # an unbounded enclosure: the float values
            self.hess0 = [np.asarray(a) for a in jax.jit(jaxpr_as_fun(self.J2))(z0, th0)]

    def point(self, Z, theta):
        """Float ``(S, Sd)`` at the rows of ``Z`` (jitted; padded to powers of two to reuse compilations)."""
        Z = np.asarray(Z, dtype=np.float64)
        k, size = len(Z), 4096
        outS, outSd = [], []
        for s in range(0, max(k, 1), size):
            Zc = Z[s : s + size]
            Zp = np.vstack([Zc, np.zeros((size - len(Zc), self.d))]) if len(Zc) < size else Zc
            S, Sd = self._point(Zp, np.asarray(theta, dtype=np.float64))
            outS.append(np.asarray(S)[: len(Zc)])
            outSd.append(np.asarray(Sd)[: len(Zc)])
        return np.concatenate(outS), np.concatenate(outSd)

    # ------------------------------------------------------------ enclosures (numpy screen)
    def _eval(self, J, lo, hi, bk_cls=IntervalBackend, s_only=False):
        """Enclosures of ``J``'s outputs for ``S`` and ``Sd`` (or, ``s_only``, for ``S`` with NaN for ``Sd``)."""
        bk = bk_cls(len(lo))
        th = bk.exact(self.theta)
        outs = evaluate(J, bk, [bk.from_bounds(lo, hi), th], outputs=[0] if s_only else None)
        if s_only:
            nan = np.full(outs[0].lo.shape[:1] + tuple(J.jaxpr.outvars[1].aval.shape), np.nan)
            outs = [outs[0], Interval(nan, nan)]
        return outs, bk.invalid

    def enclose(self, lo, hi, hull: np.ndarray, s_only: bool = False) -> dict:
        """numpy-interval enclosures for boxes ``[lo, hi]`` (K, d); Hessians on the hull with 0 where ``hull``.

        ``s_only`` (the faces, whose test needs ``S`` alone): ``Sd``'s enclosures are not computed (NaN).
        """
        K = len(lo)
        m = 0.5 * (lo + hi)
        r = np.nextafter(np.maximum(hi - m, m - lo), np.inf)
        (S, Sd), bad0 = self._eval(self.J0, np.vstack([lo, m]), np.vstack([hi, m]), s_only=s_only)
        (gS, gSd), bad1 = self._eval(self.J1, lo, hi, s_only=s_only)
        out = {
            "m": m,
            "r": r,
            "S_lo": S.lo[:K],
            "S_hi": S.hi[:K],
            "Sc": (S.lo[K:], S.hi[K:]),
            "Sdc": (Sd.lo[K:], Sd.hi[K:]),
            "gS": (gS.lo, gS.hi),
            "gSd": (gSd.lo, gSd.hi),
            "bad": bad0[:K] | bad0[K:] | bad1,
        }
        out["HS"] = np.full((K, 2, self.d, self.d), np.nan)
        out["HSd"] = np.full((K, 2, self.d, self.d), np.nan)
        idx = np.nonzero(hull)[0]
        if len(idx):
            hlo, hhi = np.minimum(lo[idx], 0.0), np.maximum(hi[idx], 0.0)
            (HS, HSd), bad2 = self._eval(self.J2, hlo, hhi)
            out["HS"][idx, 0], out["HS"][idx, 1] = HS.lo, HS.hi
            out["HSd"][idx, 0], out["HSd"][idx, 1] = HSd.lo, HSd.hi
            out["bad"][idx] |= bad2
        # mean-value lower bound of S
        S_mv = out["Sc"][0] - np.sum(np.maximum(np.abs(gS.lo), np.abs(gS.hi)) * r, axis=1)
        out["S_lo"] = np.maximum(out["S_lo"], S_mv)
        return out

    # ------------------------------------------------------------ tests (numpy screen)
    def screen(self, E: dict, alpha: float, level: float, k1_floor: float, lo, hi) -> dict:
        """Which boxes each test settles (float screen of the interval data)."""
        a2 = 2.0 * alpha
        drop = E["S_lo"] > level
        glo = E["gSd"][0] + a2 * E["gS"][0]
        ghi = E["gSd"][1] + a2 * E["gS"][1]
        Vc = E["Sdc"][1] + a2 * E["Sc"][1]
        Vhi = Vc + np.sum(np.maximum(np.abs(glo), np.abs(ghi)) * E["r"], axis=1)
        z2max = np.sum(np.maximum(lo**2, hi**2), axis=1)
        far_ok = Vhi < 0
        far_k1 = E["S_lo"] >= k1_floor * z2max
        has = ~np.isnan(E["HS"][:, 0, 0, 0])
        near_ok = np.zeros(len(lo), bool)
        near_k1 = np.zeros(len(lo), bool)
        if np.any(has):
            i = np.nonzero(has)[0]
            Vlo = -(E["HSd"][i, 1] + a2 * E["HS"][i, 1])
            Vup = -(E["HSd"][i, 0] + a2 * E["HS"][i, 0])
            near_ok[i] = eig_lower_interval(Vlo, Vup) >= 0
            near_k1[i] = eig_lower_interval(E["HS"][i, 0], E["HS"][i, 1]) / 2 >= k1_floor
        ok = ~E["bad"] & (drop | ((far_ok & far_k1) | (near_ok & near_k1)))
        return {"ok": ok, "drop": drop & ~E["bad"], "far": far_ok & far_k1, "near": near_ok & near_k1, "Vhi": Vhi}

    def is_near(self, lo, hi):
        w = np.max((hi - lo) / self.h, axis=1)
        dist = np.max(np.maximum(0.0, np.maximum(lo, -hi)) / self.h, axis=1)
        return dist <= self.near_factor * w

    # ------------------------------------------------------------ arb confirmation
    def confirm_tree(self, tree, kind, alpha, level, k1_floor, **kw) -> dict:
        """`confirm` on a tree's leaves (the interface `SplitProver.confirm_tree` shares)."""
        return self.confirm(tree.lo, tree.hi, kind, alpha, level, k1_floor, **kw)

    def confirm(self, lo, hi, kind, alpha, level, k1_floor, *, prec=64, chunk=256, deadline=np.inf) -> dict:
        """Re-prove every leaf in arb: ``kind`` per leaf in {"drop", "far", "near"}.

        Returns ``{"ok": bool array, "k1": float, "k2": float}`` with ``k1``,
        ``k2`` rigorous bounds of ``S / |z|^2`` over the non-dropped leaves. Past
        ``deadline`` (`time.perf_counter`), checked before each chunk of leaves, the
        leaves not yet re-proven stay ``ok = False`` (the proof is then inconclusive).
        """
        from flint import arb

        K = len(lo)
        ok = np.zeros(K, bool)
        k1s, k2s = [], []
        with arb_precision(prec):
            A2, C = arb(2) * arb(float(alpha)), arb(float(level))
            for s in range(0, K, chunk):
                if time.perf_counter() > deadline:
                    break
                sl = slice(s, min(K, s + chunk))
                res = self._confirm_chunk(lo[sl], hi[sl], kind[sl], A2, C, k1_floor)
                ok[sl] = res[0]
                k1s += res[1]
                k2s += res[2]
        return {"ok": ok, "k1": float(min(k1s)) if k1s else float("inf"), "k2": float(max(k2s)) if k2s else 0.0}

    def _confirm_chunk(self, lo, hi, kind, A2, C, k1_floor):
        from flint import arb

        K = len(lo)
        m = 0.5 * (lo + hi)
        r = np.nextafter(np.maximum(hi - m, m - lo), np.inf)
        ok = np.zeros(K, bool)
        k1s, k2s = [], []
        sub = np.nonzero(kind != "near")[0]
        if len(sub):
            outs = [0] if np.all(kind[sub] == "drop") else None  # dropped leaves (all of the faces') need S alone
            bk = ArbBackend(2 * len(sub))
            v0 = evaluate(
                self.J0,
                bk,
                [bk.from_bounds(np.vstack([lo[sub], m[sub]]), np.vstack([hi[sub], m[sub]])), bk.exact(self.theta)],
                outputs=outs,
            )
            bk1 = ArbBackend(len(sub))
            v1 = evaluate(self.J1, bk1, [bk1.from_bounds(lo[sub], hi[sub]), bk1.exact(self.theta)], outputs=outs)
            S, gS = v0[0], v1[0]
            Sd, gSd = (None, None) if outs else (v0[1], v1[1])
            bad = bk.invalid[: len(sub)] | bk.invalid[len(sub) :] | bk1.invalid
            n = len(sub)
            for t, i in enumerate(sub):
                if bad[t]:
                    continue
                ri = [arb(float(x)) for x in r[i]]
                dS = sum((abs(gS[t, j]).upper() * ri[j] for j in range(self.d)), arb(0))
                S_lo_mv = S[n + t]
                S_box = S[t]
                s_lower = max(float_lower(S_box), float_lower(S_lo_mv - dS))
                if kind[i] == "drop":
                    ok[i] = arb(s_lower) > C
                    continue
                assert Sd is not None and gSd is not None  # a leaf other than "drop": both were evaluated
                gV = [gSd[t, j] + A2 * gS[t, j] for j in range(self.d)]
                Vhi = Sd[n + t] + A2 * S[n + t] + sum((abs(g).upper() * ri[j] for j, g in enumerate(gV)), arb(0))
                z2max = sum(max(lo[i, j] ** 2, hi[i, j] ** 2) for j in range(self.d))
                z2max = float(np.nextafter(z2max * (1 + 4e-16 * self.d), np.inf))
                z2min = float(np.sum(np.where((lo[i] <= 0) & (hi[i] >= 0), 0.0, np.minimum(lo[i] ** 2, hi[i] ** 2))))
                z2min = float(np.nextafter(z2min * (1 - 4e-16 * self.d), -np.inf)) if z2min > 0 else 0.0
                k1 = float_lower(arb(s_lower) / arb(z2max))
                ok[i] = bool(Vhi < 0) and k1 >= k1_floor * (1 - 1e-9) and k1 > 0
                if ok[i]:
                    k1s.append(k1)
                    k2s.append(float_upper(S_box / arb(z2min)) if z2min > 0 else float("inf"))
        near = np.nonzero(kind == "near")[0]
        if len(near):
            bk = ArbBackend(len(near))
            HS, HSd = evaluate(
                self.J2,
                bk,
                [bk.from_bounds(np.minimum(lo[near], 0.0), np.maximum(hi[near], 0.0)), bk.exact(self.theta)],
            )
            for t, i in enumerate(near):
                if bk.invalid[t]:
                    continue
                mV = -(HSd[t] + A2 * HS[t])
                if not eig_lower_arb(mV, 0.0):
                    continue
                s1 = _prove_lower(HS[t])
                s2 = _prove_lower(-HS[t])
                if s1 is None or s1 / 2 < k1_floor * (1 - 1e-9) or s1 <= 0 or s2 is None:
                    continue
                ok[i] = True
                k1s.append(s1 / 2)
                k2s.append(-s2 / 2)
        return ok, k1s, k2s


def float_lower(b) -> float:
    """A float ``<=`` every point of the arb ball ``b`` (``-inf`` if not finite)."""
    from ._arb import arb_bounds

    return float(arb_bounds(np.array([b], dtype=object))[0][0])


def float_upper(b) -> float:
    from ._arb import arb_bounds

    return float(arb_bounds(np.array([b], dtype=object))[1][0])


def _prove_lower(A):
    """The largest of a few candidate lower bounds on ``lambda_min`` over the arb-ball matrix ``A`` that arb proves.

    Candidates start at the float screen's bound (midpoint eigenvalue less the
    radius's spectral bound) and back off; None if none is proven.
    """
    from ._arb import arb_bounds

    lo, hi = arb_bounds(A)
    guess = float(eig_lower_interval(lo[None], hi[None])[0])
    if not np.isfinite(guess):
        return None
    span = abs(guess) + 1e-300
    for s in (guess - 1e-9 * span, guess - 1e-6 * span, guess - 1e-3 * span, guess - 0.1 * span, guess - span):
        if eig_lower_arb(A, s):
            return s
    return None


# ---------------------------------------------------------------------------- the branch-and-bound loops
def _split(lo, hi, dim):
    """Bisect boxes ``k`` along ``dim[k]``: children (2K, d), ordered [left..., right...]."""
    K = len(lo)
    mid = 0.5 * (lo[np.arange(K), dim] + hi[np.arange(K), dim])
    lo2, hi2 = np.vstack([lo, lo]), np.vstack([hi, hi])
    hi2[np.arange(K), dim] = mid
    lo2[K + np.arange(K), dim] = mid
    return lo2, hi2


class _Tree:
    """Leaves of a partition with their cached enclosures (grown by `BoxProver.grow`)."""

    def __init__(self, lo, hi, depth, E):
        self.lo, self.hi, self.depth, self.E = lo, hi, depth, E

    def take(self, idx):
        return _Tree(self.lo[idx], self.hi[idx], self.depth[idx], _take(self.E, idx))

    @staticmethod
    def join(trees):
        trees = [t for t in trees if len(t.lo)]
        if not trees:
            return None
        return _Tree(
            np.vstack([t.lo for t in trees]),
            np.vstack([t.hi for t in trees]),
            np.concatenate([t.depth for t in trees]),
            _join([t.E for t in trees]),
        )


def _take(E, idx):
    return {k: (tuple(a[idx] for a in v) if isinstance(v, tuple) else v[idx]) for k, v in E.items()}


def _join(Es):
    out = {}
    for k, v in Es[0].items():
        if isinstance(v, tuple):
            out[k] = tuple(np.concatenate([E[k][i] for E in Es]) for i in range(len(v)))
        else:
            out[k] = np.concatenate([E[k] for E in Es])
    return out


def _grow(
    self, tree, alpha, level, k1_floor, *, deadline, max_boxes, faces=False, witness_fn=None, chunk=4096, last=False
):
    """Split failing leaves until all pass the screen (``"proven"``), a witness is confirmed, or the budget ends.

    Returns ``(status, tree, kinds, witness, boxes_examined)``: ``kinds`` per leaf of the final tree in
    {"drop", "far", "near"} when proven. Centres of failing boxes with ``V > 0`` (or, for ``faces``,
    ``S <= c``) in float are passed to ``witness_fn(points)``, which returns a confirmed witness or None.
    ``last`` (``deadline`` is the proof's own) changes nothing here: a round stops at the deadline between
    chunks of children, so it cannot overrun it (`SplitProver.grow` predicts its rounds instead).
    """
    examined = 0
    # the tree is screened once, then each round's children only (a box's tests do not depend on the others);
    # the deadline is checked between chunks of children: re-screening every leaf each round and enclosing all
    # children at once ran 32 s past a 60 s budget on 174,000 boxes
    sc = self.screen(tree.E, alpha, level, k1_floor, tree.lo, tree.hi)
    drop, near_ok, ok = sc["drop"], sc["near"], sc["drop"] if faces else sc["ok"]
    while True:
        if np.all(ok):
            kinds = np.where(drop, "drop", np.where(near_ok, "near", "far"))
            return "proven", tree, kinds, None, examined
        bad = np.nonzero(~ok)[0]
        fail = tree.take(bad)
        # witness candidates: float values at the failing boxes' centres
        S_m, Sd_m = (np.asarray(a) for a in self.point(fail.E["m"], self.theta))
        cand = (S_m <= level) if faces else ((S_m <= level) & (Sd_m + 2 * alpha * S_m > 0))
        if np.any(cand) and witness_fn is not None:
            w = witness_fn(fail.E["m"][cand][:8])
            if w is not None:
                return "refuted", tree, None, w, examined
        self.last_ok = (tree.depth, ok)  # what an inconclusive end leaves settled (`settled_fraction`)
        if time.perf_counter() > deadline or len(tree.lo) + len(bad) > max_boxes:
            return "inconclusive", tree, None, None, examined
        good = np.nonzero(ok)[0]
        keep = tree.take(good)
        dim = self._split_dims(fail, alpha, faces)
        lo2, hi2 = _split(fail.lo, fail.hi, dim)
        d2 = np.concatenate([fail.depth, fail.depth]) + 1
        for _ in range(self.splits_per_level - 1):  # fewer levels, fewer (costly) interpreter passes
            # the children inherit the parent's enclosures to choose their next dimension (only a heuristic)
            E2 = _take(fail.E, np.concatenate([np.arange(len(fail.lo))] * 2))
            E2["r"] = 0.5 * (hi2 - lo2)
            par = _Tree(lo2, hi2, d2, E2)
            dim = self._split_dims(par, alpha, faces)
            lo2, hi2 = _split(lo2, hi2, dim)
            d2 = np.concatenate([d2, d2]) + 1
            fail = _Tree(lo2, hi2, d2, _take(E2, np.concatenate([np.arange(len(E2["r"]))] * 2)))
            fail.E["r"] = 0.5 * (hi2 - lo2)
            if len(tree.lo) + len(lo2) > max_boxes:
                break
        # children grouped by parent (child i's parent is i mod len(bad)), so that the chunks done when the
        # deadline comes replace whole parents and their work is kept
        order = np.argsort(np.arange(len(lo2)) % len(bad), kind="stable")
        lo2, hi2, d2 = lo2[order], hi2[order], d2[order]
        per = len(lo2) // len(bad)
        chunk = max(per, chunk - chunk % per)
        parts = []
        for s in range(0, len(lo2), chunk):
            if time.perf_counter() > deadline:
                left = tree.take(bad[s // per :])  # the failing boxes not split yet
                tree, ok = _partial(keep, parts, left, alpha, level, k1_floor, faces, self)
                self.last_ok = (tree.depth, ok)
                return "inconclusive", tree, None, None, examined
            sl = slice(s, s + chunk)
            near = np.zeros(len(lo2[sl]), bool) if faces else self.is_near(lo2[sl], hi2[sl])
            parts.append(_Tree(lo2[sl], hi2[sl], d2[sl], self.enclose(lo2[sl], hi2[sl], near, s_only=faces)))
            examined += len(lo2[sl])
        child = _Tree.join(parts)
        assert child is not None  # the (non-empty) children of the failing boxes
        c = self.screen(child.E, alpha, level, k1_floor, child.lo, child.hi)
        joined = _Tree.join([keep, child])
        assert joined is not None
        tree = joined
        drop = np.concatenate([drop[good], c["drop"]])
        near_ok = np.concatenate([near_ok[good], c["near"]])
        ok = np.concatenate([np.ones(len(good), bool), c["drop"] if faces else c["ok"]])


def _partial(keep, parts, left, alpha, level, k1_floor, faces, pr):
    """The tree when the deadline ends a round: the passed leaves, the children enclosed so far, the failing
    boxes left unsplit; and which of them pass (the children screened, the others as they were)."""
    child = _Tree.join(parts)
    ok_c = np.zeros(0, bool)
    if child is not None:
        c = pr.screen(child.E, alpha, level, k1_floor, child.lo, child.hi)
        ok_c = c["drop"] if faces else c["ok"]
    tree = _Tree.join([keep, *([child] if child is not None else []), left])
    assert tree is not None
    return tree, np.concatenate([np.ones(len(keep.lo), bool), ok_c, np.zeros(len(left.lo), bool)])


def _refine(self, sub, faces=False):
    """Children of leaves that failed their arb confirmation: each bisected along its widest coordinate."""
    dim = np.argmax((sub.hi - sub.lo) / self.h, axis=1)
    lo2, hi2 = _split(sub.lo, sub.hi, dim)
    near = np.zeros(len(lo2), bool) if faces else self.is_near(lo2, hi2)
    return _Tree(lo2, hi2, np.concatenate([sub.depth, sub.depth]) + 1, self.enclose(lo2, hi2, near, s_only=faces))


def _split_dims(self, fail, alpha, faces):
    w = (fail.hi - fail.lo) / self.h
    free = w > 0
    widest = np.argmax(np.where(free, w, -1.0), axis=1)
    if faces:
        g = np.maximum(np.abs(fail.E["gS"][0]), np.abs(fail.E["gS"][1])) * fail.E["r"]
    else:
        glo = fail.E["gSd"][0] + 2 * alpha * fail.E["gS"][0]
        ghi = fail.E["gSd"][1] + 2 * alpha * fail.E["gS"][1]
        g = np.maximum(np.abs(glo), np.abs(ghi)) * fail.E["r"]
    g = np.where(free & np.isfinite(g), g, -1.0)
    near = ~np.isnan(fail.E["HS"][:, 0, 0, 0])
    use_g = ~near & np.all(np.isfinite(np.where(free, g, 0.0)), axis=1) & (g.max(axis=1) > 0)
    return np.where(use_g, np.argmax(g, axis=1), widest)


def _root(self, faces):
    """The initial partition: the box itself, or its 2d faces."""
    h = self.h
    if not faces:
        lo, hi = -h[None].copy(), h[None].copy()
    else:
        lo = np.repeat(-h[None], 2 * self.d, axis=0)
        hi = np.repeat(h[None], 2 * self.d, axis=0)
        for j in range(self.d):
            lo[2 * j, j] = hi[2 * j, j] = -h[j]
            lo[2 * j + 1, j] = hi[2 * j + 1, j] = h[j]
    near = np.zeros(len(lo), bool) if faces else self.is_near(lo, hi)
    return _Tree(lo, hi, np.zeros(len(lo), int), self.enclose(lo, hi, near, s_only=faces))


def _check_point(self, z, alpha, level, faces, prec=128):
    """Arb check of a witness: ``S(z) <= c`` and (unless ``faces``) ``V(z) > 0``, ``z`` in the box; returns floats."""
    from flint import arb

    z = np.asarray(z, dtype=np.float64)
    if np.any(np.abs(z) > self.h):
        return None
    if faces and not np.any(np.abs(z) == self.h):
        return None
    with arb_precision(prec):
        bk = ArbBackend(1)
        S, Sd = evaluate(self.J0, bk, [bk.exact(z), bk.exact(self.theta)])
        S, Sd = S[0], Sd[0]
        V = Sd + arb(2) * arb(float(alpha)) * S
        if bk.invalid[0] or not (S <= arb(float(level))):
            return None
        if not faces and not (V > 0):
            return None
        return {
            "S": float(S.mid()),
            "Sdot": float(Sd.mid()),
            "V": float(V.mid()),
            "rate_at_witness": float((-Sd / (arb(2) * S)).mid()) if S > 0 else float("nan"),
            "arithmetic": f"arb, {prec} bits",
        }


BoxProver.grow = _grow
BoxProver.refine = _refine
BoxProver._split_dims = _split_dims
BoxProver.root = _root
BoxProver.check_point = _check_point
