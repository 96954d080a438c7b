"""Tuning (Section 4, ERRATA E10): rate maps, sensitivities, synthesis, and the ``tune``/``ratemap`` commands.

The checks are independent of the code under test where it matters: true
local rates against `pbctune.local_rate` of closed loops built by the public
constructors; derivatives against finite differences of those; synthesized
gains against a fresh `pbctune.certify` call with another seed.
"""

from __future__ import annotations

import json

import jax
import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

import pbctune  # noqa: E402
from pbctune import GainError, PbcError, certify, local_rate, pid_pbc  # noqa: E402
from pbctune._tune._certified import _REDUCED_CERTIFY  # noqa: E402
from pbctune._tune._gain_space import GUIDELINE, gain_space  # noqa: E402
from pbctune._tune._rate_map import rate_map  # noqa: E402
from pbctune._tune._search import synthesize  # noqa: E402
from pbctune._tune._sensitivities import sensitivities  # noqa: E402
from pbctune._util._parse import parse_range  # noqa: E402
from pbctune.cli._main import main as cli_main  # noqa: E402
from pbctune.models import ball_and_beam, ball_and_beam_ida_pbc, inertia_wheel_pendulum, iwp_ida_pbc, pera  # noqa: E402

Q_STAR = [-1.8, 1.57, 0.78]
S1 = dict(kp=[5.0, 15.0, 20.0], ki=[200.0, 250.0, 350.0])
S3 = dict(kp=[5.0, 1.0, 20.0], ki=[200.0, 250.0, 350.0])


@pytest.fixture(scope="module")
def arm():
    return pera()


@pytest.fixture(scope="module")
def s1(arm):
    return pid_pbc(arm, S1["kp"], S1["ki"], q_star=Q_STAR)


@pytest.fixture(scope="module")
def synthesized(s1):
    """PERA, certified target 15 1/s, default settings (one synthesis shared by several tests)."""
    return synthesize(s1, 15.0)


def _pid(arm, kp, ki, kd=None):
    return pid_pbc(arm, kp, ki, kd, q_star=Q_STAR)


# ------------------------------------------------------------------ names and ranges
def test_gain_names_and_input_errors(s1):
    sp = gain_space(s1)
    assert sp.names[:3] == ("kp1", "kp2", "kp3") and "kp13" in sp.names and "kd3" in sp.names
    assert sp.index("KP2") == 1
    np.testing.assert_allclose(sp.base[[sp.index(n) for n in ("kp1", "kp2", "kp3")]], S1["kp"])
    with pytest.raises(GainError, match="unknown gain 'kp7'.*kp1..kp3"):
        sp.index("kp7")
    with pytest.raises(GainError, match="unknown gain"):
        rate_map(s1, "ki0", [1.0, 2.0], certify_points=0)
    for bad, pat in (
        ("40:0.5", "0 < lo < hi"),
        ("0:4", "0 < lo < hi"),
        ("abc", "lo:hi"),
        ("1:2:3", "lo:hi"),
        ("1:inf", "finite"),
    ):
        with pytest.raises(PbcError, match=pat):
            parse_range(bad)
    assert parse_range("-0.2:-0.1", positive=False) == (-0.2, -0.1)
    assert sp.is_signed("kp12") and not sp.is_signed("kp2")
    for bad in (0.0, -3.0, float("nan"), "fast"):
        with pytest.raises(PbcError, match="target rate"):
            synthesize(s1, bad)
    with pytest.raises(GainError, match="K_I must be positive definite"):
        sp.closed_loop(sp.theta(ki1=0.0))


# ------------------------------------------------------------------ true local rates
def test_batched_rates_equal_local_rate_of_public_closed_loops(arm, s1):
    sp = gain_space(s1)
    designs = [
        S1,
        dict(kp=[5.0, 15.0, 20.0], ki=[200.0, 250.0, 200.0]),
        S3,
        dict(kp=[[5.0, 0.5, 0.0], [0.5, 15.0, 0.0], [0.0, 0.0, 20.0]], ki=[200.0, 250.0, 350.0], kd=[0.0, 0.01, 0.002]),
    ]
    T, ref = [], []
    for d in designs:
        cl = _pid(arm, d["kp"], d["ki"], d.get("kd"))
        T.append(gain_space(cl).base)
        ref.append(local_rate(cl))
    np.testing.assert_allclose(sp.rates(np.array(T)), ref, rtol=1e-10)
    # inadmissible gains give NaN, not an exception
    assert np.isnan(sp.rates(sp.theta(ki2=-1.0))[0])


def test_linearization_is_the_second_order_form_used_by_the_sdp(arm, s1):
    """Eigenvalues of the autodiff Jacobian = those of (M + K_D) s^2 + K_P s + (grad^2 U + K_I) (law (21), G = I)."""
    sp = gain_space(s1)
    th = sp.theta(kd1=0.02, kd3=0.001, kp12=0.3)
    A = sp.jacobians(th)[0]
    M = sp.matrices(th)
    qs = np.asarray(Q_STAR)
    M0 = np.asarray(arm.M(qs)) + M["kd"]
    Kst = np.asarray(arm.hess_U(qs)) + M["ki"]
    n = 3
    Ab = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(M0, Kst), -np.linalg.solve(M0, M["kp"])]])
    la, lb = np.sort_complex(np.linalg.eigvals(A)), np.sort_complex(np.linalg.eigvals(Ab))
    np.testing.assert_allclose(la, lb, rtol=1e-9)


# ------------------------------------------------------------------ sensitivities
def _fd(arm, base, name, h):
    """Central difference of pbctune.local_rate over closed loops rebuilt by pid_pbc (independent path);
    forward difference for a gain at 0 (K_D >= 0)."""
    sp = gain_space(base)
    v = sp.base[sp.index(name)]
    out = []
    for s in (+1, -1):
        if v + s * h < 0:
            out.append(local_rate(base))
            continue
        M = sp.matrices(sp.theta(**{name: v + s * h}))
        out.append(local_rate(_pid(arm, M["kp"], M["ki"], M["kd"])))
    return (out[0] - out[1]) / ((2 if v - h >= 0 else 1) * h), out


def test_sensitivities_agree_with_finite_differences(arm, s1):
    se = sensitivities(s1)
    assert se.slow_mode["status"] == "simple real"
    assert se.true_local_rate == pytest.approx(local_rate(s1), rel=1e-12)
    rows = {r["gain"]: r for r in se.rows}
    assert set(rows) == {"kp1", "kp2", "kp3", "ki1", "ki2", "ki3", "kd1", "kd2", "kd3"}
    for name in ("kp3", "ki3", "kd3", "kp1"):
        h = 1e-4 * max(abs(rows[name]["value"]), 1.0)
        fd, _ = _fd(arm, s1, name, h)
        assert rows[name]["d_true"] == pytest.approx(fd, rel=1e-3 if rows[name]["value"] == 0 else 1e-4, abs=1e-8)
    # S1 is limited by joint 3, overdamped: more K_P3 slows it (the guideline says the opposite), more K_I3 helps
    assert rows["kp3"]["advice"] == "lower" and rows["kp3"]["agrees"] is False
    assert rows["ki3"]["advice"] == "raise" and rows["ki3"]["agrees"] is True
    assert rows["kp2"]["advice"] == "no effect"
    assert "turn it" in se.summary() and se.to_dict()["slow_mode"]["status"] == "simple real"


def test_sensitivity_of_a_complex_pair(arm):
    """S3: joint 2 underdamped (K_P2 = 1), rate = K_P2 / (2 m22): one derivative for the pair."""
    cl = _pid(arm, S3["kp"], S3["ki"])
    se = sensitivities(cl, gains=["kp2", "ki2"])
    assert se.slow_mode["status"] == "complex pair"
    rows = {r["gain"]: r for r in se.rows}
    m22 = float(np.asarray(arm.M(np.asarray(Q_STAR)))[1, 1])
    assert rows["kp2"]["d_true"] == pytest.approx(1 / (2 * m22), rel=1e-8)
    fd, _ = _fd(arm, cl, "ki2", 1e-2)
    assert rows["ki2"]["d_true"] == pytest.approx(fd, abs=1e-7)  # more K_I does not speed an underdamped joint
    assert rows["ki2"]["advice"] == "no effect"


def test_sensitivity_at_a_tied_slow_mode_gives_one_sided_derivatives(arm, s1):
    """K_P2 = 2 m22 r(S1): joint 2's complex pair has the real part of joint 3's slow mode (a kink)."""
    m22 = float(np.asarray(arm.M(np.asarray(Q_STAR)))[1, 1])
    kp2 = 2 * m22 * local_rate(s1)
    cl = _pid(arm, [5.0, kp2, 20.0], S1["ki"])
    se = sensitivities(cl, gains=["kp2"])
    assert se.slow_mode["status"] == "tied" and se.slow_mode["multiplicity"] == 2
    r = se.rows[0]
    h = 1e-5
    _, (up, down) = _fd(arm, cl, "kp2", h)
    r0 = local_rate(cl)
    assert r["d_right"] == pytest.approx((up - r0) / h, abs=1e-3)
    assert r["d_left"] == pytest.approx((r0 - down) / h, rel=1e-3)
    assert abs(r["d_right"]) < 1e-6 and r["d_left"] == pytest.approx(1 / (2 * m22), rel=1e-3)
    assert np.isnan(r["d_true"]) and "kink" in se.table()


# ------------------------------------------------------------------ rate maps
def test_rate_map_pera_kp2_shows_what_the_guideline_misses(arm, s1, tmp_path):
    v = np.linspace(0.5, 40.0, 41)
    msgs = []
    rm = rate_map(s1, "kp2", v, certify_points=2, progress=msgs.append)
    assert any(m.startswith("ratemap certificates: 2/2 in") for m in msgs), msgs  # the counted loop (issue 12)
    # true rates = local_rate of the public closed loops
    for k in (0, 20, 40):
        assert rm.true_rate[k] == pytest.approx(local_rate(_pid(arm, [5.0, v[k], 20.0], S1["ki"])), rel=1e-10)
    # the guideline says +; beyond critical damping of joint 2 more K_P2 slows its slow mode, then the loop
    assert rm.guideline == (1,)
    m22 = float(np.asarray(arm.M(np.asarray(Q_STAR)))[1, 1])
    kp_crit = 2 * np.sqrt(m22 * (250.0 + float(np.asarray(arm.hess_U(np.asarray(Q_STAR)))[1, 1])))
    jr = rm.joint_rates[:, 1]
    over = v > kp_crit * 1.05
    assert np.all(rm.joint_real[over, 1]) and not np.any(rm.joint_real[v < kp_crit * 0.95, 1])
    assert np.all(np.diff(jr[over]) < 0)
    miss = rm.guideline_misses()
    assert miss[-1] and not miss[:5].any()
    assert rm.true_rate[-1] < 0.5 * np.nanmax(rm.true_rate)
    assert any("overdamped regime raising kp2 lowers it" in f for f in rm.findings())
    assert any("guideline misses" in f for f in rm.findings())
    # certificates at the end points: valid (never above the true rate) and close to it
    c = rm.cert["certified"][rm.cert_mask]
    t = rm.true_rate[rm.cert_mask]
    assert len(c) == 2 and np.all(c <= t * (1 + 1e-9)) and np.all(c > 0.95 * t)
    # data and figure
    rows = rm.to_csv(tmp_path / "m.csv").strip().splitlines()
    assert len(rows) == 42 and rows[0].startswith("kp2,true_local_rate")
    d = json.loads(rm.to_json(tmp_path / "m.json"))
    assert d["gains"] == ["kp2"] and len(d["true_local_rate"]) == 41
    ax = rm.plot()
    ax.figure.savefig(tmp_path / "m.png")
    assert (tmp_path / "m.png").stat().st_size > 10_000


def test_rate_map_2d_heat_map(s1, tmp_path):
    v0, v1 = np.linspace(1.0, 40.0, 7), np.linspace(20.0, 500.0, 6)
    rm = rate_map(s1, ("kp3", "ki3"), (v0, v1), certify_points=0)
    assert rm.true_rate.shape == (7, 6) and rm.guideline_misses().shape == (7, 6)
    sp = gain_space(s1)
    np.testing.assert_allclose(rm.true_rate[3, 2], sp.rate(sp.theta(kp3=v0[3], ki3=v1[2])), rtol=1e-12)
    # large K_P3 with small K_I3 is overdamped: the guideline's direction (+kp3, +ki3) lowers the rate somewhere
    assert rm.guideline_misses().any() and not rm.guideline_misses().all()
    ax = rm.plot()
    ax.figure.savefig(tmp_path / "h.png")
    assert len(rm.to_csv().strip().splitlines()) == 43


# ------------------------------------------------------------------ synthesis
def test_synthesized_gains_are_certified_independently(synthesized, arm):
    res = synthesized
    assert res.feasible and res.mode == "certified"
    assert res.certified_rate >= 15.0 and res.true_local_rate >= res.certified_rate
    # rebuilt from the reported matrices by the public constructor, certified afresh with another seed
    cl = pid_pbc(arm, res.kp, res.ki, res.kd, q_star=Q_STAR)
    cert = certify(cl, seed=12345, empirical=False)
    assert cert.rate >= 15.0
    assert local_rate(cl) >= 15.0
    assert np.allclose(res.kp, np.diag(np.diag(res.kp))) and np.allclose(res.kd, 0)
    # simulation check: decays, stays under the certified envelope, reports the torques
    ch = res.check
    assert ch["envelope_holds"] and ch["final_relative_error"] < 1e-8
    assert len(ch["peak_torque"]) == 3 and ch["empirical_rate"] > 0.9 * 15.0
    d = res.to_dict()
    for k in ("kp", "ki", "kd", "certified_rate", "true_local_rate", "target_rate", "feasible"):
        assert k in d
    assert np.asarray(d["kp"]).shape == (3, 3) and d["target_rate"] == 15.0 and d["feasible"] is True
    axes = res.plot()
    assert len(axes) == 2
    assert "reached" in res.summary()
    # not proven unless asked (PERA's proof does not fit a default budget): said, not left out
    assert d["certificate"]["proven_rate"] is None and d["certificate"]["proof"] is None
    assert "proven rate: not computed" in res.summary()


@pytest.mark.slow
def test_synthesis_with_prove_reports_the_proven_rate_of_the_returned_gains():
    """Issue 10: pbctune tune reports the proven rate of its gains (pendulum: the proof fits the budget)."""
    cl = pid_pbc(pbctune.models.pendulum(), [1.0], [10.0], q_star=[0.5])
    res = synthesize(cl, 1.5, simulate=False, prove=True, prove_budget_s=300.0)
    c = res.certificate
    assert res.feasible and c.proof is not None and c.proof["status"] == "proven", c.proof
    assert 0 < c.proven_rate <= res.certified_rate <= res.true_local_rate
    assert res.to_dict()["certificate"]["proven_rate"] == c.proven_rate
    assert "proof (rigorous, arb): proven" in res.summary()


def test_synthesis_prove_arguments_are_checked(s1):
    with pytest.raises(PbcError, match="prove must be"):
        synthesize(s1, 15.0, prove="yes")
    with pytest.raises(PbcError, match="prove_budget_s"):
        synthesize(s1, 15.0, prove=True, prove_budget_s=0)


def test_local_target_is_cheaper_and_reaches_the_true_rate(s1, synthesized):
    res = synthesize(s1, 15.0, certified=False, simulate=False, certify_kw=_REDUCED_CERTIFY)
    assert res.feasible and res.true_local_rate >= 15.0
    assert local_rate(res.closed_loop) >= 15.0
    # the certified design pays for its pole separation; the local one is critically damped
    assert res.cost < synthesized.cost
    assert res.certified_rate <= res.true_local_rate * (1 + 1e-9)


def test_full_symmetric_gains(s1):
    res = synthesize(
        s1, 12.0, certified=False, structure="full", cost="trace", simulate=False, certify_kw=_REDUCED_CERTIFY
    )
    assert res.feasible and local_rate(res.closed_loop) >= 12.0
    for K in (res.kp, res.ki):
        assert np.allclose(K, K.T) and np.linalg.eigvalsh(K).min() >= -1e-12


@pytest.mark.slow  # the CLI test test_cli_tune_json_and_infeasible covers the same path in the default suite
def test_infeasible_target_reports_the_best_reachable_rate(arm, s1):
    res = synthesize(s1, 15.0, certified=False, bounds={"kp": (0.0, 1.0)}, simulate=False, certify_kw=_REDUCED_CERTIFY)
    assert not res.feasible
    assert "INFEASIBLE" in res.message and "best reachable true local rate" in res.message
    best = res.best_reachable["true_local_rate"]
    # decoupled joints with K_P <= 1 cannot beat K_P / (2 m_ii); the heaviest joint sets the bound
    M = np.asarray(arm.M(np.asarray(Q_STAR)))
    bound = min(1.0 / (2 * M[i, i]) for i in range(3))
    assert best == pytest.approx(bound, rel=1e-3) and best < 15.0
    assert res.true_local_rate == pytest.approx(best, rel=1e-6)
    assert np.all(np.diag(res.kp) <= 1.0 + 1e-9)
    assert "best reachable: true local rate" in res.summary()


# ------------------------------------------------------------------ command line
# Each command builds its model anew (new closures, hence new compilations): the default tests use the
# pendulum, whose programs compile quickly; the PERA runs of the brief are marked slow.
def test_cli_tune_json_and_infeasible(capsys):
    rc = cli_main(["tune", "--model", "pendulum", "--rate", "5", "--json", "--no-simulate", "--quiet"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["feasible"] is True and d["target_rate"] == 5.0
    assert np.asarray(d["kp"]).shape == (1, 1) and np.asarray(d["ki"]).shape == (1, 1)
    assert d["certified_rate"] >= 5.0 and d["true_local_rate"] >= d["certified_rate"]
    # K_P <= 1 caps the rate of the pendulum (M = m l^2 = 0.25) at K_P / (2 M) = 2 1/s
    rc = cli_main(
        ["tune", "--model", "pendulum", "--rate", "5", "--local", "--kp-max", "1", "--no-simulate", "--json", "--quiet"]
    )
    d = json.loads(capsys.readouterr().out)
    assert rc == 3 and d["feasible"] is False and "INFEASIBLE" in d["message"]
    assert d["best_reachable"]["true_local_rate"] == pytest.approx(2.0, rel=1e-4)


def test_cli_input_errors(capsys, tmp_path):
    assert cli_main(["tune", "--model", "pera", "--rate", "0"]) == 2
    assert "--rate must be a positive number" in capsys.readouterr().err
    assert cli_main(["tune", "--model", "pera", "--rate", "-2"]) == 2
    assert "--rate must be a positive number" in capsys.readouterr().err
    assert cli_main(["ratemap", "--model", "pera", "--gain", "kp7", "--range", "0.5:40", "--out", str(tmp_path)]) == 2
    assert "unknown gain 'kp7'" in capsys.readouterr().err
    for bad in ("40:0.5", "0:40", "0.5-40"):
        assert cli_main(["ratemap", "--model", "pera", "--gain", "kp2", "--range", bad, "--out", str(tmp_path)]) == 2
        assert "--range" in capsys.readouterr().err
    assert (
        cli_main(
            ["ratemap", "--model", "pera", "--gain", "kp2", "--range", "1:4", "--gain2", "ki2", "--out", str(tmp_path)]
        )
        == 2
    )
    assert "--range2" in capsys.readouterr().err


def test_cli_ratemap_writes_figure_and_data(tmp_path, capsys):
    rc = cli_main(
        [
            "ratemap",
            "--model",
            "pendulum",
            "--gain",
            "kp",
            "--range",
            "0.5:40",
            "--points",
            "9",
            "--certify-points",
            "0",
            "--out",
            str(tmp_path),
            "--quiet",
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "guideline misses" in out and "overdamped regime raising kp1 lowers it" in out
    for ext in ("png", "csv", "json"):
        assert (tmp_path / f"ratemap_kp1.{ext}").exists()
    assert len((tmp_path / "ratemap_kp1.csv").read_text().strip().splitlines()) == 10
    d = json.loads((tmp_path / "ratemap_kp1.json").read_text())
    assert d["gains"] == ["kp1"] and d["guideline"]["kp1"]["sign"] == 1


@pytest.mark.slow
def test_cli_pera_commands_of_the_brief(tmp_path, capsys):
    rc = cli_main(["tune", "--model", "pera", "--rate", "15", "--json", "--quiet"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["feasible"] and d["certified_rate"] >= 15.0 and np.asarray(d["kd"]).shape == (3, 3)
    rc = cli_main(
        ["ratemap", "--model", "pera", "--gain", "kp2", "--range", "0.5:40", "--out", str(tmp_path), "--quiet"]
    )
    assert rc == 0 and "overdamped regime raising kp2 lowers it" in capsys.readouterr().out
    assert (tmp_path / "ratemap_kp2.png").exists()


def test_help_of_both_commands(capsys):
    for cmd in ("tune", "ratemap"):
        with pytest.raises(SystemExit) as e:
            cli_main([cmd, "--help"])
        assert e.value.code == 0
        assert "--model" in capsys.readouterr().out


# ------------------------------------------------------------------ IDA-PBC
@pytest.mark.parametrize("which", ["iwp", pytest.param("bb", marks=pytest.mark.slow)])
def test_ida_gain_space_matches_the_published_designs(which):
    if which == "iwp":
        system = inertia_wheel_pendulum(damping=[1e-3, 1e-3])
        cl = iwp_ida_pbc(system)
        new = dict(kv=2.0, kp=0.02, a1=0.11, a2=-0.13, a3=0.17)
        ref = iwp_ida_pbc(system, **new)
    else:
        system = ball_and_beam(damping=[0.2, 0.3])
        cl = ball_and_beam_ida_pbc(system)
        new = dict(kv=1.5, kp=0.7, K=1.3)
        ref = ball_and_beam_ida_pbc(system, **new)
    sp = gain_space(cl)
    assert set(new) == set(sp.names)
    r_base, r_new = local_rate(cl), local_rate(ref)  # the public designs, through pbctune.local_rate
    assert sp.rate() == pytest.approx(r_base, rel=1e-10)
    assert sp.rate(sp.theta(**new)) == pytest.approx(r_new, rel=1e-10)
    se = sp.at(sp.theta(**new))
    s = sensitivities(se, full=True)
    for r in s.rows:
        assert r["d_true"] == pytest.approx(r["d_true_fd"], rel=1e-4, abs=1e-7)
    with pytest.raises(GainError, match="unknown gain"):
        sp.index("kd1")


@pytest.mark.slow
def test_ida_synthesis_local_target():
    system = inertia_wheel_pendulum(damping=[1e-3, 1e-3])
    cl = iwp_ida_pbc(system)
    res = synthesize(cl, 2.5, certified=False, simulate=False, certify_kw=_REDUCED_CERTIFY)
    assert res.feasible and res.method.startswith("search")
    g = res.gains
    with jax.disable_jit():
        r = local_rate(iwp_ida_pbc(system, kv=g["kv"], kp=g["kp"]))
    assert r >= 2.5 * (1 - 1e-9)


@pytest.mark.slow
def test_torque_limit_is_met_in_simulation(s1):
    res = synthesize(s1, 8.0, certified=False, torque_limit=2.0)
    assert res.feasible
    assert np.all(np.asarray(res.check["peak_torque"]) <= 2.0 * (1 + 1e-9))
    assert local_rate(res.closed_loop) >= 8.0


@pytest.mark.slow
def test_certified_sensitivities_by_finite_differences(arm):
    # S2: the q3 mode (10.03 1/s) is the slowest by far (q2: 17.66), so the +-2 % steps of the certified
    # finite difference stay on one mode. (At S1 the q2 and q3 modes are 0.4 % apart and the true rate has a
    # kink at K_P3 ~ 19.8, inside the step.)
    s2 = _pid(arm, [5.0, 15.0, 20.0], [200.0, 250.0, 200.0])
    se = sensitivities(s2, gains=["kp3", "ki3"], certified=True)
    rows = {r["gain"]: r for r in se.rows}
    # the certified rate tracks the true rate here (99.99 %): its derivative has the same sign and size
    for g in ("kp3", "ki3"):
        assert np.sign(rows[g]["d_certified"]) == np.sign(rows[g]["d_true"])
        assert rows[g]["d_certified"] == pytest.approx(rows[g]["d_true"], rel=0.1)


def test_exports_exist():
    for name in (
        "rate_map",
        "RateMap",
        "sensitivities",
        "Sensitivities",
        "synthesize",
        "Synthesis",
        "GainSpace",
        "gain_space",
    ):
        assert name in pbctune.__all__ and getattr(pbctune, name) is getattr(pbctune._tune, name)
    assert set(GUIDELINE) >= {"kp", "ki", "kd", "kv"}
