"""Issue 11, "no silent wrong answers": hostile and careless inputs on the CLI and the API.

Each CLI case runs ``pbctune.cli.main(argv)`` in-process and checks the exit code, a fragment of
the one-line message, that no traceback was printed and that no result file was written. Almost
every case fails during validation (before any computation); the few that need one use the
pendulum with small sample counts.
"""

from __future__ import annotations

import contextlib
import io
import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

import pbctune as pb
from pbctune import cli
from pbctune._errors import (
    EquilibriumError,
    GainError,
    InputError,
    NonFiniteError,
    OutputError,
    PbcError,
)
from pbctune._util import _io

PEND = ["--model", "pendulum"]


def _main(argv):
    """``pbctune argv`` in-process: (exit code, stdout, stderr); argparse's SystemExit becomes its code."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli.main(argv)
        except SystemExit as exc:
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


def _refused(argv, fragment, out_dir=None):
    rc, out, err = _main(argv)
    assert rc == 2, (argv, rc, out, err)
    assert fragment in err, (argv, err)
    assert "Traceback" not in err + out, err
    assert err.strip().splitlines()[-1].startswith("pbctune"), err
    if out_dir is not None:
        assert not any(n.endswith((".json", ".csv", ".png", ".md", ".html")) for n in os.listdir(out_dir)), argv
    return err


# ------------------------------------------------------------------------- options the model would ignore
@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["certify", "--model", "iwp", "--q-star", "0.5,0"], "--q-star does not apply to model 'iwp'"),
        (["certify", "--model", "pendulum", "--inertia", "1,2,3"], "--inertia does not apply"),
        (["certify", "--model", "pera", "--kv", "3"], "--kv does not apply"),
        (["certify", "--model", "iwp", "--kp", "1"], "--kp does not apply"),
        (["certify", "--model", "ball_and_beam", "--ki", "1"], "--ki does not apply"),
        (["simulate", "--model", "pelican", "--damping", "0.1,0.1"], "--damping does not apply"),
        (["tune", "--model", "iwp", "--rate", "1", "--gravity-compensation"], "--gravity-compensation"),
        (["ratemap", "--model", "pendulum", "--gain", "kp", "--range", "1:2", "--kv", "2"], "--kv does not apply"),
    ],
)
def test_option_that_does_not_apply_is_an_error(argv, fragment, tmp_path):
    err = _refused([*argv, "--out", str(tmp_path)], fragment, tmp_path)
    assert "options that apply" in err


def test_applicable_options_are_listed():
    err = _refused(["certify", "--model", "iwp", "--kp", "1"], "--kp")
    assert "--kv, --damping" in err


# ------------------------------------------------------------------------- numbers: radii, counts, seeds, gains
@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--q-radius", "0"], "--q-radius"),
        (["--q-radius", "-0.1"], "--q-radius"),
        (["--q-radius", "nan"], "--q-radius"),
        (["--q-radius", "abc"], "--q-radius"),
        (["--v-radius", "0"], "--v-radius"),
        (["--v-radius", "inf"], "--v-radius"),
        (["--samples", "0"], "--samples"),
        (["--samples", "-5"], "--samples"),
        (["--samples", "1.5"], "--samples"),
        (["--verify-samples", "0"], "--verify-samples"),
        (["--seed", "-1"], "--seed"),
        (["--kp", "abc"], "--kp"),
        (["--kp", "[[1,2],[3]]"], "--kp"),
        (["--kp", "nan"], "--kp"),
        (["--kp", "[1,"], "not valid JSON"),
        (["--kp", "1,,2"], "empty entry"),
        (["--kp", "-1"], "K_P must be positive"),
        (["--ki", "[[1,2],[3,4]]"], "1x1"),
        (["--q-star", "nan"], "--q-star"),
        (["--q-star", "0.1,0.2"], "expected 1 numbers"),
        (["--phi", "A"], "--phi"),
    ],
)
def test_certify_refuses_bad_numbers(argv, fragment, tmp_path):
    _refused(["certify", *PEND, *argv, "--out", str(tmp_path)], fragment, tmp_path)


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["simulate", *PEND, "--t", "nan"], "--t"),
        (["simulate", *PEND, "--t", "-1"], "--t"),
        (["simulate", *PEND, "--points", "1"], "--points"),
        (["simulate", *PEND, "--points", "1e9x"], "--points"),
        (["simulate", *PEND, "--rtol", "-1"], "--rtol"),
        (["simulate", *PEND, "--rtol", "2"], "--rtol"),
        (["simulate", *PEND, "--atol", "0"], "--atol"),
        (["simulate", *PEND, "--x0", "abc"], "--x0"),
        (["tune", *PEND, "--rate", "nan"], "--rate"),
        (["tune", *PEND, "--rate", "5", "--torque-limit", "abc"], "--torque-limit"),
        (["tune", *PEND, "--rate", "5", "--torque-limit", "-3"], "--torque-limit"),
        (["tune", *PEND, "--rate", "5", "--seed", "-2"], "--seed"),
        (["ratemap", *PEND, "--gain", "kp", "--range", "nan:2"], "--range"),
        (["ratemap", *PEND, "--gain", "kp", "--range", "1:2", "--points", "1"], "--points"),
        (["certify", "--model", "iwp", "--kv", "abc"], "--kv"),
        (["certify", "--model", "iwp", "--kv", "-1"], "--kv"),
        (["certify", "--model", "iwp", "--damping", "1"], "--damping"),
        (["reproduce", "--samples", "-5"], "--samples"),
        (["reproduce", "--samples", "0"], "--samples"),
        (["reproduce", "--seed", "-1"], "--seed"),
        (["reproduce", "--t", "inf"], "--t"),
    ],
)
def test_other_commands_refuse_bad_numbers(argv, fragment, tmp_path):
    _refused([*argv, "--out", str(tmp_path)], fragment, tmp_path)


# ------------------------------------------------------------------------- output locations, before computing
@pytest.mark.parametrize(
    "argv",
    [
        ["certify", *PEND],
        ["simulate", *PEND],
        ["tune", *PEND, "--rate", "5"],
        ["ratemap", *PEND, "--gain", "kp", "--range", "1:2"],
        ["reproduce"],
    ],
)
def test_out_that_is_a_file_or_under_a_file(argv, tmp_path):
    f = tmp_path / "afile"
    f.write_text("keep me")
    _refused([*argv, "--out", str(f)], "is an existing file")
    _refused([*argv, "--out", str(f / "sub")], "cannot create")
    assert f.read_text() == "keep me"


@pytest.mark.parametrize(
    "argv, existing",
    [
        (["certify", *PEND], "certificate.json"),
        (["simulate", *PEND], "simulation_pendulum.csv"),
        (["tune", *PEND, "--rate", "5"], "synthesis.json"),
        (["ratemap", *PEND, "--gain", "kp", "--range", "1:2"], "ratemap_kp1.csv"),
    ],
)
def test_existing_run_is_not_replaced_without_force(argv, existing, tmp_path):
    (tmp_path / existing).write_text("earlier run")
    _refused([*argv, "--out", str(tmp_path)], "--force")
    assert (tmp_path / existing).read_text() == "earlier run"


def test_reproduce_refuses_incomplete_and_complete_folders(tmp_path):
    # an interrupted run: new rates.json beside nothing else, no manifest
    (tmp_path / "rates.json").write_text("{}")
    (tmp_path / "notes.txt").write_text("mine")
    _refused(["reproduce", "--out", str(tmp_path)], "INCOMPLETE")
    # a complete run (manifest matching its files) is reported as such
    _io.write_manifest(tmp_path, "run-1", command="t", version="0", inputs={}, files=[str(tmp_path / "rates.json")])
    assert _io.folder_state(tmp_path, pb._paper._reproduce.outputs()) == ("complete", "run-1")
    _refused(["reproduce", "--out", str(tmp_path)], "complete earlier run (run-1)")
    # a file changed after the manifest: incomplete again
    (tmp_path / "rates.json").write_text('{"changed": 1}')
    state, detail = _io.folder_state(tmp_path, pb._paper._reproduce.outputs())
    assert state == "incomplete" and "rates.json changed" in detail
    # a figure of another run beside a manifest that does not list it
    (tmp_path / "joints.png").write_bytes(b"x")
    _io.write_manifest(tmp_path, "run-2", command="t", version="0", inputs={}, files=[str(tmp_path / "rates.json")])
    assert _io.folder_state(tmp_path, pb._paper._reproduce.outputs())[0] == "incomplete"
    with pytest.raises(OutputError, match="INCOMPLETE"):
        pb.reproduce(tmp_path, progress=False)


def test_force_removes_only_documented_outputs(tmp_path):
    from pbctune._paper._reproduce import _remove_outputs, outputs

    for name in outputs():
        (tmp_path / name).write_text("old")
    (tmp_path / "notes.txt").write_text("mine")
    _remove_outputs(str(tmp_path))
    assert sorted(os.listdir(tmp_path)) == ["notes.txt"]


def test_atomic_writes_leave_no_partial_file(tmp_path):
    p = tmp_path / "a.json"
    _io.atomic_write_json(p, {"x": 1})
    assert json.loads(p.read_text()) == {"x": 1}

    class Boom:
        def savefig(self, path, **kw):
            with open(path, "w") as fh:
                fh.write("half")
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _io.atomic_savefig(Boom(), tmp_path / "fig.png")
    assert sorted(os.listdir(tmp_path)) == ["a.json"]  # neither fig.png nor a temporary file
    with pytest.raises(ValueError):
        _io.atomic_write_json(tmp_path / "a.json", {"x": float("nan")})
    assert json.loads(p.read_text()) == {"x": 1}  # the old content survives a failed write


def test_check_output_dir_read_only_parent(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):  # root ignores permissions
            pytest.skip("running as root: permissions are not enforced")
        with pytest.raises(OutputError, match="not writable"):
            _io.check_output_dir(ro / "out")
    finally:
        ro.chmod(0o700)


# ------------------------------------------------------------------------- exit codes: interrupt, internal failure
def test_ctrl_c_is_one_line_and_130(monkeypatch):
    import pbctune.cli._main as m

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(m, "cmd_models", interrupted)
    rc, out, err = _main(["models", "--no-params"])
    assert rc == 130
    assert len(err.strip().splitlines()) == 1 and "interrupted" in err and "Traceback" not in err


def test_internal_failure_is_1_with_a_request_to_report(monkeypatch):
    import pbctune.cli._main as m

    def broken(args):
        raise ZeroDivisionError("boom")

    monkeypatch.setattr(m, "cmd_models", broken)
    monkeypatch.delenv("PBCTUNE_DEBUG", raising=False)
    rc, out, err = _main(["models", "--no-params"])
    assert rc == 1
    assert "internal error: ZeroDivisionError: boom" in err and "please report" in err and "Traceback" not in err


def test_unknown_model_and_command_exit_2():
    assert _main(["certify", "--model", "nosuch"])[0] == 2
    assert _main(["nosuch"])[0] == 2


# ------------------------------------------------------------------------- API boundary
def test_api_gain_of_strings_is_a_gain_error():
    s = pb.models.pendulum()
    for bad in (["a"], "a", None, [True], [[1.0, 2.0], [3.0]]):
        with pytest.raises(GainError, match="K"):
            pb.pid_pbc(s, bad, [10.0], q_star=[0.5])


@pytest.mark.parametrize(
    "kw, fragment",
    [
        ({"q_radius": 0.0, "p_radius": 0.1}, "q_radius must be > 0"),
        ({"q_radius": -0.1, "p_radius": 0.1}, "q_radius must be > 0"),
        ({"q_radius": float("nan"), "p_radius": 0.1}, "q_radius must be finite"),
        ({"q_radius": 0.1, "p_radius": "x"}, "p_radius"),
        ({"q_radius": [[0.1]], "p_radius": 0.1}, "shape"),
        ({"q_radius": 0.1, "p_radius": 0.1, "coordinates": "polar"}, "coordinates"),
    ],
)
def test_api_box_refuses_bad_radii(kw, fragment):
    with pytest.raises(InputError, match=fragment):
        pb.Box(**kw)


def test_api_region_of_wrong_length_and_bad_counts_fail_before_computing():
    s = pb.models.pendulum()
    cl = pb.pid_pbc(s, [1.0], [10.0], q_star=[0.5])
    with pytest.raises(InputError, match="q_radius has shape"):
        pb.certify(cl, pb.Box([0.1, 0.1], 0.1))
    for kw, frag in (
        ({"n_samples": 0}, "n_samples"),
        ({"n_samples": -5}, "n_samples"),
        ({"n_samples": 1.5}, "n_samples"),
        ({"n_verify": 0}, "n_verify"),
        ({"seed": -1}, "seed"),
        ({"bisection_tol": 0.0}, "bisection_tol"),
    ):
        with pytest.raises(InputError, match=frag):
            pb.certify(cl, **kw)
    with pytest.raises(InputError, match="v_radius"):
        pb.default_region(cl, v_radius=0)
    with pytest.raises(InputError, match="Ball radius"):
        pb.Ball(float("nan"))


def test_api_q_star_outside_joint_limits_is_refused():
    base = pb.models.pendulum()
    lim = pb.MechanicalSystem(
        base.M, base.U, 1, name="limited", params={"q_lower": [-0.2], "q_upper": [0.2], "joint_names": ["j1"]}
    )
    with pytest.raises(EquilibriumError, match=r"j1 \(q1\) = 0.5 not in \[-0.2, 0.2\]"):
        pb.certify(pb.pid_pbc(lim, [1.0], [10.0], q_star=[0.5]))
    from pbctune._certify._region import check_joint_limits

    warn = check_joint_limits(pb.pid_pbc(lim, [1.0], [10.0], q_star=[0.15]), pb.Box(0.1, 0.1))
    assert len(warn) == 1 and "crosses the limits" in warn[0]


def test_finite_guard_names_the_state():
    from pbctune._certify._guards import check_finite_terms

    X = np.zeros((4, 2))
    X[2] = [0.55, 0.01]
    d = {"H": np.ones((4, 3)), "lamU": np.ones((4, 1))}
    check_finite_terms(d, X, 1)  # all finite: no error
    d["H"][2, 1] = np.nan
    with pytest.raises(NonFiniteError, match=r"1 of 4 design samples \(first at q = \[0.55\], p = \[0.01\]\).*S"):
        check_finite_terms(d, X, 1)
    d["H"][2, 1] = 1.0
    d["lamU"][3, 0] = np.inf
    with pytest.raises(NonFiniteError, match="Hessian of U_d"):
        check_finite_terms(d, X, 1)


def test_nan_patch_in_the_model_stops_the_certificate():
    """U with a NaN patch 0.05 rad from q* (its derivatives finite): no certificate, the state named."""

    def M(q):
        return jnp.array([[0.25]])

    def U(q):
        base = 4.905 * (1 - jnp.cos(q[0]))
        return jnp.where(jnp.abs(q[0] - 0.55) < 0.01, jnp.nan, base)

    s = pb.MechanicalSystem(M, U, 1, name="nan-patch")
    cl = pb.pid_pbc(s, [1.0], [10.0], q_star=[0.5])
    with pytest.raises(NonFiniteError, match=r"NaN or inf at \d+ of \d+ design samples \(first at q = \[0\.5[45]"):
        pb.certify(cl, n_samples=64, n_boundary=64, optimize=False, empirical=False)


# ------------------------------------------------------------------------- derived figures the grid cannot resolve
def test_settling_time_is_resolved_on_a_finer_grid(monkeypatch):
    """A decay e(t) = e0 exp(-2t) settles (2 %) at ln(50)/2 = 1.956 s; 1001 points over 1e6 s put it at 1000 s."""
    from types import SimpleNamespace

    from pbctune.cli import _reproduce as r

    def fake(t_final, n_points):
        t = np.linspace(0.0, t_final, n_points)
        e = 0.3 * np.exp(-2.0 * t)[:, None]
        x = np.hstack([0.5 + e, 0 * e])[None]
        return SimpleNamespace(
            t=t,
            x=x,
            joint_errors=lambda: e[None],
            settling_times=lambda tol=0.02: pb.SimulationResult.settling_times(
                SimpleNamespace(t=t, joint_errors=lambda: e[None]), tol
            ),
        )

    monkeypatch.setattr("pbctune._simulate._simulate.simulate", lambda cl, x0, T, n_points, **kw: fake(T, n_points))
    coarse = fake(1e6, 1001)
    assert coarse.settling_times()[0][0] == pytest.approx(1000.0)  # the silent wrong answer of the issue
    settle, res = r._settling(coarse, None, None, 1e6, 1001, {}, 1e-8, 1e-10)
    assert settle[0] == pytest.approx(np.log(50) / 2, rel=0.01)
    assert res[0] <= 0.01 * settle[0]
    assert "not resolved" in r._fmt_settle(1000.0, 1000.0) and r._fmt_settle(1.956, 0.002) == "1.96"


# ------------------------------------------------------------------------- text tables: "not computed"
def test_rate_table_says_not_computed():
    from types import SimpleNamespace

    from pbctune.cli._main import rate_table

    def rc(name, rate, valid=True, note=""):
        return SimpleNamespace(name=name, rate=rate, valid=valid, note=note, structure="constant")

    cert = SimpleNamespace(
        true_local_rate=2.0,
        empirical_rate=float("nan"),
        simulation=None,
        phi="AT",
        paper=rc("paper", 0.97, False),
        corrected=rc("corrected", 6e-4),
        sharp=rc("sharp", 1.99),
        optimized=rc("optimized", float("nan"), note="not computed"),
        summary=lambda: "Certificate for x\nregion: r\nheader\nrows...\nbeta_min = 1\nbest certificate: sharp",
    )
    text = rate_table(cert)
    assert "nan" not in text
    opt = next(line for line in text.splitlines() if line.startswith("optimized"))
    assert "not computed (--no-optimize)" in opt and "certified" not in opt
    emp = next(line for line in text.splitlines() if line.startswith("empirical"))
    assert "not computed (--no-simulate)" in emp
    assert text.splitlines()[-2:] == ["beta_min = 1", "best certificate: sharp"]
    # an unfinished proof: its row names the bottleneck instead of leaving "why" empty
    cert.proven_rate = float("nan")
    cert.proof = {"status": "inconclusive", "info": {"bottleneck": "(a) faces: arb: 7.1 of 10.2 s"}}
    row = next(line for line in rate_table(cert).splitlines() if line.startswith("proven"))
    assert "inconclusive" in row and "(a) faces: arb: 7.1 of 10.2 s" in row and "nan" not in row


# ------------------------------------------------------------------------- end to end (a computation: slow)
@pytest.mark.slow
def test_certify_pendulum_writes_atomically_then_refuses_to_replace(tmp_path):
    argv = ["certify", *PEND, "--samples", "32", "--verify-samples", "32", "--no-optimize", "--no-simulate"]
    rc, out, err = _main([*argv, "--quiet", "--out", str(tmp_path)])
    assert rc == 0, err
    assert "nan" not in out and "not computed" in out
    d = json.loads((tmp_path / "certificate.json").read_text())
    assert d["sharp_rate"] > 0
    assert sorted(os.listdir(tmp_path)) == ["certificate.json"]  # no temporary files left
    _refused([*argv, "--out", str(tmp_path)], "--force")


def test_errors_are_pbc_errors():
    for cls in (InputError, GainError, OutputError, NonFiniteError, EquilibriumError):
        assert issubclass(cls, PbcError)


def test_urdf_path_that_is_a_folder_is_named_as_such(tmp_path):
    with pytest.raises(pb.ModelError, match="is a folder; give the .urdf file"):
        pb.models.from_urdf(str(tmp_path))


def test_certificate_summary_says_not_computed_for_skipped_rates():
    cl = pb.pid_pbc(pb.models.pendulum(), kp=[1.0], ki=[10.0], q_star=[0.5])
    cert = pb.certify(cl, n_samples=64, n_boundary=64, optimize=False, empirical=False)
    text = cert.summary()
    assert "nan" not in text
    for name in ("optimized", "empirical", "proven"):
        line = next(ln for ln in text.splitlines() if ln.startswith(name))
        assert "not computed" in line and "certified" not in line, line


def test_empirical_check_retries_with_the_i_controller_then_names_the_remedy(monkeypatch):
    """A failed simulation is retried once with the I step-size controller; a second failure says what to do."""
    from pbctune._simulate import _simulate as simmod

    real, calls = simmod.simulate, []

    def flaky(*args, fail_always=False, **kw):
        calls.append({k: kw.get(k) for k in ("pcoeff", "icoeff", "max_steps")})
        if len(calls) == 1 or fail_always:
            raise pb.PbcError("max_steps reached")
        return real(*args, **kw)

    cl = pb.pid_pbc(pb.models.pendulum(), 1.0, 10.0, q_star=[0.5])
    monkeypatch.setattr(simmod, "simulate", flaky)
    cert = pb.certify(cl, n_samples=256, n_boundary=128, n_verify=512)
    assert calls == [
        {"pcoeff": None, "icoeff": None, "max_steps": 200_000},
        {"pcoeff": 0.0, "icoeff": 1.0, "max_steps": 400_000},
    ]
    assert np.isfinite(cert.empirical_rate) and cert.simulation is not None
    monkeypatch.setattr(simmod, "simulate", lambda *a, **kw: flaky(*a, fail_always=True, **kw))
    with pytest.raises(pb.PbcError, match=r"empirical=False"):
        pb.certify(cl, n_samples=256, n_boundary=128, n_verify=512)
