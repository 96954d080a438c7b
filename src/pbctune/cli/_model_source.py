"""Where a command's model comes from: a built-in name, a URDF file, an example-robot-data robot, or a factory.

``--model`` accepts

* a built-in name (``pera``, ``pelican``, ..., see ``pbctune models``);
* ``robot:NAME``: a fixed-base robot of the installed example-robot-data
  (`pbctune.models.robot`, e.g. ``robot:ur10``, ``robot:xarm7``);
* ``path/to/file.py:factory`` or ``package.module:factory``: a function of no
  arguments that returns a `pbctune.MechanicalSystem` (the contract is in
  ``docs/howto/own-model.md``).

``--urdf FILE`` builds the model from a URDF file (`pbctune.models.from_urdf`);
``--lock NAME=VALUE,...`` holds joints fixed and ``--gravity gx,gy,gz`` sets
gravity for the URDF models (``--urdf`` and ``robot:NAME``).

Defaults for models that are not built in (each one printed in the joint
table of the commands, never silent):

* q*: ``params["q_star"]`` if the model gives one, else `default_pose`: the
  midpoint of each joint's limits, 0 for a joint without two finite limits;
* the law: the gravity-compensated PID-PBC (35) for fully actuated systems,
  (21) otherwise;
* the gains: ``params["kp"]``, ``["ki"]``, ``["kd"]`` if the model gives them,
  else `default_gains`: per joint critically damped at ``omega = 5 rad/s``
  with the joint's own inertia ``M_ii(q*)``: ``K_P = 2 omega M_ii(q*)``,
  ``K_I = omega^2 M_ii(q*)`` (plus ``max(0, -lambda_min(hess U(q*)))`` under
  the law (21), which makes (23) hold), ``K_D = 0``.
"""

from __future__ import annotations

import argparse
import inspect
import os
from typing import Optional

import numpy as np

from .._errors import ModelError, OptionError
from .._tune._defaults import RULE_OMEGA, _midpoints, default_gains, default_pose
from .._util._factory import load_factory, safe_name
from .._util._parse import parse_vector
from ._spec import ModelSpec

__all__ = [
    "add_model_source_arguments",
    "resolve_model",
    "default_pose",
    "default_gains",
    "joint_names",
    "joint_table",
    "parse_locks",
    "load_factory",
    "robot_rows",
    "RULE_OMEGA",
]


_URDF_ONLY = ("lock", "gravity", "urdf_damping")


def _urdf_supports_damping() -> bool:
    from ..models import from_urdf

    return "damping" in inspect.signature(from_urdf).parameters


def add_model_source_arguments(p: argparse.ArgumentParser) -> None:
    """Add ``--model``, ``--urdf``, ``--lock``, ``--gravity`` (and ``--urdf-damping``) to a command's parser."""
    p.add_argument(
        "--model",
        default=None,
        metavar="MODEL",
        help="built-in model name (default pera; see `pbctune models`), robot:NAME (a robot of "
        "example-robot-data), path/to/file.py:factory or package.module:factory (a function returning a "
        "pbctune.MechanicalSystem)",
    )
    p.add_argument("--urdf", metavar="FILE", help="build the model from this URDF file (fixed base)")
    p.add_argument(
        "--lock",
        metavar="NAME=VALUE,...",
        help="URDF models: joints held fixed at these values (rad or m), e.g. finger_joint1=0,finger_joint2=0",
    )
    p.add_argument(
        "--gravity", metavar="GX,GY,GZ", help="URDF models: gravity in the root link frame, m/s^2 (default 0,0,-9.81)"
    )
    if _urdf_supports_damping():
        p.add_argument(
            "--urdf-damping",
            dest="urdf_damping",
            action="store_true",
            default=False,
            help="URDF models: use the URDF's joint <dynamics damping> as the natural damping D "
            "(default: D = 0, as without the flag)",
        )


def parse_locks(text: Optional[str]) -> dict:
    """``"a=0,b=0.5"`` -> ``{"a": 0.0, "b": 0.5}`` (None -> ``{}``).

    Raises
    ------
    OptionError
        An entry that is not ``NAME=NUMBER`` with a finite number, or a name given twice.
    """
    if text is None:
        return {}
    out = {}
    for item in str(text).split(","):
        item = item.strip()
        if not item:
            continue
        name, sep, value = item.partition("=")
        name = name.strip()
        try:
            v = float(value)
        except ValueError:
            v = None
        if not sep or not name or v is None or not np.isfinite(v):
            raise OptionError(
                f"--lock: expected NAME=VALUE entries separated by commas (VALUE a finite number, rad or m), "
                f"got {item!r} in {text!r}; e.g. --lock panda_finger_joint1=0,panda_finger_joint2=0."
            )
        if name in out:
            raise OptionError(f"--lock: joint {name!r} is given twice in {text!r}; give each joint once.")
        out[name] = v
    if not out:
        raise OptionError(f"--lock: no NAME=VALUE entry in {text!r}; e.g. --lock finger_joint=0.")
    return out


def _urdf_kw(args) -> dict:
    kw = {}
    locks = parse_locks(getattr(args, "lock", None))
    if locks:
        kw["locked_joints"] = locks
    g = parse_vector(getattr(args, "gravity", None), 3, "--gravity")
    if g is not None:
        kw["gravity"] = tuple(g)
    if getattr(args, "urdf_damping", False):
        kw["damping"] = True
    return kw


def joint_names(system) -> list:
    """``params["joint_names"]`` of the model, else ``q1..qn``."""
    names = system.params.get("joint_names")
    if isinstance(names, (list, tuple)) and len(names) == system.n:
        return [str(v) for v in names]
    return [f"q{i + 1}" for i in range(system.n)]


def joint_table(cl) -> str:
    """The joints of a closed loop: name, q*, limits and, for PID-PBC, the diagonal gains."""
    system = cl.system
    names = joint_names(system)
    qs = np.asarray(cl.q_star, dtype=float)
    lo = system.params.get("q_lower") or [None] * system.n
    hi = system.params.get("q_upper") or [None] * system.n
    ctrl = cl.controller
    gains = {}
    if system.m == system.n:
        for key in ("KP", "KI", "KD"):
            if hasattr(ctrl, key):
                gains[key] = np.diag(np.asarray(getattr(ctrl, key)))
    w = max(5, max(len(s) for s in names))
    head = f"{'#':>3s} {'joint':{w}s} {'q*':>10s} {'lower':>9s} {'upper':>9s}" + "".join(
        f" {k.replace('K', 'K_'):>10s}" for k in gains
    )
    lines = [head]

    def num(v):
        return "" if v is None or not np.isfinite(v) else f"{v:.4g}"

    for i, nm in enumerate(names):
        row = f"{i + 1:3d} {nm:{w}s} {qs[i]:10.5g} {num(lo[i]):>9s} {num(hi[i]):>9s}"
        row += "".join(f" {g[i]:10.4g}" for g in gains.values())
        lines.append(row)
    return "\n".join(lines)


def robot_rows(check: bool = True) -> list:
    """The entries of ``pbctune models`` for the robots reachable as ``--model robot:NAME``.

    With ``check`` each URDF is parsed (no compilation): ``n``, the joint
    names, the default q* of `default_pose`, or why the robot is unavailable.
    """
    from ..models._robots import robot_info, robot_names

    try:
        names = robot_names()
    except ImportError:  # pragma: no cover - example-robot-data's loader failed to import
        return []
    rows = []
    for name, desc in names.items():
        entry = {
            "name": f"robot:{name}",
            "description": desc,
            "controller": "pid",
            "q_star": "midpoint of the joint limits",
            "kp": f"2 w M_ii(q*), w = {RULE_OMEGA:g}",
            "ki": f"w^2 M_ii(q*), w = {RULE_OMEGA:g}",
            "kd": 0.0,
            "law": "(35) gravity-compensated",
        }
        if check:
            try:
                info = robot_info(name)
            except (ModelError, ImportError) as exc:
                entry["parameters"] = f"unavailable: {exc}"
                rows.append(entry)
                continue
            lo, hi = np.array(info["q_lower"]), np.array(info["q_upper"])
            entry["q_star"] = [round(float(v), 6) for v in _midpoints(lo, hi)]
            entry["n"] = info["n"]
            entry["parameters"] = {"joint_names": info["joint_names"], "locked_joints": info["locked_joints"]}
        rows.append(entry)
    return rows


# ---------------------------------------------------------------------------------------------- factories
def _call_factory(text: str):
    from .._loop._system import MechanicalSystem

    fn = load_factory(text)
    try:
        system = fn()
    except ModelError as exc:
        raise ModelError(f"--model {text!r}: the factory's system is invalid: {exc}") from exc
    except Exception as exc:  # noqa: BLE001 - user code may raise anything
        raise ModelError(
            f"--model {text!r}: calling the factory failed ({type(exc).__name__}: {exc}). The factory is called "
            "with no arguments and must return a pbctune.MechanicalSystem."
        ) from exc
    if not isinstance(system, MechanicalSystem):
        raise ModelError(
            f"--model {text!r}: the factory returned a {type(system).__name__}, not a pbctune.MechanicalSystem; "
            "return pbctune.MechanicalSystem(M, U, n, ...)."
        )
    return system


# ---------------------------------------------------------------------------------------------- resolution
def _rule_spec(name, build, description, source, urdf=None) -> ModelSpec:
    return ModelSpec(name, build, None, description=description, source=source, urdf=urdf)


def resolve_model(args, builtins: dict) -> ModelSpec:
    """The `ModelSpec` of the parsed options (``--model``, ``--urdf``, ...); ``builtins``: name -> `ModelSpec`.

    Raises
    ------
    OptionError
        ``--model`` and ``--urdf`` together; an unknown built-in name; a URDF
        option (``--lock``, ``--gravity``, ``--urdf-damping``) on a model that
        is not a URDF.
    ModelError
        An invalid factory (see `load_factory`).
    """
    model = getattr(args, "model", None)
    urdf = getattr(args, "urdf", None)
    if urdf is not None and model is not None:
        raise OptionError(
            f"--model {model!r} and --urdf {urdf!r} both name a model; give one of them "
            "(use --lock and --gravity to adapt the URDF)."
        )
    if urdf is not None:
        from ..models import from_urdf

        def build_urdf(a, _p=urdf, **kw):
            return from_urdf(_p, **_urdf_kw(a), **kw)

        stem = os.path.splitext(os.path.basename(str(urdf)))[0]
        return _rule_spec("urdf_" + safe_name(stem), build_urdf, f"URDF {urdf}", "urdf", urdf=build_urdf)
    model = "pera" if model is None else str(model)
    if model.startswith("robot:"):
        name = model[len("robot:") :]
        from ..models import robot

        def build(a, _n=name, **kw):
            return robot(_n, **_urdf_kw(a), **kw)

        return _rule_spec("robot_" + safe_name(name), build, f"{name} from example-robot-data", "robot", urdf=build)
    used = [k for k in _URDF_ONLY if getattr(args, k, None) not in (None, False)]
    if used:
        opts = ", ".join("--" + k.replace("_", "-") for k in used)
        raise OptionError(
            f"{opts} apply to URDF models only (--urdf FILE or --model robot:NAME); model {model!r} is not one."
        )
    if model in builtins:
        return builtins[model]
    if ":" in model:
        return _rule_spec(
            "factory_" + safe_name(model.rpartition(":")[2]),
            lambda a, _t=model: _call_factory(_t),
            f"factory {model}",
            "factory",
        )
    raise OptionError(
        f"--model {model!r}: not a built-in model (choose from {sorted(builtins)}), robot:NAME, "
        "path/to/file.py:factory or package.module:factory. `pbctune models` lists them."
    )
