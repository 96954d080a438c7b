"""`pbctune reproduce` end to end, `pbctune simulate`, and the per-joint rate definitions.

`reproduce` runs once per module (fixture ``run``) into a temporary folder; the tests read the files it wrote.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

import pbctune
from pbctune import cli
from pbctune._loop._spectra import joint_true_rates, modal_participation
from pbctune._paper._section5 import PAPER_CLAIMS, PERA_GAIN_SETS, PERA_Q_STAR, PERA_REST_POSE
from pbctune._simulate._decay import _tail_envelope, joint_empirical_rates
from pbctune._simulate._simulate import SimulationResult
from pbctune.cli import _reproduce as _cli_reproduce
from pbctune.cli._registry import closed_loop_from_args

# smaller sample sets than the command's defaults keep the module fast; the certify comparison uses the same
SAMPLES = ["--samples", "1024", "--verify-samples", "2048", "--seed", "3"]
FIGURES = ["fig2_S1_vs_S2.png", "fig3_S1_vs_S3.png", "joints.png", "joint_errors_log.png", "decay_envelopes.png",
           "rate_bands.png"]  # fmt: skip
SETS = ("S1", "S2", "S3")


def _main(argv):
    """Run ``pbctune`` in-process; returns (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli.main(argv)
        except SystemExit as exc:  # argparse (--help, bad choices)
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    # run as a user does: from a working folder, with --out relative to it (the default,
    # ./pbctune-out, is relative too)
    work = tmp_path_factory.mktemp("reproduce")
    out = work / "pbctune-out"
    cwd = os.getcwd()
    os.chdir(work)
    try:
        rc, stdout, stderr = _main(["reproduce", "--out", "pbctune-out", *SAMPLES])
    finally:
        os.chdir(cwd)
    assert rc == 0, stderr
    rates = json.loads((out / "rates.json").read_text())
    claims = json.loads((out / "claims.json").read_text())
    # the objects behind the files; their closed loops share the compiled programs of the run
    result = _cli_reproduce.last_result
    assert result is not None and os.path.samefile(result.out_dir, out)
    return {"dir": out, "stdout": stdout, "stderr": stderr, "rates": rates, "claims": claims, "result": result}


def _closed_loop(name, system=None):
    g = PERA_GAIN_SETS[name]
    system = pbctune.models.pera() if system is None else system
    return pbctune.pid_pbc(system, np.diag(g["kp"]), np.diag(g["ki"]), np.diag(g["kd"]), q_star=PERA_Q_STAR)


# ----------------------------------------------------------------------------- the files
def test_writes_every_file(run):
    d = run["dir"]
    for name in ["rates.json", "claims.json", "report.md", "report.html", *FIGURES]:
        assert (d / name).is_file(), name
        assert (d / name).stat().st_size > 0, name
    for name in FIGURES:
        assert (d / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_terminal_output_ends_with_table_and_paths(run):
    out = run["stdout"]
    assert "true local" in out and "optimized" in out and "NOT a valid bound" in out
    for s in SETS:
        assert re.search(rf"^{s}\s+\d", out, re.M), s
    tail = out[out.index("wrote:") :]
    for name in ["rates.json", "claims.json", "report.md", "report.html", *FIGURES]:
        assert str(run["dir"] / name) in tail, name
    # progress went to stderr, one "done" line per gain set
    for i, s in enumerate(SETS):
        assert f"[{i + 1}/3] {s}: done" in run["stderr"]


def test_rates_json_model_and_sets(run):
    r = run["rates"]
    m = r["model"]
    assert m["name"] == "pera"
    assert (m["parameters"]["I1"], m["parameters"]["I2"], m["parameters"]["I3"]) == (0.03, 0.016, 0.006)
    assert m["q_star"] == PERA_Q_STAR and m["q0"] == list(PERA_REST_POSE)
    assert "omits" in m["inertia_assumption"] and "0.016" in m["inertia_assumption"]
    for s in SETS:
        d = r[s]
        assert d["gain_set"]["kp"] == PERA_GAIN_SETS[s]["kp"] and d["gain_set"]["ki"] == PERA_GAIN_SETS[s]["ki"]
        for key in (
            "true_local_rate",
            "empirical_rate",
            "paper_rate",
            "corrected_rate",
            "sharp_rate",
            "optimized_rate",
            "certified_rate",
            "certificates",
            "region",
            "samples_checked",
        ):
            assert key in d, (s, key)
        assert d["certificates"]["paper"]["valid"] is False
        # no valid certificate exceeds the true rate; every one is positive
        for w in ("corrected", "sharp", "optimized"):
            assert 0 < d[f"{w}_rate"] <= d["true_local_rate"] * (1 + 1e-9), (s, w)
        assert len(d["joints"]) == 3
        for j in d["joints"]:
            assert j["true_rate"] > 0 and j["empirical_rate"] > 0 and j["settling_time_2pct"] > 0
        # the slowest joint sets the overall rate
        assert min(j["true_rate"] for j in d["joints"]) == pytest.approx(d["true_local_rate"], rel=1e-9)


def test_certify_command_builds_the_same_closed_loop_as_s1(run):
    # `pbctune certify --model pera` (default gains) is S1 of Table 1: the comparison below is with that command
    args = cli.build_parser().parse_args(["certify", "--model", "pera", "--json", *SAMPLES])
    _, _, cl = closed_loop_from_args(args)
    s1 = run["result"].sets["S1"].closed_loop
    assert cl.describe() == s1.describe()
    assert cl.describe()["model_parameters"] == run["rates"]["model"]["parameters"]
    assert args.seed == 3 and args.samples == 1024 and args.verify_samples == 2048


def test_rates_agree_with_certify(run):
    # certify() called directly on the same closed loop object (so that it reuses the compiled programs), with the
    # settings of `pbctune certify --json --samples 1024 --verify-samples 2048 --seed 3`
    cl = run["result"].sets["S1"].closed_loop
    ref = pbctune.certify(cl, n_samples=1024, n_verify=2048, seed=3).to_dict()
    got = run["rates"]["S1"]
    for key in (
        "true_local_rate",
        "empirical_rate",
        "paper_rate",
        "corrected_rate",
        "sharp_rate",
        "optimized_rate",
        "certified_rate",
        "epsilon",
        "envelope_constant",
        "beta_min",
        "beta_max",
        "mu",
        "samples_checked",
    ):
        assert got[key] == pytest.approx(ref[key], rel=1e-9, abs=1e-300), key
    assert got["region"] == ref["region"]
    assert got["certificates"]["optimized"]["level"] == pytest.approx(
        ref["certificates"]["optimized"]["level"], rel=1e-9
    )


def test_true_rates_match_the_linearization(run):
    for s in SETS:
        cl = run["result"].sets[s].closed_loop
        assert run["rates"][s]["true_local_rate"] == pytest.approx(pbctune.local_rate(cl), rel=1e-12)
        rates, _ = joint_true_rates(cl)
        got = [j["true_rate"] for j in run["rates"][s]["joints"]]
        np.testing.assert_allclose(got, rates, rtol=1e-12)


def test_empirical_joint_rates_follow_the_true_ones(run):
    for s in SETS:
        for i, j in enumerate(run["rates"][s]["joints"]):
            # q1 carries a weakly coupled slower mode (participation ~1e-5) that shows at the end of the fit window
            tol = 0.1 if i == 0 else 0.02
            assert j["empirical_rate"] == pytest.approx(j["true_rate"], rel=tol), (s, i)


def test_envelopes_start_at_entry_and_hold(run):
    for s in SETS:
        env = run["rates"][s]["trajectory"]["envelopes"]
        assert env["optimized"] is not None and env["sharp"] is not None
        for w, e in env.items():
            if e is None:
                continue
            # q0 (the rest pose) is far outside the certified region: entry strictly after t = 0
            assert e["time"] > 0, (s, w)
            assert e["holds"], (s, w)
            assert e["max_ratio"] <= 1 + 1e-6, (s, w)
            # invariance of the sublevel set is reported, not assumed (the level is estimated from samples)
            assert e["stays_inside"] == (e["leaves_at"] is None), (s, w)
            if e["leaves_at"] is not None:
                assert e["leaves_at"] > e["time"]


def test_the_trajectory_reuses_the_certificate_s_simulation_program(run):
    """The trajectory from q0 is simulated with every static setting of the certificate's own simulation
    (batch, saved points, tolerances, solver, step control, step budget), so it runs the same compiled
    program; a step budget that differed made a second diffrax program (about 10 s on a cold start)."""
    for s in SETS:
        r = run["result"].sets[s]
        mine, ref = r.simulation.stats, r.certificate.simulation.stats
        for key in ("batch", "rtol", "atol", "solver", "pcoeff", "icoeff", "max_steps"):
            assert mine[key] == ref[key], (s, key)
        assert len(r.simulation.t) == len(r.certificate.simulation.t)


# ----------------------------------------------------------------------------- the claims
def test_claims_verdicts_follow_the_numbers(run):
    c = run["claims"]
    rel = c["rel_tol"]
    rates = run["rates"]
    assert [x["id"] for x in c["claims"]] == [p[0] for p in PAPER_CLAIMS]
    for x in c["claims"]:
        a, b = x["faster"], x["slower"]
        if x["joint"] is None:
            ta, tb = rates[a]["true_local_rate"], rates[b]["true_local_rate"]
        else:
            k = int(x["joint"][1:]) - 1
            ta, tb = rates[a]["joints"][k]["true_rate"], rates[b]["joints"][k]["true_rate"]
        assert x["true_rate"][a] == pytest.approx(ta, rel=1e-12)
        assert x["true_rate"][b] == pytest.approx(tb, rel=1e-12)
        assert x["verdict"] == ("holds" if ta > (1 + rel) * tb else "fails"), x["id"]
        assert f"{ta:.4g}" in x["numbers"] and f"{tb:.4g}" in x["numbers"]


def test_claims_in_the_model_errata_e11(run):
    v = {x["id"]: x for x in run["claims"]["claims"]}
    assert v["S1>S2"]["verdict"] == "holds"
    assert v["S1>S2 in q3"]["verdict"] == "holds"
    assert v["S1>S3 in q2"]["verdict"] == "holds"
    # K_P2 acts on q2 only and M(q*) is almost decoupled: q3 has the same rate in S1 and S3 (ERRATA E11)
    q3 = v["S1>S3 in q3"]
    assert q3["verdict"] == "fails"
    assert q3["true_rate"]["S1"] == pytest.approx(q3["true_rate"]["S3"], rel=1e-6)
    # (13) gives practically the same value for S1 and S3
    assert v["S1>S3"]["paper_13"]["S1"] == pytest.approx(v["S1>S3"]["paper_13"]["S3"], rel=0.01)


# ----------------------------------------------------------------------------- the report
def test_claims_for_every_inertia_of_the_default_box(run):
    """Issue 13, item 5: each claim decided over [I / 2, 2 I], beside its nominal verdict; bands in the files."""
    box = run["claims"]["inertia_box"]
    assert box["factor"] == 2.0 and box["grid_points"] == 125
    assert [c["id"] for c in box["claims"]] == [c["id"] for c in run["claims"]["claims"]]
    nominal = {c["id"]: c["verdict"] for c in run["claims"]["claims"]}
    for c in box["claims"]:
        assert c["box_verdict"] in ("holds for every inertia", "fails for every inertia", "holds for some")
        assert c["nominal_verdict"] == nominal[c["id"]]
        assert c["min_margin"] <= c["max_margin"]
        if c["box_verdict"] == "holds for every inertia":
            assert nominal[c["id"]] == "holds" and c["min_margin"] > 0
        if c["box_verdict"] == "fails for every inertia":
            assert nominal[c["id"]] == "fails" and c["max_margin"] <= 0
        if c["box_verdict"] == "holds for some":
            assert c["boundary"] is not None and c["min_margin"] <= 0 < c["max_margin"]
    bands = run["rates"]["inertia_box"]["bands"]
    for name in SETS:
        lo, hi = bands[name]["overall"]
        assert lo <= run["rates"][name]["true_local_rate"] * (1 + 1e-12) and hi >= lo
        for (jlo, jhi), r in zip(bands[name]["joints"], run["result"].sets[name].joint_true_rates):
            assert jlo <= r * (1 + 1e-12) <= jhi * (1 + 2e-12)
    assert "The claims for every inertia in [I / 2, 2 I]" in (run["dir"] / "report.md").read_text()
    assert "for every inertia I_k in [I_k / 2, 2 I_k]" in run["stdout"]


def test_report_markdown(run):
    md = (run["dir"] / "report.md").read_text()
    for heading in (
        "## The model",
        "## The gains (Table 1)",
        "## Rates",
        "## Per-joint rates",
        "## The claims of Section 5",
        "## Figures",
        "## Errata that change the numbers",
    ):
        assert heading in md, heading
    assert pbctune.models.PERA_INERTIA_ASSUMPTION.format(I1=0.03, I2=0.016, I3=0.006) in md
    assert "not a valid bound" in md and "E7" in md and "E11" in md
    for x in run["claims"]["claims"]:
        assert x["statement"] in md
    for s in SETS:
        assert f"{run['rates'][s]['true_local_rate']:.5g}" in md
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert sorted(links) == sorted(FIGURES)
    for link in links:
        assert (run["dir"] / link).is_file()


def test_report_html_is_self_contained(run):
    h = (run["dir"] / "report.html").read_text()
    assert h.startswith("<!DOCTYPE html>") and h.rstrip().endswith("</html>")
    srcs = re.findall(r'<img [^>]*src="([^"]+)"', h)
    assert len(srcs) == len(FIGURES)
    assert all(s.startswith("data:image/png;base64,") for s in srcs)
    assert "<link" not in h and "<script" not in h
    assert "<table>" in h and "not a valid bound" in h
    assert f"{run['rates']['S1']['optimized_rate']:.5g}" in h


# ----------------------------------------------------------------------------- per-joint definitions
def _quadratic_rate(m, kp, k):
    """-max Re of the roots of m s^2 + kp s + k."""
    return float(-np.roots([m, kp, k]).real.max())


def test_joint_true_rate_of_the_decoupled_elbow_pitch(run):
    # at q* the elbow pitch q2 is decoupled (m12 = m23 = 0): m22 s^2 + K_P2 s + K_I2 + m2 dc2 g cos q2* = 0
    P = run["result"].system.params
    m22 = P["I2"] + P["I3"] + P["m2"] * P["dc2"] ** 2
    for s in SETS:
        g = PERA_GAIN_SETS[s]
        rates, modes = joint_true_rates(run["result"].sets[s].closed_loop)
        k = g["ki"][1] + P["m2"] * P["dc2"] * P["g"] * np.cos(PERA_Q_STAR[1])
        assert rates[1] == pytest.approx(_quadratic_rate(m22, g["kp"][1], k), rel=1e-9), s
        assert modes[1]["participation"] > 0.4


def test_joint_true_rates_errata_e11_inertias():
    # ERRATA E11, with I = (0.05, 0.03, 0.01): q3 17.7 (S1) vs 10.1 (S2); q2 18.1 (S1) vs 7.6 (S3)
    system = pbctune.models.pera(I1=0.05, I2=0.03, I3=0.01)
    r = {s: joint_true_rates(_closed_loop(s, system))[0] for s in SETS}
    assert r["S1"][2] == pytest.approx(17.7, abs=0.05)
    assert r["S2"][2] == pytest.approx(10.1, abs=0.05)
    assert r["S1"][1] == pytest.approx(18.1, abs=0.05)
    assert r["S3"][1] == pytest.approx(7.6, abs=0.05)
    assert r["S3"][2] == pytest.approx(r["S1"][2], rel=1e-9)


def test_modal_participation_rows_sum_to_one_and_threshold(run):
    cl = run["result"].sets["S1"].closed_loop
    lam, a = modal_participation(cl)
    np.testing.assert_allclose(a.sum(axis=1), 1.0, rtol=1e-12)
    assert np.all(np.diff(lam.real) <= 1e-9)  # slowest first
    rates, modes = joint_true_rates(cl, threshold=1e-3)
    # the elbow-yaw mode reaches the shoulder yaw only through m13 = I3 cos q2* ~ 5e-6: below the threshold
    assert modes[0]["slowest_coupled"]["participation"] < 1e-3
    assert modes[0]["slowest_coupled"]["rate"] < rates[0]
    tiny, _ = joint_true_rates(cl, threshold=1e-12)
    assert tiny[0] == pytest.approx(modes[0]["slowest_coupled"]["rate"], rel=1e-12)
    with pytest.raises(pbctune.PbcError):
        joint_true_rates(cl, threshold=0.0)


def test_joint_empirical_rate_on_a_known_signal():
    t = np.linspace(0, 4, 4001)
    e1 = 0.8 * np.exp(-5.0 * t) * np.cos(40 * t)  # oscillating: zero crossings
    e2 = -0.3 * np.exp(-3.0 * t)
    e3 = 1.2 * np.exp(-7.0 * t)
    qs = np.array([1.0, -0.5, 0.2])
    q = qs + np.stack([e1, e2, e3], axis=1)
    x = np.concatenate([q, np.zeros_like(q)], axis=1)[None]
    sim = SimulationResult(
        t=t,
        x=x,
        u=np.zeros((1, len(t), 3)),
        Hd=np.zeros((1, len(t))),
        x_star=np.concatenate([qs, np.zeros(3)]),
        field="plant",
    )
    r = joint_empirical_rates(sim)
    np.testing.assert_allclose(r, [5.0, 3.0, 7.0], rtol=0.02)
    env = _tail_envelope(np.abs(e1))
    assert np.all(np.diff(env) <= 0) and np.all(env >= np.abs(e1))


# ----------------------------------------------------------------------------- command line
def test_entry_point_help():
    exe = shutil.which("pbctune") or os.path.join(os.path.dirname(sys.executable), "pbctune")
    p = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    for cmd in ("reproduce", "simulate", "certify", "models"):
        assert cmd in p.stdout


@pytest.mark.parametrize("cmd", ["reproduce", "simulate"])
def test_subcommand_help(cmd):
    rc, out, _ = _main([cmd, "--help"])
    assert rc == 0
    assert "--out" in out and "--t" in out


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["reproduce", "--inertia", "1,2"], "--inertia"),
        (["reproduce", "--inertia", "0.03,-0.016,0.006"], "positive"),
        (["reproduce", "--q0", "a,b,c"], "--q0"),
        (["reproduce", "--t", "-1"], "--t"),
        (["reproduce", "--samples", "0"], "--samples"),
        (["reproduce", "--inertia-range", "0.5"], "--inertia-range"),
        (["reproduce", "--inertia-range", "x"], "--inertia-range"),
        (["simulate", "--model", "pendulum", "--x0", "1,2,3"], "--x0"),
        (["simulate", "--model", "pendulum", "--t", "0"], "--t"),
    ],
)
def test_bad_input_exits_2(argv, fragment, tmp_path):
    rc, _, err = _main(argv + ["--out", str(tmp_path), "--quiet"])
    assert rc == 2
    assert "error" in err and fragment in err


def test_simulate_writes_csv_and_figure(tmp_path):
    rc, out, err = _main(
        [
            "simulate",
            "--model",
            "pendulum",
            "--kp",
            "1",
            "--ki",
            "10",
            "--x0",
            "0.8,0.2",
            "--t",
            "3",
            "--points",
            "301",
            "--solver",
            "tsit5",
            "--out",
            str(tmp_path),
            "--quiet",
        ]
    )
    assert rc == 0, err
    csv = tmp_path / "simulation_pendulum.csv"
    png = tmp_path / "simulation_pendulum.png"
    assert png.read_bytes()[:4] == b"\x89PNG"
    header = csv.read_text().splitlines()[0].split(",")
    assert header == ["t", "q1", "p1", "u1", "Hd"]
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert data.shape == (301, 5)
    np.testing.assert_allclose(data[0, :3], [0.0, 0.8, 0.2])
    assert data[-1, 0] == pytest.approx(3.0)
    # converges to q* = 0.5 and H_d decreases (passivity)
    assert abs(data[-1, 1] - 0.5) < 0.05 * abs(0.8 - 0.5)
    assert np.all(np.diff(data[:, 4]) <= 1e-7 * data[0, 4])
    assert "true local rate" in out and str(csv) in out
