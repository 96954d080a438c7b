"""Result objects of `reproduce`: one gain set, and the whole reproduction."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._util._json import finite_or_none
from ._section5 import JOINT_NAMES

__all__ = ["GainSetResult", "ReproduceResult"]


@dataclass
class GainSetResult:
    """One gain set of Table 1: closed loop, certificate, trajectory from ``q0`` and per-joint figures.

    Attributes
    ----------
    name : str
        ``"S1"``, ``"S2"`` or ``"S3"``.
    gains : dict
        ``kp``, ``ki``, ``kd`` (diagonals).
    closed_loop : ClosedLoop
    certificate : Certificate
    simulation : SimulationResult
        One trajectory from ``(q0, 0)``.
    joint_true_rates, joint_empirical_rates, settling_times : ndarray (n,)
        See the module docstring; settling times at 2 %, NaN if not settled.
    joint_modes : list of dict
        `joint_true_rates` details.
    empirical_rate : float
        Decay rate of ``||x(t) - x*||`` fitted to the trajectory from ``q0`` (same window).
    entry : dict
        Per certificate name: ``{"index", "time", "state", "holds", "max_ratio", "stays_inside",
        "leaves_at"}``: where the trajectory first lies in the certified sublevel set (and the region),
        whether it stays there (the set should be invariant; ``leaves_at`` the first time it is not;
        ``S_nonincreasing``, ``S_stays_below_level``: how ``S`` behaves along the trajectory from there),
        and whether it stays under the envelope from there
        (``max_ratio``: largest ``||x - x*|| / envelope`` where the envelope exceeds 1e-10, the floor
        below which the simulated state is not accurate); ``None`` if it never enters.
    timings : dict
        Seconds spent certifying and simulating.
    """

    name: str
    gains: dict
    closed_loop: Any
    certificate: Any
    simulation: Any
    joint_true_rates: np.ndarray
    joint_modes: list
    joint_empirical_rates: np.ndarray
    settling_times: np.ndarray
    empirical_rate: float
    entry: dict
    timings: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The certificate's `Certificate.to_dict` plus the gain set, per-joint rates and the trajectory."""
        d = self.certificate.to_dict()
        d["gain_set"] = {"name": self.name, **{k: list(map(float, v)) for k, v in self.gains.items()}}
        d["joints"] = [
            {
                "joint": f"q{i + 1}",
                "name": JOINT_NAMES[i] if i < len(JOINT_NAMES) else f"q{i + 1}",
                "true_rate": finite_or_none(self.joint_true_rates[i]),
                "empirical_rate": finite_or_none(self.joint_empirical_rates[i]),
                "settling_time_2pct": finite_or_none(self.settling_times[i]),
                **{"mode": self.joint_modes[i]},
            }
            for i in range(len(self.joint_true_rates))
        ]
        sim = self.simulation
        d["trajectory"] = {
            "x0": sim.x[0, 0].tolist(),
            "t_final": float(sim.t[-1]),
            "n_points": int(len(sim.t)),
            "solver": sim.stats.get("solver"),
            "rtol": sim.stats.get("rtol"),
            "atol": sim.stats.get("atol"),
            "empirical_rate_state_norm": finite_or_none(self.empirical_rate),
            "final_joint_errors": sim.joint_errors()[0, -1].tolist(),
            "envelopes": {
                w: (None if e is None else {k: v for k, v in e.items() if k != "state"}) for w, e in self.entry.items()
            },
        }
        d["reproduce_timings_s"] = {k: round(v, 3) for k, v in self.timings.items()}
        return d


@dataclass
class ReproduceResult:
    """What `reproduce` computed and wrote.

    Attributes
    ----------
    out_dir : str
    paths : dict
        ``name -> path`` of every file written (``rates``, ``claims``, ``report_md``, ``report_html``
        and the figures).
    sets : dict
        ``"S1" | "S2" | "S3" -> GainSetResult``.
    claims : list of dict
        The claims of Section 5 with ``"verdict"`` ``"holds"`` or ``"fails"`` and their numbers.
    rates : dict
        The content of ``rates.json``.
    system : MechanicalSystem
    q_star, q0 : list of float
    t_final : float
    timings : dict
        Seconds per stage and in total.
    inertia_box : dict or None
        The claims and rate bands for every inertia in ``[I / F, F I]``
        (`pbctune._paper._inertia_box.claims_over_inertia_box`); None with ``inertia_range=1``.
    """

    out_dir: str
    paths: dict
    sets: dict
    claims: list
    rates: dict
    system: Any
    q_star: list
    q0: list
    t_final: float
    timings: dict
    inertia_box: Any = None

    def table(self) -> str:
        """Plain-text table of the rates (1/s) and the claims."""
        names = list(self.sets)
        cols = [
            ("true local", lambda c: c.true_local_rate),
            ("empirical", lambda c: c.empirical_rate),
            ("paper (13)*", lambda c: c.paper.rate),
            ("corrected", lambda c: c.corrected.rate),
            ("sharp", lambda c: c.sharp.rate),
            ("optimized", lambda c: c.optimized.rate),
        ]
        lines = [
            "rates of ||x - x*|| in 1/s (* paper (13) as printed: NOT a valid bound, ERRATA E7)",
            f"{'set':4s}" + "".join(f"{h:>13s}" for h, _ in cols),
        ]
        for s in names:
            c = self.sets[s].certificate
            lines.append(f"{s:4s}" + "".join(f"{_g(fn(c)):>13s}" for _, fn in cols))
        n = len(self.q_star)
        lines.append("")
        lines.append("per joint: true / empirical rate (1/s), 2 % settling time (s), from q0 at rest")
        lines.append(f"{'set':4s}" + "".join(f"{'q' + str(i + 1):>26s}" for i in range(n)))
        for s in names:
            r = self.sets[s]
            lines.append(
                f"{s:4s}"
                + "".join(
                    f"{_g(r.joint_true_rates[i], 4):>9s} /{_g(r.joint_empirical_rates[i], 4):>7s} /{_g(r.settling_times[i], 3):>7s}"
                    for i in range(n)
                )
            )
        lines.append("")
        lines.append("claims of Section 5 (in the model):")
        for c in self.claims:
            lines.append(f"  {c['verdict'].upper():5s}  {c['statement']}: {c['numbers']}")
        if self.inertia_box is not None:
            f = self.inertia_box["factor"]
            lines.append("")
            lines.append(f"the same claims for every inertia I_k in [I_k / {f:g}, {f:g} I_k] (true rates):")
            for c in self.inertia_box["claims"]:
                where = f" (changes near {_theta(c['boundary'])})" if c["boundary"] else ""
                lines.append(
                    f"  {c['box_verdict']:24s} {c['statement']}: margin {c['min_margin']:+.3g} .. "
                    f"{c['max_margin']:+.3g}{where}"
                )
        return "\n".join(lines)


def _theta(theta) -> str:
    return ", ".join(f"{k} = {v:.4g}" for k, v in theta.items())


def _g(v, digits=5):
    if v is None or not np.isfinite(v):
        return "n/a"
    return f"{v:.{digits}g}"


def _num(v, digits=4):
    if v is None:
        return "n/a"
    v = float(v)
    if not np.isfinite(v):
        return "n/a"
    return f"{v:.{digits}g}"
