"""Model recipes: how a worker rebuilds the system of a configuration (builder and keyword parameters).

Workers receive a recipe, not a system: a system's ``M`` and ``U`` closures
are the static part of every compiled program, so a worker builds each
distinct system once (`build_system`, cached per process) and every batch of
that model reuses its compiled programs.
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass
from typing import Callable, Union

from .._errors import InputError, ModelError
from .._loop._uncertain import builder_keywords

__all__ = ["ModelRecipe", "recipe", "build_system"]

#: Built-in builders by name (PID-PBC models of `pbctune.models`).
_BUILDERS = ("pera", "pendulum", "pelican")
_ROBOTS = ("panda", "ur5")
#: The builder keywords of URDF arms a sweep may vary (`pbctune.models.from_urdf`), besides the links'
#: inertial parameters ``LINK.KIND``.
_URDF_VARYING = ("payload",)
#: Fixed keywords of URDF arms that are not numbers (held in `ModelRecipe.options`).
_URDF_OPTIONS = ("locked_joints", "gravity", "damping", "payload_link", "payload_offset")


@dataclass(frozen=True)
class ModelRecipe:
    """A model builder and its fixed keyword parameters.

    Attributes
    ----------
    name : str
        ``"pera"``, ``"pendulum"``, ``"pelican"``, ``"panda"``, ``"ur5"``, ``"robot:NAME"`` (a robot of
        example-robot-data), ``"urdf:/path/to/file.urdf"``, or a factory ``"module:function"`` /
        ``"/path/to/file.py:function"``.
    params : tuple of (str, float)
        Fixed numeric builder keywords (sorted).
    varying : tuple of str
        The builder keywords a sweep may vary.
    options : str
        JSON of the fixed keywords that are not numbers (a URDF arm's ``locked_joints``, ``gravity``,
        ``damping``, ``payload_link``, ``payload_offset``).
    """

    name: str
    params: tuple
    varying: tuple
    options: str = "{}"

    def builder(self) -> Callable:
        return _resolve(self.name)[0]

    def describe(self) -> dict:
        out = {"model": self.name, "parameters": dict(self.params)}
        options = json.loads(self.options)
        if options:
            out["model_options"] = options
        return out


def _link_keywords(kw: dict) -> dict:
    """The flat keywords of a URDF recipe with the link parameters (``LINK.KIND``) as ``link_parameters``."""
    links = {k: v for k, v in kw.items() if "." in k}
    out = {k: v for k, v in kw.items() if "." not in k}
    if links:
        out["link_parameters"] = links
    return out


def _robot_builder(name: str, **kw):
    """`pbctune.models.robot` (module level, so a worker can rebuild it)."""
    from .. import models

    return models.robot(name, **_link_keywords(kw))


def _urdf_builder(path: str, **kw):
    """`pbctune.models.from_urdf` of a file (module level, so a worker can rebuild it)."""
    from .. import models

    return models.from_urdf(path, **_link_keywords(kw))


def _urdf_varying(path: str) -> tuple:
    """``payload``, the inertial parameters ``LINK.KIND`` of every link and ``JOINT.damping`` of every movable joint."""
    from ..models._urdf_params import LINK_KINDS
    from ..models._urdf_parse import _read_xml

    root, _ = _read_xml(path)
    links = [el.get("name") for el in root.findall("link") if el.get("name")]
    joints = [
        el.get("name") for el in root.findall("joint") if el.get("type") in ("revolute", "continuous", "prismatic")
    ]
    return (
        _URDF_VARYING
        + tuple(f"{link}.{kind}" for link in links for kind in LINK_KINDS)
        + tuple(f"{j}.damping" for j in joints if j)
    )


@functools.lru_cache(maxsize=16)
def _factory(name: str) -> Callable:
    """A user's builder, loaded once per process (a file is executed once, so its functions keep their identity
    and every parameter point shares their compiled programs)."""
    from .._util._factory import load_factory

    try:
        return load_factory(name)
    except ModelError as exc:
        raise InputError(f"model {name!r}: {exc}") from exc


def _resolve(name: str):
    """``(builder, varying keywords)`` of a model name."""
    from .. import models

    if name in _BUILDERS:
        fn = getattr(models, name)
        kws = tuple(k for k in builder_keywords(fn) if k != "damping")
        if name == "pelican":
            from ..models._classic import PELICAN_DEFAULTS

            kws = tuple(k for k, v in PELICAN_DEFAULTS.items() if isinstance(v, (int, float)))
        return fn, kws
    if name in _ROBOTS or name.startswith("robot:"):
        robot = name.removeprefix("robot:")
        try:
            varying = _urdf_varying(models.robot_urdf_path(robot))
        except (ModelError, ImportError):  # the builder reports the missing robot (or package) when it is used
            varying = _URDF_VARYING
        return functools.partial(_robot_builder, robot), varying
    if name.startswith("urdf:"):
        path = name[len("urdf:") :]
        if not os.path.isfile(path):
            raise InputError(f"model {name!r}: the URDF file {path!r} does not exist on this machine.")
        return functools.partial(_urdf_builder, path), _urdf_varying(path)
    if ":" in name:
        fn = _factory(name)
        return fn, builder_keywords(fn)
    raise InputError(
        f"model {name!r} is not one a sweep can build: give one of {', '.join(_BUILDERS + _ROBOTS)}, robot:NAME, "
        "urdf:/path/file.urdf or 'module:function' / '/path/file.py:function' (a builder returning a "
        "MechanicalSystem, importable on every worker)."
    )


def recipe(model: Union[str, Callable], params=None) -> ModelRecipe:
    """The recipe of a model given by name or by builder function, with fixed ``params``.

    Numeric ``params`` are builder keywords a sweep may also vary; a URDF arm's other keywords
    (``locked_joints``, ``gravity``, ``damping``, ``payload_link``, ``payload_offset``) may be given
    too and are passed unchanged.

    Raises
    ------
    InputError
        Unknown model, a builder that workers cannot import (a lambda or a local function),
        or fixed parameters the builder does not take.
    """
    if callable(model) and not isinstance(model, str):
        mod, qual = getattr(model, "__module__", None), getattr(model, "__qualname__", "")
        if not mod or "<" in qual or "." in qual:
            raise InputError(
                f"model {model!r}: a sweep needs a module-level builder function that every worker can import "
                "(not a lambda or a nested function); or a built-in name such as 'pera'."
            )
        name = f"{mod}:{qual}"
        if mod == "pbctune.models._classic" and qual in _BUILDERS:
            name = qual
    elif isinstance(model, str):
        name = model.strip()
        if ":" not in name or name.lower().startswith("robot:"):
            name = name.lower()
        elif name.startswith("urdf:"):
            name = "urdf:" + os.path.abspath(name[len("urdf:") :])
    else:
        raise InputError(f"model must be a name such as 'pera' or a builder function; got {type(model).__name__}.")
    _, varying = _resolve(name)
    urdf = name in _ROBOTS or name.startswith(("robot:", "urdf:"))
    fixed, options = {}, {}
    for k, v in dict(params or {}).items():
        if urdf and k in _URDF_OPTIONS:
            options[k] = _plain_option(k, v)
            continue
        if k not in varying:
            from ._spec import describe_parameters

            accepted = list(varying) + (list(_URDF_OPTIONS) if urdf else [])
            raise InputError(
                f"model parameter {k!r}: the {name} builder takes {describe_parameters(accepted) or 'no parameters'}."
            )
        try:
            fixed[k] = float(v)
        except (TypeError, ValueError) as exc:
            raise InputError(f"model parameter {k}={v!r}: expected a number.") from exc
    return ModelRecipe(name, tuple(sorted(fixed.items())), tuple(varying), json.dumps(options, sort_keys=True))


def _plain_option(key: str, value):
    """A URDF keyword as plain JSON (``gravity`` and ``payload_offset`` as lists of floats)."""
    if key in ("gravity", "payload_offset"):
        try:
            return [float(v) for v in value]
        except (TypeError, ValueError) as exc:
            raise InputError(f"model option {key}={value!r}: expected 3 numbers.") from exc
    if key == "locked_joints":
        try:
            return {str(k): float(v) for k, v in dict(value).items()}
        except (TypeError, ValueError) as exc:
            raise InputError(f"model option locked_joints={value!r}: expected joint names mapped to numbers.") from exc
    if key == "damping":
        return bool(value)
    return None if value is None else str(value)


@functools.lru_cache(maxsize=32)
def _build_cached(name: str, params_json: str, options_json: str):
    fn, _ = _resolve(name)
    return fn(**json.loads(options_json), **json.loads(params_json))


def build_system(rec: ModelRecipe, overrides: dict | None = None):
    """The system of a recipe with some parameters overridden (one object per distinct set, per process)."""
    p = dict(rec.params)
    p.update({k: float(v) for k, v in (overrides or {}).items()})
    return _build_cached(rec.name, json.dumps(p, sort_keys=True), rec.options)
