"""Industrial arms (Franka Panda, UR5) from the URDFs of ``example-robot-data``.

The URDF files are read offline from the ``example-robot-data`` package
(installed with ``pip install "pbctune[robots]"``) and turned into a
`MechanicalSystem` by `from_urdf`; Pinocchio is only needed for
`pinocchio_model`, the reference used to validate the JAX model.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Optional

from .._errors import InputError, ModelError
from .._loop._system import MechanicalSystem
from ._urdf import _system_from_urdf

__all__ = ["robot", "pinocchio_model", "robot_urdf_path", "ROBOT_NAMES"]

_INSTALL = 'pip install "pbctune[robots]"'


@dataclass(frozen=True)
class _Spec:
    package: str  # folder under example-robot-data's robots/
    subpath: str  # folder of the URDF inside it
    urdf: str
    locked: tuple  # ((joint, value), ...) held fixed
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

ROBOT_NAMES = tuple(_ROBOTS)


def _spec(name: str) -> _Spec:
    key = str(name).lower()
    if key not in _ROBOTS:
        raise ModelError(
            f"unknown robot {name!r}; available robots are {list(_ROBOTS)}. "
            "For another robot, call from_urdf on its URDF file."
        )
    return _ROBOTS[key]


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
    name : {"panda", "ur5"}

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
    name : {"panda", "ur5"}
        ``"panda"``: Franka Emika Panda, 7 DoF arm; the two finger joints are
        locked (closed, 0 m). ``"ur5"``: Universal Robots UR5, 6 DoF.
    **kw
        Passed to `from_urdf` (``locked_joints``, ``gravity``, ``name``).
        ``locked_joints`` is merged with (and overrides) the default locks.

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
    TypeError
        A keyword other than ``locked_joints``, ``gravity``, ``name``.
    """
    unknown = set(kw) - {"locked_joints", "gravity", "name"}
    if unknown:
        raise InputError(
            f"robot() got unexpected keyword arguments {sorted(unknown)}; accepted are locked_joints, gravity and name."
        )
    spec = _spec(name)
    path = robot_urdf_path(name)
    locked = dict(spec.locked)
    locked.update(kw.get("locked_joints") or {})
    return _system_from_urdf(
        path,
        locked,
        kw.get("gravity", (0.0, 0.0, -9.81)),
        kw.get("name") or str(name).lower(),
        extra_params={"robot": spec.display},
    )


def pinocchio_model(name: str, locked_joints: Optional[dict] = None):
    """Pinocchio model of robot ``name`` with the same locked joints as `robot`.

    For validation of `robot` (``pinocchio.crba``,
    ``pinocchio.computeGeneralizedGravity``); joint order and gravity
    ``(0, 0, -9.81)`` are the same.

    Parameters
    ----------
    name : {"panda", "ur5"}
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
    spec = _spec(name)
    model = pin.buildModelFromUrdf(robot_urdf_path(name))
    locked = dict(spec.locked)
    locked.update(locked_joints or {})
    if not locked:
        return model
    q_ref = pin.neutral(model)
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
    return pin.buildReducedModel(model, ids, q_ref)
