"""The command line's registry of built-in models, their default gains and designs."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from .._paper._section5 import PERA_GAIN_SETS, PERA_Q_STAR
from .._util._parse import parse_gain, parse_vector

__all__ = ["ModelSpec", "MODELS", "closed_loop_from_args"]


@dataclass
class ModelSpec:
    """A built-in model for the command line.

    Attributes
    ----------
    name : str
    build : callable
        ``build(args) -> MechanicalSystem`` (``args`` the parsed namespace).
    q_star : list of float
        Default equilibrium.
    kp, ki, kd : list of float
        Default (diagonal) gains.
    controller : {"pid", "ida"}
        ``"ida"``: the model's own IDA-PBC design (``design(system, args)``).
    gravity_compensation : bool
        Default law (35) instead of (21) (fully actuated robots).
    description : str
    """

    name: str
    build: Callable
    q_star: list
    kp: Optional[list] = None
    ki: Optional[list] = None
    kd: Optional[list] = None
    controller: str = "pid"
    design: Optional[Callable] = None
    gravity_compensation: bool = False
    description: str = ""
    params: Callable = field(default=lambda: {})


def _pera(args):
    from ..models import pera

    inertia = parse_vector(getattr(args, "inertia", None), 3, "--inertia")
    if inertia is None:
        return pera()
    return pera(I1=inertia[0], I2=inertia[1], I3=inertia[2])


def _pendulum(args):
    from ..models import pendulum

    return pendulum()


def _pelican(args):
    from ..models import pelican

    return pelican()


def _robot(name):
    def build(args):
        from ..models import robot

        return robot(name)

    return build


def _iwp(args):
    from ..models import inertia_wheel_pendulum

    return inertia_wheel_pendulum(damping=parse_vector(getattr(args, "damping", None), 2, "--damping"))


def _iwp_design(system, args):
    from ..models import iwp_ida_pbc

    kv = getattr(args, "kv", None)
    return iwp_ida_pbc(system, kv=None if kv is None else float(kv))


def _bb(args):
    from ..models import ball_and_beam

    return ball_and_beam(damping=parse_vector(getattr(args, "damping", None), 2, "--damping"))


def _bb_design(system, args):
    from ..models import ball_and_beam_ida_pbc

    kv = getattr(args, "kv", None)
    return ball_and_beam_ida_pbc(system, kv=None if kv is None else float(kv))


MODELS = {
    "pera": ModelSpec(
        "pera",
        _pera,
        PERA_Q_STAR,
        **PERA_GAIN_SETS["S1"],
        description="PERA 3-DoF arm of Section 5 (Philips Experimental Robotic Arm, reduced)",
    ),
    "pendulum": ModelSpec("pendulum", _pendulum, [0.5], kp=[1.0], ki=[10.0], kd=[0.0], description="simple pendulum"),
    "pelican": ModelSpec(
        "pelican",
        _pelican,
        [0.5, 0.5],
        kp=[5.0, 3.0],
        ki=[100.0, 50.0],
        kd=[0.0, 0.0],
        description="2-link planar Pelican arm (Kelly, Santibanez, Loria)",
    ),
    "panda": ModelSpec(
        "panda",
        _robot("panda"),
        [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
        kp=[20.0] * 7,
        ki=[400.0] * 7,
        kd=[0.0] * 7,
        gravity_compensation=True,
        description="Franka Emika Panda, 7 DoF (URDF, needs pbctune[robots])",
    ),
    "ur5": ModelSpec(
        "ur5",
        _robot("ur5"),
        [0.0, -1.571, 1.571, -1.571, -1.571, 0.0],
        kp=[20.0] * 6,
        ki=[400.0] * 6,
        kd=[0.0] * 6,
        gravity_compensation=True,
        description="Universal Robots UR5, 6 DoF (URDF, needs pbctune[robots])",
    ),
    "iwp": ModelSpec(
        "iwp",
        _iwp,
        [0.0, 0.0],
        controller="ida",
        design=_iwp_design,
        description="inertia-wheel pendulum with the IDA-PBC of Ortega et al. 2002",
    ),
    "ball_and_beam": ModelSpec(
        "ball_and_beam",
        _bb,
        [0.0, 0.0],
        controller="ida",
        design=_bb_design,
        description="ball and beam with the IDA-PBC of Ortega et al. 2002",
    ),
}


def closed_loop_from_args(args, *, kp=None, ki=None, kd=None):
    """Build ``(spec, system, closed_loop)`` from parsed options (explicit gains override them)."""
    from .._loop._pid import pid_pbc

    spec = MODELS[args.model]
    system = spec.build(args)
    n = system.n
    q_star = parse_vector(getattr(args, "q_star", None), n, "--q-star") or spec.q_star
    if spec.controller == "ida":
        cl = spec.design(system, args)
        return spec, system, cl
    KP = kp if kp is not None else parse_gain(getattr(args, "kp", None), n, "--kp")
    KI = ki if ki is not None else parse_gain(getattr(args, "ki", None), n, "--ki")
    KD = kd if kd is not None else parse_gain(getattr(args, "kd", None), n, "--kd")
    KP = np.diag(spec.kp) if KP is None else KP
    KI = np.diag(spec.ki) if KI is None else KI
    KD = np.diag(spec.kd) if KD is None else KD
    gc = getattr(args, "gravity_compensation", None)
    gc = spec.gravity_compensation if gc is None else gc
    cl = pid_pbc(system, KP, KI, KD, q_star=q_star, gravity_compensation=gc)
    return spec, system, cl
