"""The split prover's centered form of Sd's p-Hessians (`pbctune._rigorous._split_refine`): its enclosures hold
at sampled states (autodiff at points), it is narrower where exactly cancelling terms widen the natural form,
its rounding is outward, and the arb re-proof reads what the screen proved with."""

from __future__ import annotations

import time

import numpy as np
import pytest

import pbctune as pb
from pbctune._certify._proof import _session
from pbctune._certify._proof_result import claim_of
from pbctune._rigorous._split import SCREEN_BACKEND
from pbctune._rigorous._split_forms import centered_pp, meet
from pbctune._rigorous._split_refine import program, third_p_bounds


@pytest.fixture(scope="module")
def bb():
    """The ball and beam's IDA-PBC (natural damping), its optimized certificate and a split session at its level:
    its J is p-dependent and skew (``v^T J v`` cancels exactly), the case the centered form is for. Sdot as traced
    (``dissipation=False``): the dissipation form, which proofs use, drops those terms before any enclosure."""
    m = pb.models
    cl = m.ball_and_beam_ida_pbc(m.ball_and_beam(damping=[[0.2, 0.1], [0.1, 0.3]]))
    cert = pb.certify(cl, empirical=False)
    c = claim_of(cert, cert.best.name)
    level = cert.best.level * (1 - 1e-6)
    sess = _session(c["closed_loop"], c["lyapunov"], c["region"], level, None, 10**6, 0, "split", dissipation=False)
    return c, cert, sess


def _boxes(pr, rng, k):
    """Boxes of e of half-widths 1e-3..1e-2 h at offsets up to 0.6 h from x*."""
    n = pr.n
    c = rng.uniform(-0.6, 0.6, (k, n)) * pr.hq
    r = np.exp(rng.uniform(np.log(1e-3), np.log(1e-2), (k, 1))) * pr.hq
    return c - r, c + r


def _hessians(pr, Z):
    """``(Hess S, Hess Sd)`` at the rows of ``Z`` by the session's own Hessian program (autodiff of S and Sd as
    traced), evaluated by the interpreter on point boxes (a few ulps wide): no compilation."""
    from pbctune._rigorous._interval_sound import SoundIntervalBackend

    outs, bad = pr._eval(pr.base.J2, Z, Z, SoundIntervalBackend)
    assert not np.any(bad)
    return tuple(0.5 * (lo + hi) for lo, hi in outs)


def _samples(rng, lo, hi, P, k):
    """``k`` states of ``B x [-P, P]``, a quarter of them at corners of the momentum box."""
    n = lo.shape[0]
    e = rng.uniform(lo, hi, (k, n))
    p = rng.uniform(-P, P, (k, n))
    corner = rng.random(k) < 0.25
    p[corner] = np.sign(p[corner]) * P
    return np.hstack([e, p])


def test_centered_hessians_enclose_autodiff_and_are_narrower(bb):
    c, _, sess = bb
    pr = sess.pr
    n = pr.n
    rng = np.random.default_rng(3)
    lo, hi = _boxes(pr, rng, 24)
    E = pr.enclose(lo, hi)
    keep = ~E["drop"] & ~E["bad"]
    assert keep.sum() >= 12
    natural = tuple(a.copy() for a in E["CSd"])
    pr.center(E, np.arange(len(lo)))
    narrower = []
    for k in np.nonzero(keep)[0]:
        Z = _samples(rng, lo[k], hi[k], E["P"][k], 400)
        H = _hessians(pr, Z)[1][:, n:, n:]
        clo, chi = E["CSd"][0][k], E["CSd"][1][k]
        tol = 1e-12 * max(1.0, np.abs(H).max())
        assert np.all((clo - tol <= H) & (H <= chi + tol)), k
        # the kept enclosure (row 2 of raw_HSd, read by the arb re-proof) is the centered one
        assert np.array_equal(E["raw_HSd"][0][k, 2, n:, n:], clo) and np.array_equal(E["raw_HSd"][1][k, 2, n:, n:], chi)
        # never wider than the natural form (they are met)
        assert np.all(clo >= natural[0][k]) and np.all(chi <= natural[1][k])
        narrower.append(np.max(natural[1][k] - natural[0][k]) / np.max(chi - clo))
    # measured: 3-800x narrower on these boxes; the ones the form is taken on gain at least 2x
    assert np.max(narrower) > 10, narrower
    assert np.median(narrower) > 2, narrower


@pytest.mark.parametrize("fourth", [False, True])
def test_third_derivative_bounds_enclose_autodiff(bb, fourth):
    """``d/dp_l Hess_pp Sd`` on boxes holds the third program's values at sampled states, and that program is the
    p-derivative of the Hessians' (central differences of the session's Hessian program agree to 1e-6)."""
    from pbctune._rigorous._split_refine import _program_bounds

    c, _, sess = bb
    pr = sess.pr
    n = pr.n
    rng = np.random.default_rng(4)
    lo, hi = _boxes(pr, rng, 8)
    P = np.full((8, n), 0.05)
    L, H = np.hstack([lo, -P]), np.hstack([hi, P])
    T = third_p_bounds(pr, L, H, SCREEN_BACKEND, fourth)
    plain = third_p_bounds(pr, L, H, SCREEN_BACKEND)
    J3 = program(pr.base, "third", n)

    def third(Z):  # the program at points (intervals of a point: a few ulps wide)
        lo_, hi_ = _program_bounds(pr, J3, Z, Z, SCREEN_BACKEND, (n, n, n))
        return 0.5 * (lo_ + hi_)

    for k in range(8):
        Z = _samples(rng, lo[k], hi[k], P[k], 300)
        V = third(Z)
        tol = 1e-11 * max(1.0, np.abs(V).max())
        assert np.all((T[0][k] - tol <= V) & (V <= T[1][k] + tol)), k
    # the truth is quadratic in p (J's p-dependent terms cancel in v^T J v): the third derivatives are 0 up to
    # rounding, and the program must agree with central differences of the Hessians to their rounding error
    Z = _samples(rng, lo[0], hi[0], P[0], 4)
    V = third(Z)
    for l_ in range(n):
        dz = np.zeros(2 * n)
        dz[n + l_] = h = 1e-5
        Hp, Hn = _hessians(pr, Z + dz)[1], _hessians(pr, Z - dz)[1]
        fd = (Hp - Hn)[:, n:, n:] / (2 * h)
        assert np.allclose(V[..., l_], fd, rtol=1e-6, atol=1e-9 * np.abs(Hp).max())
    if fourth:  # the slopes' mean-value form: measured 0.07 -> 3e-5 on a box 1e-3 wide
        assert np.median(np.max(plain[1] - plain[0], axis=(1, 2, 3)) / np.max(T[1] - T[0], axis=(1, 2, 3))) > 5
    assert program(pr.base, "third", n) is program(pr.base, "third", n)  # traced once


def test_centered_pp_rounds_outward_and_meet_flags_empty():
    H0 = (np.array([[[1.0]]]), np.array([[[1.0]]]))
    T = (np.array([[[[-2.0]]]]), np.array([[[[3.0]]]]))
    P = np.array([[0.1]])
    lo, hi = centered_pp(H0, T, P)
    assert lo[0, 0, 0] <= 1.0 - 0.3 and hi[0, 0, 0] >= 1.0 + 0.3  # 1 + [-3, 3] * 0.1, outward
    assert lo[0, 0, 0] > 1.0 - 0.3 - 1e-14 and hi[0, 0, 0] < 1.0 + 0.3 + 1e-14
    lo, hi = centered_pp(H0, (T[0] * np.nan, T[1]), P)  # a slope not enclosed: no bound from the form
    assert lo[0, 0, 0] == -np.inf and hi[0, 0, 0] == np.inf
    a = (np.array([0.0, 0.0]), np.array([1.0, 1.0]))
    b = (np.array([0.5, 2.0]), np.array([2.0, 3.0]))
    m = meet(a, b)
    assert m[0][0] == 0.5 and m[1][0] == 1.0 and np.isnan(m[0][1]) and np.isnan(m[1][1])


@pytest.mark.slow  # 35-50 s: a whole proof (the enclosure tests above run by default)
def test_ball_and_beam_rate_proven_and_arb_agrees(bb):
    """A rate of the ball and beam's optimized certificate is proven (before the centered form no rate was: 94 %
    of the boxes failed at any alpha), every leaf the screen passed is re-proven by arb (the near leaves' p
    bounds are taken with the box's Hessians, not the hull's), and no sampled state of the set decays slower."""
    c, cert, sess = bb
    alpha = 0.004
    st, kinds, _ = sess.screen(alpha, time.perf_counter() + 240)
    assert st == "proven"
    pr = sess.pr
    res = pr.confirm_tree(sess.tree, kinds, alpha, sess.level, sess.k1_floor)
    assert res["ok"].all()
    assert np.any(sess.tree.E["c_done"] & (kinds != "drop"))
    rng = np.random.default_rng(0)
    Z = rng.uniform(-1, 1, (200_000, pr.d)) * pr.h * rng.choice([1.0, 0.3, 0.05], (200_000, 1))
    S, Sd = (np.asarray(v) for v in pr.point(Z, pr.theta))
    inside = (S <= sess.level) & (S > 0)
    assert inside.sum() > 10_000
    assert np.all(Sd[inside] + 2 * alpha * S[inside] <= 0)
    assert alpha < cert.best.rate


def test_second_order_value_forms_enclose_and_are_narrower(bb):
    """The value forms at p = 0 (``s0``, ``sd0``) meet the second-order form ``v(m) + g(m)^T d + d^T H d / 2``
    (`mv_value` with the box's Hessians): they hold at sampled states of ``B x {0}``, and the second-order form
    is narrower than the mean-value one on these boxes (measured: 3x on ball-and-beam boxes 0.06 h wide)."""
    from pbctune._rigorous._split_forms import mv_value

    c, _, sess = bb
    pr = sess.pr
    n = pr.n
    rng = np.random.default_rng(8)
    lo, hi = _boxes(pr, rng, 16)
    hi = lo + 6 * (hi - lo)  # wider boxes: up to 0.06 h
    E = pr.enclose(lo, hi)
    for k in range(len(lo)):
        Z = np.hstack([rng.uniform(lo[k], hi[k], (500, n)), np.zeros((500, n))])
        for v, key in zip(pr.point(Z, pr.theta), ("s0", "sd0")):  # the session's compiled values of S, Sd
            v = np.asarray(v)
            tol = 1e-13 * max(1.0, np.abs(v).max())
            assert np.all((E[key][0][k] - tol <= v) & (v <= E[key][1][k] + tol)), (k, key)
    m = 0.5 * (lo + hi)
    r = np.nextafter(np.maximum(hi - m, m - lo), np.inf)
    rows = E["raw_Sd"], E["raw_gSd"], E["raw_HSd"]
    v = tuple(np.concatenate([a[:, 0], a[:, 1]]) for a in rows[0])
    g = tuple(np.concatenate([a[:, 0], a[:, 1]]) for a in rows[1])
    Hb = tuple(a[:, 0] for a in rows[2])
    first, second = mv_value(v, g, r, n), mv_value(v, g, r, n, Hb)
    assert np.all(second[0] >= first[0]) and np.all(second[1] <= first[1])
    assert np.median((first[1] - first[0]) / (second[1] - second[0])) > 1.5


def _gauss01(k):
    """Gauss-Legendre nodes and weights on [0, 1] (exact for polynomials of degree < 2 k)."""
    x, w = np.polynomial.legendre.leggauss(k)
    return 0.5 * (x + 1), 0.5 * w


def test_averaged_hull_blocks_enclose_the_near_tests_integrals_and_are_narrower(bb):
    """`center_hull`: the near test's blocks ``2 int (1 - t) Hess_ee(t e) dt`` and ``int Hess_pe(t e) dt`` (``p =
    0``) of S and Sd, by quadrature of autodiff Hessians at sampled ``e`` of each box, lie in the blocks the screen
    keeps (and hands to arb, row 3), which are much narrower than the Hessians' natural range on the hull."""
    c, _, sess = bb
    pr = sess.pr
    n = pr.n
    rng = np.random.default_rng(5)
    cen = rng.uniform(-0.12, 0.12, (24, n)) * pr.hq
    r = np.exp(rng.uniform(np.log(2e-3), np.log(2e-2), (24, 1))) * pr.hq
    lo, hi = cen - r, cen + r
    E = pr.enclose(lo, hi)
    ok = E["near"] & ~E["bad_hull"] & ~E["drop"] & ~E["bad"]
    assert ok.sum() >= 12
    keys = ("HS_ee", "HS_pe", "HSd_ee", "HSd_pe")
    natural = {key: tuple(a.copy() for a in E[key]) for key in keys}
    pr.center(E, np.arange(len(lo)), hull=True)
    assert np.array_equal(E["hull_done"], ok)
    tq, wq = _gauss01(12)
    ratios = []
    for k in np.nonzero(ok)[0]:
        e = rng.uniform(lo[k], hi[k], (30, n))
        e[:4] = np.where(rng.random((4, n)) < 0.5, lo[k], hi[k])  # corners too
        Z = np.concatenate([np.hstack([t * e, np.zeros_like(e)]) for t in tq])  # (12 * 30, 2n)
        for H, name in zip(_hessians(pr, Z), ("HS", "HSd")):
            H = H.reshape(len(tq), len(e), 2 * n, 2 * n)
            ee = np.einsum("t,tkij->kij", 2 * wq * (1 - tq), H[:, :, :n, :n])
            pe = np.einsum("t,tkij->kij", wq, H[:, :, n:, :n])
            for val, key in ((ee, name + "_ee"), (pe, name + "_pe")):
                blo, bhi = E[key][0][k], E[key][1][k]
                tol = 1e-10 * max(1.0, np.abs(val).max())
                assert np.all((blo - tol <= val) & (val <= bhi + tol)), (k, key)
            rows = slice(0, n), slice(n, 2 * n)
            for b in range(2):  # what arb reads for a near leaf: row 3, its e columns
                for key, rr in zip((name + "_ee", name + "_pe"), rows):
                    assert np.array_equal(E["raw_" + name][b][k, 3, rr, :n], E[key][b][k])
        for key in ("HSd_ee", "HSd_pe"):
            ratios.append(np.max(E[key][1][k] - E[key][0][k]) / np.max(natural[key][1][k] - natural[key][0][k]))
    assert np.median(ratios) < 0.75, np.median(ratios)  # measured 0.57 (the Pelican's: 0.02-0.05)
