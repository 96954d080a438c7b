"""The result of a proof (`Proof`) and what every proof assumes (`ASSUMPTIONS`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

__all__ = ["Proof", "ASSUMPTIONS", "claim_of"]

#: What every proof assumes (reported in `Proof.assumptions`).
ASSUMPTIONS = (
    "The model proven is the closed loop (16)-(17) as computed by ClosedLoop.Fd, Md_inv and Ud, with U_d tilted by "
    "its own gradient at q* (U_d(q) - grad U_d(q*).(q - q*), the tilt evaluated inside the proof): q* is then an "
    "exact equilibrium, and the tilted model equals the design's whenever its equilibrium constants (kappa of "
    "(22)) are exact; the float model's |grad U_d(q*)| is reported.",
    "Constants are enclosed where they enter the traced JAX program, as the tightest interval holding both the float "
    "and its shortest decimal repr (9.81 is the decimal 9.81); constants a model computes in Python before tracing "
    "are enclosed as those floats. alpha, c, theta and the region's half-widths are exact floats.",
    "The screen trusts numpy's IEEE 754 double + - * / sqrt with one-ulp outward rounding and libm sin/cos/exp "
    "widened by 4 ulps; every leaf it accepts is re-proven in arb ball arithmetic (python-flint), which alone "
    "decides: the proof trusts arb and python-flint's bindings.",
    "The JAX tracer (jax.make_jaxpr, jax.hessian) is trusted to produce a program computing S, Sdot and their "
    "derivatives (custom JVP rules of the model, e.g. d(M^-1) = -M^-1 dM M^-1, are taken as exact derivatives); "
    "the interpreter encloses that program.",
    "Sdot = grad S . F_d grad H_d, with its energy part grad H_d . F_d grad H_d taken as -grad_p H_d^T D_d grad_p "
    "H_d: exact where M(q) and M_d(q) are symmetric and J(q, p) skew-symmetric, as (16)-(17) require (checked in "
    "floats, to 1e-9 of the largest entry of F_d + blockdiag(0, D_d), at x* and 8 random states; where the check "
    "fails, Sdot is proven as traced, without this form).",
    "Near x* the proof uses Taylor's formula with integral remainder, V(z) = z^T Q z with Q in (1/2)[Hess V] over "
    "the hull of the box and x*, valid because V(x*) = 0 and grad V(x*) = 0 hold exactly in the tilted model; the "
    "model is taken C^2 on the region.",
)


@dataclass
class Proof:
    """Result of `prove_claim` / `prove_rate`.

    Attributes
    ----------
    status : {"proven", "refuted", "inconclusive"}
    alpha : float
        The rate claimed (for `prove_rate`: the last rate tried).
    proven_rate : float
        The largest ``alpha`` proven (NaN if none).
    level : float
        ``c`` of ``Omega_c``.
    witness : dict or None
        For "refuted": ``state`` (original coordinates ``(qq, pp)``), the part
        it refutes, and ``S``, ``Sdot``, ``V`` re-evaluated in arb at 128 bits.
    k1, k2 : float
        Proven ``S / ||x - x*||^2`` bounds on ``Omega_c`` (region coordinates).
    boxes, max_depth : int
        Boxes examined (faces and set), deepest bisection level.
    seconds : float
    arithmetic : str
    assumptions : tuple of str
    parts : dict
        Status of (a) faces, (b) envelope, (c) decrease.
    info : dict
        Details: ``seconds_by_stage`` (wall-clock seconds of each stage: the sampled falsifiers, the float
        screens and the arb re-proofs of (a) and (c)); ``progress``, one record for each stage the budget
        (or a rate's share of it) ended inconclusive: ``stage``, ``alpha``, ``settled`` (the share of the
        stage's partition whose boxes passed, a box ``d`` bisections deep weighing ``2^-d`` of its root box)
        and ``boxes``; for an inconclusive proof, ``bottleneck``: the slowest stage and the last unfinished one.
        `prove_rate` adds ``tried`` (the rates and their outcomes) and the level's history.
    """

    status: str
    alpha: float
    proven_rate: float
    level: float
    witness: Optional[dict] = None
    k1: float = float("nan")
    k2: float = float("nan")
    boxes: int = 0
    max_depth: int = 0
    seconds: float = 0.0
    arithmetic: str = ""
    assumptions: tuple = ASSUMPTIONS
    parts: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    leaves: Any = field(default=None, repr=False)  # (lo, hi, kinds) of the proof's partition (not serialized)

    def to_dict(self) -> dict:
        """Plain JSON (NaN as None)."""

        def f(x):
            return float(x) if x is not None and np.isfinite(x) else None

        w = None
        if self.witness is not None:
            w = {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in self.witness.items()}
        return {
            "status": self.status,
            "alpha": f(self.alpha),
            "proven_rate": f(self.proven_rate),
            "level": f(self.level),
            "witness": w,
            "k1": f(self.k1),
            "k2": f(self.k2),
            "envelope_constant": f(np.sqrt(self.k2 / self.k1)) if self.k1 > 0 else None,
            "boxes": int(self.boxes),
            "max_depth": int(self.max_depth),
            "seconds": round(self.seconds, 3),
            "arithmetic": self.arithmetic,
            "assumptions": list(self.assumptions),
            "parts": dict(self.parts),
            "info": {k: v for k, v in self.info.items() if isinstance(v, (int, float, str, bool, list, dict))},
        }


def claim_of(certificate, which: str = "best") -> dict:
    """``closed_loop, lyapunov, region, alpha, level`` of one of a certificate's rates (``"sharp"``, ...)."""
    rc = certificate.best if which == "best" else getattr(certificate, which)
    fam, fam_opt = certificate.families
    if rc.structure in ("constant", "ATK"):
        lyap = (fam_opt, np.asarray(rc.theta, float).reshape(-1))
    else:
        lyap = (fam, np.atleast_1d(np.asarray(rc.epsilon, float)))
    return {
        "closed_loop": certificate.closed_loop,
        "lyapunov": lyap,
        "region": certificate.region,
        "alpha": float(rc.rate),
        "level": float(rc.level),
        "name": rc.name,
    }
