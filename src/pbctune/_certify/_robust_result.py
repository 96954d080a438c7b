"""The result of a robust certificate: per parameter point its loop, equilibrium, rates; the robust figures."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from .._util._json import finite_or_none, jsonable

__all__ = ["ParameterPoint", "RobustCertificate"]


@dataclass
class ParameterPoint:
    """One parameter value of the box and what the true closed loop does there.

    Attributes
    ----------
    theta : dict
        The parameter values.
    u : numpy.ndarray
        Their unit-cube coordinates in the box.
    loop : ClosedLoop or None
        The true closed loop (None where it has no stable equilibrium near ``q*``).
    q_eq : numpy.ndarray
        Its equilibrium ``q_eq(theta)``.
    true_local_rate : float
        ``-max Re(lambda)`` of its linearization at ``(q_eq, 0)`` (``-inf`` without equilibrium).
    steady_state_error : float
        ``|q_eq(theta) - q*|_inf`` in the units of ``q``.
    error : str or None
        Why there is no loop.
    certificate : Certificate or None
        Its `certify` result, at the certified points.
    """

    theta: dict
    u: np.ndarray
    loop: Any
    q_eq: np.ndarray
    true_local_rate: float
    steady_state_error: float
    error: Optional[str]
    certificate: Any = None

    @property
    def key(self) -> tuple:
        return tuple(np.round(self.u, 15))

    @property
    def certified_rate(self) -> float:
        return float(self.certificate.rate) if self.certificate is not None else float("nan")

    def to_dict(self) -> dict:
        return {
            "parameters": dict(self.theta),
            "q_eq": [finite_or_none(v) for v in np.asarray(self.q_eq, dtype=float)],
            "true_local_rate": finite_or_none(self.true_local_rate),
            "steady_state_error": finite_or_none(self.steady_state_error),
            "certified_rate": finite_or_none(self.certified_rate),
            "error": self.error,
        }


@dataclass
class RobustCertificate:
    """A rate valid at every certified parameter point of a box, with the worst cases over the box.

    Attributes
    ----------
    nominal : ClosedLoop
        The loop as designed.
    box : ParameterBox
    points : list of ParameterPoint
        Every parameter point evaluated (screen and optimizer).
    certified : list of ParameterPoint
        The points given a full certificate.
    worst_rate_point, worst_error_point : ParameterPoint
        Where the optimizer found the smallest true local rate and the largest steady-state error.
    certified_rate : float
        The robust rate: the smallest certified rate of the certified points, at most the worst
        true local rate; 0 when a point of the box has no stable equilibrium.
    seconds : float
    """

    nominal: Any
    box: Any
    points: list
    certified: list
    worst_rate_point: ParameterPoint
    worst_error_point: ParameterPoint
    certified_rate: float
    seconds: float
    coverage: str = ""
    timings: dict = field(default_factory=dict)

    @classmethod
    def collect(cls, nominal, box, points, certified, worst_rate, worst_err, seconds) -> "RobustCertificate":
        unstable = [p for p in points if p.loop is None or not p.true_local_rate > 0]
        rates = [p.certified_rate for p in certified if p.certificate is not None]
        if unstable or not rates:
            rate = 0.0
        else:
            rate = min(min(rates), worst_rate.true_local_rate)
        coverage = (
            f"sampled over the parameters: {len(certified)} parameter points certified (sampled and falsified "
            f"in x), {len(points)} points screened and optimized for the worst true rate and error; not proven "
            "for the parameter values between them"
        )
        return cls(nominal, box, points, certified, worst_rate, worst_err, float(rate), float(seconds), coverage)

    @property
    def worst_true_local_rate(self) -> float:
        return float(self.worst_rate_point.true_local_rate)

    @property
    def worst_parameters(self) -> dict:
        return dict(self.worst_rate_point.theta)

    @property
    def worst_steady_state_error(self) -> float:
        return float(self.worst_error_point.steady_state_error)

    @property
    def nominal_certificate(self):
        """The certificate at the nominal parameters (None if the nominal point is outside the box)."""
        for p in self.certified:
            # the unit-cube round trip lo + u (hi - lo) may move the nominal value by an ulp
            if np.allclose([p.theta[k] for k in self.box.names], self.box.nominal, rtol=1e-12, atol=0):
                return p.certificate
        return None

    def to_dict(self) -> dict:
        """The robust figures (the keys `pbctune certify --json` adds with parameter ranges)."""
        return {
            "certified_rate": finite_or_none(self.certified_rate),
            "parameter_box": self.box.to_dict(),
            "worst_true_local_rate": finite_or_none(self.worst_true_local_rate),
            "worst_parameters": self.worst_parameters,
            "worst_steady_state_error": finite_or_none(self.worst_steady_state_error),
            "worst_steady_state_error_parameters": dict(self.worst_error_point.theta),
            "worst_q_eq": [float(v) for v in self.worst_error_point.q_eq],
            "coverage": self.coverage,
            "certified_points": [p.to_dict() for p in self.certified],
            "screened_points": len(self.points),
            "seconds": round(self.seconds, 3),
        }

    def to_json(self, **kw) -> str:
        return json.dumps(jsonable(self.to_dict()), indent=kw.pop("indent", 2), **kw)

    def summary(self) -> str:
        """A readable table: the robust rate, the worst cases and each certified point."""
        names = self.box.names
        lines = [
            "robust certificate over "
            + ", ".join(f"{k} in [{a:g}, {b:g}]" for k, a, b in zip(names, self.box.lo, self.box.hi)),
            f"  robust certified rate     {self.certified_rate:.6g} 1/s ({self.coverage})",
            f"  worst true local rate     {self.worst_true_local_rate:.6g} 1/s at {self._fmt(self.worst_rate_point.theta)}",
            f"  worst steady-state error  {self.worst_steady_state_error:.3g} at {self._fmt(self.worst_error_point.theta)}",
            "  certified points:",
        ]
        for p in self.certified:
            lines.append(
                f"    {self._fmt(p.theta)}: true {p.true_local_rate:.6g}, certified {p.certified_rate:.6g} 1/s, "
                f"|q_eq - q*| = {p.steady_state_error:.3g}"
            )
        return "\n".join(lines)

    @staticmethod
    def _fmt(theta) -> str:
        return ", ".join(f"{k}={v:.4g}" for k, v in theta.items())
