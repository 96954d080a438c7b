"""Issue 14: `pbctune sweep` on a user's URDF (payload varied), robot:NAME and a file factory, rebuilt on workers."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest
import xarray as xr

import pbctune as pb
from pbctune._errors import InputError
from pbctune._sweep._models import build_system, recipe
from pbctune.cli import main
from test_urdf import _arm_urdf

Q_STAR = [0.3, 0.4]


@pytest.fixture(scope="module")
def arm_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("arm") / "arm2.urdf"
    path.write_text(_arm_urdf())
    return str(path)


def test_cli_sweep_of_a_urdf_payload_equals_local_rate(arm_file, tmp_path, capsys):
    """--urdf FILE --vary payload=...: each true rate is local_rate of that payload's loop (law (35), matched)."""
    out = str(tmp_path / "s")
    argv = ["sweep", "--urdf", arm_file, "--payload-link", "payload", "--q-star", "0.3,0.4", "--kp", "30,30",
            "--ki", "60,60", "--vary", "payload=0,0.5,2", "--no-certify", "--no-figures", "--out", out, "--json"]  # fmt: skip
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["dims"] == {"payload": 3} and summary["status"] == {"ok": 3}
    ds = xr.open_dataset(f"{out}/sweep.nc")
    assert ds.attrs["model"] == "urdf:" + arm_file
    assert "payload" in ds.attrs["model_options"]  # the payload link, as the workers rebuilt the arm
    for v, rate in zip(ds["payload"].values, ds["true_local_rate"].values):
        system = pb.models.from_urdf(arm_file, payload=float(v), payload_link="payload")
        cl = pb.pid_pbc(system, np.diag([30.0, 30.0]), np.diag([60.0, 60.0]), q_star=Q_STAR, gravity_compensation=True)
        assert rate == pytest.approx(pb.local_rate(cl), rel=1e-12)
    rates = ds["true_local_rate"].values
    assert np.ptp(rates) > 1e-3  # the payload changes the loop (it is not silently dropped)


def test_cli_sweep_of_a_urdf_link_mass_equals_local_rate(arm_file, tmp_path, capsys):
    """--vary link2.mass=...: each true rate is local_rate of the arm with that mass; a fixed --param is kept."""
    out = str(tmp_path / "s")
    argv = ["sweep", "--urdf", arm_file, "--param", "link1.com_x=0.3", "--q-star", "0.3,0.4", "--kp", "30,30",
            "--ki", "60,60", "--vary", "link2.mass=0.5,1.5", "--no-certify", "--no-figures", "--out", out, "--json"]  # fmt: skip
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["dims"] == {"link2.mass": 2} and summary["status"] == {"ok": 2}
    ds = xr.open_dataset(f"{out}/sweep.nc")
    for v, rate in zip(ds["link2.mass"].values, ds["true_local_rate"].values):
        system = pb.models.from_urdf(arm_file, link_parameters={"link2.mass": float(v), "link1.com_x": 0.3})
        cl = pb.pid_pbc(system, np.diag([30.0, 30.0]), np.diag([60.0, 60.0]), q_star=Q_STAR, gravity_compensation=True)
        assert rate == pytest.approx(pb.local_rate(cl), rel=1e-12)
    assert np.ptp(ds["true_local_rate"].values) > 1e-5  # the mass is not silently dropped (rates agree to 1e-12)
    bad = ["sweep", "--urdf", arm_file, "--q-star", "0.3,0.4", "--kp", "30,30", "--ki", "60,60"]
    assert main(bad + ["--vary", "link2.weight=1,2", "--no-certify", "--out", out + "2", "--json"]) == 2
    assert "unknown quantity" in capsys.readouterr().err


FACTORY = textwrap.dedent(
    """
    import jax.numpy as jnp
    import pbctune


    def double_pendulum(m2=0.5):
        m1, l1, l2, g = 1.0, 0.7, 0.5, 9.81

        def M(q):
            c = jnp.cos(q[1])
            m11 = (m1 + m2) * l1**2 + m2 * l2**2 + 2 * m2 * l1 * l2 * c
            m12 = m2 * l2**2 + m2 * l1 * l2 * c
            return jnp.array([[m11, m12], [m12, m2 * l2**2]])

        def U(q):
            return -g * ((m1 + m2) * l1 * jnp.cos(q[0]) + m2 * l2 * jnp.cos(q[0] + q[1]))

        return pbctune.MechanicalSystem(M, U, 2, name="double pendulum", params={"m2": m2})
    """
)


def test_cli_sweep_of_a_file_factory_varies_its_keyword(tmp_path, capsys, monkeypatch):
    path = tmp_path / "my_robot.py"
    path.write_text(FACTORY)
    monkeypatch.chdir(tmp_path)  # a relative path: the workers get the absolute one
    out = str(tmp_path / "s")
    argv = ["sweep", "--model", "my_robot.py:double_pendulum", "--q-star", "0.3,-0.2", "--kp", "1,0.5",
            "--ki", "20,10", "--no-gravity-compensation", "--vary", "m2=0.5,1.5", "--no-certify", "--no-figures",
            "--out", out, "--json"]  # fmt: skip
    assert main(argv) == 0, capsys.readouterr().err
    capsys.readouterr()
    ds = xr.open_dataset(f"{out}/sweep.nc")
    fn = pb.cli._model_source.load_factory(f"{path}:double_pendulum")
    for v, rate in zip(ds["m2"].values, ds["true_local_rate"].values):
        cl = pb.pid_pbc(fn(m2=float(v)), np.diag([1.0, 0.5]), np.diag([20.0, 10.0]), q_star=[0.3, -0.2])
        assert rate == pytest.approx(pb.local_rate(cl), rel=1e-12)


def test_recipes_of_urdf_arms_carry_their_options(arm_file, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rec = recipe("urdf:" + arm_file, {"payload": 1.0, "payload_link": "payload", "gravity": (0, 0, -9.0)})
    assert rec.varying[0] == "payload" and rec.params == (("payload", 1.0),)
    assert {"link2.mass", "link2.com_x", "link1.iyz"} <= set(rec.varying)  # the links' inertial parameters
    assert json.loads(rec.options) == {"gravity": [0.0, 0.0, -9.0], "payload_link": "payload"}
    assert rec.describe()["model_options"]["payload_link"] == "payload"
    system = build_system(rec, {"payload": 2.0})
    assert system.params["payload"] == 2.0 and system.params["gravity"] == [0.0, 0.0, -9.0]
    assert build_system(rec, {"payload": 0.5}).M_fn is system.M_fn  # one compiled program for every payload
    assert recipe("robot:UR10").name == "robot:ur10" and recipe("ur5").varying[0] == "payload"
    with pytest.raises(InputError, match="does not exist"):
        recipe("urdf:" + str(tmp_path / "missing.urdf"))
    with pytest.raises(InputError, match=r"payload, locked_joints, .*LINK.KIND .* shoulder_link"):
        recipe("ur5", {"I3": 1.0})


def test_cli_sweep_refuses_a_payload_range(arm_file, tmp_path, capsys):
    argv = ["sweep", "--urdf", arm_file, "--payload", "0:1", "--vary", "kp1=1,2", "--out", str(tmp_path / "s")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "parameter ranges (payload=0:1)" in err and "--vary NAME=lo:hi:count" in err


def test_parameter_lists_summarize_link_and_joint_parameters():
    from pbctune._sweep._spec import describe_parameters

    text = describe_parameters(["payload", "l1.mass", "l1.ixx", "l2.mass", "j1.damping", "j2.damping"])
    assert text.startswith("payload, LINK.KIND (KIND: mass, com_x")
    assert "for LINK one of l1, l2" in text and text.endswith("JOINT.damping for JOINT one of j1, j2")
    assert "j1," not in text.split("JOINT")[0]  # joints are not listed as links
