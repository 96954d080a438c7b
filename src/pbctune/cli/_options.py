"""Command-line options shared by the commands, and figure output."""

from __future__ import annotations

from ._model_source import add_model_source_arguments

#: Exit code of a command that ran correctly but whose answer is "no": ``pbctune tune`` when the target rate
#: cannot be reached within the bounds (the best reachable rate is reported). 2 is bad input, 1 an internal failure.
EXIT_NOT_REACHED = 3

__all__ = ["add_model_arguments"]


def add_model_arguments(p, *, gains=True):
    """The model and gain options shared by the commands."""
    add_model_source_arguments(p)  # --model, --urdf, --lock, --gravity (cli/_model_source.py)
    p.add_argument("--q-star", dest="q_star", help="equilibrium q*, comma list (default: the model's)")
    p.add_argument(
        "--inertia",
        help="PERA only: I1,I2,I3 in kg m^2 (default 0.03,0.016,0.006, an estimate); an entry lo:hi is a range "
        "(pbctune certify: the robust certificate over it; pbctune tune: robust tuning)",
    )
    p.add_argument(
        "--param",
        action="append",
        metavar="NAME=lo:hi",
        help="pera, pendulum, pelican: a model parameter's value or range, repeatable (e.g. m2=0.8:1.5); URDF "
        "arms: a link inertial LINK.KIND, KIND one of mass, com_x, com_y, com_z, ixx, iyy, izz, ixy, ixz, iyz "
        "(e.g. panda_link3.mass=2.5:3.5) or a joint's damping JOINT.damping; ranges: pbctune certify (robust certificate) and tune (robust tuning)",
    )
    p.add_argument(
        "--payload",
        metavar="KG|lo:hi",
        help="URDF arms (--urdf, robot:NAME, panda, ur5): a point-mass payload in kg at the last joint's link "
        "(or --payload-link); a range lo:hi is an uncertain payload (pbctune certify: the robust certificate; tune: robust tuning; "
        "the controller designed with 0 kg if in the range, else the midpoint)",
    )
    p.add_argument(
        "--payload-link",
        dest="payload_link",
        metavar="LINK",
        help="URDF arms: the link that holds the --payload, at its frame's origin (default the last joint's link)",
    )
    if gains:
        p.add_argument("--kp", help="K_P: comma list (diagonal) or JSON symmetric matrix")
        p.add_argument("--ki", help="K_I: comma list (diagonal) or JSON symmetric matrix")
        p.add_argument("--kd", help="K_D: comma list (diagonal) or JSON symmetric matrix (default 0)")
        p.add_argument(
            "--gravity-compensation",
            dest="gravity_compensation",
            action="store_true",
            default=None,
            help="use the gravity-compensated law (35) (default for panda, ur5)",
        )
        p.add_argument(
            "--no-gravity-compensation",
            dest="gravity_compensation",
            action="store_false",
            help="use the law (21) even where (35) is the default",
        )
        p.add_argument("--kv", help="IDA-PBC models only: damping injection K_v")
        p.add_argument("--damping", help="underactuated models only: natural damping b1,b2")


def save_plot(plot, path):
    """Draw with ``plot()`` (returns an Axes or a sequence of them) on the Agg backend and save the figure.

    The commands write figures without a display; this is the one place that
    picks the backend and the resolution.
    """
    import matplotlib

    matplotlib.use("Agg")
    axes = plot()
    ax = axes[0] if isinstance(axes, (list, tuple)) or getattr(axes, "ndim", 0) else axes
    from .._util._io import atomic_savefig

    atomic_savefig(ax.figure, path, dpi=130, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(ax.figure)
    return path


# ---------------------------------------------------------------------------------------------- validation
# which model options apply to which model: `pbctune.cli._applies` (MODEL_OPTIONS, check_model_options)


def _arg_type(parse, *a, **kw):
    """An argparse ``type`` from a parser of `pbctune._util._parse` (its message becomes argparse's)."""
    import argparse

    from .._errors import PbcError

    def convert(text):
        try:
            return parse(text, *a, **kw)
        except PbcError as exc:
            msg = str(exc)
            prefix = f"{a[0]}: " if a and isinstance(a[0], str) else ""
            raise argparse.ArgumentTypeError(msg[len(prefix) :] if prefix and msg.startswith(prefix) else msg)

    convert.__name__ = getattr(parse, "__name__", "value")
    return convert


def positive_float(what: str, unit: str = ""):
    """argparse ``type``: a finite number > 0."""
    from .._util._parse import parse_positive

    return _arg_type(parse_positive, what, unit=unit)


def count(what: str, minimum: int = 1):
    """argparse ``type``: a whole number >= ``minimum``."""
    from .._util._parse import parse_count

    return _arg_type(parse_count, what, minimum=minimum)


def seed_type(what: str = "--seed"):
    """argparse ``type``: a seed (whole number >= 0)."""
    from .._util._parse import parse_seed

    return _arg_type(parse_seed, what)


def add_prove_arguments(p, what: str = "the rate on the whole certified set") -> None:
    """``--prove`` and ``--prove-budget S`` (certify, tune, sweep): the proof with rigorous arithmetic."""
    p.add_argument(
        "--prove",
        action="store_true",
        help=f"prove {what} with rigorous (arb) arithmetic; adds proven_rate and proof (off by default: "
        "minutes for 2-4 states on 2 cores)",
    )
    p.add_argument(
        "--prove-budget",
        dest="prove_budget",
        type=positive_float("--prove-budget", "s"),
        default=60.0,
        help="wall-clock budget of each proof in seconds (default 60), a hard deadline: past it the proof is "
        "'inconclusive'",
    )


def add_force_argument(p, replaced: str) -> None:
    """``--force``: replace the files of an earlier run in the output folder (``replaced`` names them)."""
    p.add_argument(
        "--force",
        action="store_true",
        help=f"replace {replaced} of an earlier run in the output folder (otherwise an error; other files "
        "are never touched)",
    )
