"""Command line: parameter ranges (``--inertia 0.015:0.06,0.016,0.003:0.012``, ``--param m2=0.8:1.5``).

A range ``lo:hi`` makes the parameter uncertain: the plant may have any value in it, the controller is
designed with the nominal value (the model's default when it lies in the range, else the range's
midpoint), and ``pbctune certify`` gives the robust certificate (`pbctune._certify._robust`).
"""

from __future__ import annotations

import math

from .._errors import InputError, OptionError

__all__ = ["RANGE_MODELS", "parse_entry", "parameter_ranges", "nominal_value"]

#: Built-in models whose parameters take ranges, with their builder's name in `pbctune.models`.
RANGE_MODELS = {"pera": "pera", "pendulum": "pendulum", "pelican": "pelican"}

#: PERA's --inertia entries, in order.
INERTIA_NAMES = ("I1", "I2", "I3")


def parse_entry(text: str, what: str):
    """``"0.02"`` -> ``0.02``; ``"0.02:0.05"`` -> ``(0.02, 0.05)``; anything else: `InputError` naming ``what``."""
    parts = str(text).strip().split(":")
    if len(parts) > 2 or not all(p.strip() for p in parts):
        raise InputError(f"{what}: {text!r} is neither a number nor a range lo:hi (e.g. 0.02:0.05).")
    try:
        vals = [float(p) for p in parts]
    except ValueError as exc:
        raise InputError(f"{what}: {text!r} is neither a number nor a range lo:hi (e.g. 0.02:0.05).") from exc
    if not all(math.isfinite(v) for v in vals):
        raise InputError(f"{what}: {text!r} must be finite.")
    if len(vals) == 1:
        return vals[0]
    if vals[0] > vals[1]:
        raise InputError(f"{what}: the range {text!r} has lo > hi; write it as lo:hi.")
    if vals[0] == vals[1]:
        raise InputError(f"{what}: the range {text!r} has lo = hi; give the single value {parts[0].strip()} instead.")
    return (vals[0], vals[1])


def nominal_value(default: float, lo: float, hi: float) -> float:
    """The controller's value of an uncertain parameter: the model's default if in ``[lo, hi]``, else the midpoint."""
    return float(default) if lo <= default <= hi else 0.5 * (lo + hi)


def parameter_ranges(args, model_name: str, source: str, urdf: bool = False) -> dict:
    """The ranges given by ``--inertia`` (PERA) and ``--param NAME=lo:hi``, by builder keyword.

    Fixed values given with ``--param NAME=V`` are returned as plain floats. For URDF arms
    (``urdf``) the names are link parameters ``LINK.KIND`` (`pbctune.models.from_urdf`). Raises
    `OptionError` for a model that takes no ranges and `InputError` for malformed entries or
    repeated names.
    """
    out: dict = {}
    inertia = getattr(args, "inertia", None)
    if model_name == "pera" and source == "built-in" and inertia is not None:
        items = [s for s in str(inertia).split(",")]
        if len(items) != 3:
            raise InputError(f"--inertia: expected 3 entries I1,I2,I3 (numbers or ranges lo:hi); got {inertia!r}.")
        for name, item in zip(INERTIA_NAMES, items):
            v = parse_entry(item, f"--inertia {name}")
            if isinstance(v, tuple) and v[0] <= 0:
                raise InputError(f"--inertia {name}: the range {item!r} must be positive (inertias are > 0).")
            out[name] = v
    for entry in getattr(args, "param", None) or []:
        if "=" not in entry:
            raise InputError(f"--param {entry!r}: expected NAME=lo:hi or NAME=value (e.g. --param m2=0.8:1.5).")
        name, _, value = entry.partition("=")
        name = name.strip()
        if urdf:
            if "." not in name:
                raise InputError(
                    f"--param {name}: a URDF arm's parameters are link inertials LINK.KIND, KIND one of "
                    "mass, com_x, com_y, com_z, ixx, iyy, izz, ixy, ixz, iyz (e.g. --param panda_link3.mass=2.5:3.5), "
                    "or a joint's viscous damping JOINT.damping; a payload is --payload KG or lo:hi."
                )
        elif source != "built-in" or model_name not in RANGE_MODELS:
            raise OptionError(
                f"--param applies to the built-in models {', '.join(RANGE_MODELS)} and to URDF arms (link "
                f"inertials LINK.KIND); got --model {model_name} ({source}). Build other models with their "
                "parameters in a factory (--model file.py:f)."
            )
        if name in out:
            raise InputError(f"--param {name}: given twice (or also by --inertia).")
        out[name] = parse_entry(value, f"--param {name}")
    return out


def check_builder_keywords(ranges: dict, builder, model_name: str) -> None:
    """Refuse a parameter that the model's builder does not take, naming those it does."""
    from .._loop._uncertain import builder_keywords

    keys = [k for k in builder_keywords(builder) if k != "damping"]
    bad = [k for k in ranges if k not in keys]
    if bad:
        raise InputError(f"--param {bad[0]}: model {model_name!r} has the parameters {', '.join(keys)}.")
