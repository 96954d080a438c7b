"""Command-line options shared by the commands, and figure output."""

from __future__ import annotations

from ._registry import MODELS

__all__ = ["add_model_arguments"]


def add_model_arguments(p, *, gains=True):
    """The model and gain options shared by the commands."""
    p.add_argument("--model", default="pera", choices=sorted(MODELS), help="built-in model (default pera)")
    p.add_argument("--q-star", dest="q_star", help="equilibrium q*, comma list (default: the model's)")
    p.add_argument("--inertia", help="PERA only: I1,I2,I3 in kg m^2 (default 0.03,0.016,0.006, an estimate)")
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
    ax.figure.savefig(path, dpi=130, bbox_inches="tight")
    return path
