"""Issue 13: URDF link masses, centres of mass and inertias as model parameters, exact against edited URDFs."""

from __future__ import annotations

import json
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pbctune import cli, local_rate, mismatched_loop, pid_pbc
from pbctune._errors import InputError, ModelError
from pbctune.models import from_urdf, urdf_builder
from test_payload import _close, _terms, assert_arm_closed_form
from test_urdf import ARM, _arm_urdf, _random_tree_urdf

#: l3 is a fixed link (lumped into l1's body), l4 and l5 have their own joints
NOMINAL = {
    "l3": (1.1, (0.05, -0.02, 0.11), (0.031, 0.027, 0.022, 0.002, -0.001, 0.003)),
    "l4": (0.7, (-0.08, 0.04, 0.02), (0.012, 0.015, 0.009, -0.001, 0.0005, 0.002)),
    "l5": (1.9, (0.0, 0.1, -0.05), (0.04, 0.035, 0.03, 0.0, 0.004, -0.002)),
}
KINDS = ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")


def _link_xml(name, m, com, inertia) -> str:
    ixx, iyy, izz, ixy, ixz, iyz = inertia
    return (
        f'<link name="{name}"><inertial><origin xyz="{" ".join(repr(float(v)) for v in com)}" rpy="0 0 0"/>'
        f'<mass value="{m!r}"/><inertia ixx="{ixx!r}" ixy="{ixy!r}" ixz="{ixz!r}" iyy="{iyy!r}" iyz="{iyz!r}" '
        f'izz="{izz!r}"/></inertial></link>'
    )


def _tree(values: dict) -> str:
    """The branched tree of test_urdf with the inertials of l3, l4, l5 given in their links' axes."""
    urdf = _random_tree_urdf()
    for link, (m, com, inertia) in values.items():
        urdf = re.sub(rf'<link name="{link}">.*?</link>', _link_xml(link, m, com, inertia), urdf)
    return urdf


def _edited(changes: dict) -> dict:
    out = {k: (m, list(c), list(i)) for k, (m, c, i) in NOMINAL.items()}
    for name, v in changes.items():
        link, _, kind = name.partition(".")
        m, c, i = out[link]
        if kind == "mass":
            m = v
        elif kind.startswith("com_"):
            c["xyz".index(kind[-1])] = v
        else:
            i[KINDS.index(kind)] = v
        out[link] = (m, c, i)
    return out


CHANGES = {
    "l3.mass": 1.6,
    "l3.com_z": 0.2,
    "l3.ixy": 0.004,
    "l4.mass": 0.45,
    "l4.com_x": 0.03,
    "l4.com_y": -0.07,
    "l4.izz": 0.011,
    "l4.ixz": -0.002,
    "l5.ixx": 0.05,
    "l5.iyy": 0.045,
    "l5.iyz": 0.001,
}
G = (0.3, -1.0, -9.0)


def _states(n, k=40, seed=5):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.5, 1.5, size=(k, n)), rng.normal(size=(k, n))


def test_link_parameters_at_the_urdf_values_change_nothing():
    urdf = _tree(NOMINAL)
    plain = from_urdf(urdf, gravity=G)
    param = from_urdf(urdf, gravity=G, link_parameters={k: None for k in CHANGES})
    assert param.theta_names == tuple(CHANGES)
    assert param.params["l3.mass"] == 1.1 and param.params["l5.iyz"] == -0.002
    Q, V = _states(plain.n)
    for a, b in zip(_terms(param, Q, V), _terms(plain, Q, V)):
        _close(a, b)


def test_link_parameters_equal_the_edited_urdf():
    """Every dynamic term with new values equals the URDF written with those values (all ten kinds)."""
    param = from_urdf(_tree(NOMINAL), gravity=G, link_parameters=CHANGES)
    reference = from_urdf(_tree(_edited(CHANGES)), gravity=G)
    Q, V = _states(param.n, seed=8)
    got, ref = _terms(param, Q, V), _terms(reference, Q, V)
    for a, b in zip(got[:6], ref[:6]):
        _close(a, b)
    _close(got[4], got[6], 1e-11)  # RNEA with the parameters equals autodiff of the CRBA mass matrix
    _close(got[5], got[7], 1e-11)
    assert "l4.com_x = 0.03" in " ".join(param.assumptions)


def test_planar_arm_link_parameters_match_the_closed_form(monkeypatch):
    system = from_urdf(_arm_urdf(), link_parameters={"link1.mass": 1.7, "link1.com_x": 0.41, "link1.iyy": 0.0215})
    for key, value in (("m1", 1.7), ("lc1", 0.41), ("I1", 0.0215)):
        monkeypatch.setitem(ARM, key, value)
    assert_arm_closed_form(system)


def test_gradient_of_U_in_the_parameters_equals_central_differences():
    """The analytic gravity rule's derivative in theta (link masses and centres of mass enter U linearly)."""
    system = from_urdf(_tree(NOMINAL), gravity=G, payload=0.8, payload_link="l4", link_parameters=CHANGES)
    theta = jnp.asarray(system.theta)
    q = jnp.asarray(_states(system.n)[0][3])
    grad = np.asarray(jax.grad(system.U_fn, argnums=1)(q, theta))
    fd = np.zeros(len(theta))
    for i in range(len(theta)):
        e = np.zeros(len(theta))
        e[i] = 1e-6
        fd[i] = (float(system.U_fn(q, theta + e)) - float(system.U_fn(q, theta - e))) / 2e-6
    assert np.abs(grad - fd).max() <= 1e-7 * max(1.0, np.abs(fd).max())
    assert np.abs(grad[1:]).max() > 1e-3  # the link parameters do move U (masses and centres of mass)


def test_parameter_values_share_the_compiled_programs():
    a = from_urdf(_tree(NOMINAL), link_parameters={"l4.mass": 0.5})
    b = from_urdf(_tree(NOMINAL), link_parameters={"l4.mass": 0.9})
    assert a.M_fn is b.M_fn and a.U_fn is b.U_fn and a.KT_fn is b.KT_fn
    assert not np.allclose(a.M(jnp.zeros(a.n)), b.M(jnp.zeros(b.n)))


@pytest.mark.parametrize(
    "parameters, fragment",
    [
        ({"l9.mass": 1.0}, "not a link of this URDF"),
        ({"l4.weight": 1.0}, "expected LINK.KIND"),
        ({"l4": 1.0}, "expected LINK.KIND"),
        ({"base.mass": 1.0}, "fixed to the base"),
        ({"l4.mass": -0.1}, "must be >= 0"),
        ({"l4.mass": float("nan")}, "not a finite number"),
        ({"l4.ixy": 0.5}, "triangle inequality"),
        ({"l4.izz": 0.05}, "triangle inequality"),
        (["l4.mass"], "must map names"),
    ],
)
def test_bad_link_parameters_are_refused(parameters, fragment):
    with pytest.raises(ModelError, match=re.escape(fragment) if fragment != "triangle inequality" else "triangle"):
        from_urdf(_tree(NOMINAL), link_parameters=parameters)


def test_joint_damping_parameters_are_the_plants_D():
    """JOINT.damping: D = diag(d) with the parameter, exact against the URDF with that <dynamics damping>."""
    from test_rnea import _damped_urdf

    param = from_urdf(_damped_urdf(d2="1.5"), damping=True, link_parameters={"j2.damping": 0.4})
    reference = from_urdf(_damped_urdf(d2="0.4"), damping=True)
    q, p = jnp.array([0.3, 0.1]), jnp.array([0.5, -0.2])
    np.testing.assert_array_equal(np.asarray(param.D(q, p)), np.asarray(reference.D(q, p)))
    assert param.theta_names == ("j2.damping",) and param.params["damping_in_model"] is True
    # without damping=True only the named joint is damped; the URDF's value is the nominal one
    only = from_urdf(_damped_urdf(d2="1.5"), link_parameters={"j2.damping": None})
    np.testing.assert_array_equal(np.asarray(only.D(q, p)), np.diag([0.0, 1.5]))
    # other values share the compiled program
    other = from_urdf(_damped_urdf(d2="1.5"), damping=True, link_parameters={"j2.damping": 0.9})
    assert other.D_fn == param.D_fn and hash(other.D_fn) == hash(param.D_fn)
    np.testing.assert_array_equal(np.asarray(other.D(q, p)), np.diag([0.7, 0.9]))
    with pytest.raises(ModelError, match="must be >= 0"):
        from_urdf(_damped_urdf(), link_parameters={"j1.damping": -0.1})
    with pytest.raises(ModelError, match="not a movable"):
        from_urdf(_damped_urdf(), link_parameters={"j9.damping": 0.1})


def test_builder_takes_link_parameters_by_name_and_refuses_others():
    b = urdf_builder(_tree(NOMINAL), ["l4.mass", "l5.com_y"], gravity=G)
    assert b.keywords == ("l4.mass", "l5.com_y")
    assert b().params["l4.mass"] == 0.7
    assert b(**{"l4.mass": 0.9}).params["l4.mass"] == 0.9
    with pytest.raises(InputError, match="takes l4.mass, l5.com_y"):
        b(**{"l3.mass": 1.0})


def test_builder_at_the_nominal_values_gives_the_nominal_loop():
    """The true loop (`mismatched_loop`) of the builder's nominal arm is the nominal loop: q_eq = q*, same rate."""
    b = urdf_builder(_arm_urdf(), ["link2.mass"])
    cl = pid_pbc(b(), kp=[20.0, 15.0], ki=[60.0, 40.0], q_star=[0.3, 0.2])
    loop, q_eq = mismatched_loop(cl, b(**{"link2.mass": 0.9}))
    np.testing.assert_allclose(q_eq, [0.3, 0.2], atol=1e-12)
    assert local_rate(loop) == pytest.approx(local_rate(cl), rel=1e-12)
    heavier, q_eq2 = mismatched_loop(cl, b(**{"link2.mass": 1.1}))
    assert np.abs(q_eq2 - np.array([0.3, 0.2])).max() > 1e-4  # (21) compensates the nominal gravity at q* only


def _link_mass_argv(tmp_path):
    path = tmp_path / "arm.urdf"
    path.write_text(_arm_urdf())
    argv = ["certify", "--urdf", str(path), "--param", "link2.mass=0.8:1.1", "--q-star", "0.3,0.2"]
    argv += ["--kp", "20,15", "--ki", "60,40", "--json", "--no-simulate", "--no-optimize", "--samples", "256"]
    return path, argv


def test_cli_refuses_a_urdf_parameter_it_cannot_name(tmp_path, capsys):
    _, argv = _link_mass_argv(tmp_path)
    assert cli.main(argv[:3] + ["--param", "link2.weight=1:2", "--json"]) == 2
    assert "expected LINK.KIND" in capsys.readouterr().err
    assert cli.main(argv[:3] + ["--param", "m2=1:2", "--json"]) == 2
    assert "link inertials LINK.KIND" in capsys.readouterr().err


@pytest.mark.slow  # compiles the robust certificate's programs of a new URDF arm: about 40-50 s on 2 cores
def test_cli_certify_a_urdf_with_a_link_mass_range(tmp_path, capsys):
    path, argv = _link_mass_argv(tmp_path)
    assert cli.main(argv) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["parameter_box"]["link2.mass"] == {"lo": 0.8, "hi": 1.1, "nominal": 0.9}
    assert d["certified_rate"] <= d["worst_true_local_rate"]
    # attacked by an independent dense grid of the box: no mass decays slower than the robust rate claims,
    # and the optimizer's worst is the grid's minimum or below it
    b = urdf_builder(str(path), ["link2.mass"])
    # the command line's law for a fully actuated URDF arm: (35), designed on the nominal mass
    cl = pid_pbc(b(), kp=[20.0, 15.0], ki=[60.0, 40.0], q_star=[0.3, 0.2], gravity_compensation=True)
    grid = [local_rate(mismatched_loop(cl, b(**{"link2.mass": m}))[0]) for m in np.linspace(0.8, 1.1, 31)]
    assert min(grid) >= d["certified_rate"]
    assert d["worst_true_local_rate"] <= min(grid) * (1 + 1e-9)
    assert d["worst_steady_state_error"] > 0  # (35) compensates the nominal gravity: other masses move q_eq
