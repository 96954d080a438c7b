"""The prover (issue 10): a proven claim survives a dense search, false claims are refuted with witnesses."""

from __future__ import annotations

import numpy as np
import pytest

import pbctune as pb
from conftest import PEND_EPS as EPS
from conftest import PEND_LEVEL as LEVEL
from conftest import PEND_SHARP as SHARP
from conftest import dense_grid_agrees, package_S_Sdot, pendulum_proof_setup
from pbctune._certify._proof import _prover, prove_claim
from pbctune._certify._proof_rate import prove_rate
from pbctune._rigorous import MpmathIVBackend, evaluate
from pbctune._rigorous._psd import eig_lower_interval


@pytest.fixture(scope="module")
def pend():
    return pendulum_proof_setup()


def _mpmath_recheck(pr, lo, hi, kinds, alpha, level):
    """Second arithmetic (mpmath iv) on the proof's leaves: each leaf's own test holds again."""
    th = pr.theta
    for i in range(len(lo)):
        bk = MpmathIVBackend(1)
        args = lambda a, b: [bk.from_bounds(a[None], b[None]), bk.exact(th)]  # noqa: E731
        if kinds[i] == "near":
            HS, HSd = evaluate(pr.J2, bk, args(np.minimum(lo[i], 0), np.maximum(hi[i], 0)))
            a, b = bk.bounds(HSd + 2 * alpha * HS)
            assert eig_lower_interval(-b, -a)[0] >= 0
            continue
        m = 0.5 * (lo[i] + hi[i])
        r = np.nextafter(np.maximum(hi[i] - m, m - lo[i]), np.inf)
        S_box, _ = evaluate(pr.J0, bk, args(lo[i], hi[i]))
        Sm, Sdm = evaluate(pr.J0, bk, args(m, m))
        gS, gSd = evaluate(pr.J1, bk, args(lo[i], hi[i]))
        if kinds[i] == "drop":
            s_mv = bk.bounds(Sm)[0][0] - np.sum(np.max(np.abs(np.stack(bk.bounds(gS))), axis=0)[0] * r)
            assert max(bk.bounds(S_box)[0][0], s_mv) > level
        else:
            glo, ghi = bk.bounds(gSd + 2 * alpha * gS)
            vhi = bk.bounds(Sdm + 2 * alpha * Sm)[1][0] + np.sum(np.maximum(np.abs(glo), np.abs(ghi))[0] * r)
            assert vhi < 0


def test_pendulum_claim_proven_and_dense_grid_agrees(pend):
    cl, fam, region = pend
    alpha, level = 1.7, 0.029
    pf = prove_claim(cl, (fam, [EPS]), region, alpha, level, budget_s=120)
    assert pf.status == "proven", pf.to_dict()
    assert pf.k1 > 0 and pf.k2 >= pf.k1 and pf.parts["(a) faces"] == "proven"
    dense_grid_agrees(cl, fam, region, pf, alpha, level, 301)
    # a second arithmetic re-checks a sample of the leaves (all near-equilibrium leaves among them)
    lo, hi, kinds = pf.leaves
    pr = _prover(cl, fam, np.array([EPS]), region)
    pick = np.unique(
        np.concatenate(
            [np.nonzero(kinds == "near")[0][:6], np.nonzero(kinds == "drop")[0][:4], np.nonzero(kinds == "far")[0][:10]]
        )
    )
    _mpmath_recheck(pr, lo[pick], hi[pick], kinds[pick], alpha, level)
    # the budget is a hard deadline: past it no leaf is re-proven (so the proof is inconclusive), before it they are
    assert not pr.confirm(lo, hi, kinds, alpha, level, 0.0, deadline=0.0)["ok"].any()
    assert pr.confirm(lo[pick], hi[pick], kinds[pick], alpha, level, 0.0)["ok"].all()


def _check_witness(cl, fam, pf, alpha, level, part):
    assert pf.status == "refuted", pf.to_dict()
    w = pf.witness
    assert w["part"].startswith(part)
    S, Sd = package_S_Sdot(fam, np.array([EPS]), np.asarray(w["state"])[None])
    assert S[0] <= level * (1 + 1e-12)
    if part == "(c)":
        assert Sd[0] + 2 * alpha * S[0] > 0 and w["V"] > 0


def test_rate_above_true_local_rate_is_refuted(pend):
    cl, fam, region = pend
    alpha = 1.01 * pb.local_rate(cl)
    pf = prove_claim(cl, (fam, [EPS]), region, alpha, 0.029, budget_s=60)
    _check_witness(cl, fam, pf, alpha, 0.029, "(c)")


def test_level_leaving_the_region_is_refuted(pend):
    cl, fam, region = pend
    pf = prove_claim(cl, (fam, [EPS]), region, 1.0, 2 * LEVEL, budget_s=60)
    _check_witness(cl, fam, pf, 1.0, 2 * LEVEL, "(a)")
    assert np.any(
        np.isclose(
            np.abs(np.asarray(pf.witness["state"]) - np.asarray(cl.x_star)), region.half_widths(1), rtol=0, atol=0
        )
    )


def test_issue_sharp_overclaim_is_refuted(pend):
    """The sharp certificate of issue 10 (1.988559 1/s at its level): its set already leaves the region."""
    cl, fam, region = pend
    pf = prove_claim(cl, (fam, [EPS]), region, SHARP, LEVEL, budget_s=60)
    assert pf.status == "refuted"


@pytest.mark.slow
def test_pendulum_proven_rate_below_sampled_and_true():
    cl = pb.pid_pbc(pb.models.pendulum(), kp=[1], ki=[10], q_star=[0.5])
    cert = pb.certify(cl, optimize=False, empirical=False)
    pf = prove_rate(cert, "sharp", budget_s=300)
    assert pf.status == "proven"
    assert 0.95 * cert.sharp.rate <= pf.proven_rate <= cert.sharp.rate <= cert.true_local_rate


def test_certify_prove_argument_is_checked(pend):
    cl, _, _ = pend
    with pytest.raises(pb.InputError, match="prove must be"):
        pb.certify(cl, prove="yes", empirical=False)
    with pytest.raises(pb.InputError, match="prove_budget_s"):
        pb.certify(cl, prove=True, prove_budget_s=0, empirical=False)


@pytest.mark.slow
def test_certify_with_prove_reports_the_proof():
    """certify(prove=True): proven_rate <= sampled (after the falsifier) <= true; JSON keys and the summary row."""
    import json

    cl = pb.pid_pbc(pb.models.pendulum(), kp=[1], ki=[10], q_star=[0.5])
    cert = pb.certify(cl, optimize=False, empirical=False, prove=True, prove_budget_s=300)
    d = json.loads(cert.to_json())
    assert d["proof"]["status"] == "proven" and d["proof"]["certificate"] == "sharp"
    assert d["proven_rate"] == pytest.approx(cert.proven_rate)
    assert 0.9 * cert.sharp.rate <= cert.proven_rate <= cert.sharp.rate <= cert.true_local_rate
    row = next(line for line in cert.summary().splitlines() if line.startswith("proven"))
    assert "proven, S of sharp" in row


@pytest.mark.parametrize("cut", [0.0, 0.05, 0.2, 0.6])
def test_a_round_cut_by_the_deadline_leaves_a_partition(pend, cut):
    """`BoxProver.grow` stopped by its deadline inside a round keeps the children enclosed so far: its tree is
    still a partition of the region (volumes add up, and sampled states lie in exactly one leaf), so a later
    rate's proof on it covers the whole region."""
    import time

    cl, fam, region = pend
    from pbctune._certify._proof import _session

    sess = _session(cl, (fam, [EPS]), region, LEVEL, None, 10**6, 0, "full")
    pr = sess.pr
    root = pr.root(faces=False)
    st, tree, _, _, _ = pr.grow(
        root, 1.99, LEVEL, sess.k1_floor, deadline=time.perf_counter() + cut, max_boxes=10**6, chunk=8
    )
    assert st == "inconclusive"
    vol = np.prod(tree.hi - tree.lo, axis=1).sum()
    assert vol == pytest.approx(np.prod(root.hi - root.lo, axis=1).sum(), rel=1e-12)
    rng = np.random.default_rng(0)
    Z = rng.uniform(root.lo[0], root.hi[0], size=(2000, len(pr.h)))
    inside = (tree.lo[None] <= Z[:, None]) & (Z[:, None] <= tree.hi[None])
    assert np.all(np.all(inside, axis=2).sum(axis=1) == 1)
    assert cut == 0.0 or len(tree.lo) > 1


def test_dissipation_form_of_sdot_equals_the_traced_one():
    """`_model_functions`: Sdot with its energy part as ``-grad_p H_d^T D_d grad_p H_d`` (F_d's skew part
    dropped) equals ``grad S . F_d grad H_d`` as traced, at random states of two closed loops' default regions,
    for S with ``Phi = A^T`` and with a random constant ``Phi`` (relative 1e-12); `skew_structure` holds for each."""
    import jax
    import jax.numpy as jnp

    from pbctune._certify._proof_model import _model_functions, skew_structure

    m = pb.models
    loops = [
        pb.pid_pbc(m.pelican(), kp=[5, 5], ki=[50, 50], kd=[1, 2], q_star=[0.6, -0.4]),  # J = E^-1 (B^T - B) E^-T
        m.ball_and_beam_ida_pbc(m.ball_and_beam(damping=[[0.2, 0.1], [0.1, 0.3]])),  # J depends on p
    ]
    rng = np.random.default_rng(3)
    for cl in loops:
        assert skew_structure(cl)
        cf, n = pb.canonical_form(cl), cl.n
        h = pb.default_region(cl).half_widths(n)
        for fam, th in (
            (pb.LyapunovFamily(cf, "phi", "AT"), [0.01]),
            (pb.LyapunovFamily(cf, "constant"), 0.01 * rng.normal(size=n * n)),
        ):
            W = jnp.asarray(rng.uniform(-1, 1, (64, 2 * n)) * h)
            new, old = (
                np.asarray(jax.vmap(lambda w, f=f: f(w, jnp.asarray(th, float)))(W))
                for f in (_model_functions(cl, fam, "original", d)[1] for d in (True, False))
            )
            np.testing.assert_allclose(new, old, rtol=1e-12, atol=1e-12 * np.abs(old).max())
            assert not np.array_equal(new, old)  # a different program: the forms agree, not the code


def test_sdot_stays_as_traced_where_the_interconnection_is_not_skew():
    """A closed loop whose ``J`` is not skew-symmetric (``J = [[0.3]]`` on the pendulum) fails `skew_structure`
    (as does a random matrix), and its Sdot is then the traced one, bit for bit; a skew one passes."""
    import jax
    import jax.numpy as jnp

    from pbctune._certify._proof_model import _model_functions, skew_structure

    sysm = pb.models.pendulum()

    def ud(q):
        return 2.0 * (1 - jnp.cos(q[0] - 0.5)) + 0.5 * (q[0] - 0.5) ** 2

    cl = pb.ida_pbc(sysm, lambda q: sysm.M(q), ud, [0.5], 1.0, J=lambda q, p: jnp.array([[0.3]]))
    assert not skew_structure(cl)
    fam = pb.LyapunovFamily(pb.canonical_form(cl), "phi", "AT")
    W = jnp.asarray(np.random.default_rng(0).uniform(-0.5, 0.5, (32, 2)))
    th = jnp.asarray([0.05])
    a, b = (
        np.asarray(jax.vmap(lambda w, f=f: f(w, th))(W))
        for f in (_model_functions(cl, fam, "original", d)[1] for d in (True, False))
    )
    assert np.array_equal(a, b)

    class Fake:  # F_d + blockdiag(0, D_d) = K: skew passes, anything else fails
        n, q_star = 2, np.zeros(2)

        def __init__(self, K):
            self.K = jnp.asarray(K)

        def Fd(self, q, p):
            return self.K + 0.0 * jnp.sum(q + p)

        def Dd(self, q, p):
            return jnp.zeros((2, 2))

    A = np.random.default_rng(1).normal(size=(4, 4))
    assert skew_structure(Fake(A - A.T)) and not skew_structure(Fake(A))
