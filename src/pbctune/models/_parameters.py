"""Checks of the physical parameters a model constructor takes (masses, lengths, inertias, damping)."""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from .._errors import InputError, ModelError

__all__ = ["model_parameters"]

_RULES = {">0": "a finite number > 0", ">=0": "a finite number >= 0", "finite": "a finite number"}


def model_parameters(model: str, defaults: Mapping[str, Any], given: Mapping[str, Any], rules: Mapping[str, tuple]):
    """``defaults`` updated by the values ``given`` (``None``: keep the default), each checked.

    Parameters
    ----------
    model : str
        The constructor's name, for the messages.
    defaults, given : mapping
        Parameter names to values.
    rules : mapping
        ``name -> (rule, unit)`` with ``rule`` one of ``">0"`` (masses, lengths, inertias),
        ``">=0"`` (damping, distances that may vanish) or ``"finite"``.

    Raises
    ------
    InputError
        A value that is not a real number (a string, a boolean, a list, None where no default exists).
    ModelError
        A number outside its rule: NaN, inf, a negative mass or damping.
    """
    out = dict(defaults)
    for name, value in given.items():
        if value is None:
            continue
        rule, unit = rules[name]
        want = f"{_RULES[rule]} ({unit})"
        if isinstance(value, (bool, np.bool_, str, bytes)) or np.ndim(value) != 0:
            raise InputError(f"{model}: {name} must be {want}; got {value!r}.")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise InputError(f"{model}: {name} must be {want}; got {value!r}.") from None
        ok = math.isfinite(v) and (rule == "finite" or (v > 0 if rule == ">0" else v >= 0))
        if not ok:
            raise ModelError(f"{model}: {name} must be {want}; got {value!r}. Give a physical value.")
        out[name] = v
    return out
