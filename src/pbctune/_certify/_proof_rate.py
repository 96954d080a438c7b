"""The largest proven rate of a certificate's ``S`` (issue 10): bisection on ``alpha`` over `prove_claim`'s parts.

The claim at one rate, its session (faces, decrease tree) and the arithmetic are `pbctune._certify._proof`;
this module chooses the level whose faces can be proven (`LEVEL_BACKOFF`) and the rates to try.
"""

from __future__ import annotations

import time
from typing import Optional

import numpy as np

from ._proof import SETUP, _falsify, _local_rate_of_S, _prove_at, _result, _session, _to_state
from ._proof_result import Proof, claim_of

__all__ = [
    "FACES_SCREEN_SHARE",
    "FACES_SHARE",
    "DEFER_GAIN",
    "DEFER_SHARE",
    "LEVEL_BACKOFF",
    "QUICK_SHARE",
    "SOFT_CAP_S",
    "prove_rate",
]


#: Levels tried below the claimed one when the faces' proof is inconclusive there: (relative drop, share of the
#: budget). On the claimed level the minimum of S over the boundary must be enclosed to its own margin (1e-6
#: relative); with each face box's bound taken around the minimizer of S in its free momenta (`SplitProver`) the
#: screen does that in 0.5-6 s (inertia-wheel pendulum, Pelican, PERA S1-S3 on 2 cores; before, around p = 0,
#: PERA S1 took 65 s and the inertia-wheel pendulum did not finish), so one step of 1 % is kept for loops whose
#: faces are harder than that.
LEVEL_BACKOFF = ((1e-2, 0.3),)

#: Share of the budget for the faces on the claimed level (and on each level a face witness forces).
FACES_SHARE = 0.5

#: Share of the budget for the float screen of the faces on the claimed level (the arb re-proof has the rest of
#: `FACES_SHARE`). Measured (2 cores): PERA S1-S3's screens take 4-6 s there, the inertia-wheel pendulum's and
#: the Pelican's under 1 s.
FACES_SCREEN_SHARE = 0.15


#: seconds left at which a bisection converged below a rate that only ran out of time tries above it again
SOFT_CAP_S = 1.0

#: a step whose screen took less than this share of its time lifts a cap that a time-out set (halfway to the bound)
QUICK_SHARE = 0.25

#: a screened rate less than this much above the proven one whose re-proof in arb (the last one's seconds per
#: leaf) would take more than `DEFER_SHARE` of the time left is re-proven at the end, with the time kept for it
DEFER_GAIN = 0.1
DEFER_SHARE = 0.05


def _faces(make, level, adjust_level, t0, deadline):
    """``(session, status, witness, note)``: (a) proven on the claimed level, or on the largest level below it found.

    A face witness inside the claimed set lowers the level below its ``S`` (the set leaves the region); an
    inconclusive proof, given `FACES_SHARE` of the budget, is retried on the levels of `LEVEL_BACKOFF`. ``note``
    records the claimed level and why it was lowered (None if it was not). ``make(c)`` is the session at level ``c``.
    """
    budget = deadline - t0
    share = FACES_SHARE * budget
    sess = make(level)
    # the claimed level: a set that touches a face within the 1e-6 margin makes the screen split without end,
    # so the screen gets `FACES_SCREEN_SHARE`; a screen that finishes gets the rest of the share for arb
    now = time.perf_counter()
    st, w = sess.prove_faces(min(deadline, now + share), FACES_SCREEN_SHARE * budget)
    note = None
    for _ in range(6):  # the claimed level leaves the region: prove on the largest sublevel set the faces allow
        if st != "refuted" or not adjust_level:
            break
        assert w is not None  # a refuted faces proof carries its witness
        note = note or {"claimed_level": float(level), "face_witness": _to_state(sess, w["z"])}
        sess = make(float(w["S"]) * (1 - 1e-6))
        st, w = sess.prove_faces(min(deadline, time.perf_counter() + share))
    base = sess.level
    for drop, part in LEVEL_BACKOFF if adjust_level else ():
        if st != "inconclusive" or time.perf_counter() >= deadline:
            break
        note = note or {"claimed_level": float(level)}
        note["faces_inconclusive_at"] = float(sess.level)
        sess = make(base * (1 - drop))
        st, w = sess.prove_faces(min(deadline, time.perf_counter() + part * budget))
    return sess, st, w, note


def prove_rate(
    certificate=None,
    which: str = "best",
    *,
    closed_loop=None,
    lyapunov=None,
    region=None,
    level: Optional[float] = None,
    alpha_max: Optional[float] = None,
    budget_s: float = 60.0,
    rel_tol: float = 2e-3,
    max_boxes: int = 400_000,
    k1_floor: Optional[float] = None,
    adjust_level: bool = True,
    seed: int = 0,
    method: str = "full",
) -> Proof:
    r"""The largest proven rate of ``S`` on ``Omega_c``: bisection on ``alpha``, the tree reused across steps.

    Give a `Certificate` (and ``which`` of its rates) or the parts
    (``closed_loop``, ``lyapunov``, ``region``, ``level``; ``alpha_max`` optional).
    Rates are bisected in ``(0, hi]``, ``hi = min(alpha_max, local rate of S at x*)``,
    from ``0.9 hi``; each step's screen gets at most 30 % of the budget left (a step that runs out
    counts as failed; one whose time went to tracing programs on first use is tried once more, with the
    time it lost), and a rate the screen passes is re-proven in arb at once, so the best rate
    proven so far is in hand whenever the budget ends (a gain under `DEFER_GAIN` whose re-proof
    would take long is re-proven at the end, in the time kept for it); a confirmed witness lowers ``hi``
    to its own ``-Sdot/(2S)``, a step that runs out of time lowers it only until a rate below it
    settles at once or the bisection converges with time left (then it goes on halfway above).
    The budget is a hard deadline: the re-proof in arb stops at it
    (checked between chunks of leaves), and a proof it cuts short is "inconclusive". With ``adjust_level``,
    a level whose set leaves the region (a face witness with ``S(w) <= c``) is
    lowered below ``S(w)`` until (a) is proven, and a level whose faces' proof is inconclusive
    within half of the budget is lowered by 1 % (`LEVEL_BACKOFF`); ``info`` records
    the claimed level (and the face witness, or the level where the faces were inconclusive), and
    ``level`` is the one proven.

    Returns
    -------
    Proof
        ``proven_rate`` (NaN if none), ``status`` of the claim ``alpha_max`` if
        given (else of the proven rate), ``info["tried"]``: the rates tried.
    """
    t0 = time.perf_counter()
    deadline = t0 + budget_s
    if certificate is not None:
        cl = claim_of(certificate, which)
        closed_loop, lyapunov, region = cl["closed_loop"], cl["lyapunov"], cl["region"]
        level = cl["level"] if level is None else level
        alpha_max = cl["alpha"] if alpha_max is None else alpha_max

    made: list = []

    def make(c):  # a session per level; the traced programs are shared, and so are the stages' records
        t = time.perf_counter()
        sess = _session(closed_loop, lyapunov, region, c, k1_floor, max_boxes, seed, method)
        if made:
            sess.seconds, sess.progress = made[-1].seconds, made[-1].progress
        sess.seconds[SETUP] = sess.seconds.get(SETUP, 0.0) + time.perf_counter() - t
        made.append(sess)
        return sess

    sess, st, w, level_note = _faces(make, level, adjust_level, t0, deadline)
    if st != "proven":
        return _result(
            sess,
            st,
            alpha_max if alpha_max is not None else np.nan,
            np.nan,
            t0,
            w,
            parts={"(a) faces": st},
            info=level_note,
        )
    hi = _local_rate_of_S(sess.pr)
    claim_status, claim_witness = None, None
    if alpha_max is not None and alpha_max > hi:  # above the local rate of S: look for the witness near x*
        with sess._timed("(c) decrease: sampled falsifier"):
            claim_witness = _falsify(sess.pr, alpha_max, sess.level, seed=seed)
        if claim_witness is not None:
            claim_witness = dict(claim_witness, part="(c) Sdot + 2 alpha S > 0 in {S <= c}")
            claim_status = "refuted"
    hi = min(hi, alpha_max) if alpha_max is not None else hi
    tried, proof, claim_status, claim_witness = _bisect(
        sess, hi, rel_tol, t0, deadline, alpha_max, claim_status, claim_witness
    )
    if proof is None:
        return _result(
            sess,
            "inconclusive" if claim_status is None else claim_status,
            alpha_max if alpha_max is not None else np.nan,
            np.nan,
            t0,
            claim_witness,
            parts={"(a) faces": "proven"},
            info={"tried": tried},
        )
    if alpha_max is not None:
        proof.info["claimed_rate"] = float(alpha_max)
        proof.info["claim_status"] = "proven" if proof.proven_rate >= alpha_max else claim_status or "not proven"
        if claim_witness is not None and proof.proven_rate < alpha_max:
            proof.witness = dict(claim_witness, state=_to_state(sess, claim_witness["z"]))
    proof.info["tried"] = tried
    if level_note is not None:
        proof.info.update(level_note)
        proof.info["level_lowered"] = True
    proof.info["seconds_by_stage"] = {k: round(v, 3) for k, v in sess.seconds.items()}  # the later rates too
    proof.info["progress"] = list(sess.progress)
    proof.seconds = time.perf_counter() - t0
    return proof


def _bisect(sess, hi, rel_tol, t0, deadline, alpha_max, claim_status, claim_witness):
    """`prove_rate`'s bisection on ``alpha`` below ``hi``: ``(tried, proof, claim_status, claim_witness)``.

    A step that runs out of time caps the rates above it only until a lower step settles at once
    (`QUICK_SHARE`) or the bisection converges below it with time left (`SOFT_CAP_S`; again only after a
    gain); a witness's rate caps them for good. A small gain whose arb re-proof would take long is recorded
    as ``"screened"`` and the largest one re-proven at the end (`DEFER_GAIN`, `DEFER_SHARE`).
    """
    tried, lo, proof = [], 0.0, None
    retried: set = set()  # rates tried again after a step that traced programs
    lost = 0.0
    # the bound no step can pass (a witness's rate); whether hi is only a step's time-out (or a bound above one,
    # untested), and whether that time-out was lifted already
    top, soft, lifted = hi, False, False
    # the largest rate the screen passed whose re-proof in arb was put off, and arb's seconds per leaf (last one)
    pending, per_leaf = None, 0.0
    lo_reset = None  # the proven rate when the bisection last went on above a time-out

    def leaves():
        return len(sess.tree.lo) if sess.tree is not None else 1

    def end():  # the steps' deadline: a put-off re-proof keeps the time it needs
        return deadline - (1.5 * per_leaf * leaves() + 0.2 if pending is not None else 0.0)

    a = 0.9 * hi
    while time.perf_counter() < end() and hi > 0 and a > 0:
        remaining = end() - time.perf_counter()
        # a retried step gets back the time its first try lost to tracing (at most half of what is left)
        step = min(max(lost, 1.0), 0.5 * remaining) if a in retried else max(0.3 * remaining, 1.0)
        step_end = min(time.perf_counter() + step, end())
        traced, t_step = sess.trace_s(), time.perf_counter()
        st, kinds, w = sess.screen(a, step_end, last=step_end >= end())  # a hard step ends early
        quick = time.perf_counter() - t_step < QUICK_SHARE * step
        if st == "inconclusive" and w is None and sess.trace_s() > traced and a not in retried:
            retried.add(a)  # its time went to tracing programs on first use (1-7 s): the same rate again
            lost = sess.trace_s() - traced
            continue
        if st == "proven" and proof is not None and a < proof.proven_rate * (1 + DEFER_GAIN):
            # a small gain whose re-proof would take a large share of the time left: put off to the end
            if per_leaf * leaves() > DEFER_SHARE * remaining:
                st, pending = "screened", a
        if st == "proven":
            # a screened rate is re-proven in arb at once (the hard deadline may cut it short): the best rate
            # proven so far is in hand when the budget ends
            t_arb = time.perf_counter()
            pf = _prove_at(sess, a, t0, deadline)
            per_leaf = (time.perf_counter() - t_arb) / leaves()
            st = pf.status
            if pf.status == "proven":
                proof, pending = pf, None
            elif pf.status == "refuted" and pf.witness is not None:
                w = pf.witness
        tried.append((float(a), st))
        if st in ("proven", "screened"):
            lo = a
            if soft and quick and not lifted:  # a rate below the time-out settled at once: the cap was the time,
                hi, lifted = 0.5 * (hi + top), True  # not the rate
        else:
            hi = min(a, float(w.get("rate_at_witness", a))) if w is not None else a
            soft, lifted = w is None, False
            if w is not None:
                top = min(top, hi)
            if w is not None and claim_witness is None and alpha_max is not None and a <= alpha_max:
                claim_status, claim_witness = "refuted", w
        if hi - lo <= rel_tol * hi:
            # converged below a rate whose step ran out of time: the tree is finer now, so with a second left
            # the bisection goes on above it (halfway to the bound), instead of stopping with time unused
            again = soft and hi < top * (1 - rel_tol) and end() - time.perf_counter() > SOFT_CAP_S
            if not again or (lo_reset is not None and lo <= lo_reset):  # once more only after a gain
                break
            hi, lo_reset = 0.5 * (hi + top), lo
        a = 0.5 * (lo + hi) if lo > 0 else 0.5 * hi
    if pending is not None:  # the put-off re-proof of the largest rate the screen passed
        pf = _prove_at(sess, pending, t0, deadline)
        tried.append((float(pending), pf.status))
        if pf.status == "proven":
            proof = pf
    return tried, proof, claim_status, claim_witness
