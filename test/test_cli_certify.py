"""`pbctune certify` and `pbctune models`: the command-line contract other tools rely on."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pbctune import cli

KEYS = [
    "true_local_rate",
    "empirical_rate",
    "paper_rate",
    "corrected_rate",
    "sharp_rate",
    "optimized_rate",
    "epsilon",
    "envelope_constant",
    "region",
    "samples_checked",
    "model_parameters",
]


def _run(capsys, argv):
    rc = cli.main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_certify_json_contract(capsys):
    rc, out, _ = _run(
        capsys,
        [
            "certify",
            "--model",
            "pera",
            "--kp",
            "5,15,20",
            "--ki",
            "200,250,350",
            "--kd",
            "0,0,0",
            "--q-star",
            "-1.8,1.57,0.78",
            "--inertia",
            "0.03,0.016,0.006",
            "--samples",
            "1024",
            "--verify-samples",
            "2048",
            "--json",
        ],
    )
    assert rc == 0
    d = json.loads(out)
    for k in KEYS:
        assert k in d, k
    assert d["true_local_rate"] == pytest.approx(17.593, abs=1e-3)
    assert 0.95 * d["true_local_rate"] <= d["optimized_rate"] <= d["true_local_rate"] * (1 + 1e-9)
    assert d["model_parameters"]["I3"] == pytest.approx(0.006)
    assert np.isfinite(d["empirical_rate"])


def test_certify_full_matrix_gain_and_text_output(capsys):
    rc, out, _ = _run(
        capsys,
        [
            "certify",
            "--model",
            "pera",
            "--kp",
            "[[5,1,0],[1,15,0],[0,0,20]]",
            "--ki",
            "200,250,350",
            "--samples",
            "512",
            "--verify-samples",
            "1024",
            "--no-simulate",
            "--quiet",
        ],
    )
    assert rc == 0
    assert "optimized" in out and "NOT a bound" in out


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--ki", "200,250"], "expected 3 diagonal entries"),
        (["--ki", "200,-250,350"], "positive definite"),
        (["--kp", "[[5,1],[1,15]]"], "3x3"),
        (["--q-star", "1,2"], "expected 3 numbers"),
        (["--inertia", "0.03,0.016,abc"], "--inertia"),
    ],
)
def test_certify_bad_input_exit_code_and_message(capsys, argv, needle):
    rc, _, err = _run(capsys, ["certify", "--model", "pera", "--json", *argv])
    assert rc == 2
    assert needle in err


def test_certify_refuses_uncertifiable_loop(capsys):
    # the inertia-wheel pendulum without natural damping fails C3 (Section 3.4); the CLI's default has some
    rc, _, err = _run(capsys, ["certify", "--model", "iwp", "--damping", "0,0", "--json", "--samples", "256"])
    assert rc == 2
    assert "C3" in err


def test_models_lists_every_model(capsys):
    rc, out, _ = _run(capsys, ["models", "--json", "--no-params"])
    assert rc == 0
    names = {m["name"] for m in json.loads(out)}
    assert {"pera", "pendulum", "pelican", "panda", "ur5", "iwp", "ball_and_beam"} <= names


def test_help_of_every_command(capsys):
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert {"certify", "models"} <= set(sub.choices)
    for name in sub.choices:
        with pytest.raises(SystemExit) as e:
            cli.main([name, "--help"])
        assert e.value.code == 0
        assert "usage" in capsys.readouterr().out
