"""Fixed-base robots (Franka Panda, UR5, UR10, xArm7, Kinova, ...) from the URDFs of ``example-robot-data``.

The URDF files are read offline from the ``example-robot-data`` package
(installed with ``pip install "pbctune[robots]"``) and turned into a
`MechanicalSystem` by `from_urdf`; Pinocchio is only needed for
`pinocchio_model`, the reference used to validate the JAX model.

Two robots are curated (``panda``, ``ur5``: hand-picked locks and display
names); every other fixed-base robot of the installed ``example-robot-data``
(its loaders with ``free_flyer = False``) is discovered by `robot_names`.
Discovered robots get *default locks* by a documented rule
(`default_locks`): mimic (coupled) joints and the joints they mimic, and
joints that move no mass (massless finger links), are held at 0 (clipped into
their limits). Robots whose URDF cannot be modelled (for instance an inertia
tensor that is not positive semidefinite) are reported by `robot_names` with
the reason, not silently dropped.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .._errors import InputError, ModelError
from .._loop._system import MechanicalSystem
from ._urdf import _system_from_urdf

__all__ = ["robot", "pinocchio_model", "robot_urdf_path", "robot_names", "robot_info", "default_locks", "ROBOT_NAMES"]

_INSTALL = 'pip install "pbctune[robots]"'


@dataclass(frozen=True)
class _Spec:
    package: str  # folder under example-robot-data's robots/
    subpath: str  # folder of the URDF inside it
    urdf: str
    locked: Optional[tuple]  # ((joint, value), ...) held fixed; None: the URDF's default locks
    display: str


_ROBOTS = {
    "panda": _Spec(
        "panda_description",
        "urdf",
        "panda.urdf",
        (("panda_finger_joint1", 0.0), ("panda_finger_joint2", 0.0)),
        "Franka Emika Panda (arm, fingers locked)",
    ),
    "ur5": _Spec("ur_description", "urdf", "ur5_robot.urdf", (), "Universal Robots UR5"),
}

#: The curated robots (always known, even without example-robot-data); `robot_names` lists all of them.
ROBOT_NAMES = tuple(_ROBOTS)

_DISCOVERED: Optional[dict] = None


def _discover() -> dict:
    """Fixed-base robots of the installed example-robot-data: ``{name: _Spec}`` (locks not yet derived).

    Empty when example-robot-data (whose loader needs Pinocchio) is not importable.
    """
    global _DISCOVERED
    if _DISCOVERED is None:
        found = {}
        try:
            from example_robot_data.robots_loader import ROBOTS
        except ImportError:
            ROBOTS = {}
        for key, loader in ROBOTS.items():
            if getattr(loader, "free_flyer", True) or not getattr(loader, "urdf_filename", ""):
                continue
            found[str(key).lower()] = _Spec(
                loader.path, loader.urdf_subpath, loader.urdf_filename, None, f"{key} (example-robot-data)"
            )
        _DISCOVERED = found
    return _DISCOVERED


def _spec(name: str) -> _Spec:
    key = str(name).lower()
    if key in _ROBOTS:
        return _ROBOTS[key]
    found = _discover()
    if key not in found:
        known = sorted(set(_ROBOTS) | set(found))
        raise ModelError(
            f"unknown robot {name!r}; available robots are {known}"
            + ("" if found else f" (install {_INSTALL} for every fixed-base robot of example-robot-data)")
            + ". For another robot, give its URDF file (from_urdf, or --urdf FILE on the command line)."
        )
    return found[key]


def default_locks(path_or_string) -> dict:
    """The joints a discovered robot holds fixed by default, with their values.

    The rule: every mimic joint, and the joint it mimics, and every movable
    joint whose child subtree has no mass (massless finger or tool links,
    which would make ``M(q)`` singular), locked at 0 clipped into the joint's
    limits.

    Parameters
    ----------
    path_or_string : str or os.PathLike
        A URDF file or its XML text, as in `from_urdf`.

    Returns
    -------
    dict of str to float
    """
    from ._urdf_parse import _read_xml

    root, _ = _read_xml(path_or_string)
    joints = root.findall("joint")
    mass = {}
    for link in root.findall("link"):
        m = link.find("inertial/mass")
        try:
            mass[link.get("name")] = float(m.get("value", "0")) if m is not None else 0.0
        except ValueError:
            mass[link.get("name")] = 0.0
    children = {}
    for j in joints:
        p, c = j.find("parent"), j.find("child")
        if p is not None and c is not None:
            children.setdefault(p.get("link"), []).append(c.get("link"))

    def subtree_mass(link, seen=()):
        if link in seen:  # a closed loop: from_urdf reports it
            return 0.0
        return mass.get(link, 0.0) + sum(subtree_mass(c, seen + (link,)) for c in children.get(link, []))

    names = set()
    for j in joints:
        if j.get("type") not in ("revolute", "continuous", "prismatic"):
            continue
        mimic = j.find("mimic")
        if mimic is not None:
            names.add(j.get("name"))
            if mimic.get("joint"):
                names.add(mimic.get("joint"))
        c = j.find("child")
        if c is not None and subtree_mass(c.get("link")) <= 0:
            names.add(j.get("name"))
    out = {}
    for j in joints:
        if j.get("name") in names:
            lim = j.find("limit")
            lo = float(lim.get("lower", "-inf")) if lim is not None and j.get("type") != "continuous" else -np.inf
            hi = float(lim.get("upper", "inf")) if lim is not None and j.get("type") != "continuous" else np.inf
            out[j.get("name")] = float(np.clip(0.0, lo, hi)) if lo <= hi else 0.0
    return out


def robot_names(*, check: bool = False) -> dict:
    """Every robot `robot` can build: the curated ones and the installed example-robot-data's fixed-base robots.

    Parameters
    ----------
    check : bool
        Also parse each URDF (with its default locks; no compilation) and
        report the ones that cannot be modelled.

    Returns
    -------
    dict of str to str
        ``{name: description}``; with ``check=True`` a description starting
        with ``"unavailable: "`` gives the reason (e.g. an inertia tensor that
        is not positive semidefinite in the URDF).
    """
    out = {k: v.display for k, v in _ROBOTS.items()}
    for k, v in sorted(_discover().items()):
        out.setdefault(k, v.display)
    if check:
        for k in list(out):
            try:
                out[k] = f"{out[k]}, {robot_info(k)['n']} DoF"
            except (ModelError, ImportError) as exc:
                out[k] = f"unavailable: {exc}"
    return out


def robot_info(name: str) -> dict:
    """What `robot` would build, from the URDF alone (parsed, nothing compiled).

    Returns
    -------
    dict
        ``n``, ``joint_names``, ``q_lower``, ``q_upper`` (lists, +-inf where
        unlimited), ``locked_joints`` (the default locks) and ``urdf`` (path).

    Raises
    ------
    ModelError
        Unknown name, or a URDF that `from_urdf` cannot model (the reason).
    ImportError
        example-robot-data is not installed.
    """
    from ._urdf_parse import _build_tree, _read_xml

    path = robot_urdf_path(name)
    root, _ = _read_xml(path)
    locks = _locks(name, path)
    tree = _build_tree(root, locks)
    return {
        "n": len(tree.joint_names),
        "joint_names": list(tree.joint_names),
        "q_lower": [float(v) for v in tree.lower],
        "q_upper": [float(v) for v in tree.upper],
        "locked_joints": locks,
        "urdf": path,
    }


def _locks(name: str, path: str) -> dict:
    spec = _spec(name)
    return dict(spec.locked) if spec.locked is not None else default_locks(path)


def _robots_dir(relpath: str) -> str:
    """Folder of example-robot-data's ``robots`` tree that contains ``relpath``."""
    # 1. through the package's own locator (imports pinocchio, which the extra installs)
    try:
        from example_robot_data.robots_loader import getModelPath
    except ImportError:
        getModelPath = None
    if getModelPath is not None:
        try:
            return getModelPath(relpath)
        except OSError:
            pass
    # 2. the data files of the example-robot-data distribution, without importing anything
    try:
        from importlib import metadata

        files = metadata.files("example-robot-data") or []
    except (metadata.PackageNotFoundError, OSError):  # not installed, or unreadable metadata
        files = []
    for f in files:
        s = str(f).replace("\\", "/")
        if s.endswith("robots/" + relpath):
            full = os.path.abspath(str(f.locate()))
            return full[: -len(relpath)].rstrip("/\\")
    raise ImportError(
        f"the URDF {relpath!r} of the example-robot-data package was not found: the robot models "
        f"need the optional dependencies; install them with {_INSTALL}"
    )


def robot_urdf_path(name: str) -> str:
    """Path of the URDF file used for robot ``name``.

    Parameters
    ----------
    name : str
        A name of `robot_names`.

    Returns
    -------
    str
        Absolute path of the URDF in the installed ``example-robot-data``.

    Raises
    ------
    ModelError
        Unknown robot name.
    ImportError
        ``example-robot-data`` is not installed (``pip install "pbctune[robots]"``).
    """
    spec = _spec(name)
    rel = f"{spec.package}/{spec.subpath}/{spec.urdf}"
    return os.path.normpath(os.path.join(_robots_dir(rel), rel))


def robot(name: str, /, **kw) -> MechanicalSystem:
    """A fully actuated industrial arm as a `MechanicalSystem`.

    Parameters
    ----------
    name : str
        ``"panda"``: Franka Emika Panda, 7 DoF arm; the two finger joints are
        locked (closed, 0 m). ``"ur5"``: Universal Robots UR5, 6 DoF. Any
        other name of `robot_names` (``"ur10"``, ``"xarm7"``, ``"kinova"``,
        ...): that robot of example-robot-data with the locks of
        `default_locks`.
    **kw
        Passed to `from_urdf` (``locked_joints``, ``gravity``, ``name``,
        ``damping``: the URDF joint damping as the natural damping ``D``;
        ``payload``, ``payload_link``, ``payload_offset``: a point-mass payload,
        parametric). ``locked_joints`` is merged with (and overrides) the
        default locks.

    Returns
    -------
    MechanicalSystem
        With ``params`` as described in `from_urdf` (joint names and limits in
        ``params["q_lower"]``, ``params["q_upper"]``) plus ``params["robot"]``.

    Raises
    ------
    ImportError
        The optional dependencies are missing; the message says
        ``pip install "pbctune[robots]"``.
    ModelError
        Unknown robot name, or an invalid ``locked_joints``/``gravity``.
    InputError
        A keyword other than those of `from_urdf` (``locked_joints``, ``gravity``, ``name``, ``damping``,
        ``payload``, ``payload_link``, ``payload_offset``).
    """
    accepted = ("locked_joints", "gravity", "name", "damping", "payload", "payload_link", "payload_offset")
    unknown = set(kw) - set(accepted)
    if unknown:
        raise InputError(
            f"robot() got unexpected keyword arguments {sorted(unknown)}; accepted are {', '.join(accepted)}."
        )
    spec = _spec(name)
    path = robot_urdf_path(name)
    locked = _locks(name, path)
    locked.update(kw.get("locked_joints") or {})
    return _system_from_urdf(
        path,
        locked,
        kw.get("gravity", (0.0, 0.0, -9.81)),
        kw.get("name") or str(name).lower(),
        extra_params={"robot": spec.display},
        damping=bool(kw.get("damping", False)),
        payload=(kw.get("payload"), kw.get("payload_link"), kw.get("payload_offset", (0.0, 0.0, 0.0))),
    )


def pinocchio_model(name: str, locked_joints: Optional[dict] = None):
    """Pinocchio model of robot ``name`` with the same locked joints as `robot`.

    For validation of `robot` (``pinocchio.crba``,
    ``pinocchio.computeGeneralizedGravity``); joint order and gravity
    ``(0, 0, -9.81)`` are the same.

    Parameters
    ----------
    name : str
        A name of `robot_names`.
    locked_joints : dict, optional
        Overrides of the default locks, as in `robot`.

    Returns
    -------
    pinocchio.Model

    Raises
    ------
    ImportError
        Pinocchio or example-robot-data is not installed.
    """
    try:
        import pinocchio as pin
    except ImportError as exc:
        raise ImportError(f"pinocchio_model needs Pinocchio; install it with {_INSTALL}") from exc
    path = robot_urdf_path(name)
    model = pin.buildModelFromUrdf(path)  # pyright: ignore[reportAttributeAccessIssue]  # pinocchio's bindings export it without stubs
    locked = _locks(name, path)
    locked.update(locked_joints or {})
    if not locked:
        return model
    q_ref = pin.neutral(model)  # pyright: ignore[reportAttributeAccessIssue]  # pinocchio's bindings export it without stubs
    ids = []
    for jname, value in locked.items():
        if not model.existJointName(jname):
            raise ModelError(f"locked joint {jname!r} is not a joint of the Pinocchio model of {name!r}.")
        jid = model.getJointId(jname)
        if model.joints[jid].nq != 1:
            raise ModelError(
                f"locked joint {jname!r} has {model.joints[jid].nq} coordinates; only 1-DoF joints can be locked."
            )
        q_ref[model.joints[jid].idx_q] = value
        ids.append(jid)
    return pin.buildReducedModel(model, ids, q_ref)  # pyright: ignore[reportAttributeAccessIssue]  # pinocchio's bindings export it without stubs
