"""The command line's registry of built-in models, their default gains and designs."""

from __future__ import annotations

import numpy as np

from .._errors import InputError, OptionError
from .._paper._section5 import PERA_GAIN_SETS, PERA_Q_STAR
from .._util._parse import parse_gain, parse_positive, parse_vector
from ._spec import ModelSpec

__all__ = ["ModelSpec", "MODELS", "model_spec", "closed_loop_from_args"]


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


def _robot_urdf(name):
    def build(args, **kw):
        from ..models import robot

        return robot(name, **kw)

    return build


def _iwp(args):
    from ..models import inertia_wheel_pendulum

    damping = parse_vector(getattr(args, "damping", None), 2, "--damping")
    # without natural damping the IDA-PBC loop fails C3 (Section 3.4): the CLI's model has some (`IWP_DAMPING`)
    return inertia_wheel_pendulum(damping=IWP_DAMPING if damping is None else damping)


#: Natural damping (viscous friction b1, b2 in N m s/rad) of the command line's ``iwp``: its certificate needs
#: damping on the unactuated pendulum (C3); ``--damping 0,0`` removes it.
IWP_DAMPING = [0.01, 0.01]


def _iwp_closed_loop(system, args):
    from ..models import iwp_ida_pbc

    kv = getattr(args, "kv", None)
    return iwp_ida_pbc(system, kv=None if kv is None else parse_positive(kv, "--kv"))


def _bb(args):
    from ..models import ball_and_beam

    return ball_and_beam(damping=parse_vector(getattr(args, "damping", None), 2, "--damping"))


def _bb_closed_loop(system, args):
    from ..models import ball_and_beam_ida_pbc

    kv = getattr(args, "kv", None)
    return ball_and_beam_ida_pbc(system, kv=None if kv is None else parse_positive(kv, "--kv"))


MODELS = {
    "pera": ModelSpec(
        "pera",
        _pera,
        PERA_Q_STAR,
        kp=PERA_GAIN_SETS["S1"]["kp"],
        ki=PERA_GAIN_SETS["S1"]["ki"],
        kd=PERA_GAIN_SETS["S1"]["kd"],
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
        urdf=_robot_urdf("panda"),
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
        urdf=_robot_urdf("ur5"),
    ),
    "iwp": ModelSpec(
        "iwp",
        _iwp,
        [0.0, 0.0],
        controller="ida",
        design=_iwp_closed_loop,
        description="inertia-wheel pendulum with the IDA-PBC of Ortega et al. 2002; natural damping "
        "b = (0.01, 0.01) N m s/rad (C3 needs it; --damping 0,0 for none)",
    ),
    "ball_and_beam": ModelSpec(
        "ball_and_beam",
        _bb,
        [0.0, 0.0],
        controller="ida",
        design=_bb_closed_loop,
        description="ball and beam with the IDA-PBC of Ortega et al. 2002",
    ),
}


def model_spec(args) -> ModelSpec:
    """The `ModelSpec` of the parsed options: a built-in name, ``--urdf``, ``robot:NAME`` or a factory."""
    from ._model_source import resolve_model

    return resolve_model(args, MODELS)


def _given_parameters(args, spec) -> tuple:
    """``(given, builder)``: ``--inertia`` / ``--param`` values and ranges by builder keyword, and the builder."""
    from .. import models
    from ._ranges import RANGE_MODELS, check_builder_keywords, parameter_ranges

    given = parameter_ranges(args, spec.name, spec.source, urdf=spec.urdf is not None)
    payload = getattr(args, "payload", None) is not None or getattr(args, "payload_link", None) is not None
    if spec.urdf is not None and (payload or given):
        if payload:
            given = {**_payload_parameter(args, spec), **given}
        # unknown links and kinds are refused by name when the nominal arm is built (_nominal_system)
        return given, _urdf_builder(spec, args, tuple(k for k in given if k != "payload"), payload)
    if not given:
        return {}, None
    builder = getattr(models, RANGE_MODELS[spec.name])
    check_builder_keywords(given, builder, spec.name)
    return given, builder


def _payload_parameter(args, spec) -> dict:
    """``{"payload": kg or (lo, hi)}`` from ``--payload`` (URDF arms)."""
    from ._ranges import parse_entry

    if spec.urdf is None:  # check_model_options refused it already; kept for library callers
        raise OptionError(f"--payload applies to URDF arms (--urdf, robot:NAME, panda, ur5), not to {spec.name!r}.")
    text = getattr(args, "payload", None)
    if text is None:
        raise OptionError(
            f"--payload-link {args.payload_link!r} names where a payload sits; give its mass too (--payload KG)."
        )
    v = parse_entry(text, "--payload")
    if min(v if isinstance(v, tuple) else (v,)) < 0:
        raise InputError(f"--payload: {text!r} must be a mass >= 0 kg (e.g. 0:3).")
    return {"payload": v}


def _urdf_builder(spec, args, link_names: tuple, payload: bool):
    """`UrdfBuilder` of the command line's URDF arm (its --lock, --gravity, --payload-link)."""
    from ..models import UrdfBuilder

    def build(**kw):
        if payload:
            kw["payload_link"] = getattr(args, "payload_link", None)
        return spec.urdf(args, **kw)

    build.__name__ = spec.name
    return UrdfBuilder(build, link_names, payload)


def parameter_ranges_from_args(args, spec) -> tuple:
    """``(ranges, builder)``: the uncertain parameters (``--inertia`` ranges, ``--param``) and the model's builder.

    ``ranges`` maps builder keywords to ``(lo, hi)`` (empty when every value is fixed); fixed ``--param``
    values are applied by `closed_loop_from_args`.
    """
    given, builder = _given_parameters(args, spec)
    return {k: v for k, v in given.items() if isinstance(v, tuple)}, builder


def _nominal_system(args, spec, allow_ranges):
    """The model built with its fixed and nominal parameter values (None: no --param and no range given)."""
    from ._ranges import nominal_value

    given, builder = _given_parameters(args, spec)
    ranges = {k: v for k, v in given.items() if isinstance(v, tuple)}
    if not (getattr(args, "param", None) or "payload" in given or ranges or hasattr(builder, "link_names")):
        return None  # plain --inertia numbers (or nothing): the model's own build
    if ranges and not allow_ranges:
        raise OptionError(
            f"parameter ranges ({', '.join(f'{k}={a:g}:{b:g}' for k, (a, b) in ranges.items())}) are supported "
            "by pbctune certify (the robust certificate) and pbctune tune (robust tuning); give single values to "
            "this command (pbctune sweep maps "
            "the rate over values instead: --vary NAME=lo:hi:count)."
        )
    defaults = builder().params
    kw = {k: nominal_value(defaults[k], *v) if isinstance(v, tuple) else float(v) for k, v in given.items()}
    return builder(**kw)


def closed_loop_from_args(args, *, kp=None, ki=None, kd=None, allow_ranges=False):
    """Build ``(spec, system, closed_loop)`` from parsed options (explicit gains override them).

    Models that are not built in (``spec.q_star``/``spec.kp`` None) take q* and
    the gains from the documented rules `default_pose` and `default_gains` of
    `pbctune.cli._model_source`, and the law (35) when fully actuated.
    """
    from .._loop._pid import pid_pbc
    from ._model_source import default_gains, default_pose

    spec = model_spec(args)
    _check_model_options(args, spec)  # options the model would ignore: an error (cli/_options.py, issue 11)
    system = _nominal_system(args, spec, allow_ranges)  # --param / --inertia ranges (cli/_ranges.py)
    if system is None:
        system = spec.build(args)
    n = system.n
    q_star = parse_vector(getattr(args, "q_star", None), n, "--q-star")
    if q_star is None:
        q_star = spec.q_star if spec.q_star is not None else default_pose(system)
    if spec.controller == "ida":
        assert spec.design is not None  # every "ida" spec names its design
        cl = spec.design(system, args)
        return spec, system, cl
    m = system.m
    KP = kp if kp is not None else parse_gain(getattr(args, "kp", None), m, "--kp")
    KI = ki if ki is not None else parse_gain(getattr(args, "ki", None), m, "--ki")
    KD = kd if kd is not None else parse_gain(getattr(args, "kd", None), m, "--kd")
    gc = getattr(args, "gravity_compensation", None)
    if gc is None:
        gc = spec.gravity_compensation if spec.source == "built-in" else m == n
    if spec.kp is None:
        rule = default_gains(system, q_star, gc)
    else:
        assert spec.ki is not None and spec.kd is not None  # a spec with kp gives all three gains
        rule = (spec.kp, spec.ki, spec.kd)
    KP = np.diag(rule[0]) if KP is None else KP
    KI = np.diag(rule[1]) if KI is None else KI
    KD = np.diag(rule[2]) if KD is None else KD
    cl = pid_pbc(system, KP, KI, KD, q_star=q_star, gravity_compensation=gc)
    return spec, system, cl


def _check_model_options(args, spec) -> None:
    from ._applies import check_model_options

    check_model_options(args, spec)
