"""Bad arguments of the model constructors, `pid_pbc`, `certify` and `synthesize` are refused by name.

Every case fails during validation, before anything is compiled (found by an audit that tried each
public function with strings, booleans, NaN, negative and misshapen values).
"""

from __future__ import annotations

import contextlib
import io

import numpy as np
import pytest

import pbctune as pb
from pbctune import InputError, ModelError, PbcError, cli, models


@pytest.mark.parametrize(
    "build, error, message",
    [
        (lambda: models.pendulum(b=float("nan")), ModelError, r"pendulum: b must be a finite number >= 0 .*got nan"),
        (lambda: models.pendulum(b=-1), ModelError, r"pendulum: b must be a finite number >= 0"),
        (lambda: models.pendulum(l=-0.5), ModelError, r"pendulum: l must be a finite number > 0 \(m\)"),
        (lambda: models.pendulum(m="abc"), InputError, r"pendulum: m must be a finite number > 0 \(kg\); got 'abc'"),
        (lambda: models.pendulum(m=[1, 2]), InputError, r"got \[1, 2\]"),
        (lambda: models.pendulum(m=True), InputError, r"got True"),
        (lambda: models.pelican(m1=-1), ModelError, r"pelican: m1 must be a finite number > 0"),
        (lambda: models.pelican(m1="x"), InputError, r"pelican: m1 .*got 'x'"),
        (lambda: models.pelican(l1=0), ModelError, r"pelican: l1 must be a finite number > 0"),
        (lambda: models.pera(I1=0), ModelError, r"pera: I1 must be a finite number > 0"),
        (lambda: models.pera(damping=[1, 2]), InputError, r"pera: damping must be 3 numbers >= 0"),
        (lambda: models.pera(damping=[1, -2, 0]), ModelError, r"pera: damping\[1\] must be a finite number >= 0"),
        (lambda: models.inertia_wheel_pendulum(I1="a"), InputError, r"inertia_wheel_pendulum: I1 .*got 'a'"),
        (lambda: models.ball_and_beam(L=-1), ModelError, r"ball_and_beam: L must be a finite number > 0"),
    ],
)
def test_model_parameters_are_checked(build, error, message):
    with pytest.raises(error, match=message):
        build()


def test_model_defaults_and_valid_overrides_are_kept():
    assert models.pelican(m1=None).params["m1"] == models.pelican().params["m1"]  # None: the default
    assert models.pendulum(b=0.1).params["b"] == 0.1 and models.pendulum(g=0).params["g"] == 0.0
    assert models.pera(damping=[0.1, 0, 0.3]).params["damping"] == [0.1, 0.0, 0.3]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"gravity_compensation": "no"}, "gravity_compensation must be True or False; got 'no'"),
        ({"q_star": "a"}, "q_star must hold real numbers; got 'a'"),
        ({"q_star": ["1"]}, "q_star must hold real numbers; got '1'"),
        ({"q_star": [True]}, "q_star must hold real numbers; got True"),
        ({"q_star": [0.5 + 1j]}, "q_star must hold real numbers"),
    ],
)
def test_pid_pbc_refuses_bad_flags_and_equilibria(kwargs, message):
    with pytest.raises(InputError, match=message):
        pb.pid_pbc(models.pendulum(), 1.0, 10.0, **kwargs)


def test_pid_pbc_refuses_what_is_not_a_system():
    with pytest.raises(InputError, match="system must be a MechanicalSystem .*got NoneType"):
        pb.pid_pbc(None, 1.0, 10.0)
    with pytest.raises(InputError, match="got ClosedLoop"):
        pb.pid_pbc(pb.pid_pbc(models.pendulum(), 1.0, 10.0), 1.0, 10.0)


_LOOP = None


def _loop():
    global _LOOP
    if _LOOP is None:
        _LOOP = pb.pid_pbc(models.pendulum(), 1.0, 10.0, q_star=[0.5])
    return _LOOP


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"n_samples": "64"}, None),  # accepted as the whole number it spells, then used as an int
        ({"optimize": "no"}, "optimize must be True or False; got 'no'"),
        ({"empirical": 0.5}, "empirical must be True or False; got 0.5"),
        ({"require_conditions": None}, "require_conditions must be True or False; got None"),
        ({"n_samples": 3.0}, "sample plan|n_samples"),
    ],
)
def test_certify_uses_the_parsed_counts_and_refuses_non_boolean_flags(kwargs, message):
    kw = dict(optimize=False, empirical=False, n_samples=64, n_boundary=32)
    kw.update(kwargs)
    if message is None:
        cert = pb.certify(_loop(), **kw)
        assert np.isfinite(cert.sharp.rate) and cert.sharp.rate > 0
        return
    with pytest.raises(PbcError, match=message):
        pb.certify(_loop(), **kw)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"separation": float("nan")}, "separation: expected a finite number, got nan"),
        ({"separation": "x"}, "separation: expected a number, got 'x'"),
        ({"bounds": {"kp": 5}}, r"bounds\['kp'\] must be a pair \(lo, hi\) of numbers; got 5"),
        ({"bounds": {"kp": (0, 1, 2)}}, r"bounds\['kp'\] must be a pair"),
        ({"bounds": {"kp": ("ab", 1)}}, r"bounds\['kp'\] lo: expected a number, got 'ab'"),
        ({"torque_limit": [1, 2, 3]}, "torque_limit needs one number or 1"),
        ({"torque_limit": "x"}, "torque_limit must hold real numbers"),
        ({"max_iter": 0}, r"max_iter .*whole number >= 1, got 0"),
        ({"certified": "no"}, "certified must be True or False; got 'no'"),
    ],
)
def test_synthesize_refuses_bad_arguments(kwargs, message):
    kw = dict(certified=False, simulate=False)
    kw.update(kwargs)
    with pytest.raises(PbcError, match=message):
        pb.synthesize(_loop(), 2.0, **kw)


def test_cli_tune_separation_nan_is_exit_2_not_an_internal_error():
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main(["tune", "--model", "pendulum", "--rate", "2", "--local", "--no-simulate", "--separation", "nan"])
    assert rc == 2, err.getvalue()
    assert (
        "separation" in err.getvalue() and "Traceback" not in err.getvalue() and "internal error" not in err.getvalue()
    )


_SWEEP = dict(kp=[1.0], ki=[10.0], q_star=[0.5])


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"vary": "kp=1,2"}, "vary must be a list of NAME=VALUES strings"),
        ({"seed": -1}, r"seed: expected a whole number >= 0, got -1"),
        ({"seed": 1.5}, r"seed: expected a whole number >= 0, got 1.5"),
        ({"q_star": "a"}, "q_star must hold real numbers; got 'a'"),
        ({"certified": "no"}, "certified must be True or False; got 'no'"),
        ({"certified": False, "prove": True}, "prove=True needs certified=True"),
        ({"n_samples": 3, "optimize": False}, "n_samples=3 is too thin"),
    ],
)
def test_sweep_refuses_bad_arguments_before_any_configuration_runs(kwargs, message, tmp_path):
    kw = {**_SWEEP, "vary": ["kp=1,2"], "out": tmp_path / "run"}
    kw.update(kwargs)
    with pytest.raises(PbcError, match=message):
        pb.sweep("pendulum", **kw)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    "X, kwargs, message",
    [
        (np.zeros((3, 5)), {}, r"X must have shape \(k, 2n\) = \(k, 2\); got \(3, 5\)"),
        ([0.01, 0.0], {}, r"X must have shape \(k, 2n\)"),
        ("abc", {}, "X must hold real numbers"),
        (np.full((3, 2), np.nan), {}, "X contains NaN or inf"),
        (np.full((3, 2), 0.01), {"eps": [1.0, 2.0]}, "eps .*expected a number"),
        (np.full((3, 2), 0.01), {"eps": float("nan")}, "eps .*expected a finite number"),
        (np.full((3, 2), 0.01), {"chunk": 0}, r"chunk .*whole number >= 1, got 0"),
    ],
)
def test_pointwise_rates_checks_its_arguments(X, kwargs, message):
    kw = {"eps": 0.1, **kwargs}
    with pytest.raises(InputError, match=message):
        pb.pointwise_rates(_loop(), X, kw.pop("eps"), **kw)


def test_local_rate_refuses_what_is_not_a_closed_loop():
    with pytest.raises(InputError, match="closed_loop must be a ClosedLoop .*got MechanicalSystem"):
        pb.local_rate(models.pendulum())


def test_empirical_rate_and_settling_time_refuse_what_does_not_fit():
    t = np.linspace(0, 20, 400)
    y = np.exp(-2 * t)
    assert abs(pb.empirical_rate(t, y) - 2.0) < 1e-9
    with pytest.raises(InputError, match=r"same length .*got shapes \(3,\) and \(2,\)"):
        pb.empirical_rate([0, 1, 2], [1, 0.5])
    with pytest.raises(InputError, match="0 < lo < hi <= 1"):
        pb.empirical_rate(t, y, lo=1e-2, hi=1e-5)
    with pytest.raises(InputError, match=r"got shapes \(400,\) and \(2, 400\)"):
        pb.empirical_rate(t, np.vstack([y, y]))
    sim = pb.simulate(_loop(), [0.1, 0.0], 1.0, n_points=11)
    with pytest.raises(InputError, match=r"trajectory must be in 0..0 .*got 5"):
        pb.joint_empirical_rates(sim, trajectory=5)
    with pytest.raises(InputError, match="tol .*expected a positive number"):
        sim.settling_times(tol=-1)
    with pytest.raises(InputError, match="tol must be below 1"):
        sim.settling_times(tol=5)


def test_tuning_helpers_refuse_bad_numbers():
    P = models.pendulum()
    with pytest.raises(InputError, match="omega .*expected a positive number"):
        pb.default_gains(P, [0.5], False, omega=-1)
    with pytest.raises(InputError, match=r"q_star must be 1 finite numbers"):
        pb.default_gains(P, [0.5, 1.0], False)
    with pytest.raises(InputError, match="rel_step .*expected a positive number"):
        pb.sensitivities(_loop(), rel_step=0)
    with pytest.raises(InputError, match="full must be True or False"):
        pb.sensitivities(_loop(), full="no")
    with pytest.raises(InputError, match=r"certify_points: expected a whole number >= 0, got -1"):
        pb.rate_map(_loop(), "kp", [1.0, 2.0], certify_points=-1)
    with pytest.raises(PbcError, match=r"must be a 1-D list of numbers; got shape \(2, 2\)"):
        pb.rate_map(_loop(), "kp", [[1.0, 2.0], [3.0, 4.0]], certify_points=0)


def test_json_strings_are_not_numbers_and_ranges_need_width():
    from pbctune._errors import GainError
    from pbctune._util._parse import parse_gain, parse_vector
    from pbctune.cli._ranges import parse_entry

    with pytest.raises(GainError, match=r"""expected numbers, got the string '1' in '\["1"\]'"""):
        parse_gain('["1"]', 1, "--kp")
    with pytest.raises(InputError, match="got the string '0.5'"):
        parse_vector('["0.5"]', 1, "--q-star")
    assert parse_gain("[1, 2]", 2, "--kp").tolist() == [[1.0, 0.0], [0.0, 2.0]]
    assert parse_gain("1,2", 2, "--kp").tolist() == [[1.0, 0.0], [0.0, 2.0]]  # a comma list is text by nature
    with pytest.raises(InputError, match="has lo = hi; give the single value 1 instead"):
        parse_entry("1:1", "--param m")
    assert parse_entry("1:2", "--param m") == (1.0, 2.0) and parse_entry("1", "--param m") == 1.0


def test_reproduce_refuses_bad_proof_options(tmp_path):
    with pytest.raises(InputError, match="prove must be True or False; got 'no'"):
        pb.reproduce(tmp_path / "r", prove="no", progress=False)
    with pytest.raises(InputError, match="prove_budget_s: expected a positive number"):
        pb.reproduce(tmp_path / "r", prove=True, prove_budget_s=0, progress=False)
    assert not (tmp_path / "r").exists()
