"""Issue 12: the user's own robot from the command line (--urdf, --lock, --gravity, robot:NAME, file.py:factory).

The URDF is a planar 2-link arm written here, whose M(q) and U(q) are known in closed form; the true
local rate of its PID-PBC closed loop is computed from them with numpy (linearization
M(q*) e'' + K_P e' + (K_I + hess U(q*)) e = 0) and compared with `pbctune certify --urdf` to 1e-9.
"""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest

from pbctune import cli
from pbctune._errors import ModelError, OptionError, PbcError
from pbctune._loop._spectra import local_rate
from pbctune.cli._model_source import RULE_OMEGA, default_gains, joint_names, parse_locks
from pbctune.cli._registry import closed_loop_from_args

P = dict(m1=1.3, m2=0.8, l1=0.6, c1=0.25, c2=0.2, I1=0.021, I2=0.012, g=9.81)
GRAVITY = "0,-9.81,0"  # the arm moves in the x-y plane (joint axes z), gravity along -y


def arm_urdf(lower=-1.0, upper=2.0, robot="planar2"):
    return f"""<?xml version="1.0"?>
<robot name="{robot}">
  <link name="base"/>
  <link name="link1">
    <inertial><origin xyz="{P["c1"]} 0 0" rpy="0 0 0"/><mass value="{P["m1"]}"/>
      <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="{P["I1"]}"/></inertial>
  </link>
  <link name="link2">
    <inertial><origin xyz="{P["c2"]} 0 0" rpy="0 0 0"/><mass value="{P["m2"]}"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.011" iyz="0" izz="{P["I2"]}"/></inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="link1"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="{lower}" upper="{upper}" effort="50" velocity="5"/>
  </joint>
  <joint name="elbow" type="revolute">
    <parent link="link1"/><child link="link2"/><origin xyz="{P["l1"]} 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="{lower}" upper="{upper}" effort="50" velocity="5"/>
  </joint>
</robot>
"""


def M_closed(q):
    m1, m2, l1, c1, c2, I1, I2 = (P[k] for k in ("m1", "m2", "l1", "c1", "c2", "I1", "I2"))
    c = np.cos(q[1])
    m11 = m1 * c1**2 + I1 + m2 * (l1**2 + c2**2 + 2 * l1 * c2 * c) + I2
    m12 = m2 * (c2**2 + l1 * c2 * c) + I2
    return np.array([[m11, m12], [m12, m2 * c2**2 + I2]])


def hess_U_closed(q):
    """U = g (m1 c1 sin q1 + m2 (l1 sin q1 + c2 sin(q1 + q2))) (gravity -g along y)."""
    m1, m2, l1, c1, c2, g = (P[k] for k in ("m1", "m2", "l1", "c1", "c2", "g"))
    s1, s12 = np.sin(q[0]), np.sin(q[0] + q[1])
    h11 = -g * (m1 * c1 * s1 + m2 * (l1 * s1 + c2 * s12))
    h12 = -g * m2 * c2 * s12
    return np.array([[h11, h12], [h12, h12]])


def rate_closed(M0, KP, KI, H):
    """-max Re(eig) of the linearization  M0 e'' + KP e' + (KI + H) e = 0."""
    n = len(M0)
    Minv = np.linalg.inv(M0)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ (KI + H), -Minv @ KP]])
    return -np.linalg.eigvals(A).real.max()


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    path = tmp_path_factory.mktemp("urdf") / "planar2.urdf"
    path.write_text(arm_urdf())
    return str(path)


def _loop(argv):
    return closed_loop_from_args(cli.build_parser().parse_args(argv))


@pytest.mark.slow  # a cold certificate of a new model: ~50 s of compilation on 2 cores (more on a busy machine)
def test_certify_urdf_gives_the_closed_form_true_rate(arm, capsys):
    q = np.array([0.4, 0.7])
    kp, ki = np.diag([2.0, 1.0]), np.diag([30.0, 20.0])
    expected = rate_closed(M_closed(q), kp, ki, hess_U_closed(q))
    rc = cli.main(
        ["certify", "--urdf", arm, "--gravity", GRAVITY, "--q-star", "0.4,0.7", "--kp", "2,1", "--ki", "30,20"]
        + ["--no-gravity-compensation", "--samples", "128", "--verify-samples", "256", "--no-optimize"]
        + ["--no-simulate", "--json"]
    )
    out = capsys.readouterr()
    assert rc == 0, out.err
    d = json.loads(out.out)
    assert d["true_local_rate"] == pytest.approx(expected, rel=1e-9, abs=0)
    assert d["joint_names"] == ["shoulder", "elbow"]
    assert 0 < d["sharp_rate"] <= d["true_local_rate"]
    assert out.err == ""  # --json: no progress output


@pytest.mark.slow  # compiles a new model (or a subprocess): over a minute on 2 cores
def test_urdf_defaults_follow_the_documented_rules(arm):
    # q*: midpoints of the limits (-1, 2) -> 0.5; law (35); K_P = 2 w M_ii(q*), K_I = w^2 M_ii(q*)
    spec, system, cl = _loop(["certify", "--urdf", arm, "--gravity", GRAVITY])
    q = np.array([0.5, 0.5])
    np.testing.assert_allclose(np.asarray(cl.q_star), q, rtol=0, atol=0)
    assert cl.controller.gravity_compensation
    M0 = M_closed(q)
    kp, ki = 2 * RULE_OMEGA * np.diag(np.diag(M0)), RULE_OMEGA**2 * np.diag(np.diag(M0))
    np.testing.assert_allclose(np.asarray(cl.controller.KP), kp, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(cl.controller.KI), ki, rtol=1e-12)
    assert local_rate(cl) == pytest.approx(rate_closed(M0, kp, ki, 0 * M0), rel=1e-9)
    assert joint_names(system) == ["shoulder", "elbow"]
    # under (21) the rule adds max(0, -lambda_min(hess U(q*))) to K_I, so that (23) holds
    H = hess_U_closed(q)
    _, ki21, _ = default_gains(system, q, False)
    np.testing.assert_allclose(ki21, np.diag(ki) + max(0.0, -np.linalg.eigvalsh(H).min()), rtol=1e-9)


def test_lock_removes_the_joint_and_changes_the_rate(arm):
    _, s2, cl2 = _loop(["certify", "--urdf", arm, "--gravity", GRAVITY, "--q-star", "0.4,0.7", "--kp", "2,1"])
    _, s1, cl1 = _loop(["certify", "--urdf", arm, "--gravity", GRAVITY, "--lock", "elbow=0.7", "--q-star", "0.4"])
    assert (s2.n, s1.n) == (2, 1)
    assert joint_names(s1) == ["shoulder"]
    # the locked arm is one rigid body about the shoulder: inertia M11(q2 = 0.7), rule gains, law (35)
    J = M_closed([0.4, 0.7])[0, 0]
    kp, ki = 2 * RULE_OMEGA * J, RULE_OMEGA**2 * J
    np.testing.assert_allclose(np.asarray(cl1.controller.KP), [[kp]], rtol=1e-12)
    expected = rate_closed(np.array([[J]]), np.array([[kp]]), np.array([[ki]]), np.zeros((1, 1)))
    assert local_rate(cl1) == pytest.approx(expected, rel=1e-9)
    assert expected == pytest.approx(RULE_OMEGA, rel=1e-12)  # critically damped: a double pole at -omega
    assert local_rate(cl2) != pytest.approx(local_rate(cl1), rel=1e-3)


DOUBLE_PENDULUM = textwrap.dedent(
    """
    import jax.numpy as jnp
    import pbctune

    M1, M2, L1, L2, G = 1.0, 0.5, 0.7, 0.5, 9.81  # point masses on massless rods


    def double_pendulum():
        def M(q):
            c = jnp.cos(q[1])
            m11 = (M1 + M2) * L1**2 + M2 * L2**2 + 2 * M2 * L1 * L2 * c
            m12 = M2 * L2**2 + M2 * L1 * L2 * c
            return jnp.array([[m11, m12], [m12, M2 * L2**2]])

        def U(q):
            return -G * ((M1 + M2) * L1 * jnp.cos(q[0]) + M2 * L2 * jnp.cos(q[0] + q[1]))

        return pbctune.MechanicalSystem(
            M, U, 2, name="double pendulum", params={"joint_names": ["hip", "knee"], "q_star": [0.3, -0.2]}
        )


    not_a_system = lambda: 42  # noqa: E731
    NOT_CALLABLE = 3.0


    def broken():
        raise RuntimeError("the user's bug")
    """
)


def dp_closed(q, kp, ki):
    m1, m2, l1, l2, g = 1.0, 0.5, 0.7, 0.5, 9.81
    c = np.cos(q[1])
    M0 = np.array(
        [[(m1 + m2) * l1**2 + m2 * l2**2 + 2 * m2 * l1 * l2 * c, m2 * l2**2 + m2 * l1 * l2 * c], [0, m2 * l2**2]]
    )
    M0[1, 0] = M0[0, 1]
    c1, c12 = np.cos(q[0]), np.cos(q[0] + q[1])
    H = np.array(
        [[g * ((m1 + m2) * l1 * c1 + m2 * l2 * c12), g * m2 * l2 * c12], [g * m2 * l2 * c12, g * m2 * l2 * c12]]
    )
    return rate_closed(M0, kp, ki, H)


@pytest.fixture(scope="module")
def user_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("user") / "my_robot.py"
    path.write_text(DOUBLE_PENDULUM)
    return str(path)


@pytest.mark.slow  # compiles a new model (or a subprocess): over a minute on 2 cores
def test_factory_from_a_file_builds_the_users_double_pendulum(user_file):
    _, system, cl = _loop(["certify", "--model", f"{user_file}:double_pendulum", "--kp", "1,0.5", "--ki", "20,10"])
    assert system.name == "double pendulum" and joint_names(system) == ["hip", "knee"]
    np.testing.assert_allclose(np.asarray(cl.q_star), [0.3, -0.2])  # params["q_star"] of the model
    assert cl.controller.gravity_compensation  # fully actuated: (35) by default
    expected = dp_closed([0.3, -0.2], np.diag([1.0, 0.5]), np.diag([20.0, 10.0]))
    H0 = np.zeros((2, 2))
    M0 = np.asarray(system.M(np.array([0.3, -0.2])))
    assert local_rate(cl) == pytest.approx(rate_closed(M0, np.diag([1.0, 0.5]), np.diag([20.0, 10.0]), H0), rel=1e-9)
    _, _, cl21 = _loop(
        ["certify", "--model", f"{user_file}:double_pendulum", "--kp", "1,0.5", "--ki", "20,10"]
        + ["--no-gravity-compensation"]
    )
    assert local_rate(cl21) == pytest.approx(expected, rel=1e-9)


@pytest.mark.slow
def test_certify_runs_the_users_factory_end_to_end(user_file, capsys):
    rc = cli.main(
        ["certify", "--model", f"{user_file}:double_pendulum", "--kp", "1,0.5", "--ki", "20,10"]
        + ["--no-gravity-compensation", "--samples", "128", "--verify-samples", "256", "--no-optimize", "--json"]
    )
    out = capsys.readouterr()
    assert rc == 0, out.err
    d = json.loads(out.out)
    assert d["true_local_rate"] == pytest.approx(dp_closed([0.3, -0.2], np.diag([1.0, 0.5]), np.diag([20.0, 10.0])))
    assert d["joint_names"] == ["hip", "knee"]


@pytest.mark.slow
def test_certify_with_a_lock_end_to_end(arm, capsys):
    rc = cli.main(
        ["certify", "--urdf", arm, "--gravity", GRAVITY, "--lock", "elbow=0.7", "--q-star", "0.4"]
        + ["--samples", "128", "--verify-samples", "256", "--no-optimize", "--no-simulate", "--json"]
    )
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["joint_names"] == ["shoulder"]
    assert d["true_local_rate"] == pytest.approx(RULE_OMEGA, rel=1e-9)


# ----------------------------------------------------------------------------------------- clear errors
def _error(capsys, argv):
    rc = cli.main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    return err


@pytest.mark.parametrize(
    "factory, words",
    [
        ("not_a_system", ["returned a int", "MechanicalSystem"]),
        ("NOT_CALLABLE", ["float, not a function"]),
        ("broken", ["RuntimeError", "the user's bug"]),
        ("missing", ["defines no 'missing'", "double_pendulum"]),
    ],
)
def test_invalid_factories_give_clear_errors(user_file, capsys, factory, words):
    err = _error(capsys, ["certify", "--model", f"{user_file}:{factory}"])
    for w in words:
        assert w in err, err


def test_invalid_model_sources_give_clear_errors(tmp_path, arm, capsys):
    assert "does not exist" in _error(capsys, ["certify", "--model", str(tmp_path / "nope.py") + ":f"])
    bad = tmp_path / "syntax.py"
    bad.write_text("def f(:\n")
    assert "SyntaxError" in _error(capsys, ["certify", "--model", f"{bad}:f"])
    assert "cannot import module 'no_such_pkg_xyz'" in _error(capsys, ["certify", "--model", "no_such_pkg_xyz:f"])
    err = _error(capsys, ["certify", "--model", "pendulum2"])
    assert "not a built-in model" in err and "robot:NAME" in err
    assert "both name a model" in _error(capsys, ["certify", "--model", "pera", "--urdf", arm])
    assert "apply to URDF models only" in _error(capsys, ["certify", "--model", "pera", "--lock", "a=0"])
    err = _error(capsys, ["certify", "--model", "robot:atlas9000"])
    assert "unknown robot 'atlas9000'" in err and "ur10" in err


def test_invalid_urdfs_and_urdf_options_give_clear_errors(tmp_path, arm, capsys):
    assert "does not exist" in _error(capsys, ["certify", "--urdf", str(tmp_path / "none.urdf")])
    broken = tmp_path / "broken.urdf"
    broken.write_text(arm_urdf().replace("</robot>", ""))
    assert "malformed URDF XML" in _error(capsys, ["certify", "--urdf", str(broken)])
    massless = tmp_path / "massless.urdf"
    massless.write_text(arm_urdf().replace(f'<mass value="{P["m2"]}"/>', '<mass value="0"/>'))
    err = _error(capsys, ["certify", "--urdf", str(massless), "--gravity", GRAVITY])
    assert "moves no mass" in err and "lock" in err
    assert "'wrist'" in _error(capsys, ["certify", "--urdf", arm, "--lock", "wrist=0"])
    assert "--gravity" in _error(capsys, ["certify", "--urdf", arm, "--gravity", "0,-9.81"])
    for bad_lock in ("elbow", "elbow=x", "elbow=0,elbow=1", "=1"):
        with pytest.raises(OptionError, match="--lock"):
            parse_locks(bad_lock)
    assert parse_locks("a=0, b=-0.5") == {"a": 0.0, "b": -0.5}
    with pytest.raises(PbcError):
        _loop(["certify", "--urdf", arm, "--q-star", "0.1,0.2,0.3"])


def test_models_lists_every_fixed_base_robot(capsys):
    pytest.importorskip("example_robot_data", reason="robot URDFs: install pbctune[robots]")
    from pbctune.models._robots import robot_names

    assert cli.main(["models", "--no-params", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    names = robot_names()
    for expected in ("robot:panda", "robot:ur5", "robot:ur10", "robot:xarm7", "robot:kinova", "robot:z1"):
        assert expected in rows and expected[6:] in names
    from example_robot_data.robots_loader import ROBOTS

    fixed = {k for k, v in ROBOTS.items() if not v.free_flyer}
    assert fixed <= set(names)


def test_robot_by_name_uses_default_locks_and_rules(capsys):
    pytest.importorskip("example_robot_data", reason="robot URDFs: install pbctune[robots]")
    from pbctune.models._robots import default_locks, robot_info, robot_urdf_path

    info = robot_info("baxter")  # mimic gripper joints are locked by the default rule
    assert info["locked_joints"] and all(v == 0.0 or np.isfinite(v) for v in info["locked_joints"].values())
    assert set(default_locks(robot_urdf_path("panda_collision"))) == {"panda_finger_joint1", "panda_finger_joint2"}
    with pytest.raises(ModelError, match="unknown robot"):
        robot_info("atlas9000")


@pytest.mark.slow  # compiles a new model (or a subprocess): over a minute on 2 cores
def test_urdf_damping_becomes_the_natural_damping_on_request(tmp_path):
    text = arm_urdf().replace(
        '<limit lower="-1.0" upper="2.0" effort="50" velocity="5"/>',
        '<limit lower="-1.0" upper="2.0" effort="50" velocity="5"/><dynamics damping="0.3"/>',
        1,
    )
    path = tmp_path / "damped.urdf"
    path.write_text(text)
    argv = ["certify", "--urdf", str(path), "--gravity", GRAVITY, "--q-star", "0.4,0.7", "--kp", "2,1"]
    _, plain, cl0 = _loop(argv)
    _, damped, cl1 = _loop(argv + ["--urdf-damping"])
    q, p = np.array([0.4, 0.7]), np.zeros(2)
    np.testing.assert_allclose(np.asarray(plain.D(q, p)), np.zeros((2, 2)), atol=0)
    np.testing.assert_allclose(np.asarray(damped.D(q, p)), np.diag([0.3, 0.0]), atol=1e-15)
    # the damping adds to K_P in the linearization  M0 e'' + (K_P + D) e' + K_I e = 0  (law (35))
    M0 = M_closed(q)
    _, ki, _ = default_gains(damped, q, True)
    expected = rate_closed(M0, np.diag([2.3, 1.0]), np.diag(ki), np.zeros((2, 2)))
    assert local_rate(cl1) == pytest.approx(expected, rel=1e-9)
    assert local_rate(cl0) != pytest.approx(local_rate(cl1), rel=1e-6)
