"""Which model options apply to which model: an option the model would ignore is an error (issue 11).

Kept apart from the parser (`pbctune.cli._options`) and the model sources (`pbctune.cli._registry`,
`pbctune.cli._model_source`) so that the registry can call `check_model_options` without an import cycle.
"""

from __future__ import annotations

from .._errors import OptionError

__all__ = ["MODEL_OPTION_FLAGS", "MODEL_OPTIONS", "CONTROLLER_OPTIONS", "applicable_options", "check_model_options"]

#: The model options of `add_model_arguments` (dest -> flag) whose use depends on the model.
MODEL_OPTION_FLAGS = {
    "q_star": "--q-star",
    "inertia": "--inertia",
    "kp": "--kp",
    "ki": "--ki",
    "kd": "--kd",
    "gravity_compensation": "--gravity-compensation/--no-gravity-compensation",
    "kv": "--kv",
    "damping": "--damping",
    "param": "--param",
    "payload": "--payload",
    "payload_link": "--payload-link",
}
_PID = ("q_star", "kp", "ki", "kd", "gravity_compensation")
_IDA = ("kv", "damping")
#: Which of `MODEL_OPTION_FLAGS` each built-in model honours. The IDA-PBC designs of iwp and
#: ball_and_beam hold q* = (0, 0) only (Ortega et al. 2002), so --q-star does not apply to them.
MODEL_OPTIONS = {
    "pera": _PID + ("inertia", "param"),
    "pendulum": _PID + ("param",),
    "pelican": _PID + ("param",),
    "panda": _PID + ("payload", "payload_link", "param"),
    "ur5": _PID + ("payload", "payload_link", "param"),
    "iwp": _IDA,
    "ball_and_beam": _IDA,
}
#: Models from other sources (--urdf, robot:NAME, file.py:factory), by controller.
CONTROLLER_OPTIONS = {"pid": _PID, "ida": _IDA}


def applicable_options(spec) -> tuple:
    """The dests of `MODEL_OPTION_FLAGS` that model ``spec`` (a `ModelSpec`) honours."""
    if getattr(spec, "source", "built-in") == "built-in" and spec.name in MODEL_OPTIONS:
        return MODEL_OPTIONS[spec.name]
    base = CONTROLLER_OPTIONS.get(spec.controller, _PID)
    if getattr(spec, "urdf", None) is not None:  # --urdf FILE, robot:NAME: a payload, link parameters
        return base + ("payload", "payload_link", "param")
    return base


def check_model_options(args, spec) -> None:
    """Refuse model options that model ``spec`` would ignore (`OptionError` naming those that apply)."""
    ok = applicable_options(spec)
    given = [k for k in MODEL_OPTION_FLAGS if getattr(args, k, None) is not None and k not in ok]
    if not given:
        return
    flags = ", ".join(MODEL_OPTION_FLAGS[k] for k in given)
    valid = ", ".join(MODEL_OPTION_FLAGS[k] for k in ok if hasattr(args, k)) or "none"
    why = ""
    if "q_star" in given and spec.controller == "ida":
        why = f" (its IDA-PBC design holds q* = {list(spec.q_star or [])} only)"
    raise OptionError(
        f"{flags} {'does' if len(given) == 1 else 'do'} not apply to model {spec.name!r}{why}: it would be "
        f"ignored. The model options that apply to {spec.name!r} are: {valid}."
    )
