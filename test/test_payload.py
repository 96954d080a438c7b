"""Issue 13: a URDF arm's payload as a parameter (a point mass at a link), exact against an equivalent URDF."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pbctune import cli
from pbctune._errors import ModelError
from pbctune.models._urdf import from_urdf
from test_urdf import ARM, _arm_closed_form, _arm_urdf, _random_tree_urdf

G0 = 9.81


def _with_point_mass(urdf: str, link: str, mass: float, offset) -> str:
    """The URDF with a massive point (a link with zero inertia) fixed to ``link`` at ``offset``."""
    extra = (
        f'<link name="pm"><inertial><origin xyz="0 0 0"/><mass value="{mass!r}"/>'
        '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>'
        f'<joint name="pm_fix" type="fixed"><parent link="{link}"/><child link="pm"/>'
        f'<origin xyz="{" ".join(repr(float(v)) for v in offset)}"/></joint>'
    )
    return urdf.replace("</robot>", extra + "</robot>")


def _terms(system, Q, V):
    """``M, U, grad U, hess U, (b, Mdot qd)`` and the autodiff ``(b, Mdot qd)`` at each state."""

    def one(q, v):
        dM = jax.jacfwd(system.M)(q)
        b_ad = 0.5 * jnp.einsum("a,abi,b->i", v, dM, v)
        md_ad = jnp.einsum("abi,i,b->a", dM, v, v)
        b, md = system.kinetic_terms(q, v)
        return system.M(q), system.U(q), system.grad_U(q), system.hess_U(q), b, md, b_ad, md_ad

    return [np.asarray(x) for x in jax.jit(jax.vmap(one))(jnp.asarray(Q), jnp.asarray(V))]


def _close(a, b, rel=1e-12):
    scale = max(1.0, float(np.abs(b).max()))
    assert np.abs(a - b).max() <= rel * scale, (np.abs(a - b).max(), scale)


def test_payload_on_a_branched_tree_equals_a_point_mass_link():
    """Every dynamic term with a payload equals the URDF with that point mass as an extra fixed link."""
    urdf = _random_tree_urdf()
    offset = (0.05, -0.11, 0.23)
    g = (0.3, -1.0, -9.0)
    with_payload = from_urdf(urdf, gravity=g, payload=1.7, payload_link="l4", payload_offset=offset)
    reference = from_urdf(_with_point_mass(urdf, "l4", 1.7, offset), gravity=g)
    assert with_payload.theta_names == ("payload",) and with_payload.params["payload"] == 1.7
    assert with_payload.params["payload_link"] == "l4" and with_payload.params["payload_offset"] == list(offset)
    rng = np.random.default_rng(5)
    Q, V = rng.uniform(-1.5, 1.5, size=(40, 5)), rng.normal(size=(40, 5))
    got, ref = _terms(with_payload, Q, V), _terms(reference, Q, V)
    for a, b in zip(got[:6], ref[:6]):
        _close(a, b)
    _close(got[4], got[6], 1e-11)  # RNEA with the payload equals autodiff of its CRBA mass matrix
    _close(got[5], got[7], 1e-11)


def test_payload_at_the_arm_tip_matches_the_closed_form(monkeypatch):
    """The planar arm with a payload at its tip link: M, U and the gravity torque in closed form (m3 + payload)."""
    system = from_urdf(_arm_urdf(), payload=0.45, payload_link="payload")
    monkeypatch.setitem(ARM, "m3", ARM["m3"] + 0.45)
    assert_arm_closed_form(system)


def assert_arm_closed_form(system, seed=2):
    """M, U and the gravity torque of ``system`` equal the planar arm's closed form (with `ARM`'s values)."""
    Q = np.random.default_rng(seed).uniform(-np.pi, np.pi, size=(20, 2))
    M, U, g = _terms(system, Q, np.zeros_like(Q))[:3]
    for q, Mq, Uq, gq in zip(Q, M, U, g):
        M_ref, U_ref, g_ref = _arm_closed_form(q)
        _close(Mq, M_ref)
        _close(np.array(Uq), np.array(U_ref))
        _close(gq, g_ref)


def test_payload_is_a_parameter_that_shares_compiled_programs():
    base = from_urdf(_arm_urdf())
    zero, heavy = from_urdf(_arm_urdf(), payload=0.0), from_urdf(_arm_urdf(), payload=2.0)
    assert zero.M_fn is heavy.M_fn and zero.U_fn is heavy.U_fn and zero.KT_fn is heavy.KT_fn
    assert heavy.params["payload_link"] == "link2"  # the default: the last joint's child link
    assert any("2 kg" in a and "link2" in a for a in heavy.assumptions)
    Q = np.random.default_rng(3).uniform(-np.pi, np.pi, size=(10, 2))
    V = np.random.default_rng(4).normal(size=(10, 2))
    for a, b in zip(_terms(zero, Q, V)[:6], _terms(base, Q, V)[:6]):
        _close(a, b, 1e-14)  # a zero payload is the arm itself
    assert not np.allclose(_terms(heavy, Q, V)[0], _terms(base, Q, V)[0])


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(payload=-0.1), "payload must be a mass >= 0"),
        (dict(payload=float("nan")), "payload must be a mass >= 0"),
        (dict(payload=1.0, payload_link="nope"), "not a link of this URDF"),
        (dict(payload=1.0, payload_link="world"), "fixed to the base"),
        (dict(payload_link="link2"), "without a payload mass"),
        (dict(payload=1.0, payload_offset=(0, 1)), "payload_offset must be a finite 3-vector"),
    ],
)
def test_payload_errors(kw, match):
    with pytest.raises(ModelError, match=match):
        from_urdf(_arm_urdf(), **kw)


@pytest.fixture
def arm_file(tmp_path):
    path = tmp_path / "arm2.urdf"
    path.write_text(_arm_urdf())
    return str(path)


def _tip_height_torque(q, link2_length):
    """Gravity torque of a unit point mass at distance ``link2_length`` along link 2 (the payload link of the arm)."""
    q1, q2 = q
    a = ARM
    return G0 * np.array([a["l1"] * np.cos(q1) + link2_length * np.cos(q1 + q2), link2_length * np.cos(q1 + q2)])


def test_payload_mismatch_moves_the_equilibrium_as_derived():
    """Controller (35) designed with no payload, plant with 0.8 kg: q_eq solves K_I (q - q*) + tau_p(q) = 0."""
    from pbctune import mismatched_loop, pid_pbc

    nominal = from_urdf(_arm_urdf(), payload=0.0, payload_link="payload")
    q_star = np.array([0.3, 0.4])
    cl = pid_pbc(nominal, np.diag([30.0, 30.0]), np.diag([60.0, 60.0]), q_star=q_star, gravity_compensation=True)
    loop, q_eq = mismatched_loop(cl, from_urdf(_arm_urdf(), payload=0.8, payload_link="payload"))
    residual = 60.0 * (q_eq - q_star) + 0.8 * _tip_height_torque(q_eq, ARM["l2"])
    assert np.abs(residual).max() < 1e-9
    assert np.abs(q_eq - q_star).max() > 1e-3  # the integral action does not remove the error
    assert np.allclose(np.asarray(loop.q_star), q_eq)


def test_cli_payload_range_poses_the_robust_problem(arm_file, monkeypatch, capsys):
    """--payload lo:hi reaches robust_certify as the box {payload: (lo, hi)} with a builder of the arm."""
    from pbctune._certify import _robust

    seen = {}

    def fake(cl, ranges, *, builder, **kw):
        seen.update(cl=cl, ranges=ranges, builder=builder)
        raise ModelError("stop here")

    monkeypatch.setattr(_robust, "robust_certify", fake)
    argv = ["certify", "--urdf", arm_file, "--payload", "0.5:1", "--payload-link", "payload", "--json"]
    assert cli.main(argv) == 2 and "stop here" in capsys.readouterr().err
    assert seen["ranges"] == {"payload": (0.5, 1.0)}
    assert seen["cl"].system.params["payload"] == 0.75  # 0 kg is outside the range: the midpoint
    built = seen["builder"](payload=0.6)
    assert built.params["payload"] == 0.6 and built.params["payload_link"] == "payload"
    assert built.M_fn is seen["cl"].system.M_fn


@pytest.mark.slow  # compiles the certificate programs of a new model: about 90 s on 2 cores
def test_cli_payload_range_gives_the_robust_certificate_with_the_equilibrium_shift(arm_file, capsys):
    """--payload lo:hi: controller with 0 kg, plant with up to 1 kg; q_eq solves K_I (q - q*) + m g-torque = 0."""
    argv = ["certify", "--urdf", arm_file, "--payload", "0:1", "--payload-link", "payload", "--q-star", "0.3,0.4",
            "--kp", "30,30", "--ki", "60,60", "--samples", "2000", "--no-simulate", "--json"]  # fmt: skip
    assert cli.main(argv) == 0
    d = json.loads(capsys.readouterr().out)
    box = d["parameter_box"]["payload"]
    assert box == {"lo": 0.0, "hi": 1.0, "nominal": 0.0}
    assert d["worst_parameters"]["payload"] == pytest.approx(1.0, abs=1e-3)  # the heaviest payload decays slowest
    assert d["certified_rate"] <= d["worst_true_local_rate"] + 1e-12
    q_eq = np.array(d["worst_q_eq"])
    m = d["worst_steady_state_error_parameters"]["payload"]
    q_star = np.array([0.3, 0.4])
    # (35) compensates the nominal gravity; the payload's own torque is left to K_I: K_I (q - q*) + tau_p(q) = 0
    residual = 60.0 * (q_eq - q_star) + m * _tip_height_torque(q_eq, ARM["l2"])
    assert np.abs(residual).max() < 1e-8
    assert d["worst_steady_state_error"] == pytest.approx(np.abs(q_eq - q_star).max(), rel=1e-12)


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--model", "pera", "--payload", "1"], "--payload"),
        (["--payload", "-1:2"], "must be a mass >= 0"),
        (["--payload", "2:1"], "lo > hi"),
        (["--payload-link", "link2"], "give its mass too"),
    ],
)
def test_cli_payload_errors(arm_file, extra, match, capsys):
    argv = ["certify"] + (extra if "--model" in extra else ["--urdf", arm_file] + extra) + ["--json"]
    assert cli.main(argv) == 2
    assert match in capsys.readouterr().err


def test_cli_payload_range_refused_where_no_robust_answer_exists(arm_file, capsys):
    assert cli.main(["simulate", "--urdf", arm_file, "--payload", "0:1"]) == 2
    assert "parameter ranges" in capsys.readouterr().err
