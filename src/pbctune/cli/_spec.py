"""`ModelSpec`: what the command line knows about a model (its builder, defaults and design)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional

__all__ = ["ModelSpec"]


@dataclass
class ModelSpec:
    """A built-in model for the command line.

    Attributes
    ----------
    name : str
    build : callable
        ``build(args) -> MechanicalSystem`` (``args`` the parsed namespace).
    q_star : list of float or None
        Default equilibrium; None: `pbctune.cli._model_source.default_pose` of the built system.
    kp, ki, kd : list of float or None
        Default (diagonal) gains; None: `pbctune.cli._model_source.default_gains`.
    controller : {"pid", "ida"}
        ``"ida"``: the model's own IDA-PBC design (``design(system, args)``).
    gravity_compensation : bool
        Default law (35) instead of (21) (fully actuated robots).
    description : str
    source : {"built-in", "urdf", "robot", "factory"}
        Where the model comes from (``--model NAME``, ``--urdf``, ``--model robot:NAME``, ``--model file.py:f``).
    urdf : callable or None
        URDF arms: ``urdf(args, **kw) -> MechanicalSystem`` with more `pbctune.models.from_urdf`
        keywords (``payload``, ``payload_link``); None for other models.
    """

    name: str
    build: Callable
    q_star: Optional[list]
    kp: Optional[list] = None
    ki: Optional[list] = None
    kd: Optional[list] = None
    controller: str = "pid"
    design: Optional[Callable] = None
    gravity_compensation: bool = False
    description: str = ""
    params: Callable = field(default=lambda: {})
    source: str = "built-in"
    urdf: Optional[Callable] = None
