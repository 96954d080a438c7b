"""The q-only prover (issue 10, `SplitProver`): proven claims survive a dense grid and a second arithmetic,
false claims are refuted, and its p bounds and S-procedure hold on samples."""

from __future__ import annotations

import time

import numpy as np
import pytest

import pbctune as pb
from conftest import PEND_EPS as EPS
from conftest import PEND_LEVEL as LEVEL
from conftest import PEND_SHARP as SHARP
from conftest import dense_grid_agrees, pendulum_proof_setup
from pbctune._certify._proof import _session, prove_claim
from pbctune._certify._proof_rate import prove_rate
from pbctune._rigorous import MpmathIVBackend
from pbctune._rigorous._psd import _pow2_scale, psd_scaled, psd_scaled_arb
from pbctune._rigorous._split import SplitProver, _box_lower


@pytest.fixture(scope="module")
def pend():
    return pendulum_proof_setup()


def test_split_claim_proven_survives_dense_grid_and_mpmath(pend):
    cl, fam, region = pend
    alpha, level = 1.8, 0.029
    pf = prove_claim(cl, (fam, [EPS]), region, alpha, level, budget_s=120, method="split")
    assert pf.status == "proven", pf.to_dict()
    assert "q-boxes" in pf.arithmetic
    dense_grid_agrees(cl, fam, region, pf, alpha, level, 401)
    # every leaf re-screened from enclosures in a second arithmetic (mpmath iv), with the p bounds the prover
    # derives for these leaves (numpy), which are the proof's own
    lo, hi, kinds = pf.leaves
    sess = _session(cl, (fam, [EPS]), region, level, None, 10**6, 0, "split")
    pr = sess.pr
    assert isinstance(pr, SplitProver)
    E = pr.enclose(lo, hi, bk_cls=MpmathIVBackend, P=pr.enclose(lo, hi)["P"])
    sc = pr.screen(E, alpha, sess.k1_floor, bk_cls=MpmathIVBackend)
    assert np.all(sc["ok"]), (kinds[~sc["ok"]], lo[~sc["ok"]])


def test_split_p_bounds_contain_the_sublevel_set(pend):
    """On random e-boxes, every sampled (e, p) with S <= c has |p_i| <= P_i, and dropped boxes hold no such point."""
    cl, fam, region = pend
    sess = _session(cl, (fam, [EPS]), region, LEVEL, None, 10**6, 0, "split")
    pr = sess.pr
    assert isinstance(pr, SplitProver)
    rng = np.random.default_rng(3)
    h = pr.h
    c = rng.uniform(-1, 1, size=(40, 1)) * h[0]
    w = rng.uniform(0.002, 0.05, size=(40, 1))
    lo, hi = np.clip(c - w, -h[0], h[0]), np.clip(c + w, -h[0], h[0])
    E = pr.enclose(lo, hi)
    for k in range(len(lo)):
        e = rng.uniform(lo[k], hi[k], size=(2000, 1))
        p = rng.uniform(-h[1], h[1], size=(2000, 1))
        Z = np.hstack([e, p])
        S, _ = (np.asarray(a) for a in pr.point(Z, pr.theta))
        inside = S <= LEVEL
        if E["drop"][k]:
            assert not np.any(inside)
        else:
            assert np.all(np.abs(p[inside, 0]) <= E["P"][k, 0])
    assert E["drop"].any() and (~E["drop"]).any()


def test_split_false_claims_are_refuted(pend):
    cl, fam, region = pend
    above = 1.01 * pb.local_rate(cl)
    pf = prove_claim(cl, (fam, [EPS]), region, above, 0.029, budget_s=60, method="split")
    assert pf.status == "refuted" and pf.witness is not None and pf.witness["V"] > 0
    pf = prove_claim(cl, (fam, [EPS]), region, 1.0, 2 * LEVEL, budget_s=60, method="split")
    assert pf.status == "refuted" and pf.witness is not None and pf.witness["part"].startswith("(a)")
    pf = prove_claim(cl, (fam, [EPS]), region, SHARP, LEVEL, budget_s=60, method="split")
    assert pf.status == "refuted"


def test_split_prove_rate_is_below_the_sampled_and_true_rates(pend):
    cl, fam, region = pend
    pf = prove_rate(
        closed_loop=cl,
        lyapunov=(fam, [EPS]),
        region=region,
        level=LEVEL * (1 - 1e-6),
        alpha_max=SHARP,
        budget_s=60,  # a bound, not a target: the bisection stops at 5 % (two or three steps)
        rel_tol=0.05,
        method="split",
    )
    assert pf.status == "proven"
    assert 0.8 * SHARP <= pf.proven_rate <= SHARP <= pb.local_rate(cl)
    # the stages' seconds are of the whole bisection (every rate tried), within the proof's own seconds
    spent = pf.info["seconds_by_stage"]
    assert {"(a) faces: screen", "(a) faces: arb", "(c) decrease: screen", "(c) decrease: arb"} <= set(spent)
    # (each stage is rounded to the millisecond)
    assert 0.5 * pf.seconds <= sum(spent.values()) <= pf.seconds + 5e-4 * len(spent), (spent, pf.seconds)
    dense_grid_agrees(cl, fam, region, pf, pf.proven_rate, pf.level, 401)  # the proven rate attacked too


def test_unknown_method_is_refused(pend):
    cl, fam, region = pend
    with pytest.raises(pb.PbcError, match="method must be one of"):
        prove_claim(cl, (fam, [EPS]), region, 1.0, 0.029, method="p-only")


def test_scaled_psd_tests_and_box_lower_bound():
    """Jacobi scaling decides badly scaled matrices the plain radius test cannot; the bounds hold on samples."""
    from flint import arb

    C = np.array([[-333.0, 3290.0], [3290.0, -40100.0]])  # negative definite, condition ~ 1e4
    R = np.array([[3.0, 20.0], [20.0, 120.0]])
    lo, hi = (-C - R)[None], (-C + R)[None]
    assert psd_scaled(lo, hi)[0]
    A = np.array([[arb(float(a), float(r)) for a, r in zip(ra, rr)] for ra, rr in zip(-C, R)], dtype=object)
    assert psd_scaled_arb(A)
    # an indefinite matrix is never accepted
    assert not psd_scaled(np.array([[[1.0, 2.0], [2.0, 1.0]]]), np.array([[[1.0, 2.0], [2.0, 1.0]]]))[0]
    assert np.all(np.log2(_pow2_scale([3.0, 1e-8, 0.0])) % 1 == 0)
    # the box lower bound of s0 + b^T p + lam |p|^2 / 2 over |p_i| <= h_i
    rng = np.random.default_rng(0)
    for _ in range(50):
        n = 3
        b = rng.normal(size=n)
        lam = rng.uniform(0.1, 3)
        hb = rng.uniform(0.1, 2, size=n)
        p = rng.uniform(-1, 1, size=(4000, n)) * hb
        vals = 0.2 + p @ b + 0.5 * lam * np.sum(p**2, axis=1)
        bound = _box_lower(np.array([0.2]), np.abs(b)[None], np.array([lam]), hb[None])[0]
        assert vals.min() >= bound - 1e-12


def test_split_score_bisects_where_the_forms_lose_most():
    """The smear rule cuts across a stiff direction first; zero-width coordinates are never chosen."""
    from pbctune._rigorous._split_forms import split_score

    w = np.array([[1.0, 1.0], [1.0, 1.0], [0.0, 1.0], [1.0, 0.5]])
    smear = np.array([[1.0, 0.01], [0.01, 1.0], [5.0, 1.0], [np.nan, 1.0]])
    assert list(np.argmax(split_score(w, smear), axis=1)) == [0, 1, 1, 0]  # the last: no smear, the widest
    assert list(np.argmax(split_score(w, None), axis=1)) == [0, 0, 1, 0]


@pytest.fixture(scope="module")
def pelican_session():
    """Pelican arm under PID-PBC: ``M(q)`` varies, so ``Sd`` is cubic in ``p`` and strongly concave in one direction.
    Sdot as traced (``dissipation=False``), with the cancelling terms the second chances were built for."""
    cl = pb.pid_pbc(pb.models.pelican(), kp=[5, 5], ki=[50, 50], q_star=[0.6, -0.4])
    fam = pb.LyapunovFamily(pb.canonical_form(cl), "phi", "AT")
    region = pb.Box(q_radius=0.1, p_radius=[0.19537272, 0.02284242])
    level = 0.0101
    sess = _session(cl, (fam, [0.0103107]), region, level, None, 10**6, 0, "split", dissipation=False)
    return cl, fam, region, level, sess


def _point_fns(cl, fam, region, op):
    """``op`` (``jax.grad``, ``jax.hessian``) of ``S`` and of ``Sd`` at rows of states, jitted (autodiff at points)."""
    import jax

    from pbctune._certify._proof import _model_functions

    fns = _model_functions(cl, fam, region.coordinates, dissipation=False)
    return tuple(jax.jit(jax.vmap(op(f), in_axes=(0, None))) for f in fns)


def test_shifted_far_forms_enclose_the_true_values_and_prove_what_p0_forms_cannot(pelican_session):
    """Around ``p0`` (`SplitProver._shift`): value and p-gradient enclosures of S and Sd hold at sampled ``e``
    of each box (autodiff at points), in float and in arb; on boxes near the edge of a small ``alpha``'s reach,
    the S-procedure around ``p = 0`` fails where the one around ``p0`` passes, and arb confirms those leaves."""
    import jax

    cl, fam, region, level, sess = pelican_session
    pr = sess.pr
    th = np.array([0.0103107])
    gS, gSd = _point_fns(cl, fam, region, jax.grad)
    rng = np.random.default_rng(5)
    # small boxes 0.1-0.3 h from x*, where Sd's p-Hessian is ~ -4e4 in one direction (measured)
    # two boxes where the S-procedure around p = 0 fails at alpha = 0.8 (found by the prover's own tree), and
    # random ones 0.1-0.25 h from x*
    c = np.vstack(
        [
            [-0.0123, 0.0189],
            [0.0064, -0.0186],
            rng.uniform(0.1, 0.25, size=(22, 2)) * rng.choice([-1.0, 1.0], size=(22, 2)) * pr.hq,
        ]
    )
    lo, hi = c - 2e-3 * pr.hq, c + 2e-3 * pr.hq
    E = pr.enclose(lo, hi)
    pr.shift(E, np.arange(len(lo)))  # every box here (the screen encloses them only where it needs them)
    k_sh = np.nonzero(np.isfinite(E["sd0h"][0]))[0]
    assert len(k_sh) >= 5 and np.any(np.abs(E["ph"][k_sh]) > 0)
    for k in k_sh:
        e = rng.uniform(lo[k], hi[k], size=(200, 2))
        Z = np.hstack([e, np.broadcast_to(E["ph"][k], e.shape)])
        S, Sd = (np.asarray(a) for a in pr.point(Z, th))
        for v, key in ((S, "s0h"), (Sd, "sd0h")):
            tol = 1e-12 * max(1.0, np.abs(v).max())
            assert np.all((E[key][0][k] - tol <= v) & (v <= E[key][1][k] + tol)), key
        for g, key in ((np.asarray(gS(Z, th))[:, 2:], "bSh"), (np.asarray(gSd(Z, th))[:, 2:], "bSdh")):
            tol = 1e-12 * max(1.0, np.abs(g).max())
            assert np.all((E[key][0][k] - tol <= g) & (g <= E[key][1][k] + tol)), key
    # the screen: some far boxes pass only around p0, and arb re-proves them there
    alpha = 0.8
    sc = pr.screen(E, alpha, sess.k1_floor)
    shifted = np.nonzero(sc["ok"] & E["shifted"] & (sc["kinds"] == "far"))[0]
    assert set(shifted) >= {0}
    from pbctune._rigorous._split_tree import _STree

    tree = _STree(lo, hi, np.zeros(len(lo), int), E, False).take(shifted)
    res = pr.confirm_tree(tree, sc["kinds"][shifted], alpha, level, sess.k1_floor)
    assert np.all(res["ok"])
    # arb read the forms the screen kept (`_shifted_from_screen`); evaluated afresh they prove the same leaves
    assert not np.isnan(tree.E["raw_hS"][0]).any()
    fresh = _STree(tree.lo, tree.hi, tree.depth, {k: v for k, v in tree.E.items() if not k.startswith("raw_")}, False)
    assert np.all(pr.confirm_tree(fresh, sc["kinds"][shifted], alpha, level, sess.k1_floor)["ok"])
    # the forms around p = 0 alone do not prove them: the same leaves with the shift switched off fail in arb
    tree.E["shifted"][:] = False
    res0 = pr.confirm_tree(tree, sc["kinds"][shifted], alpha, level, sess.k1_floor)
    assert not np.any(res0["ok"])


def test_one_pass_of_the_whole_program_equals_its_parts(pend):
    """`SplitProver._eval_all`: one pass of the whole program (values, gradients, Hessians of S and Sd) gives, bit
    for bit, what its parts J0, J1, J2 give on the same boxes; with ``s_only`` S's outputs are the same and Sd's are
    not evaluated."""
    from pbctune._rigorous import IntervalBackend

    cl, fam, region = pend
    sess = _session(cl, (fam, [EPS]), region, LEVEL, None, 10**6, 0, "split")
    pr = sess.pr
    assert isinstance(pr, SplitProver)
    rng = np.random.default_rng(5)
    K, hq, hp = 7, pr.hq, pr.hp
    c = rng.uniform(-0.8, 0.8, size=(K, 1)) * hq
    lo, hi = c - 0.05 * hq, c + 0.05 * hq
    z = np.zeros((K, 1))
    L = np.vstack([np.hstack([lo, z]), np.hstack([lo, -hp + z])])
    H = np.vstack([np.hstack([hi, z]), np.hstack([hi, hp + z])])
    parts = []
    for J in (pr.base.J0, pr.base.J1, pr.base.J2):
        outs, bad_p = pr._eval(J, L, H, IntervalBackend)
        parts += outs
        assert not bad_p.any()
    whole, bad = pr._eval_all(L, H, IntervalBackend)
    alone, _ = pr._eval_all(L, H, IntervalBackend, s_only=True)
    assert not bad.any()
    for i, (a, b) in enumerate(zip(parts, whole)):
        for k in (0, 1):
            assert np.array_equal(np.broadcast_to(a[k], b[k].shape), b[k]), i
            if i % 2 == 0:  # S's outputs
                assert np.array_equal(alone[i][k], b[k]), i
            else:
                assert alone[i] is None


def _face_minimum(pr):
    """The least ``S`` on the faces of the region (float; Nelder-Mead on each face from its model's minimizer)."""
    from scipy.optimize import minimize

    from pbctune._certify._falsify import face_model_minima

    h, best = pr.h, np.inf
    for k, z0 in enumerate(face_model_minima(pr.hess0[0], h)):
        j, s = k // 2, z0[k // 2]

        def f(u, j=j, s=s):
            z = np.clip(u, -h, h)
            z[j] = s
            return float(np.asarray(pr.point(z[None], pr.theta)[0])[0])

        res = minimize(f, z0, method="Nelder-Mead", options={"xatol": 1e-12, "fatol": 1e-16, "maxiter": 4000})
        best = min(best, res.fun)
    return best


def test_faces_of_a_touching_set_are_proven_just_below_the_least_S_and_refuted_above(pelican_session):
    """A certificate's level is the least ``S`` on the region's faces, so its set touches a face: with each face
    box's forms taken around the minimizer in the free momenta (`SplitProver._newton_p`), (a) is proven 1e-6 below
    that minimum, re-proven in arb, and refuted (a witness on a face with ``S <= c``) 1e-5 above it."""
    cl, fam, region, _, _ = pelican_session
    probe = _session(cl, (fam, [0.0103107]), region, 1.0, None, 10**6, 0, "split")
    smin = _face_minimum(probe.pr)
    below = _session(cl, (fam, [0.0103107]), region, smin * (1 - 1e-6), None, 10**6, 0, "split")
    st, w = below.prove_faces(time.perf_counter() + 60)
    assert st == "proven", (st, w)
    above = _session(cl, (fam, [0.0103107]), region, smin * (1 + 1e-5), None, 10**6, 0, "split")
    st, w = above.prove_faces(time.perf_counter() + 60)
    assert st == "refuted" and w is not None and w["S"] <= above.level
    assert np.any(np.abs(w["z"]) >= above.pr.h * (1 - 1e-12))  # on a face


def test_face_forms_around_the_momentum_minimizer_enclose_S_and_drop_soundly(pelican_session):
    """On random boxes of every face with random base momenta: ``S``'s value and p-gradient enclosures at the base
    point hold at sampled ``e``; the next base point zeroes ``S``'s free p-gradient at the midpoint (``S`` is
    quadratic in ``p``); and a dropped box holds no sampled point of its face with ``S <= c``."""
    import jax

    cl, fam, region, _, _ = pelican_session
    level = 0.03  # three times the faces' least S: boxes of every face hold points of the set, others drop
    pr = _session(cl, (fam, [0.0103107]), region, level, None, 10**6, 0, "split").pr
    n, hq, hp = pr.n, pr.hq, pr.hp
    th = np.array([0.0103107])
    gS, _ = _point_fns(cl, fam, region, jax.grad)
    rng = np.random.default_rng(11)
    K = 64
    fj = rng.integers(0, 2 * n, size=K)
    fs = rng.choice([-1.0, 1.0], size=K)
    c = rng.uniform(-1, 1, size=(K, n)) * hq
    w = rng.uniform(0.01, 0.2, size=(K, n)) * hq
    lo, hi = np.clip(c - w, -hq, hq), np.clip(c + w, -hq, hq)
    q = np.nonzero(fj < n)[0]
    lo[q, fj[q]] = hi[q, fj[q]] = fs[q] * hq[fj[q]]
    start = rng.choice([-0.95, 0.95], size=(K, n)) * hp  # base points far from 0
    E = pr.enclose(lo, hi, fj, fs, p_start=start)
    p_hat, free = pr._faces_setup(K, fj, fs, start)
    assert np.array_equal(E["p_hat"], p_hat) and np.all(E["p_hat"][free] == start[free])
    # on small boxes (where the interval Hessian's midpoint is the midpoint's Hessian to 1e-4) the step lands on
    # the minimizer: the free p-gradient there is 1e-6 of the one at the base point, where no coordinate is clipped
    r = 1e-4 * hq
    slo, shi = np.clip(c - r, -hq, hq), np.clip(c + r, -hq, hq)
    small = pr.enclose(np.where(lo == hi, lo, slo), np.where(lo == hi, hi, shi), fj, fs, p_start=start)
    g0 = np.asarray(gS(np.hstack([small["m"], p_hat]), th))[:, n:]
    g1 = np.asarray(gS(np.hstack([small["m"], small["p_next"]]), th))[:, n:]
    inner = np.all(~free | (np.abs(small["p_next"]) < hp), axis=1)
    assert inner.sum() >= K // 4
    for k in np.nonzero(inner)[0]:
        assert np.all(np.abs(g1[k, free[k]]) <= 1e-6 * np.abs(g0[k, free[k]]).max() + 1e-15), k
    inside = np.zeros(K, bool)
    for k in range(K):
        e = rng.uniform(lo[k], hi[k], size=(300, n))
        Z = np.hstack([e, np.broadcast_to(p_hat[k], e.shape)])
        S, _ = (np.asarray(a) for a in pr.point(Z, th))
        g = np.asarray(gS(Z, th))[:, n:]
        tol = 1e-12 * max(1.0, np.abs(S).max())
        assert np.all((E["s0"][0][k] - tol <= S) & (S <= E["s0"][1][k] + tol))
        gt = 1e-12 * max(1.0, np.abs(g).max())
        assert np.all((E["bS"][0][k][free[k]] - gt <= g[:, free[k]]) & (g[:, free[k]] <= E["bS"][1][k][free[k]] + gt))
        # the drop test's lower bound holds on the whole face box (free momenta over the region, which reach
        # farther from a base point off 0 than from 0), with the extremes of the free momenta among the samples
        p = np.where(free[k], rng.uniform(-1, 1, size=(300, n)) * hp, p_hat[k])
        p[:8] = np.where(free[k], rng.choice([-1.0, 1.0], size=(8, n)) * hp, p_hat[k])
        S2, _ = (np.asarray(a) for a in pr.point(np.hstack([e, p]), th))
        assert S2.min() >= E["S_lower"][k] - tol, k
        inside[k] = S2.min() <= level
        if E["drop"][k]:
            assert not inside[k]
    assert E["drop"].any() and inside.any()
    # arb re-proves the dropped boxes, and refuses to drop any box holding a sampled point with S <= c
    from pbctune._rigorous._split_tree import _STree

    tree = _STree(lo, hi, np.zeros(K, int), E, True)
    res = pr.confirm_tree(tree, np.full(K, "drop"), 0.0, level, 0.0)
    assert np.all(res["ok"][E["drop"]]) and not np.any(res["ok"][inside])


def test_arb_reproof_reads_the_screens_sound_enclosures(pelican_session):
    """The screen runs on `SoundIntervalBackend`, so the arb re-proof takes each leaf's enclosures from it
    (`screen_enclosures`): those hold at sampled points (values, gradients, and the Hessians on B x [-P, P]
    of S and Sd, by autodiff), and the leaves they prove are the leaves a fresh evaluation proves."""
    import jax

    from pbctune._rigorous._split_tree import _STree

    cl, fam, region, level, _ = pelican_session
    sess = _session(cl, (fam, [0.0103107]), region, level, None, 10**6, 0, "split")
    pr = sess.pr
    alpha = 0.5
    st, kinds, _ = sess.screen(alpha, time.perf_counter() + 120)
    assert st == "proven"
    tree = sess.tree
    assert "raw_S" in tree.E and "raw_HSd" in tree.E
    fresh = _STree(tree.lo, tree.hi, tree.depth, {k: v for k, v in tree.E.items() if not k.startswith("raw_")}, False)
    a = pr.confirm_tree(tree, kinds, alpha, level, sess.k1_floor)
    b = pr.confirm_tree(fresh, kinds, alpha, level, sess.k1_floor)
    assert np.array_equal(a["ok"], b["ok"]) and a["ok"].mean() > 0.9
    n = pr.n
    th = np.array([0.0103107])
    hS, hSd = _point_fns(cl, fam, region, jax.hessian)
    rng = np.random.default_rng(2)
    tested = np.nonzero(kinds != "drop")[0]  # near and far leaves read row 2 (B x [-P, P])
    assert len(tested) >= 12
    for k in rng.choice(tested, size=12, replace=False):
        P = tree.E["P"][k]
        Z = np.hstack([rng.uniform(tree.lo[k], tree.hi[k], (50, n)), rng.uniform(-P, P, (50, n))])
        for f, key in ((hS, "raw_HS"), (hSd, "raw_HSd")):
            H = np.asarray(f(Z, th))
            lo, hi = tree.E[key][0][k, 2], tree.E[key][1][k, 2]
            tol = 1e-12 * max(1.0, np.abs(H).max())
            assert np.all((lo - tol <= H) & (H <= hi + tol)), key
    # the near test reads the Hessians on the hull of each box with 0: those are the rows a near leaf gets
    from pbctune._rigorous._split_arb import screen_enclosures

    idx = np.arange(len(kinds))
    near = kinds == "near"
    assert near.any()
    F = screen_enclosures(tree.E, idx, near, False)
    for key, raw in (("HS", "raw_HS"), ("HSd", "raw_HSd")):
        for b in (0, 1):
            assert np.array_equal(F[key][b][near, 0], tree.E[raw][b][near, 3], equal_nan=True)
            assert np.array_equal(F[key][b][~near, 0], tree.E[raw][b][~near, 0], equal_nan=True)
            assert np.array_equal(F[key][b][:, 2], tree.E[raw][b][:, 2], equal_nan=True)
    # (where the screen met them with their averaged form, `center_hull`, the e columns hold the averages the near
    # test needs, not every Hessian on the segment: `test_split_centered.py` checks those)
    for k in np.nonzero(near & ~tree.E["hull_done"])[0][:8]:
        t = rng.uniform(0, 1, (50, 1))
        e = t * rng.uniform(tree.lo[k], tree.hi[k], (50, n))  # points of the segment from 0 into the box
        Z = np.hstack([e, np.zeros((50, n))])
        H = np.asarray(hSd(Z, th))
        lo, hi = tree.E["raw_HSd"][0][k, 3], tree.E["raw_HSd"][1][k, 3]
        tol = 1e-12 * max(1.0, np.abs(H).max())
        assert np.all((lo - tol <= H) & (H <= hi + tol))


def test_split_encloses_a_round_in_chunks_of_bounded_seconds(pend):
    """`SplitProver.split` sizes its chunks by the last chunk's seconds per box (`CHUNK_S`): the same children
    and enclosures as in one chunk, and a deadline that passes between chunks ends the round (`_OutOfTime`)."""
    from pbctune._rigorous._split import CHUNK_S
    from pbctune._rigorous._split_tree import _OutOfTime

    cl, fam, region = pend
    pr = _session(cl, (fam, [EPS]), region, LEVEL, None, 10**6, 0, "split").pr
    tree = pr.split(pr.root(False), 5)  # 32 boxes
    whole = pr.split(tree, 1)  # one chunk: the pendulum's boxes take far less than CHUNK_S / 1024 each
    sizes, enclose = [], pr.enclose

    def recorded(lo, hi, *args, **kw):
        sizes.append(len(lo))
        return enclose(lo, hi, *args, **kw)

    pr.enclose = recorded
    pr.enclose_s[False] = CHUNK_S / 8  # as if a box took an eighth of a chunk's seconds
    chunked = pr.split(tree, 1)
    assert sizes[0] == 8 and sum(sizes) == len(chunked.lo) == 2 * len(tree.lo) == 64
    assert np.array_equal(chunked.lo, whole.lo) and np.array_equal(chunked.hi, whole.hi)
    for key in ("s0", "sd0", "CSd"):
        for b in range(2):
            np.testing.assert_array_equal(chunked.E[key][b], whole.E[key][b])
    assert pr.enclose_s[False] < CHUNK_S / 8  # measured: the pendulum's boxes take far less
    pr.enclose_s[False] = CHUNK_S / 8
    with pytest.raises(_OutOfTime):
        pr.split(tree, 1, deadline=time.perf_counter() - 1.0)
