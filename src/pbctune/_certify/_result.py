"""Result objects of a certificate: `RateCertificate` (one Lyapunov function) and `Certificate`."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any, Optional, cast

import jax.numpy as jnp
import numpy as np

from .._errors import CertificateError
from .._util._json import finite_or_none, jsonable
from ._pointwise import pointwise, region_terms, to_canonical_batch
from ._region import Box
from ._sampling import SampleSet

__all__ = ["RateCertificate", "Certificate"]


@dataclass
class RateCertificate:
    """One certified (or reported) rate with the Lyapunov function that gives it.

    Attributes
    ----------
    name : str
        ``"paper"``, ``"corrected"``, ``"sharp"`` or ``"optimized"``.
    rate : float
        In 1/s, for ``||x - x*||``. NaN when no such certificate was found.
    valid : bool
        Whether the rate is a valid bound (False for the paper's (13), ERRATA E7).
    epsilon : float or None
        The ``eps`` of (2) (scalar structures).
    theta : ndarray or None
        ``eps Phi`` (constant structure) or ``eps K`` (``Phi = A^T K``).
    level : float or None
        ``c`` of the certified sublevel set ``{S <= c}``.
    k1, k2 : float or None
        Extremes of ``S / ||x - x*||^2`` over the sublevel set (original coordinates).
    note : str
    """

    name: str
    rate: float
    valid: bool
    epsilon: Optional[float] = None
    theta: Optional[np.ndarray] = None
    level: Optional[float] = None
    k1: Optional[float] = None
    k2: Optional[float] = None
    structure: Optional[str] = None
    note: str = ""

    @property
    def envelope_constant(self) -> float:
        """``sqrt(k2 / k1)`` (NaN if not available)."""
        if self.k1 is None or self.k2 is None or not self.k1 > 0:
            return float("nan")
        return float(np.sqrt(self.k2 / self.k1))

    def to_dict(self) -> dict:
        d = {
            "rate": finite_or_none(self.rate),
            "valid": bool(self.valid),
            "epsilon": finite_or_none(self.epsilon),
            "level": finite_or_none(self.level),
            "k1": finite_or_none(self.k1),
            "k2": finite_or_none(self.k2),
            "envelope_constant": finite_or_none(self.envelope_constant),
            "structure": self.structure,
            "note": self.note,
        }
        if self.theta is not None:
            d["theta"] = np.asarray(self.theta).tolist()
        return d


@dataclass
class Certificate:
    """Result of `certify`: every figure of the certificate and the data behind it.

    Attributes
    ----------
    true_local_rate : float
        ``-max Re(lambda)`` of the closed-loop Jacobian at the equilibrium.
    empirical_rate : float
        Slowest decay rate fitted to simulated trajectories started in the
        certified sublevel set (NaN if not simulated).
    paper, corrected, sharp, optimized : RateCertificate
        The four rates (see the module docstring).
    beta_min, beta_max, A_norm, Phi_norm : float
        Bounds over the sampled region (``beta`` include 1, as in (4)).
    mu : float
        ``min lambda_min(Upsilon_sym)`` at the paper-rate ``eps``.
    epsilon_range : tuple of float
        ``(0, eps_max)``: the ``eps`` with ``mu(eps) > 0`` on the samples.
    epsilon_k1_max : float
        ``beta_min / (||Phi|| beta_max^2)``: the largest ``eps`` with ``k1 > 0`` in (6).
    conditions : dict
        C1, C2, C3 of Proposition 3 on the samples (worst values).
    region : Box or Ball
    samples, verify_samples : SampleSet
        The points checked (design set, and the fresh verification set).
    simulation : SimulationResult or None
        The trajectories behind ``empirical_rate`` (original coordinates).
    envelope_check : dict
        For each valid rate, whether every saved state of ``simulation`` started in the certified
        sublevel set lay under its envelope (``holds``, ``trajectories``, ``violations``), up to the
        simulation's ``resolution`` (ten times ``rtol ||x*|| + atol``; below it the integration cannot
        tell a violation from round-off).
    falsifier : dict
        Per valid rate: what the adversarial falsifier searched (face minima of ``S``, local minima of
        ``-Sdot/(2S)`` and of ``S/||x - x*||^2`` on the certified set) and what it lowered.
    proven_rate : float
        The rate proved on the whole certified set with rigorous arithmetic (`prove_rate`); NaN when
        not computed (``certify(..., prove=False)``) or when nothing was proven.
    proof : dict or None
        The proof block (`Proof.to_dict` plus ``certificate``: which rate's ``S`` was proven); None when
        not computed.
    timings : dict
        Wall seconds of each step (``evaluate``, ``mu``, ``sharp``, ``optimize``, ``falsify``, ``prove``,
        ``simulate``) and the ``total``. ``mu`` runs beside ``sharp`` and ``optimize``, so their
        times overlap and the steps can add up to more than the total.
    """

    closed_loop: Any
    canonical: Any
    region: Any
    true_local_rate: float
    paper: RateCertificate
    corrected: RateCertificate
    sharp: RateCertificate
    optimized: RateCertificate
    beta_min: float
    beta_max: float
    A_norm: float
    Phi_norm: float
    mu: float
    epsilon_range: tuple
    epsilon_k1_max: float
    conditions: dict
    samples: SampleSet
    verify_samples: Optional[SampleSet]
    phi: str
    families: tuple = ()
    empirical_rate: float = float("nan")
    empirical_rates: list = field(default_factory=list)
    simulation: Any = None
    envelope_check: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    worst_points: dict = field(default_factory=dict)
    falsifier: dict = field(default_factory=dict)
    proven_rate: float = float("nan")
    proof: Optional[dict] = None

    # ----------------------------------------------------------- accessors
    @property
    def best(self) -> RateCertificate:
        """The largest valid certified rate (optimized if found, else sharp)."""
        cands = [c for c in (self.optimized, self.sharp, self.corrected) if c.valid and np.isfinite(c.rate)]
        return max(cands, key=lambda c: c.rate)

    @property
    def rate(self) -> float:
        """The best certified rate in 1/s."""
        return self.best.rate

    @property
    def envelope_constant(self) -> float:
        """``sqrt(k2/k1)`` of the best certificate."""
        return self.best.envelope_constant

    @property
    def samples_checked(self) -> int:
        return len(self.samples) + (len(self.verify_samples) if self.verify_samples is not None else 0)

    def S(self, x_orig, which=None):
        """The Lyapunov function of certificate ``which`` (default: `best`) at original states ``(k, 2n)``."""
        rc = self.best if which is None else getattr(self, which)
        xc = np.asarray(to_canonical_batch(self.canonical, jnp.atleast_2d(jnp.asarray(x_orig, dtype=float))))
        d = pointwise(region_terms, self.families, xc)
        if rc.structure in ("constant", "ATK"):
            return d["H"] + d["C_opt"] @ np.asarray(rc.theta).reshape(-1)
        return d["H"] + d["C"] @ np.atleast_1d(np.asarray(rc.epsilon))

    def contains(self, x_orig, which=None):
        """Whether original states ``(k, 2n)`` lie in the certified sublevel set ``{S <= c}`` (and the region)."""
        rc = self.best if which is None else getattr(self, which)
        x_orig = np.atleast_2d(np.asarray(x_orig, dtype=float))
        return (self.S(x_orig, which) <= rc.level) & _in_region(self, x_orig)

    def envelope(self, t, x0, which=None):
        """``sqrt(S(x0)/k1) exp(-alpha t)``: the certified bound on ``||x(t) - x*||`` from ``x0``."""
        rc = self.best if which is None else getattr(self, which)
        s0 = float(self.S(np.atleast_2d(x0), which)[0])
        # k1 is None only for a certificate without an envelope (then this raises TypeError, as it always has)
        return np.sqrt(s0 / cast(float, rc.k1)) * np.exp(-rc.rate * np.asarray(t))

    # ----------------------------------------------------------- reports
    def to_dict(self) -> dict:
        """Plain-JSON summary; the keys of ``pbctune certify --json``."""
        sysm = self.closed_loop.system
        return {
            "true_local_rate": finite_or_none(self.true_local_rate),
            "empirical_rate": finite_or_none(self.empirical_rate),
            "paper_rate": finite_or_none(self.paper.rate),
            "corrected_rate": finite_or_none(self.corrected.rate),
            "sharp_rate": finite_or_none(self.sharp.rate),
            "optimized_rate": finite_or_none(self.optimized.rate),
            "certified_rate": finite_or_none(self.rate),
            "epsilon": finite_or_none(self.sharp.epsilon),
            "envelope_constant": finite_or_none(self.envelope_constant),
            "region": self.region.describe(self.canonical.n),
            "samples_checked": int(self.samples_checked),
            "sampling": {
                "design": self.samples.describe(),
                "verify": self.verify_samples.describe() if self.verify_samples is not None else None,
            },
            "model": sysm.name,
            "model_parameters": jsonable(sysm.params),
            "assumptions": list(sysm.assumptions),
            "closed_loop": jsonable(self.closed_loop.describe()),
            "phi": self.phi,
            "beta_min": finite_or_none(self.beta_min),
            "beta_max": finite_or_none(self.beta_max),
            "A_norm": finite_or_none(self.A_norm),
            "Phi_norm": finite_or_none(self.Phi_norm),
            "mu": finite_or_none(self.mu),
            "epsilon_range": [finite_or_none(e) for e in self.epsilon_range],
            "epsilon_k1_max": finite_or_none(self.epsilon_k1_max),
            "conditions": jsonable(self.conditions),
            "certificates": {rc.name: rc.to_dict() for rc in (self.paper, self.corrected, self.sharp, self.optimized)},
            "empirical_rates": [finite_or_none(r) for r in self.empirical_rates],
            "envelope_check": jsonable(self.envelope_check),
            "worst_points": jsonable(self.worst_points),
            "timings_s": {k: round(v, 3) for k, v in self.timings.items()},
            "falsifier": jsonable(self.falsifier),
            "proven_rate": finite_or_none(self.proven_rate),
            "proof": jsonable(self.proof) if self.proof is not None else None,
        }

    def to_json(self, path=None, **kw) -> str:
        """JSON text of `to_dict`; written to ``path`` if given."""
        text = json.dumps(self.to_dict(), indent=kw.pop("indent", 2), **kw)
        if path is not None:
            with open(path, "w") as fh:
                fh.write(text + "\n")
        return text

    def summary(self) -> str:
        """A readable table of the rates and the figures behind them."""
        tr = self.true_local_rate
        rows = [
            ("true local rate (linearization)", tr, "truth"),
            ("empirical rate (simulation)", self.empirical_rate, "truth"),
        ]
        for rc in (self.paper, self.corrected, self.sharp, self.optimized):
            label = {
                "paper": "paper (13) as printed",
                "corrected": "corrected (13), ERRATA E7",
                "sharp": f"sharp, Phi = {self.phi}, best eps",
                "optimized": f"optimized, Phi {rc.structure}",
            }[rc.name]
            if np.isfinite(rc.rate):
                rows.append((label, rc.rate, "NOT a bound" if not rc.valid else "certified"))
            else:
                rows.append(
                    (
                        label,
                        rc.rate,
                        "not computed" + (f" ({rc.note})" if rc.note and rc.note != "not computed" else ""),
                    )
                )
        if not np.isfinite(self.empirical_rate):
            rows[1] = ("empirical rate (simulation)", float("nan"), "not computed")
        if self.proof is None:
            rows.append(("proven (rigorous, arb)", float("nan"), "not computed (certify(..., prove=True))"))
        else:
            pf = self.proof
            st = f"{pf.get('status')}, S of {pf.get('certificate')}"
            if pf.get("seconds") is not None:
                st += f", {pf.get('boxes', 0)} boxes, {pf['seconds']:.1f} s"
            if pf.get("level") is not None:
                st += f", on S <= {pf['level']:.6g}"
            if (pf.get("info") or {}).get("bottleneck"):
                st += f"; slowest: {pf['info']['bottleneck']}"
            rows.append(("proven (rigorous, arb)", self.proven_rate, st))
        lines = [
            f"Certificate for {self.closed_loop.system.name} ({self.closed_loop.describe().get('controller', '')})",
            f"region: {self.region.describe(self.canonical.n)}",
            f"{'rate':38s} {'1/s':>12s} {'% of true':>10s}  status",
        ]
        for lab, v, st in rows:
            if np.isfinite(v):
                pct = f"{100 * v / tr:9.2f}%" if tr > 0 else f"{'-':>10s}"
                lines.append(f"{lab:38s} {v:12.6g} {pct}  {st}")
            else:
                lines.append(f"{lab:38s} {'-':>12s} {'-':>10s}  {st}")
        b = self.best
        lines += [
            f"beta_min = {self.beta_min:.6g}, beta_max = {self.beta_max:.6g}, ||A|| <= {self.A_norm:.6g}, "
            f"||Phi|| <= {self.Phi_norm:.6g}",
            f"eps with mu > 0: (0, {self.epsilon_range[1]:.4g}); k1 > 0 needs eps < {self.epsilon_k1_max:.3g}",
            f"best certificate: {b.name}, alpha = {b.rate:.6g} 1/s, envelope constant sqrt(k2/k1) = "
            f"{b.envelope_constant:.4g}, sublevel set S <= {b.level:.4g}",
            f"samples checked: {self.samples_checked} ({self.samples.method}; verification: "
            f"{self.verify_samples.method if self.verify_samples is not None else 'none'})",
        ]
        return "\n".join(lines)

    def __str__(self):
        return self.summary()

    def plot(self, ax=None, *, which=("sharp", "optimized"), n_traj=None):
        """``||x(t) - x*||`` (log scale) of the simulated trajectories against the certified envelopes.

        Parameters
        ----------
        ax : matplotlib Axes, optional
        which : tuple of str
            Certificates whose envelopes are drawn (from the trajectory with the largest ``S(x0)``).
        """
        import matplotlib.pyplot as plt

        if self.simulation is None:
            raise CertificateError("this certificate has no simulation; call certify(..., empirical=True).")
        if ax is None:
            _, ax = plt.subplots(figsize=(7, 4.2))
        sim = self.simulation
        en = sim.error_norm()
        k = len(en) if n_traj is None else min(n_traj, len(en))
        for i in range(k):
            ax.semilogy(sim.t, en[i], color="0.55", lw=0.8, label="simulated ||x(t) - x*||" if i == 0 else None)
        i0 = int(np.argmax(en[:, 0]))
        x0 = sim.x[i0, 0]
        e0 = en[i0, 0]
        ax.semilogy(
            sim.t,
            e0 * np.exp(-self.true_local_rate * sim.t),
            "k--",
            lw=1.2,
            label=f"true local rate {self.true_local_rate:.3g}/s",
        )
        colors = {"sharp": "tab:blue", "optimized": "tab:red", "corrected": "tab:green"}
        for w in which:
            rc = getattr(self, w)
            if rc.valid and np.isfinite(rc.rate) and rc.k1:
                ax.semilogy(
                    sim.t,
                    self.envelope(sim.t, x0, w),
                    color=colors.get(w, None),
                    lw=1.5,
                    label=f"{w} envelope, alpha = {rc.rate:.3g}/s",
                )
        ax.set_xlabel("t [s]")
        ax.set_ylabel("||x - x*||")
        ax.set_ylim(max(en.min(), e0 * 1e-10), None)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(f"{self.closed_loop.system.name}: decay against certified envelopes")
        return ax


def _in_region(cert, x_orig):
    n = cert.canonical.n
    xs = np.concatenate([np.asarray(cert.canonical.q_star), np.zeros(n)])
    if cert.region.coordinates == "original":
        d = x_orig - xs
    else:
        d = np.asarray(to_canonical_batch(cert.canonical, jnp.asarray(x_orig)))
    if isinstance(cert.region, Box):
        return np.all(np.abs(d) <= cert.region.half_widths(n) * (1 + 1e-12), axis=1)
    return np.linalg.norm(d, axis=1) <= cert.region.radius * (1 + 1e-12)
