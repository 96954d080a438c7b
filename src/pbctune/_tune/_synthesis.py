"""The result of a gain synthesis and its simulation check."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._errors import PbcError
from .._util._io import atomic_write_text
from .._util._json import finite_or_none, jsonable
from ._gain_space import GainSpace

__all__ = ["Synthesis"]


@dataclass
class Synthesis:
    """Gains synthesized for a prescribed rate (`synthesize`).

    Attributes
    ----------
    target_rate : float
        ``alpha*`` in 1/s.
    mode : {"certified", "local"}
        Which rate had to reach ``alpha*``: the best certified rate of `pbctune.certify`
        (default settings) or the true local rate.
    feasible : bool
        Whether ``alpha*`` was reached within the gain bounds (and torque limit).
    message : str
        What happened, in words (for an infeasible target: the best reachable rate and the remedy).
    closed_loop : ClosedLoop
        The synthesized closed loop (the best reachable one if infeasible).
    true_local_rate, certified_rate : float
    certificate : Certificate or None
        The final certificate (default sampling; its simulation is replaced by `check`).
    cost : float
        Value of the cost at the synthesized gains.
    best_reachable : dict
        For an infeasible target: the best reachable true local and certified rates and their gains.
    simulation : SimulationResult or None
        The simulation check: trajectories from the corners of the region (``|q - q*|_i = 0.1``, at rest)
        and from the same states shrunk into the certified sublevel set.
    check : dict
        Results of the simulation check: peak torque per joint, empirical decay rate, envelope check.
    iterations : list of dict
        The candidates tried (target of the inner design, rates, cost).
    """

    target_rate: float
    mode: str
    feasible: bool
    message: str
    space: GainSpace
    theta: np.ndarray
    closed_loop: Any
    true_local_rate: float
    certified_rate: float
    certificate: Any
    cost: float
    cost_name: str
    structure: str
    free: tuple
    bounds: dict
    separation: float
    method: str
    best_reachable: dict = field(default_factory=dict)
    simulation: Any = None
    check: dict = field(default_factory=dict)
    iterations: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)

    # ------------------------------------------------------------- gains
    @property
    def gains(self) -> dict:
        """The gain matrices (PID: ``kp``, ``ki``, ``kd``) or parameters (IDA)."""
        return self.space.matrices(self.theta)

    @property
    def kp(self):
        return self.gains.get("kp")

    @property
    def ki(self):
        return self.gains.get("ki")

    @property
    def kd(self):
        return self.gains.get("kd")

    @property
    def rate(self) -> float:
        """The rate that had to reach the target (certified or true local)."""
        return self.certified_rate if self.mode == "certified" else self.true_local_rate

    # ------------------------------------------------------------- reports
    def to_dict(self) -> dict:
        """Plain JSON: ``kp``, ``ki``, ``kd`` as matrices (PID), the rates, the target, ``feasible`` and details."""
        g = self.gains
        d = {}
        for k, v in g.items():
            d[k] = np.asarray(v).tolist()
        d.update(
            {
                "certified_rate": self.certified_rate,
                "true_local_rate": self.true_local_rate,
                "target_rate": self.target_rate,
                "feasible": bool(self.feasible),
                "mode": self.mode,
                "message": self.message,
                "model": self.space.system.name,
                "controller": self.space.description,
                "cost": self.cost,
                "cost_name": self.cost_name,
                "structure": self.structure,
                "free": list(self.free),
                "bounds": {k: list(v) for k, v in self.bounds.items()},
                "separation": self.separation,
                "method": self.method,
                "best_reachable": self.best_reachable,
                "simulation_check": self.check,
                "iterations": self.iterations,
                "timings_s": {k: round(v, 3) for k, v in self.timings.items()},
            }
        )
        if self.certificate is not None:
            c = self.certificate
            d["certificate"] = {
                "certified_rate": c.rate,
                "optimized_rate": c.optimized.rate,
                "sharp_rate": c.sharp.rate,
                "corrected_rate": c.corrected.rate,
                "paper_rate_not_a_bound": c.paper.rate,
                "envelope_constant": c.envelope_constant,
                "level": c.best.level,
                "region": c.region.describe(c.canonical.n),
                "samples_checked": int(c.samples_checked),
                "seed": int(c.samples.seed),
                "proven_rate": finite_or_none(c.proven_rate),
                "proof": c.proof,
            }
        if self.space.kind == "pid":
            assert self.space.q_star is not None  # a PID-PBC gain space always has q*
            d["q_star"] = self.space.q_star.tolist()
            d["law"] = "(35)" if self.space.gravity_compensation else "(21)"
        return jsonable(d)

    def to_json(self, path=None) -> str:
        """JSON text of `to_dict` (written to ``path`` if given)."""
        text = json.dumps(self.to_dict(), indent=2)
        if path is not None:
            atomic_write_text(path, text + "\n")
        return text

    def summary(self) -> str:
        """The gains, the rates reached and the checks, as text."""
        verdict = "reached" if self.feasible else "NOT reached"
        lines = [
            f"Synthesis for {self.space.description}: target {self.mode} rate {self.target_rate:.6g} 1/s -- {verdict}",
            self.message,
        ]
        for k, v in self.gains.items():
            a = np.asarray(v)
            if a.ndim == 2 and np.allclose(a, np.diag(np.diag(a))):
                lines.append(f"  {k.upper():3s} = diag({', '.join(f'{x:.6g}' for x in np.diag(a))})")
            elif a.ndim == 2:
                lines.append(f"  {k.upper():3s} = {np.array2string(a, precision=6, separator=', ')}")
            else:
                lines.append(f"  {k} = {float(a):.6g}")
        lines.append(
            f"true local rate {self.true_local_rate:.6g} 1/s; certified rate {self.certified_rate:.6g} 1/s"
            + (
                f" ({100 * self.certified_rate / self.true_local_rate:.2f} % of the true rate)"
                if np.isfinite(self.certified_rate) and self.true_local_rate > 0
                else ""
            )
        )
        lines.append(
            f"cost ({self.cost_name}) = {self.cost:.6g}; structure {self.structure}; free {list(self.free)}; "
            f"method: {self.method}"
            + (f", pole separation eta = {self.separation:g}" if self.method.startswith("sdp") else "")
        )
        c = self.certificate
        if c is not None:
            lines.append(
                f"certificate: {c.best.name}, alpha = {c.rate:.6g} 1/s on {c.samples_checked} samples, "
                f"envelope constant {c.envelope_constant:.4g}, region {c.region.describe(c.canonical.n)}"
            )
            if c.proof is not None:
                pf = c.proof
                lines.append(
                    f"proof (rigorous, arb): {pf.get('status')}; proven rate {c.proven_rate:.6g} 1/s"
                    + (f" in {pf['seconds']:.1f} s" if "seconds" in pf else "")
                    + (f" ({pf['reason']})" if "reason" in pf else "")
                )
            else:
                lines.append("proven rate: not computed (synthesize(..., prove=True); pbctune tune --prove)")
        ch = self.check
        if ch:
            if "peak_torque" in ch:
                lines.append(
                    "simulation check: peak |u_i| = "
                    + ", ".join(f"{v:.4g}" for v in ch["peak_torque"])
                    + (
                        f" (limit {', '.join(f'{v:.4g}' for v in ch['torque_limit'])})"
                        if ch.get("torque_limit")
                        else ""
                    )
                    + f"; empirical decay rate {ch.get('empirical_rate', float('nan')):.5g} 1/s; "
                    f"{ch.get('trajectories', 0)} trajectories"
                )
            if "envelope_holds" in ch:
                lines.append(
                    f"certified envelope along the {ch.get('inside', 0)} trajectories started in the "
                    f"certified set: {'holds' if ch['envelope_holds'] else 'VIOLATED'}"
                )
        if self.best_reachable:
            b = self.best_reachable
            lines.append(
                f"best reachable: true local rate {b.get('true_local_rate', float('nan')):.6g} 1/s, "
                f"certified {b.get('certified_rate', float('nan')):.6g} 1/s"
            )
        t = self.timings
        if t:
            lines.append("time: " + ", ".join(f"{k} {v:.2f} s" for k, v in t.items()))
        return "\n".join(lines)

    def __str__(self):
        return self.summary()

    def plot(self, axes=None):
        """Joint errors (log scale) and torques of the simulation check, with the target decay marked."""
        import matplotlib.pyplot as plt

        if self.simulation is None:
            raise PbcError("this synthesis has no simulation check; call synthesize(..., simulate=True).")
        sim = self.simulation
        if axes is None:
            _, axes = plt.subplots(1, 2, figsize=(10, 3.8))
        ax1, ax2 = axes
        en = sim.error_norm()
        for k in range(len(en)):
            ax1.semilogy(
                sim.t, np.maximum(en[k], 1e-300), color="0.5", lw=0.8, label="||x(t) - x*||" if k == 0 else None
            )
        e0 = en[:, 0].max()
        ax1.semilogy(
            sim.t, e0 * np.exp(-self.target_rate * sim.t), "r--", lw=1.2, label=f"target rate {self.target_rate:.3g}/s"
        )
        if self.certificate is not None and self.check.get("envelope_x0") is not None:
            x0 = np.asarray(self.check["envelope_x0"])
            ax1.semilogy(
                sim.t,
                self.certificate.envelope(sim.t, x0),
                "b-",
                lw=1.2,
                label=f"certified envelope, alpha = {self.certificate.rate:.3g}/s",
            )
        ax1.set_ylim(max(en.min(), e0 * 1e-12), None)
        ax1.set_xlabel("t [s]")
        ax1.set_ylabel("||x - x*||")
        ax1.grid(True, which="both", alpha=0.3)
        ax1.legend(fontsize=7)
        u = sim.u
        for i in range(u.shape[-1]):
            ax2.plot(sim.t, u[:, :, i].T, lw=0.7, color=f"C{i}")
            ax2.plot([], [], color=f"C{i}", label=f"u{i + 1}")
        lim = self.check.get("torque_limit")
        if lim:
            for i, v in enumerate(lim):
                ax2.axhline(v, color=f"C{i}", ls=":", lw=0.8)
                ax2.axhline(-v, color=f"C{i}", ls=":", lw=0.8)
        ax2.set_xlabel("t [s]")
        ax2.set_ylabel("torque")
        ax2.grid(True, alpha=0.3)
        ax2.legend(fontsize=7)
        ax1.set_title(f"{self.space.system.name}: synthesized gains, simulation check", fontsize=9)
        return axes


def _simulation_check(space, theta, cl, x0, cert, target, torque_limit):
    from .._simulate._decay import empirical_rate
    from .._simulate._simulate import simulate

    xs = np.asarray(cl.x_star)
    X = [np.asarray(x0)]
    inside = 0
    env_x0 = None
    if cert is not None and np.isfinite(cert.rate) and cert.best.level is not None:
        S = cert.S(x0)
        lvl = cert.best.level
        scale = np.sqrt(np.clip(0.9 * lvl / np.maximum(S, 1e-300), 0, 1))
        shrunk = xs + (x0 - xs) * scale[:, None]
        shrunk = shrunk[cert.contains(shrunk)]
        if len(shrunk):
            X.append(shrunk)
            inside = len(shrunk)
            env_x0 = shrunk[int(np.argmax(cert.S(shrunk)))]
    X = np.vstack(X)
    lam = np.linalg.eigvals(space.jacobians(theta)[0])
    r = float(-lam.real.max())
    t_final = float(np.clip(30.0 / max(min(r, target), 1e-6), 1e-3, 400.0))
    stiff = float(np.abs(lam).max()) * t_final
    solver = "tsit5" if stiff < 3e4 else "rodas5"
    # tight tolerances: the state is (q, p) with |q| ~ |q*|, so the error x - x* is resolved to ~ rtol |q*|
    sim = simulate(cl, X, t_final, n_points=601, solver=solver, rtol=1e-12, atol=1e-14)
    en = sim.error_norm()
    # slope of log||x|| late in the decay, on the trajectories from the corners (a faster mode of opposite
    # sign makes an early window read low; it approaches the slowest rate from below)
    rates = [empirical_rate(sim.t, e, lo=1e-10, hi=1e-6) for e in en[: len(x0)]]
    fin = [v for v in rates if np.isfinite(v)]
    peak = np.abs(sim.u[: len(x0)]).max(axis=(0, 1))
    check = {
        "trajectories": int(len(X)),
        "x0": "corners of |q - q*|_i = 0.1 rad at rest"
        + (f", plus {inside} shrunk into the certified set" if inside else ""),
        "t_final": t_final,
        "solver": solver,
        "peak_torque": peak.tolist(),
        "peak_torque_all": np.abs(sim.u).max(axis=(0, 1)).tolist(),
        "empirical_rate": float(min(fin)) if fin else float("nan"),
        "final_relative_error": float((en[:, -1] / np.maximum(en[:, 0], 1e-300)).max()),
    }
    if torque_limit is not None:
        check["torque_limit"] = np.broadcast_to(np.asarray(torque_limit, float), peak.shape).tolist()
        check["torque_ok"] = bool(np.all(peak <= np.asarray(check["torque_limit"]) * (1 + 1e-9)))
    if inside:
        assert cert is not None and env_x0 is not None  # set together with inside > 0
        ok = True
        for k in range(len(x0), len(X)):
            bound = cert.envelope(sim.t, X[k])
            ok &= bool(np.all(en[k] <= bound * (1 + 1e-6) + 1e-12))
        check["envelope_holds"] = ok
        check["inside"] = inside
        check["envelope_x0"] = env_x0.tolist()
    return sim, check
