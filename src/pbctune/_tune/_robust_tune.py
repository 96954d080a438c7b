r"""Robust tuning: gains whose robust certified rate (every parameter in a box) reaches a target.

The nominal synthesis (`synthesize`) designs gains for the nominal model; the
robust certificate (`robust_certify`) then measures the rate that holds for
every parameter value of the box, with the controller keeping its nominal
design. Parameter uncertainty costs rate (the worst plant is slower and its
equilibrium moves), so the outer loop raises the nominal target by the
measured ratio target / robust rate, and stops when the robust certified rate
reaches the target, when the nominal target can no longer be reached within
the gain bounds, or after ``max_rounds`` rounds. Every reported rate is the
one of a full `robust_certify` of the returned gains; the loop itself only
proposes candidates.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Optional, Tuple

from .._certify._robust import robust_certify
from .._certify._robust_result import RobustCertificate
from .._errors import InputError
from .._util._json import finite_or_none
from .._util._progress import Progress, ProgressArg
from ._search import synthesize
from ._synthesis import Synthesis

__all__ = ["RobustSynthesis", "robust_synthesize"]


@dataclass
class RobustSynthesis:
    """Gains designed on the nominal model whose robust certified rate was asked to reach ``target_rate``.

    Attributes
    ----------
    target_rate : float
        ``alpha*`` (1/s), for every parameter value of the box.
    feasible : bool
        The robust certified rate of the returned gains reaches ``alpha*``.
    message : str
    synthesis : Synthesis
        The nominal synthesis of the returned gains (its ``certified_rate`` is the nominal one).
    robust : RobustCertificate
        The robust certificate of the returned gains.
    rounds : list of dict
        Per round: the nominal target, the nominal certified and the robust certified rate.
    timings : dict
    """

    target_rate: float
    feasible: bool
    message: str
    synthesis: Synthesis
    robust: RobustCertificate
    rounds: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)

    @property
    def certified_rate(self) -> float:
        """The robust certified rate of the returned gains (1/s)."""
        return float(self.robust.certified_rate)

    @property
    def closed_loop(self):
        """The nominal closed loop with the returned gains."""
        return self.synthesis.closed_loop

    def to_dict(self) -> dict:
        """The nominal synthesis's keys (gains, ...) with ``certified_rate`` the robust one, plus the robust keys."""
        d = self.synthesis.to_dict()
        d["nominal_certified_rate"] = d.pop("certified_rate")
        rob = self.robust.to_dict()
        d.update(
            {
                "certified_rate": finite_or_none(self.certified_rate),
                "target_rate": self.target_rate,
                "feasible": bool(self.feasible),
                "message": self.message,
                "robust": True,
                "parameter_box": rob["parameter_box"],
                "worst_true_local_rate": rob["worst_true_local_rate"],
                "worst_parameters": rob["worst_parameters"],
                "worst_steady_state_error": rob["worst_steady_state_error"],
                "coverage": rob["coverage"],
                "rounds": self.rounds,
                "timings_s": {k: round(v, 3) for k, v in self.timings.items()},
            }
        )
        return d

    def summary(self) -> str:
        lines = [
            f"robust tuning for alpha* = {self.target_rate:.6g} 1/s over {self.robust.box.to_dict()}: "
            f"{'reached' if self.feasible else 'NOT reached'}",
            f"  robust certified rate {self.certified_rate:.6g} 1/s (worst true local rate "
            f"{self.robust.worst_true_local_rate:.6g} 1/s at {self.robust.worst_parameters}); nominal certified "
            f"{self.synthesis.certified_rate:.6g} 1/s",
        ]
        for i, r in enumerate(self.rounds):
            lines.append(
                f"  round {i + 1}: nominal target {r['nominal_target']:.6g}, nominal certified "
                f"{_fmt(r['nominal_certified_rate'])}, robust certified {_fmt(r['robust_certified_rate'])} 1/s"
            )
        lines.append("  " + self.message)
        return "\n".join(lines)


def _fmt(v) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.6g}"


def robust_synthesize(
    model,
    rate: float,
    parameters: Mapping[str, Tuple[float, float]],
    *,
    builder: Callable,
    max_rounds: int = 4,
    seed: int = 0,
    robust_kw: Optional[dict] = None,
    progress: ProgressArg = False,
    **synthesize_kw,
) -> RobustSynthesis:
    r"""Gains whose robust certified rate reaches ``rate`` for every parameter value in a box.

    Parameters
    ----------
    model : ClosedLoop
        The nominal PID-PBC design to retune (model, ``q*``, law (21)/(35), as in `synthesize`).
    rate : float
        Target ``alpha*`` (1/s) for every parameter value of the box.
    parameters : mapping of str to (float, float)
        The box (`robust_certify`): builder keywords and their ranges.
    builder : callable
        Builds the plant from keyword parameters (e.g. `pbctune.models.pera`).
    max_rounds : int
        Nominal syntheses (each followed by one robust certificate).
    seed : int
        Seed of the syntheses' and the robust certificates' samples.
    robust_kw : dict, optional
        Passed to `robust_certify` (``n_screen``, ``max_certified``, ``q_radius``, ``v_radius``, ...;
        default without the certificates' simulation, ``empirical=False``).
    progress : bool or callable
    **synthesize_kw
        Passed to `synthesize` (``structure``, ``free``, ``cost``, ``bounds``, ``separation``, ...);
        the nominal synthesis is always certified and runs no simulation check.

    Returns
    -------
    RobustSynthesis
        The gains with the largest robust certified rate found (the first that reaches ``alpha*``);
        ``feasible`` False with the best robust rate and the reason when it is not reached.

    Raises
    ------
    InputError
        ``rate`` not positive, ``max_rounds`` below 1, a ``certified``/``simulate`` keyword, and
        whatever `synthesize` and `robust_certify` refuse.
    """
    try:
        alpha = float(rate)
    except (TypeError, ValueError):
        alpha = float("nan")
    if not (math.isfinite(alpha) and alpha > 0):
        raise InputError(f"the target rate must be a positive number of 1/s; got {rate!r}.")
    if not isinstance(max_rounds, int) or isinstance(max_rounds, bool) or max_rounds < 1:
        raise InputError(f"max_rounds must be a whole number >= 1; got {max_rounds!r}.")
    for k in ("certified", "simulate"):
        if k in synthesize_kw:
            raise InputError(f"{k}: robust tuning always certifies the nominal design and simulates nothing.")
    say = Progress(progress, "tune")
    kw = {"empirical": False, **(robust_kw or {})}
    t0 = time.perf_counter()
    rounds, best = [], None
    target, message = alpha, ""
    for k in range(max_rounds):
        say(f"robust tuning round {k + 1}/{max_rounds}: nominal target {target:.6g} 1/s")
        syn = synthesize(model, target, certified=True, simulate=False, seed=seed, progress=say, **synthesize_kw)
        rob = robust_certify(syn.closed_loop, parameters, builder=builder, seed=seed, progress=say, **kw)
        r = float(rob.certified_rate)
        rounds.append(
            {
                "nominal_target": target,
                "nominal_feasible": bool(syn.feasible),
                "nominal_certified_rate": finite_or_none(syn.certified_rate),
                "robust_certified_rate": finite_or_none(r),
                "worst_true_local_rate": finite_or_none(rob.worst_true_local_rate),
            }
        )
        say(f"robust tuning round {k + 1}: robust certified rate {_fmt(r)} 1/s (nominal {_fmt(syn.certified_rate)})")
        if best is None or (math.isfinite(r) and not r <= float(best[1].certified_rate)):
            best = (syn, rob)
        if math.isfinite(r) and r >= alpha:
            message = f"the robust certified rate {r:.6g} 1/s reaches the target {alpha:.6g} 1/s"
            break
        if not syn.feasible:
            message = (
                f"the nominal design cannot reach {target:.6g} 1/s within the gain bounds ({syn.message}), so the "
                f"robust target {alpha:.6g} 1/s is out of reach; widen the bounds or narrow the parameter box"
            )
            break
        if not (math.isfinite(r) and r > 0):
            message = "the last candidate has no certified rate at some critical parameter point"
            target *= 1.25
            continue
        target = target * (alpha / r) * (1 + 2e-3)
    else:
        message = (
            f"no candidate of {max_rounds} rounds reaches the robust target {alpha:.6g} 1/s; give more rounds "
            "(max_rounds), wider gain bounds or a narrower parameter box"
        )
    assert best is not None  # max_rounds >= 1
    syn, rob = best
    feasible = math.isfinite(rob.certified_rate) and rob.certified_rate >= alpha
    return RobustSynthesis(
        target_rate=alpha,
        feasible=bool(feasible),
        message=message,
        synthesis=syn,
        robust=rob,
        rounds=rounds,
        timings={"total": time.perf_counter() - t0},
    )
