"""What a proof reports about its own work (issue 10): time by stage, the settled share of an unfinished
partition, the bottleneck of an inconclusive proof; and the one-trace split of the prover's programs."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import PEND_EPS as EPS
from conftest import pendulum_proof_setup
from pbctune._certify._proof import SETUP, _confirm, _percent, _session, bottleneck, prove_claim, settled_fraction
from pbctune._rigorous import IntervalBackend, evaluate
from pbctune._rigorous._bnb import BoxProver


def test_settled_fraction_weighs_boxes_by_their_depth():
    assert settled_fraction([0], [True]) == 1.0
    assert settled_fraction([1, 1], [True, False]) == 0.5
    # a root split once, one half split again: the two quarters passed, the other half did not
    assert settled_fraction([1, 2, 2], [False, True, True]) == 0.5
    assert settled_fraction([3] * 8, [True] * 7 + [False]) == pytest.approx(7 / 8)
    assert settled_fraction([], []) == 0.0


def test_percent_never_rounds_a_short_share_up_to_the_whole():
    assert _percent(0.99999) == "99.9 %"
    assert _percent(1.0) == "100.0 %"
    assert _percent(0.12345) == "12.3 %"


def test_bottleneck_names_the_slowest_stage_and_where_the_budget_ended():
    seconds = {SETUP: 2.0, "(a) faces: screen": 1.0, "(c) decrease: arb": 7.5}
    progress = [{"stage": "(c) decrease: arb", "alpha": 0.5, "settled": 0.972, "boxes": 4096}]
    line = bottleneck(seconds, progress)
    assert line.startswith("(c) decrease: arb: 7.5 of 10.5 s")
    assert "last unfinished: (c) decrease: arb at alpha = 0.5, 97.2 %" in line and "4096 boxes" in line
    assert bottleneck({}, []) == "no stage ran"
    assert bottleneck({"(a) faces: screen": 1.0}, []) == "(a) faces: screen: 1.0 of 1.0 s"


def test_one_trace_split_into_values_gradients_hessians_matches_separate_derivatives():
    """`sub_program` parts of the one traced program equal jax's own value, gradient and Hessian."""

    def S(z, th):
        return th[0] * jnp.sin(z[0]) ** 2 + z[1] ** 2 * jnp.cos(z[0]) + th[1] * z[0] * z[1]

    def Sd(z, th):
        return -th[0] * z[1] ** 2 - jnp.sin(z[0] + z[1]) ** 2

    th = np.array([1.3, 0.4])
    pr = BoxProver(S, Sd, th, np.array([0.5, 0.7]))
    bk = IntervalBackend(1)
    z = np.array([0.21, -0.37])
    args = [bk.from_bounds(z[None], z[None]), bk.exact(th)]
    want = [
        (S(z, th), Sd(z, th)),
        (jax.grad(S)(z, th), jax.grad(Sd)(z, th)),
        (jax.hessian(S)(z, th), jax.hessian(Sd)(z, th)),
    ]
    for J, ref in zip((pr.J0, pr.J1, pr.J2), want):
        got = evaluate(J, bk, args)
        assert len(got) == 2
        for g, r in zip(got, ref):
            lo, hi = bk.bounds(g)
            assert np.all(lo[0] <= np.asarray(r) + 1e-13) and np.all(np.asarray(r) - 1e-13 <= hi[0])
    np.testing.assert_allclose(pr.hess0[0], jax.hessian(S)(np.zeros(2), th), rtol=0, atol=1e-14)
    np.testing.assert_allclose(pr.hess0[1], jax.hessian(Sd)(np.zeros(2), th), rtol=0, atol=1e-14)
    # the parts are smaller than the whole: the Hessians' part drops nothing it needs, the values' part drops most
    assert len(pr.J0.jaxpr.eqns) < len(pr.J2.jaxpr.eqns)


@pytest.mark.parametrize("method", ["split", "full"])
def test_an_unfinished_proof_reports_time_by_stage_progress_and_bottleneck(method):
    cl, fam, region = pendulum_proof_setup()
    pf = prove_claim(cl, (fam, [EPS]), region, 1.7, 0.029, budget_s=0.05, method=method)
    assert pf.status == "inconclusive"
    info = pf.info
    assert SETUP in info["seconds_by_stage"] and info["seconds_by_stage"][SETUP] > 0
    assert all(v >= 0 for v in info["seconds_by_stage"].values())
    assert info["progress"], "an inconclusive end records what it left settled"
    for p in info["progress"]:
        assert 0.0 <= p["settled"] <= 1.0 and p["boxes"] >= 1 and p["stage"] in info["seconds_by_stage"]
    slowest = max(info["seconds_by_stage"], key=info["seconds_by_stage"].get)
    assert info["bottleneck"].startswith(slowest)
    d = json.loads(json.dumps(pf.to_dict()))
    assert d["info"]["bottleneck"] == info["bottleneck"] and d["info"]["progress"] == info["progress"]


def test_an_arb_stage_cut_off_at_once_records_nothing_settled():
    """A decrease screen that passes, then its arb re-proof with no time left: a "(c) decrease: arb" record with
    none of the partition settled, and no proof."""
    cl, fam, region = pendulum_proof_setup()
    sess = _session(cl, (fam, [EPS]), region, 0.029, None, 400_000, 0, "split")
    st, kinds, _ = sess.screen(1.0, np.inf)
    assert st == "proven"
    assert _confirm(sess.pr, sess.tree, kinds, 1.0, sess.level, sess.k1_floor, -np.inf, sess) is None
    last = sess.progress[-1]
    assert last["stage"] == "(c) decrease: arb" and last["settled"] == 0.0 and last["boxes"] == len(kinds)


class _ScriptedSession:
    """A session whose screen settles every rate up to ``provable`` at once and runs out of time above it, or
    at ``once`` on its first try (the first step of a proof whose time went to the screen's first rounds);
    above ``refuted_above`` it returns a witness whose own rate is that bound."""

    def __init__(self, provable, once=None, refuted_above=np.inf):
        self.provable, self.once, self.refuted_above, self.calls = provable, once, refuted_above, []
        self.tree = None  # no partition: one leaf

    def trace_s(self):
        return 0.0

    def screen(self, a, end, last=False):
        self.calls.append(a)
        if a > self.refuted_above:
            return "refuted", None, {"rate_at_witness": self.refuted_above, "z": np.zeros(2)}
        if a == self.once:
            self.once = None
            return "inconclusive", None, None
        return ("proven", None, None) if a <= self.provable else ("inconclusive", None, None)


@pytest.mark.parametrize("provable", [0.93, 0.99])
def test_a_step_that_ran_out_of_time_does_not_cap_the_bisection_for_good(monkeypatch, provable):
    """The first step (0.9 of the bound) runs out of time once; the rates below it settle at once, so the cap
    it set is lifted and the bisection ends within its tolerance of what the screen can settle. Before, it
    stayed below the first step (0.8998 here, whatever was provable)."""
    import time as _time
    from types import SimpleNamespace

    import pbctune._certify._proof_rate as R

    monkeypatch.setattr(
        R, "_prove_at", lambda sess, a, t0, dl: SimpleNamespace(status="proven", witness=None, proven_rate=a)
    )
    sess = _ScriptedSession(provable, once=0.9)
    t0 = _time.perf_counter()
    tried, proof, st, w = R._bisect(sess, 1.0, 2e-3, t0, t0 + 30.0, None, None, None)
    assert tried[0] == (0.9, "inconclusive")
    best = max(a for a, s in tried if s == "proven")
    assert provable * (1 - 4e-3) <= best <= provable
    assert proof is not None and st is None and w is None


def test_a_witness_caps_the_bisection_for_good(monkeypatch):
    """Above a witness's own rate nothing is tried again, however fast the rates below it settle."""
    import time as _time
    from types import SimpleNamespace

    import pbctune._certify._proof_rate as R

    monkeypatch.setattr(
        R, "_prove_at", lambda sess, a, t0, dl: SimpleNamespace(status="proven", witness=None, proven_rate=a)
    )
    sess = _ScriptedSession(0.99, once=None, refuted_above=0.8)
    t0 = _time.perf_counter()
    tried, proof, st, w = R._bisect(sess, 1.0, 2e-3, t0, t0 + 30.0, 1.0, None, None)
    assert max(sess.calls[1:]) <= 0.8
    assert max(a for a, s in tried if s == "proven") == pytest.approx(0.8, rel=4e-3)
    assert st == "refuted" and w["rate_at_witness"] == 0.8


def test_small_gains_whose_re_proof_takes_long_are_re_proven_once_at_the_end(monkeypatch):
    """A re-proof in arb that takes a large share of the time left (0.3 s of at most 3 s here) is put off for
    rates less than 10 % above the proven one: the bisection goes on with the screen alone, and the largest
    rate screened is re-proven at the end, in the time kept for it."""
    import time as _time
    from types import SimpleNamespace

    import pbctune._certify._proof_rate as R

    proved = []

    def slow_prove_at(sess, a, t0, dl):
        proved.append(a)
        _time.sleep(0.3)
        return SimpleNamespace(status="proven", witness=None, proven_rate=a)

    monkeypatch.setattr(R, "_prove_at", slow_prove_at)
    sess = _ScriptedSession(0.99)
    sess.tree = SimpleNamespace(lo=np.zeros((1000, 2)))
    t0 = _time.perf_counter()
    tried, proof, st, w = R._bisect(sess, 1.0, 2e-3, t0, t0 + 3.0, None, None, None)
    screened = [a for a, s in tried if s == "screened"]
    assert screened, tried
    assert tried[-1] == (max(screened), "proven") and proof.proven_rate == max(screened)
    assert len(proved) < sum(s in ("proven", "screened") for _, s in tried)
