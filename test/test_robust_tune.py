"""Issue 13, item 4: robust tuning (gains whose robust certified rate reaches a target for every parameter)."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

import pbctune as pb
from pbctune import cli
from pbctune._errors import InputError, ModelError
from pbctune._tune import _robust_tune
from pbctune.models import pendulum

BOX = {"m": (0.8, 1.3)}


def _nominal():
    return pb.pid_pbc(pendulum(), [1.0], [10.0], q_star=[0.5])


class _Fakes:
    """`synthesize` and `robust_certify` stand-ins: the robust rate is ``ratio`` x the nominal target."""

    def __init__(self, ratio, reachable=float("inf")):
        self.ratio, self.reachable, self.targets = ratio, reachable, []

    def synthesize(self, model, target, **kw):
        assert kw["certified"] is True and kw["simulate"] is False
        self.targets.append(target)
        ok = target <= self.reachable
        return SimpleNamespace(
            closed_loop=("loop", min(target, self.reachable)),
            feasible=ok,
            certified_rate=min(target, self.reachable),
            message="bounds",
        )

    def robust_certify(self, loop, parameters, *, builder, **kw):
        assert parameters == BOX and builder is pendulum and kw["empirical"] is False
        r = self.ratio * loop[1]
        return SimpleNamespace(certified_rate=r, worst_true_local_rate=1.01 * r)


def _run(monkeypatch, fakes, rate=3.0, **kw):
    monkeypatch.setattr(_robust_tune, "synthesize", fakes.synthesize)
    monkeypatch.setattr(_robust_tune, "robust_certify", fakes.robust_certify)
    return pb.robust_synthesize(_nominal(), rate, BOX, builder=pendulum, **kw)


def test_retargets_by_the_measured_ratio_until_the_robust_rate_reaches_the_target(monkeypatch):
    fakes = _Fakes(ratio=0.8)
    res = _run(monkeypatch, fakes)
    assert fakes.targets[0] == 3.0
    assert fakes.targets[1] == pytest.approx(3.0 / 0.8 * (1 + 2e-3), rel=1e-12)
    assert len(fakes.targets) == 2 and res.feasible
    assert res.certified_rate == pytest.approx(0.8 * fakes.targets[1]) and res.certified_rate >= 3.0
    assert [r["robust_certified_rate"] for r in res.rounds] == pytest.approx([2.4, 0.8 * fakes.targets[1]])
    assert "reaches the target" in res.message


def test_an_unreachable_nominal_target_stops_with_the_best_candidate(monkeypatch):
    fakes = _Fakes(ratio=0.8, reachable=3.2)
    res = _run(monkeypatch, fakes)
    assert not res.feasible and len(fakes.targets) == 2
    assert "cannot reach" in res.message and "narrow the parameter box" in res.message
    assert res.certified_rate == pytest.approx(0.8 * 3.2)  # the better of the two candidates (the capped one)


def test_rounds_run_out_with_a_message(monkeypatch):
    fakes = _Fakes(ratio=0.5)
    monkeypatch.setattr(_Fakes, "robust_certify", lambda self, loop, p, **kw: SimpleNamespace(
        certified_rate=1.0 + 0.01 * len(self.targets), worst_true_local_rate=2.0))  # fmt: skip
    res = _run(monkeypatch, fakes, max_rounds=3)
    assert not res.feasible and len(fakes.targets) == 3
    assert "no candidate of 3 rounds" in res.message
    assert res.certified_rate == pytest.approx(1.03)  # the best round is returned


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(rate=0.0), "positive number"),
        (dict(rate=float("nan")), "positive number"),
        (dict(rate=2.0, max_rounds=0), "max_rounds"),
        (dict(rate=2.0, certified=False), "always certifies"),
    ],
)
def test_bad_input_is_refused(kw, match):
    rate = kw.pop("rate")
    with pytest.raises(InputError, match=match):
        pb.robust_synthesize(_nominal(), rate, BOX, builder=pendulum, **kw)


def test_cli_tune_with_a_range_poses_the_robust_problem(monkeypatch, capsys):
    seen = {}

    def fake(cl, rate, ranges, *, builder, **kw):
        seen.update(rate=rate, ranges=ranges, builder=builder, kw=kw)
        raise ModelError("stop here")

    monkeypatch.setattr(_robust_tune, "robust_synthesize", fake)
    argv = ["tune", "--model", "pendulum", "--param", "m=0.8:1.3", "--rate", "3", "--kp-max", "50", "--json"]
    assert cli.main(argv) == 2 and "stop here" in capsys.readouterr().err
    assert seen["rate"] == 3.0 and seen["ranges"] == BOX and seen["builder"] is pendulum
    assert seen["kw"]["bounds"] == {"kp": (0.0, 50.0)}


def test_cli_tune_with_a_range_refuses_the_options_it_cannot_honour(capsys):
    argv = ["tune", "--model", "pendulum", "--param", "m=0.8:1.3", "--rate", "3", "--local"]
    assert cli.main(argv) == 2
    assert "--local with parameter ranges" in capsys.readouterr().err


@pytest.mark.slow  # two to four syntheses and robust certificates: about 90 s on 2 cores
def test_robust_tuning_reaches_the_target_and_a_fresh_certificate_with_another_seed_confirms(capsys):
    """The issue's test: the returned gains' robust certificate, recomputed from scratch with another seed."""
    start = pb.robust_certify(_nominal(), BOX, builder=pendulum, empirical=False)
    target = 3.0
    assert start.certified_rate < target  # the starting gains do not reach it: tuning has work to do
    argv = ["tune", "--model", "pendulum", "--kp", "1", "--ki", "10", "--q-star", "0.5", "--param", "m=0.8:1.3",
            "--rate", str(target), "--json"]  # fmt: skip
    assert cli.main(argv) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["feasible"] and d["certified_rate"] >= target and d["robust"]
    assert d["parameter_box"]["m"] == {"lo": 0.8, "hi": 1.3, "nominal": 1.0}
    assert d["certified_rate"] <= d["worst_true_local_rate"] + 1e-12
    cl = pb.pid_pbc(pendulum(), d["kp"], d["ki"], d["kd"], q_star=[0.5])
    again = pb.robust_certify(cl, BOX, builder=pendulum, seed=7, empirical=False)
    assert again.certified_rate >= target
