"""URDF parsing (standard library XML) into a kinematic tree of bodies; fixed and locked joints merged into their parents."""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import Any, Mapping, Optional, overload

import numpy as np

from .._errors import ModelError

_MOVABLE = ("revolute", "continuous", "prismatic")


_KNOWN = _MOVABLE + ("fixed", "floating", "planar")


@dataclass
class _Link:
    name: str
    mass: float = 0.0
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))  # in link frame
    inertia: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))  # about com, link axes
    has_inertial: bool = False


@dataclass
class _Joint:
    name: str
    type: str
    parent: str
    child: str
    xyz: np.ndarray
    rpy: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float
    effort: float
    velocity: float
    damping: float
    mimic: Optional[str]
    friction: float = 0.0


def _rpy_matrix(rpy) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _skew(v) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _floats(text, n, what) -> np.ndarray:
    try:
        vals = [float(t) for t in str(text).split()]
    except ValueError:
        raise ModelError(f"{what}: cannot read numbers from {text!r}; write {n} space-separated numbers.") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise ModelError(f"{what}: expected {n} finite space-separated numbers, got {text!r}.")
    return np.array(vals)


@overload
def _float_attr(elem, attr, what) -> Optional[float]: ...
@overload
def _float_attr(elem, attr, what, default: float) -> float: ...
def _float_attr(elem, attr, what, default=None) -> Optional[float]:
    text = elem.get(attr) if elem is not None else None
    if text is None:
        return default
    try:
        v = float(text)
    except ValueError:
        raise ModelError(f"{what}: attribute {attr}={text!r} is not a number.") from None
    if math.isnan(v):
        raise ModelError(f"{what}: attribute {attr} is NaN.")
    return v


def _origin(elem, what):
    """``(xyz, rpy)`` of an ``<origin>`` child (zeros if absent)."""
    org = elem.find("origin") if elem is not None else None
    if org is None:
        return np.zeros(3), np.zeros(3)
    return (
        _floats(org.get("xyz", "0 0 0"), 3, f"{what} <origin xyz>"),
        _floats(org.get("rpy", "0 0 0"), 3, f"{what} <origin rpy>"),
    )


def _parse_link(el) -> _Link:
    name = el.get("name")
    if not name:
        raise ModelError("a <link> has no name attribute; every URDF link needs a unique name.")
    link = _Link(name)
    inertial = el.find("inertial")
    if inertial is None:
        return link  # URDF convention: no <inertial> means a massless link
    what = f"link {name!r}"
    mass_el = inertial.find("mass")
    mass = _float_attr(mass_el, "value", f"{what} <mass>")
    if mass is None:
        raise ModelError(
            f"{what}: <inertial> has no <mass value=...>; give the link's mass (kg) or remove "
            "<inertial> to declare it massless."
        )
    if mass < 0 or not math.isfinite(mass):
        raise ModelError(f"{what}: mass {mass} must be finite and >= 0.")
    xyz, rpy = _origin(inertial, f"{what} <inertial>")
    inertia_el = inertial.find("inertia")
    if inertia_el is None:
        if mass > 0:
            raise ModelError(
                f"{what}: <inertial> has a mass but no <inertia ixx=... izz=...>; give the rotational "
                "inertia about the centre of mass (all zeros for a point mass)."
            )
        Ic = np.zeros((3, 3))
    else:
        vals = {}
        for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
            v = _float_attr(inertia_el, key, f"{what} <inertia>")
            if v is None:
                raise ModelError(f"{what}: <inertia> lacks attribute {key}; give all of ixx, ixy, ixz, iyy, iyz, izz.")
            if not math.isfinite(v):
                raise ModelError(f"{what}: <inertia> {key} = {v} is not finite.")
            vals[key] = v
        Ic = np.array(
            [
                [vals["ixx"], vals["ixy"], vals["ixz"]],
                [vals["ixy"], vals["iyy"], vals["iyz"]],
                [vals["ixz"], vals["iyz"], vals["izz"]],
            ]
        )
        lam = np.linalg.eigvalsh(Ic).min()
        if lam < -1e-12 * max(1.0, np.abs(Ic).max()):
            raise ModelError(
                f"{what}: the inertia tensor is not positive semidefinite (smallest eigenvalue "
                f"{lam:.3g}); check the signs of ixy, ixz, iyz."
            )
    R = _rpy_matrix(rpy)
    link.mass = mass
    link.com = xyz
    link.inertia = R @ Ic @ R.T
    link.has_inertial = True
    return link


def _parse_joint(el, links) -> _Joint:
    name = el.get("name")
    if not name:
        raise ModelError("a <joint> has no name attribute; every URDF joint needs a unique name.")
    what = f"joint {name!r}"
    jtype = el.get("type")
    if jtype not in _KNOWN:
        raise ModelError(f"{what} has type {jtype!r}; supported types are revolute, continuous, prismatic and fixed.")
    if jtype == "floating":
        raise ModelError(
            f"{what} is a floating joint: floating-base robots are not supported. Model the robot "
            "with a fixed base (remove the floating joint so its child link becomes the root)."
        )
    if jtype == "planar":
        raise ModelError(
            f"{what} is a planar joint, which is not supported; replace it by two prismatic joints "
            "and one revolute joint in series (with massless intermediate links)."
        )
    ends = {}
    for tag in ("parent", "child"):
        e = el.find(tag)
        lname = e.get("link") if e is not None else None
        if not lname:
            raise ModelError(f"{what} has no <{tag} link=...>; every joint needs a parent and a child link.")
        if lname not in links:
            raise ModelError(f"{what}: {tag} link {lname!r} is not defined; add <link name={lname!r}> or fix the name.")
        ends[tag] = lname
    if ends["parent"] == ends["child"]:
        raise ModelError(f"{what} connects link {ends['parent']!r} to itself; parent and child must differ.")
    xyz, rpy = _origin(el, what)
    axis_el = el.find("axis")
    axis = _floats(axis_el.get("xyz", "1 0 0"), 3, f"{what} <axis>") if axis_el is not None else np.array([1.0, 0, 0])
    if jtype in _MOVABLE:
        nrm = np.linalg.norm(axis)
        if nrm < 1e-12:
            raise ModelError(f'{what} has a zero <axis>; give a nonzero direction, e.g. xyz="0 0 1".')
        axis = axis / nrm
    lim = el.find("limit")
    lower = _float_attr(lim, "lower", f"{what} <limit>", -math.inf)
    upper = _float_attr(lim, "upper", f"{what} <limit>", math.inf)
    if jtype == "continuous":
        lower, upper = -math.inf, math.inf
    if lower > upper:
        raise ModelError(f"{what}: lower limit {lower} exceeds upper limit {upper}; swap them.")
    effort = _float_attr(lim, "effort", f"{what} <limit>", math.inf)
    velocity = _float_attr(lim, "velocity", f"{what} <limit>", math.inf)
    damping = _float_attr(el.find("dynamics"), "damping", f"{what} <dynamics>", 0.0)
    friction = _float_attr(el.find("dynamics"), "friction", f"{what} <dynamics>", 0.0)
    if not (math.isfinite(damping) and damping >= 0) or not (math.isfinite(friction) and friction >= 0):
        raise ModelError(
            f"{what} <dynamics>: damping ({damping}) and friction ({friction}) must be finite and non-negative."
        )
    mimic_el = el.find("mimic")
    mimic = (mimic_el.get("joint") or "?") if mimic_el is not None else None
    return _Joint(
        name,
        jtype,
        ends["parent"],
        ends["child"],
        xyz,
        rpy,
        axis,
        lower,
        upper,
        effort,
        velocity,
        damping,
        mimic,
        friction,
    )


def _read_xml(path_or_string):
    if isinstance(path_or_string, bytes):
        text = path_or_string
    elif isinstance(path_or_string, os.PathLike):
        text = None
        path = os.fspath(path_or_string)
    elif isinstance(path_or_string, str):
        text = path_or_string if path_or_string.lstrip().startswith("<") else None
        path = path_or_string
    else:
        raise ModelError(f"from_urdf expects a file path or a URDF XML string; got {type(path_or_string).__name__}.")
    if text is None:
        if os.path.isdir(path):
            raise ModelError(f"URDF path {path!r} is a folder; give the .urdf file inside it (or the XML text itself).")
        if not os.path.isfile(path):
            raise ModelError(f"URDF file {path!r} does not exist; give an existing path or the XML text itself.")
        with open(path, "rb") as fh:
            raw = fh.read()
        source = path
    else:
        raw = text.encode("utf-8") if isinstance(text, str) else text
        source = "<string>" if isinstance(text, str) else "<bytes>"
    try:
        root = ET.fromstring(raw)
    except ET.ParseError as exc:
        raise ModelError(
            f"malformed URDF XML in {source} ({exc}); fix the XML syntax (e.g. run it through "
            "`check_urdf` or an XML validator)."
        ) from None
    if root.tag != "robot":
        raise ModelError(
            f"the URDF root element is <{root.tag}>, expected <robot>; is this a URDF file "
            "(xacro files must be expanded first)?"
        )
    return root, source


@dataclass
class _Tree:
    """Static description of the fixed-base tree (numpy constants)."""

    robot_name: str
    joint_names: list
    joint_types: list
    parent: list  # parent body index, -1 for the fixed base
    R_fixed: np.ndarray  # (n, 3, 3): parent body frame -> joint frame
    p_fixed: np.ndarray  # (n, 3)
    axis: np.ndarray  # (n, 3) in the joint (= child body) frame, unit
    mass: np.ndarray  # (n,) lumped body masses
    com: np.ndarray  # (n, 3) body centre of mass in the body frame
    inertia: np.ndarray  # (n, 3, 3) about the body com, body axes
    lower: list
    upper: list
    effort: list
    velocity: list
    damping: list
    link_masses: dict
    base_mass: float
    body_links: list  # links lumped into each body
    friction: Optional[list] = None  # URDF <dynamics friction> per movable joint (Coulomb; informational)
    link_frames: Optional[dict] = None  # link name -> (body index or -1 for the base, R, p in the body frame)
    link_inertials: Optional[dict] = None  # link name -> (mass, com in the link frame, inertia about it, link axes)


def _lump(props, body, R, p, link: _Link):
    """Add a link's inertia, placed at ``(R, p)`` in ``body``'s frame, to ``props[body]``."""
    if not link.has_inertial:
        return
    c = p + R @ link.com
    m = link.mass
    acc = props[body]
    acc[0] += m
    acc[1] += m * c
    acc[2] += R @ link.inertia @ R.T + m * (c @ c * np.eye(3) - np.outer(c, c))  # about the body origin


def _build_tree(root_el, locked: Mapping[str, float]) -> _Tree:
    """The kinematic tree of a parsed ``<robot>``: bodies in depth-first order, links lumped, checked."""
    links, joints, parent_joint = _links_and_joints(root_el, locked)
    root = _root_link(links, parent_joint)
    info, props = _walk(root, links, joints, locked)
    n = len(info["joint_names"])
    if n == 0:
        raise ModelError(
            "the URDF has no movable joints (revolute, continuous or prismatic) after locking; "
            "there is nothing to model. Unlock a joint or add one."
        )
    mass, com, inertia = _body_inertias(props, info, n)
    return _Tree(
        robot_name=root_el.get("name") or "robot",
        joint_names=info["joint_names"],
        joint_types=info["joint_types"],
        parent=info["parent"],
        R_fixed=np.array(info["R_fixed"]),
        p_fixed=np.array(info["p_fixed"]),
        axis=np.array(info["axis"]),
        mass=mass,
        com=com,
        inertia=inertia,
        lower=info["lower"],
        upper=info["upper"],
        effort=info["effort"],
        velocity=info["velocity"],
        damping=info["damping"],
        friction=info["friction"],
        link_masses={name: float(link.mass) for name, link in links.items()},
        base_mass=float(props[-1][0]),
        body_links=info["body_links"],
        link_frames=info["link_frames"],
        link_inertials={
            name: (float(link.mass), np.array(link.com, float), np.array(link.inertia, float))
            for name, link in links.items()
        },
    )


def _links_and_joints(root_el, locked: Mapping[str, float]):
    """Parse and check the links and joints: unique names, a tree, lockable locked joints, no mimic."""
    links = {}
    for el in root_el.findall("link"):
        link = _parse_link(el)
        if link.name in links:
            raise ModelError(f"link {link.name!r} is defined twice; link names must be unique.")
        links[link.name] = link
    if not links:
        raise ModelError("the URDF defines no <link>; a robot needs at least one link and one movable joint.")
    joints = {}
    parent_joint = {}
    for el in root_el.findall("joint"):
        j = _parse_joint(el, links)
        if j.name in joints:
            raise ModelError(f"joint {j.name!r} is defined twice; joint names must be unique.")
        if j.child in parent_joint:
            raise ModelError(
                f"link {j.child!r} has two parents (joints {parent_joint[j.child]!r} and {j.name!r}): "
                "closed kinematic loops are not supported. Remove one of the joints (cut the loop) "
                "to obtain a tree."
            )
        joints[j.name] = j
        parent_joint[j.child] = j.name
    for name in locked:
        if name not in joints:
            raise ModelError(
                f"locked_joints names {name!r}, which is not a joint of this URDF; joints are {sorted(joints)}."
            )
        if joints[name].type not in _MOVABLE:
            raise ModelError(
                f"locked_joints names {name!r}, a {joints[name].type} joint; only revolute, continuous "
                "and prismatic joints can be locked."
            )
        if not math.isfinite(float(locked[name])):
            raise ModelError(f"locked_joints[{name!r}] = {locked[name]} must be a finite number.")
    for j in joints.values():
        if j.mimic is not None and j.name not in locked:
            raise ModelError(
                f"joint {j.name!r} mimics joint {j.mimic!r}: mimic (coupled) joints are not supported. "
                f"Lock it, e.g. locked_joints={{{j.name!r}: 0.0}}, or remove the <mimic> tag to make "
                "it an independent joint."
            )
    return links, joints, parent_joint


def _root_link(links, parent_joint) -> str:
    """The one link without a parent joint."""
    roots = [name for name in links if name not in parent_joint]
    if not roots:
        raise ModelError(
            "every link has a parent joint, so the joints form a closed loop; a URDF must be a tree "
            "with one root link. Remove a joint to cut the loop."
        )
    if len(roots) > 1:
        raise ModelError(
            f"the URDF has {len(roots)} root links {roots}: the links are not connected into one tree. "
            "Connect them with joints (or delete unused links)."
        )
    return roots[0]


def _walk(root, links, joints, locked):
    """Depth-first from the root: per movable joint its frame, axis, limits and the mass properties lumped into it."""
    children = {name: [] for name in links}
    for j in joints.values():  # document order
        children[j.parent].append(j)

    # depth-first from the root; bodies are numbered in topological order
    info: dict[str, Any] = dict(
        joint_names=[],
        joint_types=[],
        parent=[],
        R_fixed=[],
        p_fixed=[],
        axis=[],
        lower=[],
        upper=[],
        effort=[],
        velocity=[],
        damping=[],
        friction=[],
        body_links=[],
        link_frames={},
    )
    props = {-1: [0.0, np.zeros(3), np.zeros((3, 3))]}
    visited = set()
    stack = [(root, -1, np.eye(3), np.zeros(3), None)]  # (link, body, R, p, movable joint into link)
    while stack:
        lname, body, R, p, j = stack.pop()
        visited.add(lname)
        if j is not None:  # a new body: (R, p) is the joint frame in the parent body's frame
            k = len(info["joint_names"])
            info["joint_names"].append(j.name)
            info["joint_types"].append(j.type)
            info["parent"].append(body)
            info["R_fixed"].append(R)
            info["p_fixed"].append(p)
            info["axis"].append(j.axis)
            info["lower"].append(j.lower)
            info["upper"].append(j.upper)
            info["effort"].append(j.effort)
            info["velocity"].append(j.velocity)
            info["damping"].append(j.damping)
            info["friction"].append(j.friction)
            info["body_links"].append([])
            props[k] = [0.0, np.zeros(3), np.zeros((3, 3))]
            body, R, p = k, np.eye(3), np.zeros(3)
        _lump(props, body, R, p, links[lname])
        info["link_frames"][lname] = (body, R, p)
        if body >= 0:
            info["body_links"][body].append(lname)
        for j in reversed(children[lname]):  # pushed in reverse: visited in document order
            Rj = R @ _rpy_matrix(j.rpy)
            pj = p + R @ j.xyz
            if j.type in _MOVABLE and j.name not in locked:
                stack.append((j.child, body, Rj, pj, j))
                continue
            if j.type in _MOVABLE:  # locked at a value
                v = float(locked[j.name])
                if j.type == "prismatic":
                    pj = pj + Rj @ (j.axis * v)
                else:
                    K = _skew(j.axis)
                    Rj = Rj @ (np.eye(3) + math.sin(v) * K + (1 - math.cos(v)) * K @ K)
            stack.append((j.child, body, Rj, pj, None))
    if len(visited) != len(links):
        cut = sorted(set(links) - visited)
        raise ModelError(
            f"links {cut} are not reachable from the root link {root!r}: their joints form a "
            "closed loop. A URDF must be a tree; remove a joint to cut the loop."
        )
    return info, props


def _body_inertias(props, info, n):
    """Mass, centre of mass and inertia about it, per body; refuses a joint that moves no mass."""
    mass = np.array([props[k][0] for k in range(n)])
    com = np.zeros((n, 3))
    inertia = np.zeros((n, 3, 3))
    for k in range(n):
        m, h, Io = props[k]
        c = h / m if m > 0 else np.zeros(3)
        com[k] = c
        inertia[k] = Io - m * (c @ c * np.eye(3) - np.outer(c, c))
    # every joint must move some mass (else M(q) is singular)
    sub_mass = mass.copy()
    for k in reversed(range(n)):
        if info["parent"][k] >= 0:
            sub_mass[info["parent"][k]] += sub_mass[k]
    for k in range(n):
        if sub_mass[k] <= 0:
            raise ModelError(
                f"joint {info['joint_names'][k]!r} moves no mass: the links it carries "
                f"({info['body_links'][k]}) have no <inertial> data or zero mass, so M(q) is singular. "
                "Add <inertial> mass and inertia to those links, or lock the joint with locked_joints."
            )
    return mass, com, inertia
