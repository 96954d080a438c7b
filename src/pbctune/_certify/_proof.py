r"""Rigorous proof of a certificate's claim on its whole sublevel set (issue 10).

For the closed loop (16)-(17), ``S = H + eps p^T Phi grad U`` of (2) (or its
``theta`` families), a region ``B0`` (a `Box`), a rate ``alpha`` and a level
``c``, `prove_claim` proves, with interval branch and bound re-confirmed in arb
ball arithmetic, on ``Omega_c = {x in B0 : S(x) <= c}``:

(a) ``S > c`` on the faces of ``B0`` (so ``Omega_c`` is forward invariant once (c) holds);
(b) ``k1 ||x - x*||^2 <= S <= k2 ||x - x*||^2`` with rigorous ``k1 > 0``, ``k2``;
(c) ``Sdot + 2 alpha S <= 0`` on all of ``Omega_c``, the equilibrium included (6)-(8),
    hence ``||x(t) - x*|| <= sqrt(k2/k1) ||x0 - x*|| exp(-alpha t)`` from ``x0`` in ``Omega_c``.

The functions proven are written here from the closed loop's own ``M_d^-1``,
``U_d`` and ``F_d`` (16)-(17), not from the package's formula (8) for ``Sdot``:
``Sdot = grad S . F_d grad H_d`` by autodiff. The whole state is branched (``method="full"``,
``2n`` dimensions) or its configuration half only (``"split"``, with the momentum bounds that
``S <= c`` implies). `pbctune._certify._proof_rate.prove_rate` bisects on ``alpha`` for the largest
proven rate.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Any, Optional

import numpy as np

from .._errors import PbcError
from .._rigorous._arb import ArbBackend
from .._rigorous._bnb import BoxProver
from .._rigorous._interval import IntervalBackend
from .._rigorous._interval_sound import SoundIntervalBackend
from .._rigorous._split import SplitProver
from ._falsify import face_model_minima
from ._proof_model import _model_functions
from ._proof_result import ASSUMPTIONS, Proof, claim_of

__all__ = ["Proof", "prove_claim", "claim_of", "ASSUMPTIONS", "METHODS", "SETUP"]

#: Stage name of the session's construction in ``Proof.info["seconds_by_stage"]``: S, Sdot and their
#: derivatives traced into one program for the interpreter.
SETUP = "setup: S, Sdot and derivatives traced"
TRACED = "setup: higher derivatives traced"

#: Branch-and-bound methods: "split" partitions the q-half of the state only, with the p bounds that
#: ``S <= c`` implies (`SplitProver`); "full" partitions the whole state (`BoxProver`).
METHODS = ("split", "full")


def settled_fraction(depth, ok) -> float:
    """Share of a partition's measure in the boxes that passed: a box ``d`` bisections deep is ``2^-d`` of its root.

    Every root box (the region's q-box, or one face) weighs the same.
    """
    w = np.exp2(-np.asarray(depth, float))
    return float(np.sum(w[np.asarray(ok, bool)]) / np.sum(w)) if len(w) else 0.0


def _percent(x: float) -> str:
    """``x`` as a percentage rounded down to 0.1 % (a share short of the whole never reads "100.0 %")."""
    return f"{np.floor(1000 * x) / 10:.1f} %"


def bottleneck(seconds: dict, progress: list) -> str:
    """One line for an inconclusive proof: the stage that took the most time, and the last stage left unfinished."""
    if not seconds:
        return "no stage ran"
    stage = max(seconds, key=lambda k: seconds[k])
    total = sum(seconds.values())
    line = f"{stage}: {seconds[stage]:.1f} of {total:.1f} s"
    if progress:
        last = progress[-1]
        rate = f" at alpha = {last['alpha']:.6g}" if last["alpha"] > 0 else ""
        line += (
            f"; last unfinished: {last['stage']}{rate}, {_percent(last['settled'])} of its partition"
            f" settled ({last['boxes']} boxes)"
        )
    return line


_CACHE: dict = {}


def _prover(cl, fam, theta, region, near_factor=1.0, dissipation=True) -> BoxProver:
    n = cl.n
    h = np.asarray(region.half_widths(n), dtype=np.float64)
    key = (id(cl), id(fam), region.coordinates, h.tobytes(), np.asarray(theta, float).tobytes(), dissipation)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is cl and hit[1] is fam:
        return hit[2]
    S, Sd = _model_functions(cl, fam, region.coordinates, dissipation)
    pr = BoxProver(S, Sd, theta, h, near_factor=near_factor)
    if len(_CACHE) > 16:
        _CACHE.clear()
    _CACHE[key] = (cl, fam, pr)
    return pr


def _resolve(closed_loop, lyapunov):
    """``(family, theta)`` from a `Lyapunov`, a ``(LyapunovFamily, theta)`` pair or a ``(Certificate, which)`` pair."""
    from ._lyapunov import Lyapunov, LyapunovFamily

    if isinstance(lyapunov, Lyapunov):
        spec = lyapunov.phi_const if lyapunov.phi_spec is None else lyapunov.phi_spec
        return LyapunovFamily(lyapunov.cf, "phi", spec), np.atleast_1d(np.asarray(lyapunov.eps, float))
    fam, theta = lyapunov
    if not isinstance(fam, LyapunovFamily):
        raise PbcError("lyapunov must be a Lyapunov, or a pair (LyapunovFamily, theta).")
    return fam, np.asarray(theta, float).reshape(-1)


# ----------------------------------------------------------------------------- falsification (float) + arb check
def _falsify(pr: BoxProver, alpha, level, seed=0, n=4096, faces=False):
    """Sampled search for a witness (float), confirmed in arb; returns a witness dict or None."""
    from scipy.stats import qmc

    d, h = pr.d, pr.h
    rng = np.random.default_rng(seed)
    # scipy's @_transition_to_rng wrapper still accepts ``seed=``; its signature (what pyright sees) names only ``rng``
    u = qmc.Sobol(d, scramble=True, seed=rng).random(n) * 2 - 1  # pyright: ignore[reportCallIssue]
    if faces:
        ax = rng.integers(0, d, size=n)
        u[np.arange(n), ax] = rng.choice([-1.0, 1.0], size=n)
        # and each face's minimizer of S's quadratic model at 0, where a certificate's level was found (its set
        # touches the region there): measured, the random samples alone came within 0.15 % (IWP) and 1.3 %
        # (Pelican) of the faces' least S, these points and their clouds within 2e-6
        pts = np.vstack([u * h, face_model_minima(pr.hess0[0], h)])
    else:
        pts = np.vstack([u * h * s for s in (1.0, 0.3, 0.1, 1e-2, 1e-3)])
        H = pr.hess0[1] + 2 * alpha * pr.hess0[0]  # Hessian of V at 0: positive directions violate near x*
        w, vec = np.linalg.eigh(0.5 * (H + H.T))
        if w[-1] > 0:
            v = vec[:, -1] / np.max(np.abs(vec[:, -1]) / h)
            pts = np.vstack([pts] + [s * v for s in np.geomspace(1e-4, 1.0, 13)])
    for rnd in range(4):
        S, Sd = (np.asarray(a) for a in pr.point(pts, pr.theta))
        V = Sd + 2 * alpha * S
        if faces:
            score = level - S
        else:
            score = np.where(S <= level, V / np.maximum(np.sum((pts / h) ** 2, axis=1), 1e-300), -np.inf)
        best = np.argsort(-score)[:32]
        good = best[score[best] >= 0] if faces else best[(score[best] > 0)]
        for i in good[:8]:
            w = pr.check_point(pts[i], alpha, level, faces)
            if w is not None:
                return dict(w, z=pts[i])
        if rnd == 3:
            break
        sc = 0.05 / 4**rnd
        c = pts[best[np.isfinite(score[best])]]
        if len(c) == 0:
            break
        cloud = np.repeat(c, 64, axis=0) + rng.normal(scale=sc, size=(64 * len(c), d)) * h
        if faces:
            src = np.repeat(c, 64, axis=0)
            on = np.abs(src) == h
            cloud = np.where(on, src, cloud)
        pts = np.vstack([c, np.clip(cloud, -h, h)])
    return None


def _witness_fn(pr, alpha, level, faces):
    def fn(points):
        for z in points:
            w = pr.check_point(z, alpha, level, faces)
            if w is not None:
                return dict(w, z=np.asarray(z))
        return None

    return fn


# ----------------------------------------------------------------------------- the session: faces once, tree reused
class _Session:
    """One ``(closed loop, S, region, c)``: the faces' proof and the decrease tree, reused across rates."""

    # set by `_session` after construction
    method: str
    cl: Any
    coords: str
    cf: Any
    gstar: float

    def __init__(self, pr: Any, level: float, k1_floor: float, max_boxes: int, seed: int):  # BoxProver | SplitProver
        self.pr, self.level, self.k1_floor, self.max_boxes, self.seed = pr, float(level), k1_floor, max_boxes, seed
        self.faces = None  # (status, witness, k-info) once done
        self.tree: Optional[Any] = None  # a _Tree (full) or _STree (split)
        self.boxes = 0
        self.depth = 0
        self.seconds: dict[str, float] = {}  # wall-clock seconds by stage (`_timed`)
        self.progress: list[dict] = []  # each inconclusive end: its stage, rate and settled share (`_settle`)

    def trace_s(self) -> float:
        """Seconds spent so far tracing the programs of higher derivatives, on first use (`_split_refine.program`)."""
        return float(getattr(getattr(self.pr, "base", self.pr), "trace_s", 0.0))

    @contextmanager
    def _timed(self, stage: str):
        t, tr = time.perf_counter(), self.trace_s()
        try:
            yield
        finally:
            traced = self.trace_s() - tr  # counted as setup, not as the stage that first needed the programs
            self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - t - traced
            if traced > 0:
                self.seconds[TRACED] = self.seconds.get(TRACED, 0.0) + traced

    def _settle(self, stage: str, alpha: float, depth, ok) -> None:
        """Record an inconclusive end: the share of the stage's partition whose boxes passed."""
        self.progress.append(
            {"stage": stage, "alpha": float(alpha), "settled": settled_fraction(depth, ok), "boxes": int(len(ok))}
        )

    def _count(self, tree, examined):
        self.boxes += examined
        if tree is not None and len(tree.depth):
            self.depth = max(self.depth, int(tree.depth.max()))

    def prove_faces(self, deadline, screen_s=None):
        """(a) on this level: ``(status, witness)``; the screen stops ``screen_s`` seconds after it starts, or at
        ``deadline`` (the default and the latest)."""
        if self.faces is not None:
            return self.faces
        pr, c = self.pr, self.level
        with self._timed("(a) faces: sampled falsifier"):
            w = _falsify(pr, 0.0, c, seed=self.seed, faces=True)
        if w is not None:
            self.faces = ("refuted", dict(w, part="(a) S <= c on the region's boundary"))
            return self.faces
        with self._timed("(a) faces: screen"):
            root = pr.root(faces=True)
            self.boxes += len(root.lo)
            st, tree, kinds, w, ex = pr.grow(
                root,
                0.0,
                c,
                0.0,
                deadline=deadline if screen_s is None else min(deadline, time.perf_counter() + screen_s),
                max_boxes=self.max_boxes,
                faces=True,
                witness_fn=_witness_fn(pr, 0.0, c, True),
            )
        self._count(tree, ex)
        if st == "refuted":
            self.faces = ("refuted", dict(w, part="(a) S <= c on the region's boundary"))
        elif st == "proven":
            with self._timed("(a) faces: arb"):
                ok = _confirm(pr, tree, kinds, 0.0, c, 0.0, deadline, self, faces=True)
            self.faces = ("proven", None) if ok is not None else ("inconclusive", None)
        else:
            if pr.last_ok is not None:
                self._settle("(a) faces: screen", 0.0, *pr.last_ok)
            return ("inconclusive", None)  # not cached: a later call with more time may finish
        return self.faces

    def screen(self, alpha, deadline, last=False):
        """Screen (numpy intervals) the decrease at ``alpha`` on the persistent tree: (status, kinds, witness);
        ``last``: ``deadline`` is the proof's own (`SplitProver.grow` does not start a round it would overrun)."""
        pr = self.pr
        with self._timed("(c) decrease: screen"):
            if self.tree is None:
                self.tree = pr.root(faces=False)
                self.boxes += 1
            st, tree, kinds, w, ex = pr.grow(
                self.tree,
                alpha,
                self.level,
                self.k1_floor,
                deadline=deadline,
                max_boxes=self.max_boxes,
                last=last,
                witness_fn=_witness_fn(pr, alpha, self.level, False),
            )
        self.tree = tree
        self._count(tree, ex)
        if st == "inconclusive" and pr.last_ok is not None:
            self._settle("(c) decrease: screen", alpha, *pr.last_ok)
        if w is not None:
            w = dict(w, part="(c) Sdot + 2 alpha S > 0 in {S <= c}")
        return st, kinds, w


#: rounds of split, re-screen and re-confirm for leaves that fail in arb (midpoint-radius balls are wider than the
#: screen's endpoint intervals on large boxes); the deadline bounds them all
MAX_DEPTH = 8


def _confirm(pr, tree, kinds, alpha, level, k1_floor, deadline, sess, faces=False):
    """Arb re-proof of every leaf; failed leaves are split, re-screened and re-confirmed (`MAX_DEPTH` rounds).

    Returns ``(k1, k2)`` (``(inf, 0)`` for faces) or None; a None records (`_Session._settle`) the share of the
    partition arb re-proved on its first pass.
    """
    first: list = []
    r = _confirm_rounds(pr, tree, kinds, alpha, level, k1_floor, deadline, sess, faces, 0, first)
    if r is None and first:
        sess._settle("(a) faces: arb" if faces else "(c) decrease: arb", alpha, tree.depth, first[0])
    return r


def _confirm_rounds(pr, tree, kinds, alpha, level, k1_floor, deadline, sess, faces, depth, first):
    res = pr.confirm_tree(tree, kinds, alpha, level, k1_floor, deadline=deadline)
    k1, k2 = res["k1"], res["k2"]
    if depth == 0:
        first.append(res["ok"])
    bad = np.nonzero(~res["ok"])[0]
    if len(bad) == 0:
        return k1, k2
    if depth >= MAX_DEPTH or time.perf_counter() > deadline:
        return None
    child = pr.refine(tree.take(bad), faces)
    sess.boxes += len(child.lo)
    st, child, ck, _, ex = pr.grow(
        child, alpha, level, k1_floor, deadline=deadline, max_boxes=sess.max_boxes, faces=faces
    )
    sess._count(child, ex)
    if st != "proven":
        return None
    r = _confirm_rounds(pr, child, ck, alpha, level, k1_floor, deadline, sess, faces, depth + 1, first)
    if r is None:
        return None
    return min(k1, r[0]), max(k2, r[1])


def _local_rate_of_S(pr: BoxProver) -> float:
    import scipy.linalg

    HS, HSd = (0.5 * (a + a.T) for a in pr.hess0)
    if np.linalg.eigvalsh(HS)[0] <= 0:
        return -np.inf
    return float(0.5 * scipy.linalg.eigh(-HSd, HS, eigvals_only=True)[0])


def _k1_floor(pr, k1_floor):
    if k1_floor is not None:
        return float(k1_floor)
    lam = np.linalg.eigvalsh(0.5 * (pr.hess0[0] + pr.hess0[0].T))[0] / 2
    return float(max(lam, 0.0) * 0.05)


def _result(sess, status, alpha, proven, t0, witness=None, k=(np.nan, np.nan), parts=None, info=None):
    if witness is not None and "z" in witness:
        witness = dict(witness, state=_to_state(sess, witness["z"]))
    if sess.method == "split":
        arith = (
            f"q-boxes with p bounds; {IntervalBackend.name} screen; every leaf re-proven: its programs enclosed "
            f"in {SoundIntervalBackend.name}, its tests in {ArbBackend.name} (64 bits); witnesses in arb at 128 bits"
        )
    else:
        arith = (
            f"boxes of the whole state; {IntervalBackend.name} screen; every leaf re-proven in {ArbBackend.name} "
            "(64 bits); witnesses in arb at 128 bits"
        )
    info = dict(info or {}, grad_Ud_at_q_star=sess.gstar)
    info["seconds_by_stage"] = {k: round(v, 3) for k, v in sess.seconds.items()}
    info["progress"] = list(sess.progress)
    if status == "inconclusive":
        info["bottleneck"] = bottleneck(sess.seconds, sess.progress)
    return Proof(
        status=status,
        alpha=float(alpha),
        proven_rate=float(proven),
        level=sess.level,
        witness=witness,
        k1=float(k[0]),
        k2=float(k[1]),
        boxes=sess.boxes,
        max_depth=sess.depth,
        seconds=time.perf_counter() - t0,
        arithmetic=arith,
        parts=parts or {},
        info=info,
    )


def _to_state(sess, z):
    cl, coords = sess.cl, sess.coords
    n = cl.n
    z = np.asarray(z, float)
    if coords == "original":
        return (np.asarray(cl.x_star) + z).tolist()
    import jax.numpy as jnp

    return np.asarray(sess.cf.from_canonical(jnp.asarray(z))).tolist() if n else z.tolist()


def _session(closed_loop, lyapunov, region, level, k1_floor, max_boxes, seed, method="full", dissipation=True):
    if not hasattr(region, "half_widths"):
        raise PbcError("prove supports Box regions only (a Ball region has no faces to branch on); use a Box.")
    fam, theta = _resolve(closed_loop, lyapunov)
    if method not in METHODS:
        raise PbcError(f"method must be one of {', '.join(map(repr, METHODS))}; got {method!r}.")
    pr = _prover(closed_loop, fam, theta, region, dissipation=dissipation)
    k1f = _k1_floor(pr, k1_floor)
    if method == "split":
        pr = SplitProver(pr, closed_loop.n, float(level))
    sess = _Session(pr, level, k1f, max_boxes, seed)
    sess.method = method
    sess.cl, sess.coords, sess.cf = closed_loop, region.coordinates, fam.cf
    import jax

    sess.gstar = float(np.max(np.abs(np.asarray(jax.grad(closed_loop.Ud)(closed_loop.q_star)))))
    return sess


def _prove_at(sess, alpha, t0, deadline):
    """The claim at one ``alpha``: faces, sampled falsifier, screen, arb confirmation.

    Where the faces' proof is inconclusive, the sampled falsifier of (c) still runs: a false rate is refuted
    by its witness whether or not (a) could be settled in time.
    """
    st, w = sess.prove_faces(deadline)
    parts = {"(a) faces": st}
    if st in ("proven", "inconclusive"):
        with sess._timed("(c) decrease: sampled falsifier"):
            wc = _falsify(sess.pr, alpha, sess.level, seed=sess.seed)
        if wc is not None:
            parts["(c) decrease"] = "refuted"
            wc = dict(wc, part="(c) Sdot + 2 alpha S > 0 in {S <= c}")
            return _result(sess, "refuted", alpha, np.nan, t0, wc, parts=parts)
    if st != "proven":
        return _result(sess, st, alpha, np.nan, t0, w, parts=parts)
    st, kinds, w = sess.screen(alpha, deadline)
    parts["(c) decrease"] = st
    if st != "proven":
        return _result(sess, st, alpha, np.nan, t0, w, parts=parts)
    with sess._timed("(c) decrease: arb"):
        k = _confirm(sess.pr, sess.tree, kinds, alpha, sess.level, sess.k1_floor, deadline, sess)
    if k is None:
        parts["(c) decrease"] = "inconclusive (arb confirmation)"
        return _result(sess, "inconclusive", alpha, np.nan, t0, parts=parts)
    parts["(b) envelope"] = "proven" if k[0] > 0 else "inconclusive"
    status = "proven" if k[0] > 0 else "inconclusive"
    res = _result(
        sess,
        status,
        alpha,
        alpha if status == "proven" else np.nan,
        t0,
        k=k,
        parts=parts,
        info={
            "leaves": int(len(sess.tree.lo)),
            "near_leaves": int(np.sum(kinds == "near")),
            "outside_leaves": int(np.sum(kinds == "drop")),
        },
    )
    res.leaves = (sess.tree.lo.copy(), sess.tree.hi.copy(), kinds)
    return res


def prove_claim(
    closed_loop,
    lyapunov,
    region,
    alpha: float,
    level: float,
    *,
    budget_s: float = 60.0,
    max_boxes: int = 400_000,
    k1_floor: Optional[float] = None,
    seed: int = 0,
    method: str = "full",
) -> Proof:
    r"""Prove (or refute) a certificate's claim (a)-(c) on ``Omega_c = {x in region : S(x) <= c}``.

    Parameters
    ----------
    closed_loop : ClosedLoop
    lyapunov : Lyapunov or (LyapunovFamily, theta)
        ``S`` of (2): a `Lyapunov` (its ``eps`` and ``Phi``), or a family and its parameter vector.
    region : Box
        In original (default) or canonical coordinates, as in `certify`.
    alpha : float
        The claimed rate (1/s, for ``||x - x*||``): ``Sdot <= -2 alpha S``.
    level : float
        ``c``.
    budget_s : float
        Wall-clock budget; past it the answer is "inconclusive".
    max_boxes : int
        Bound on the partition's size.
    k1_floor : float, optional
        Leaves must show ``S >= k1_floor |z|^2``; default 5 % of ``lambda_min(Hess S(x*))/2``.
    method : {"split", "full"}
        "split" branches over the configuration half of the state only, with the bounds on the
        momenta that ``S <= c`` implies and Taylor forms in the momenta; "full" (default) branches over the
        whole state.

    Returns
    -------
    Proof
        "proven": (a)-(c) hold with the reported ``k1 > 0``, ``k2``; "refuted":
        ``witness`` is a state where the claim fails, re-evaluated in arb; else "inconclusive".
    """
    t0 = time.perf_counter()
    sess = _session(closed_loop, lyapunov, region, level, k1_floor, max_boxes, seed, method)
    sess.seconds[SETUP] = time.perf_counter() - t0
    return _prove_at(sess, float(alpha), t0, t0 + budget_s)
