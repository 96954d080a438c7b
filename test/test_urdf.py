"""URDF models: closed-form checks (pure JAX) and Pinocchio cross-checks."""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pbctune._errors import ModelError
from pbctune.models._urdf import from_urdf

jax.config.update("jax_enable_x64", True)

G0 = 9.81

# ------------------------------------------------------------------ helpers
ARM = dict(
    h=0.3,
    l1=0.7,
    lc1=0.35,
    m1=1.3,
    I1=0.021,
    l2=0.55,
    lc2=0.2,
    m2=0.9,
    Ixx2=0.004,
    Iyy2=0.017,
    Izz2=0.015,
    th=0.3,
    m3=0.25,
)


# fmt: off
def _inertial(m, xyz="0 0 0", rpy="0 0 0", ixx=0.0, iyy=0.0, izz=0.0, ixy=0.0):
    return (f'<inertial><origin xyz="{xyz}" rpy="{rpy}"/><mass value="{m}"/>'
            f'<inertia ixx="{ixx}" ixy="{ixy}" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/></inertial>')


def _arm_urdf(payload_joint="fixed", payload_offset=0.0, extra=""):
    """Planar 2-link arm in the x-z plane, joints about -y, payload point mass at the tip."""
    a = ARM
    lock = (f'<joint name="slide" type="prismatic"><parent link="link2"/><child link="payload"/>'
            f'<origin xyz="{a["l2"]} 0 0"/><axis xyz="1 0 0"/><limit lower="-1" upper="1"/></joint>'
            if payload_joint == "prismatic" else
            f'<joint name="tip" type="fixed"><parent link="link2"/><child link="payload"/>'
            f'<origin xyz="{a["l2"] + payload_offset} 0 0" rpy="0.4 -0.2 1.0"/></joint>')
    return f"""<?xml version="1.0"?>
<robot name="arm2">
  <link name="world"/>
  <link name="link1">{_inertial(a["m1"], f'{a["lc1"]} 0 0', ixx=0.002, iyy=a["I1"], izz=0.02)}</link>
  <link name="link2">{_inertial(a["m2"], f'{a["lc2"]} 0 0', f'0 0 {a["th"]}', ixx=a["Ixx2"], iyy=a["Iyy2"],
                                izz=a["Izz2"])}</link>
  <link name="payload">{_inertial(a["m3"])}</link>
  <joint name="j1" type="revolute"><parent link="world"/><child link="link1"/>
    <origin xyz="0 0 {a["h"]}"/><axis xyz="0 -1 0"/><limit lower="-3" upper="3" effort="10" velocity="2"/></joint>
  <joint name="j2" type="continuous"><parent link="link1"/><child link="link2"/>
    <origin xyz="{a["l1"]} 0 0"/><axis xyz="0 -2 0"/></joint>
  {lock}
  {extra}
</robot>"""
# fmt: on


def _arm_closed_form(q, tip=None):
    """Closed-form M(q), U(q) and gravity torque of the arm with the payload at distance ``tip``."""
    a = ARM
    tip = a["l2"] if tip is None else tip
    q1, q2 = q
    I2 = np.sin(a["th"]) ** 2 * a["Ixx2"] + np.cos(a["th"]) ** 2 * a["Iyy2"]  # inertial rpy about z
    m2 = a["m2"] + a["m3"]
    lc2 = (a["m2"] * a["lc2"] + a["m3"] * tip) / m2
    I2 = I2 + a["m2"] * (a["lc2"] - lc2) ** 2 + a["m3"] * (tip - lc2) ** 2
    m1, lc1, l1, I1 = a["m1"], a["lc1"], a["l1"], a["I1"]
    c2 = np.cos(q2)
    M11 = I1 + I2 + m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2)
    M12 = I2 + m2 * (lc2**2 + l1 * lc2 * c2)
    M22 = I2 + m2 * lc2**2
    M = np.array([[M11, M12], [M12, M22]])
    U = G0 * (m1 * (a["h"] + lc1 * np.sin(q1)) + m2 * (a["h"] + l1 * np.sin(q1) + lc2 * np.sin(q1 + q2)))
    g = G0 * np.array(
        [m1 * lc1 * np.cos(q1) + m2 * (l1 * np.cos(q1) + lc2 * np.cos(q1 + q2)), m2 * lc2 * np.cos(q1 + q2)]
    )
    return M, U, g


_BATCH = {}


def _batch(system, derivatives=False):
    """``jit(vmap(q -> (M, U, grad U[, hess U, dM/dq])))``, compiled once per model."""
    key = (system.M_fn, system.U_fn, derivatives)
    if key not in _BATCH:

        def one(q):
            out = (system.M(q), system.U(q), system.grad_U(q))
            if derivatives:
                out += (system.hess_U(q), jax.jacfwd(system.M)(q))
            return out

        _BATCH[key] = jax.jit(jax.vmap(one))
    return _BATCH[key]


def _rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


# ------------------------------------------------------- closed form (pure JAX)
@pytest.fixture(scope="module")
def arm():
    system = from_urdf(_arm_urdf())
    Q = np.random.default_rng(0).uniform(-np.pi, np.pi, size=(50, 2))
    return system, Q, [np.asarray(x) for x in _batch(system, derivatives=True)(jnp.asarray(Q))]


def test_arm_structure(arm):
    system = arm[0]
    assert system.n == 2
    assert system.name == "arm2"
    p = system.params
    assert p["joint_names"] == ["j1", "j2"]
    assert p["joint_types"] == ["revolute", "continuous"]
    assert p["q_lower"] == [-3.0, -np.inf] and p["q_upper"] == [3.0, np.inf]
    assert p["effort_limits"][0] == 10.0
    assert p["link_masses"] == {"world": 0.0, "link1": ARM["m1"], "link2": ARM["m2"], "payload": ARM["m3"]}
    assert np.allclose(p["body_masses"], [ARM["m1"], ARM["m2"] + ARM["m3"]])


def test_arm_closed_form(arm):
    _, Q, (Ms, Us, gs, _, _) = arm
    for q, Mq, Uq, gq in zip(Q, Ms, Us, gs):
        M_ref, U_ref, g_ref = _arm_closed_form(q)
        assert np.abs(Mq - M_ref).max() < 1e-12 * np.abs(M_ref).max()
        assert abs(Uq - U_ref) < 1e-12 * max(1.0, abs(U_ref))
        assert np.abs(gq - g_ref).max() < 1e-12 * np.abs(g_ref).max()
        assert np.array_equal(Mq, Mq.T)


def test_arm_derivatives(arm):
    """Hessian of U (through the analytic gravity-torque rule) and dM/dq against the closed form."""
    _, Q, (_, _, _, Hs, dMs) = arm
    a = ARM
    m2 = a["m2"] + a["m3"]
    lc2 = (a["m2"] * a["lc2"] + a["m3"] * a["l2"]) / m2
    for (q1, q2), H, dM in zip(Q, Hs, dMs):
        s1, s12 = np.sin(q1), np.sin(q1 + q2)
        h22 = -G0 * m2 * lc2 * s12
        h11 = -G0 * (a["m1"] * a["lc1"] * s1 + m2 * a["l1"] * s1) + h22
        np.testing.assert_allclose(H, [[h11, h22], [h22, h22]], rtol=0, atol=1e-12 * abs(h11) + 1e-13)
        s = -m2 * a["l1"] * lc2 * np.sin(q2)
        np.testing.assert_allclose(dM[:, :, 0], 0.0, atol=1e-13)
        np.testing.assert_allclose(dM[:, :, 1], [[2 * s, s], [s, 0.0]], rtol=0, atol=1e-13)


def test_locked_prismatic_equals_fixed_payload():
    d = 0.13
    Q = np.random.default_rng(1).uniform(-np.pi, np.pi, size=(20, 2))
    locked = from_urdf(_arm_urdf("prismatic"), locked_joints={"slide": d}, name="locked")
    assert locked.n == 2 and locked.name == "locked" and locked.params["locked_joints"] == {"slide": d}
    assert any("slide" in s for s in locked.assumptions)
    fixed = from_urdf(_arm_urdf(payload_offset=d))
    for system in (locked, fixed):
        Ms, Us, gs = (np.asarray(x) for x in _batch(system)(jnp.asarray(Q)))
        for q, Mq, gq in zip(Q, Ms, gs):
            M_ref, _, g_ref = _arm_closed_form(q, tip=ARM["l2"] + d)
            assert np.abs(Mq - M_ref).max() < 1e-12 * np.abs(M_ref).max()
            assert np.abs(gq - g_ref).max() < 1e-12 * np.abs(g_ref).max()


def test_cart_pole_prismatic_and_gravity_vector():
    mc, mp, l, I = 2.0, 0.4, 0.6, 0.03
    gx, gz = 1.5, -2 * G0  # gravity with a component along the rail
    urdf = f"""<robot name="cartpole"><link name="rail"/>
      <link name="cart">{_inertial(mc, ixx=0.1, iyy=0.1, izz=0.1)}</link>
      <link name="pole">{_inertial(mp, f"0 0 {l}", ixx=I, iyy=I, izz=0.001)}</link>
      <joint name="x" type="prismatic"><parent link="rail"/><child link="cart"/><axis xyz="1 0 0"/>
        <limit lower="-2" upper="2"/></joint>
      <joint name="theta" type="continuous"><parent link="cart"/><child link="pole"/><axis xyz="0 1 0"/></joint>
    </robot>"""
    cp = from_urdf(urdf, gravity=(gx, 0.0, gz))
    assert cp.params["joint_types"] == ["prismatic", "continuous"] and cp.params["gravity"] == [gx, 0.0, gz]
    Q = np.array([(0.0, 0.0), (0.5, 1.0), (-1.2, -2.5)])
    Ms, Us, gs = (np.asarray(x) for x in _batch(cp)(jnp.asarray(Q)))
    for (x, th), Mq, Uq, gq in zip(Q, Ms, Us, gs):
        M_ref = np.array([[mc + mp, mp * l * np.cos(th)], [mp * l * np.cos(th), mp * l**2 + I]])
        U_ref = -gx * (mc * x + mp * (x + l * np.sin(th))) - gz * mp * l * np.cos(th)
        g_ref = [-gx * (mc + mp), -gx * mp * l * np.cos(th) + gz * mp * l * np.sin(th)]
        np.testing.assert_allclose(Mq, M_ref, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(Uq, U_ref, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(gq, g_ref, rtol=1e-12, atol=1e-14)
    # unbatched, under jit and grad
    q = jnp.array([0.5, 1.0])
    M1, g1 = jax.jit(lambda q: (cp.M(q), cp.grad_U(q)))(q)
    np.testing.assert_allclose(np.asarray(M1), Ms[1], rtol=1e-14)
    np.testing.assert_allclose(np.asarray(g1), gs[1], rtol=1e-14)


def test_file_path_and_locked_mimic(tmp_path):
    mimic = (
        '<link name="f"><inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" '
        'izz="1e-4"/></inertial></link><joint name="fj" type="prismatic"><parent link="payload"/>'
        '<child link="f"/><axis xyz="0 1 0"/><mimic joint="j2"/></joint>'
    )
    path = tmp_path / "arm.urdf"
    path.write_text(_arm_urdf(extra=mimic))
    first = from_urdf(path, locked_joints={"fj": 0.0})
    second = from_urdf(str(path), locked_joints={"fj": 0.0})
    assert first.n == second.n == 2 and second.params["urdf"] == str(path)
    assert first.params["body_masses"][1] == pytest.approx(ARM["m2"] + ARM["m3"] + 0.1)
    assert second.M_fn is first.M_fn  # identical dynamics share the compiled functions
    third = from_urdf(path.read_bytes(), locked_joints={"fj": 0.0})
    assert third.M_fn is first.M_fn and third.params["urdf"] == "<bytes>"


# ------------------------------------------------------------------ errors
def _err(urdf, match, **kw):
    with pytest.raises(ModelError, match=match):
        from_urdf(urdf, **kw)


def test_error_floating_joint():
    _err(
        _arm_urdf().replace('name="j1" type="revolute"', 'name="j1" type="floating"'),
        "floating-base robots are not supported",
    )


def test_error_planar_joint():
    _err(_arm_urdf().replace('name="j1" type="revolute"', 'name="j1" type="planar"'), "planar")


def test_error_mimic_joint():
    extra = (
        '<link name="f"/><joint name="fj" type="prismatic"><parent link="payload"/><child link="f"/>'
        '<axis xyz="0 1 0"/><mimic joint="j2" multiplier="1"/></joint>'
    )
    _err(_arm_urdf(extra=extra), r"mimic.*locked_joints")


def test_error_malformed_xml():
    _err(_arm_urdf()[:-20], "malformed URDF XML")
    _err("<robot><link name='a'></robot>", "malformed URDF XML")
    _err("<sdf version='1.6'/>", "expected <robot>")


def test_error_two_parents_and_loops():
    extra = '<joint name="j3" type="fixed"><parent link="world"/><child link="link2"/></joint>'
    _err(_arm_urdf(extra=extra), "two parents")
    loop = """<robot name="r"><link name="a"/><link name="b"/><link name="c"/>
      <joint name="ab" type="fixed"><parent link="a"/><child link="b"/></joint>
      <joint name="bc" type="revolute"><parent link="b"/><child link="c"/></joint>
      <joint name="cb" type="revolute"><parent link="c"/><child link="b"/></joint></robot>"""
    _err(loop, "two parents")
    cycle = """<robot name="r"><link name="a"/><link name="b"/><link name="c"/>
      <joint name="bc" type="revolute"><parent link="b"/><child link="c"/></joint>
      <joint name="cb" type="revolute"><parent link="c"/><child link="b"/></joint></robot>"""
    _err(cycle, "closed loop")
    _err("""<robot name="r"><link name="a"/><link name="b"/></robot>""", "root links")


def test_error_missing_inertial_data():
    _err(_arm_urdf().replace(f'<mass value="{ARM["m1"]}"/>', ""), r"link1.*no <mass")
    no_inertia = _arm_urdf().replace('<inertia ixx="0.002"', '<foo ixx="0.002"')
    _err(no_inertia, r"link1.*no <inertia")
    _err(_arm_urdf().replace('ixx="0.002" ', ""), "lacks attribute ixx")
    massless = """<robot name="r"><link name="a"/><link name="b"/>
      <joint name="ab" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/></joint></robot>"""
    _err(massless, r"joint 'ab' moves no mass")
    _err(_arm_urdf().replace(f'<mass value="{ARM["m1"]}"/>', '<mass value="-1"/>'), "mass -1.0 must be")
    _err(_arm_urdf().replace(f'<mass value="{ARM["m1"]}"/>', '<mass value="heavy"/>'), "not a number")


def test_error_no_movable_joints_and_bad_arguments():
    fixed = """<robot name="r"><link name="a"/><link name="b"><inertial><mass value="1"/>
      <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
      <joint name="ab" type="fixed"><parent link="a"/><child link="b"/></joint></robot>"""
    _err(fixed, "no movable joints")
    _err(_arm_urdf(), "no movable joints", locked_joints={"j1": 0.0, "j2": 0.0})
    _err(_arm_urdf(), "not a joint of this URDF", locked_joints={"nope": 0.0})
    _err(_arm_urdf(), "only revolute", locked_joints={"tip": 0.0})
    _err(_arm_urdf(), "gravity must be", gravity=(0.0, -9.81))
    _err("/nonexistent/robot.urdf", "does not exist")
    _err(_arm_urdf().replace('type="continuous"', 'type="spherical"'), "supported types")
    _err(_arm_urdf().replace('<child link="link2"/>', '<child link="link9"/>'), "'link9' is not defined")
    _err(_arm_urdf().replace('<axis xyz="0 -2 0"/>', '<axis xyz="0 0 0"/>'), "zero <axis>")
    _err(_arm_urdf().replace('<axis xyz="0 -2 0"/>', '<axis xyz="0 1"/>'), "expected 3")


def test_robot_import_error_message(monkeypatch):
    from importlib import metadata

    from pbctune.models import _robots

    monkeypatch.setitem(sys.modules, "example_robot_data", None)
    monkeypatch.setitem(sys.modules, "example_robot_data.robots_loader", None)
    # the discovered robots are cached per process: start without, and restore the cache afterwards (without this,
    # the empty discovery of this test would stay for the later tests of the same process)
    monkeypatch.setattr(_robots, "_DISCOVERED", None)

    def missing(name):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(metadata, "files", missing)
    with pytest.raises(ImportError, match=r'pip install "pbctune\[robots\]"'):
        _robots.robot("panda")
    with pytest.raises(ModelError, match="unknown robot"):
        _robots.robot("atlas")


# ------------------------------------------------- Pinocchio cross-validation
@pytest.mark.parametrize("name, n", [("panda", 7), ("ur5", 6)])
def test_robot_vs_pinocchio(name, n):
    pin = pytest.importorskip("pinocchio", reason="Pinocchio cross-check: install pbctune[robots]")
    pytest.importorskip("example_robot_data", reason="robot URDFs: install pbctune[robots]")
    from pbctune.models._robots import pinocchio_model, robot

    system = robot(name)
    assert system.n == n
    model = pinocchio_model(name)
    assert model.nq == model.nv == n
    assert [model.names[i] for i in range(1, model.njoints)] == system.params["joint_names"]
    np.testing.assert_allclose(model.lowerPositionLimit, system.params["q_lower"])
    np.testing.assert_allclose(model.upperPositionLimit, system.params["q_upper"])
    data = model.createData()

    rng = np.random.default_rng(42)
    lo, hi = np.array(system.params["q_lower"]), np.array(system.params["q_upper"])
    Q = lo + (hi - lo) * rng.uniform(size=(1000, n))
    Ms, _, gs = (np.asarray(x) for x in _batch(system)(jnp.asarray(Q)))  # one compile per robot
    err_M = err_g = 0.0
    for q, Mq, gq in zip(Q, Ms, gs):
        Mp = pin.crba(model, data, q)
        Mp = np.triu(Mp) + np.triu(Mp, 1).T
        gp = pin.computeGeneralizedGravity(model, data, q)
        err_M = max(err_M, _rel(Mq, Mp))
        err_g = max(err_g, _rel(gq, gp))
    assert err_M < 1e-10, err_M
    assert err_g < 1e-10, err_g


def _random_tree_urdf(seed=3):
    """A branched tree: revolute/continuous/prismatic joints, fixed links, random origins and inertias."""
    rng = np.random.default_rng(seed)

    def vec(scale=0.3):
        return " ".join(f"{v:.17g}" for v in rng.uniform(-scale, scale, 3))

    def inertial():
        A = rng.normal(size=(3, 3))
        Ic = A @ A.T * 0.01 + 0.001 * np.eye(3)
        return (
            f'<inertial><origin xyz="{vec(0.2)}" rpy="{vec(1.5)}"/><mass value="{rng.uniform(0.2, 3):.17g}"/>'
            f'<inertia ixx="{Ic[0, 0]:.17g}" ixy="{Ic[0, 1]:.17g}" ixz="{Ic[0, 2]:.17g}" iyy="{Ic[1, 1]:.17g}" '
            f'iyz="{Ic[1, 2]:.17g}" izz="{Ic[2, 2]:.17g}"/></inertial>'
        )

    # (joint, type, parent, child)
    edges = [
        ("a", "revolute", "base", "l1"),
        ("b", "prismatic", "l1", "l2"),
        ("c", "fixed", "l1", "l3"),
        ("d", "continuous", "l3", "l4"),
        ("e", "revolute", "l2", "l5"),
        ("f", "revolute", "l1", "l6"),
    ]
    links = "".join(f'<link name="{name}">{inertial()}</link>' for name in ["base", "l1", "l2", "l3", "l4", "l5", "l6"])
    joints = ""
    for jname, jtype, parent, child in edges:
        axis = rng.normal(size=3)
        limited = jtype in ("revolute", "prismatic")
        limit = '<limit lower="-1.5" upper="1.5" effort="1" velocity="1"/>' if limited else ""
        joints += (
            f'<joint name="{jname}" type="{jtype}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{vec()}" rpy="{vec(2.0)}"/><axis xyz="{" ".join(f"{v:.17g}" for v in axis)}"/>'
            f"{limit}</joint>"
        )
    return f'<robot name="tree">{links}{joints}</robot>'


def test_branched_tree_vs_pinocchio():
    pin = pytest.importorskip("pinocchio", reason="Pinocchio cross-check: install pbctune[robots]")
    urdf = _random_tree_urdf()
    system = from_urdf(urdf, gravity=(0.3, -1.0, -9.0))
    assert system.params["joint_names"] == ["a", "b", "e", "d", "f"]  # depth-first, document order
    model = pin.buildModelFromXML(urdf)
    model.gravity.linear = np.array([0.3, -1.0, -9.0])
    data = model.createData()
    joints = [model.joints[model.getJointId(j)] for j in system.params["joint_names"]]
    perm = [jm.idx_v for jm in joints]  # our coordinate k is Pinocchio's velocity index perm[k]
    rng = np.random.default_rng(7)
    Q = rng.uniform(-1.5, 1.5, size=(100, system.n))
    Ms, _, gs = (np.asarray(x) for x in _batch(system)(jnp.asarray(Q)))
    for q, Mq, gq in zip(Q, Ms, gs):
        qp = np.empty(model.nq)
        for jm, qk in zip(joints, q):
            qp[jm.idx_q : jm.idx_q + jm.nq] = [np.cos(qk), np.sin(qk)] if jm.nq == 2 else [qk]  # continuous: (cos, sin)
        Mp = pin.crba(model, data, qp)
        Mp = (np.triu(Mp) + np.triu(Mp, 1).T)[np.ix_(perm, perm)]
        gp = pin.computeGeneralizedGravity(model, data, qp)[perm]
        assert _rel(Mq, Mp) < 1e-10 and _rel(gq, gp) < 1e-10
