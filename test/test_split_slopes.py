"""The far test with e-slopes (`pbctune._rigorous._split_slopes`): its enclosures hold at sampled states (autodiff
at points), its vertex forms enclose V and S at every state of the box (the mean-value identity it rests on), it
proves the ball and beam's valley boxes that the far test's independent intervals cannot, the arb re-proof agrees,
and a false claim is not passed."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import pbctune as pb
from pbctune._certify._proof import _model_functions, _resolve, _session
from pbctune._certify._proof_result import claim_of
from pbctune._rigorous import _split
from pbctune._rigorous import _split_slopes as _slopes
from pbctune._rigorous._split_slopes import _parts, sloped_screen
from pbctune._rigorous._split_tree import _STree

#: boxes of (q1, q2) along the ball and beam's valley q2 ~ 0 (the far test failed on them at 0.45 of the sharp rate)
VALLEY = [
    ([-0.05, 0.0], [-0.0469, 0.0008]),
    ([0.05, 0.0], [0.0531, 0.0008]),
    ([-0.075, 0.0], [-0.0719, 0.0008]),
    ([0.075, 0.0062], [0.0781, 0.007]),
    ([0.0281, 0.0008], [0.0312, 0.0016]),
    ([-0.0344, -0.0055], [-0.0312, -0.0047]),
]


@pytest.fixture(scope="module")
def bb():
    """The ball and beam's IDA-PBC with natural damping, its sharp certificate and a split session at its level."""
    m = pb.models
    cl = m.ball_and_beam_ida_pbc(m.ball_and_beam(damping=[[0.2, 0.1], [0.1, 0.3]]))
    cert = pb.certify(cl, optimize=False, empirical=False)
    c = claim_of(cert, "sharp")
    level = cert.sharp.level * (1 - 1e-6)
    sess = _session(c["closed_loop"], c["lyapunov"], c["region"], level, None, 10**6, 0, "split")
    fam, _ = _resolve(c["closed_loop"], c["lyapunov"])
    fns = _model_functions(c["closed_loop"], fam, c["region"].coordinates)
    lo, hi = (np.array([b[i] for b in VALLEY], float) for i in (0, 1))
    return cert, sess, fns, lo, hi


@pytest.fixture(autouse=True)
def _trace_at_once(monkeypatch):
    """The slopes' program is traced however few boxes need it (a proof waits for `SLOPE_TRACE_MIN` of them)."""
    monkeypatch.setattr(_slopes, "SLOPE_TRACE_MIN", 1)


def _samples(rng, lo, hi, P, k):
    return np.hstack([rng.uniform(lo, hi, (k, len(lo))), rng.uniform(-P, P, (k, len(lo)))])


def test_slope_enclosures_hold_at_sampled_states(bb):
    """``Hess_pp`` on ``m x [-P, P]`` and ``d/de_k Hess_pp`` on ``B x [-P, P]``, of S and Sd, hold at sampled states;
    the slopes' program is the e-derivative of the Hessians' (central differences agree to 1e-6)."""
    from pbctune._rigorous._interval_sound import SoundIntervalBackend
    from pbctune._rigorous._split_refine import _program_bounds_all, program

    _, sess, _, lo, hi = bb
    pr = sess.pr
    n = pr.n
    E = pr.enclose(lo, hi)
    idx = np.arange(len(lo))
    sloped_screen(pr, E, 0.0, idx, np.ones(len(lo)), (0.0,))
    assert E["sl_done"].all() and not E["bad_sl"].any()
    rng = np.random.default_rng(5)
    J = program(pr.base, "slopes_pp", n)

    def at(Z):  # point values by the interpreter (intervals of a point: a few ulps wide)
        D = [0.5 * (lo_ + hi_) for lo_, hi_ in _program_bounds_all(pr, J, Z, Z, SoundIntervalBackend, (n, n, n))]
        H = [0.5 * (lo_ + hi_)[:, n:, n:] for lo_, hi_ in pr._eval(pr.base.J2, Z, Z, SoundIntervalBackend)[0]]
        return D, H

    for k in idx:
        P = E["P"][k]
        Zm, Z = _samples(rng, E["m"][k], E["m"][k], P, 200), _samples(rng, lo[k], hi[k], P, 200)
        (_, Hm), (Dz, _) = at(Zm), at(Z)
        for j, X in enumerate(("S", "Sd")):
            for vals, key in ((Hm[j], "slQ" + X), (Dz[j], "slD" + X)):
                tol = 1e-12 * max(1.0, np.abs(vals).max())
                assert np.all((E[key][0][k] - tol <= vals) & (vals <= E[key][1][k] + tol)), (key, k)
    # the program differentiates what it should: d/de_k of Hess_pp by central differences of the Hessians
    Z = _samples(rng, lo[0], hi[0], E["P"][0], 4)
    D, _ = at(Z)
    for kk in range(n):
        h = 1e-5 * pr.hq[kk]
        dz = np.zeros(2 * n)
        dz[kk] = h
        (_, Hp), (_, Hn) = at(Z + dz), at(Z - dz)
        for j in range(2):
            fd = (Hp[j] - Hn[j]) / (2 * h)
            assert np.allclose(D[j][..., kk], fd, rtol=1e-6, atol=1e-6 * np.abs(D[j]).max())


def _interval_form(parts, d, p):
    """Float bounds of ``(1, p)^T [F(m) + sum_k d_k X_k] (1, p)`` (the vertex forms' affine family at ``d``)."""
    a_m, b_m, Q_m, a_k, B_k, D = (tuple(np.asarray(x[0]) for x in v) for v in parts)

    def lin(x0, xk):  # x0 + sum_k d_k xk, intervals
        u, w = xk[0] * d, xk[1] * d
        return x0[0] + np.sum(np.minimum(u, w), -1), x0[1] + np.sum(np.maximum(u, w), -1)

    a, b, Q = lin(a_m, a_k), lin(b_m, B_k), lin(Q_m, D)
    pp = np.outer(p, p)
    bl, bh = np.minimum(b[0] * p, b[1] * p), np.maximum(b[0] * p, b[1] * p)
    ql, qh = np.minimum(Q[0] * pp, Q[1] * pp), np.maximum(Q[0] * pp, Q[1] * pp)
    return a[0] + bl.sum() + 0.5 * ql.sum(), a[1] + bh.sum() + 0.5 * qh.sum()


def test_vertex_forms_enclose_S_and_Sd_at_every_state_of_the_box(bb):
    """The identity the test rests on: ``V(e, p) = (1, p)^T F(e, p) (1, p)`` with ``F(e, p)`` in
    ``F(m) + sum_k (e - m)_k X_k``, checked for S and Sd at 2,000 states of each box (and of its corners)."""
    _, sess, _, lo, hi = bb
    pr = sess.pr
    n = pr.n
    E = pr.enclose(lo, hi)
    sloped_screen(pr, E, 0.0, np.arange(len(lo)), np.ones(len(lo)), (0.0,))
    rng = np.random.default_rng(6)
    for k in range(len(lo)):
        P = E["P"][k]
        Z = _samples(rng, lo[k], hi[k], P, 2000)
        Z[:16, :n] = np.where(rng.random((16, n)) < 0.5, lo[k], hi[k])
        S, Sd = (np.asarray(v) for v in pr.point(Z, pr.theta))
        for X, vals in (("S", S), ("Sd", Sd)):
            parts = _parts(E, X, np.array([k]), n)
            widths = []
            for z, v in zip(Z, vals):
                flo, fhi = _interval_form(parts, z[:n] - E["m"][k], z[n:])
                tol = 1e-10 * max(1.0, abs(v))
                assert flo - tol <= v <= fhi + tol, (X, k, flo, v, fhi)
                widths.append(fhi - flo)
            assert np.max(widths) < 1e-2 * max(1e-12, np.abs(vals).max()) + 1e-9  # a form, not a loose bound


def test_sloped_far_test_proves_the_valley_boxes_and_arb_agrees(bb, monkeypatch):
    """At 0.9 of the sharp rate, the valley boxes fail every other test of the screen; the e-slopes settle most
    of them, and the arb re-proof of those leaves (from the same enclosures) agrees."""
    cert, sess, _, lo, hi = bb
    pr = sess.pr
    alpha = 0.9 * cert.sharp.rate
    with monkeypatch.context() as mp:
        mp.setattr(
            _split, "sloped_screen", lambda pr, E, a2, idx, scale, grid, deadline=None: np.full(len(idx), np.nan)
        )
        E0 = pr.enclose(lo, hi)
        assert not pr.screen(E0, alpha, sess.k1_floor)["ok"].any()
    E = pr.enclose(lo, hi)
    sc = pr.screen(E, alpha, sess.k1_floor)
    assert sc["ok"].sum() >= 4 and np.all(E["sloped"][sc["ok"]]) and np.all(sc["kinds"][sc["ok"]] == "far")
    ok = np.nonzero(sc["ok"])[0]
    tree = _STree(lo, hi, np.zeros(len(lo), int), E, False).take(ok)
    res = pr.confirm_tree(tree, sc["kinds"][ok], alpha, sess.level, sess.k1_floor)
    assert res["ok"].all()


def test_sloped_far_test_does_not_pass_a_false_claim(bb):
    """Above the least ``-Sdot / (2 S)`` sampled on a box's part of the set, the test passes nowhere, and arb
    refuses the leaf at every multiplier of the grid."""
    _, sess, _, lo, hi = bb
    pr = sess.pr
    n = pr.n
    k = 0
    E = pr.enclose(lo[k : k + 1], hi[k : k + 1])
    rng = np.random.default_rng(7)
    Z = _samples(rng, lo[k], hi[k], E["P"][0], 200_000)
    S, Sd = (np.asarray(v) for v in pr.point(Z, pr.theta))
    inside = (S <= sess.level) & (S > 0)
    assert inside.sum() > 1000
    rate = np.min(-Sd[inside] / (2 * S[inside]))
    alpha = 1.05 * rate
    tau = sloped_screen(pr, E, 2 * alpha, np.array([0]), np.ones(1), _split.TAU_GRID)
    assert np.isnan(tau[0])
    from flint import arb

    from pbctune._rigorous._split_slopes import slope_balls, sloped_arb

    D = SimpleNamespace(n=n, half=arb(0.5), r=E["r"], slopes=slope_balls(E, np.array([0]), n))
    A2, C = arb(2) * arb(float(alpha)), arb(float(sess.level))
    assert not any(sloped_arb(D, 0, A2, C, t) for t in (0.0, 1e-6, 1e-4, 1e-2, 1.0))


def test_sloped_screen_stops_at_its_deadline_and_traces_only_for_enough_boxes(bb, monkeypatch):
    """Past the screen's deadline no slopes are enclosed and no box passes (a step's budget is a hard limit); the
    slopes' program is not traced for fewer boxes than `SLOPE_TRACE_MIN`."""
    cert, sess, _, lo, hi = bb
    pr = sess.pr
    higher = dict(pr.base.higher)
    monkeypatch.setattr(_slopes, "SLOPE_TRACE_MIN", 32)
    monkeypatch.setattr(pr.base, "higher", {k: v for k, v in higher.items() if k[0] != "slopes_pp"})
    E = pr.enclose(lo, hi)
    tau = sloped_screen(pr, E, 2 * 0.9 * cert.sharp.rate, np.arange(len(lo)), np.ones(len(lo)), _split.TAU_GRID)
    assert np.all(np.isnan(tau)) and not E["sl_done"].any() and ("slopes_pp", pr.n) not in pr.base.higher
    monkeypatch.setattr(pr.base, "higher", higher)
    E = pr.enclose(lo, hi)
    tau = sloped_screen(pr, E, 2 * 0.9 * cert.sharp.rate, np.arange(len(lo)), np.ones(len(lo)), _split.TAU_GRID, 0.0)
    assert np.all(np.isnan(tau)) and not E["sl_done"].any()
    tau = sloped_screen(pr, E, 2 * 0.9 * cert.sharp.rate, np.arange(len(lo)), np.ones(len(lo)), _split.TAU_GRID)
    assert np.sum(~np.isnan(tau)) >= 4 and E["sl_done"].any()


@pytest.mark.slow  # about a minute: a whole proof
def test_ball_and_beam_sharp_rate_proven_and_no_sampled_state_decays_slower(bb):
    """The sharp certificate (inconclusive at any budget before the e-slopes) is proven at 0.8 of its sampled
    rate or more, and none of 400,000 sampled states of its set, at four scales, decays slower."""
    from pbctune._certify._proof_rate import prove_rate

    cert, sess, _, _, _ = bb
    pf = prove_rate(cert, "sharp", level=sess.level, budget_s=90, method="split")
    assert pf.status == "proven" and 0.8 * cert.sharp.rate <= pf.proven_rate <= cert.sharp.rate
    import jax

    pr = sess.pr
    c = claim_of(cert, "sharp")
    fam, _ = _resolve(c["closed_loop"], c["lyapunov"])
    # Sdot as traced (not the dissipation form the proof used): an independent evaluation
    fns = _model_functions(c["closed_loop"], fam, c["region"].coordinates, dissipation=False)
    both = jax.jit(jax.vmap(lambda z: tuple(f(z, pr.theta) for f in fns)))
    rng = np.random.default_rng(11)
    Z = rng.uniform(-1, 1, (400_000, pr.d)) * pr.h * rng.choice([1.0, 0.3, 0.1, 0.02], (400_000, 1))
    S, Sd = (np.asarray(v) for v in both(Z))
    inside = (S <= pf.level) & (S > 0)
    assert inside.sum() > 50_000
    assert np.all(Sd[inside] + 2 * pf.proven_rate * S[inside] <= 0)
