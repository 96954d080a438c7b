"""Model recipes: how a worker rebuilds the system of a configuration (builder and keyword parameters).

Workers receive a recipe, not a system: a system's ``M`` and ``U`` closures
are the static part of every compiled program, so a worker builds each
distinct system once (`build_system`, cached per process) and every batch of
that model reuses its compiled programs.
"""

from __future__ import annotations

import functools
import inspect
import json
from dataclasses import dataclass
from typing import Callable, Union

from .._errors import InputError

__all__ = ["ModelRecipe", "recipe", "build_system"]

#: Built-in builders by name (PID-PBC models of `pbctune.models`).
_BUILDERS = ("pera", "pendulum", "pelican")
_ROBOTS = ("panda", "ur5")


@dataclass(frozen=True)
class ModelRecipe:
    """A model builder and its fixed keyword parameters.

    Attributes
    ----------
    name : str
        ``"pera"``, ``"pendulum"``, ``"pelican"``, ``"panda"``, ``"ur5"`` or ``"module:function"``.
    params : tuple of (str, float)
        Fixed builder keywords (sorted).
    varying : tuple of str
        The builder keywords a sweep may vary.
    """

    name: str
    params: tuple
    varying: tuple

    def builder(self) -> Callable:
        return _resolve(self.name)[0]

    def describe(self) -> dict:
        return {"model": self.name, "parameters": dict(self.params)}


def _resolve(name: str):
    """``(builder, varying keywords)`` of a model name."""
    from .. import models

    if name in _BUILDERS:
        fn = getattr(models, name)
        sig = inspect.signature(fn)
        kws = tuple(
            p.name
            for p in sig.parameters.values()
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name != "damping"
        )
        if name == "pelican":
            from ..models._classic import PELICAN_DEFAULTS

            kws = tuple(k for k, v in PELICAN_DEFAULTS.items() if isinstance(v, (int, float)))
        return fn, kws
    if name in _ROBOTS:
        return functools.partial(models.robot, name), ()
    if ":" in name:
        import importlib

        mod, _, attr = name.partition(":")
        try:
            fn = getattr(importlib.import_module(mod), attr)
        except (ImportError, AttributeError) as exc:
            raise InputError(f"model {name!r}: cannot import {attr} from {mod} ({exc}).") from exc
        sig = inspect.signature(fn)
        kws = tuple(p.name for p in sig.parameters.values() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY))
        return fn, kws
    raise InputError(
        f"model {name!r} is not one a sweep can build: give one of {', '.join(_BUILDERS + _ROBOTS)} or "
        "'module:function' (a builder returning a MechanicalSystem, importable on every worker)."
    )


def recipe(model: Union[str, Callable], params=None) -> ModelRecipe:
    """The recipe of a model given by name or by builder function, with fixed ``params``.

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
        name = model.strip().lower() if ":" not in model else model.strip()
    else:
        raise InputError(f"model must be a name such as 'pera' or a builder function; got {type(model).__name__}.")
    _, varying = _resolve(name)
    fixed = {}
    for k, v in dict(params or {}).items():
        if k not in varying:
            raise InputError(
                f"model parameter {k!r}: the {name} builder takes {', '.join(varying) or 'no parameters'}."
            )
        try:
            fixed[k] = float(v)
        except (TypeError, ValueError) as exc:
            raise InputError(f"model parameter {k}={v!r}: expected a number.") from exc
    return ModelRecipe(name, tuple(sorted(fixed.items())), tuple(varying))


@functools.lru_cache(maxsize=32)
def _build_cached(name: str, params_json: str):
    fn, _ = _resolve(name)
    return fn(**json.loads(params_json))


def build_system(rec: ModelRecipe, overrides: dict | None = None):
    """The system of a recipe with some parameters overridden (one object per distinct set, per process)."""
    p = dict(rec.params)
    p.update({k: float(v) for k, v in (overrides or {}).items()})
    return _build_cached(rec.name, json.dumps(p, sort_keys=True))
