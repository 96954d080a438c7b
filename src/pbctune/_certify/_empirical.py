"""The certificate's empirical check: simulated trajectories against the certified envelope."""

from __future__ import annotations

from typing import Any

import numpy as np

from .._errors import PbcError
from .._simulate._decay import empirical_rate


def _empirical(cert, n_traj, seed, say):
    """Simulate from the edge of the certified sublevel set; fit the decay; check the envelopes."""
    from .._simulate._simulate import simulate

    rc = cert.best
    cands = cert.verify_samples if cert.verify_samples is not None else cert.samples
    S = cert.S(cands.x_original)
    ok = (S < 0.95 * rc.level) & ~cands.on_boundary
    if not np.any(ok):
        return
    idx = np.nonzero(ok)[0][np.argsort(-S[ok])][: max(1, 4 * n_traj)]
    rng = np.random.default_rng(seed)
    idx = rng.choice(idx, size=min(n_traj, len(idx)), replace=False)
    x0 = cands.x_original[idx]
    truth = cert.true_local_rate
    t_final = float(np.clip(28.0 / truth, 0.5, 400.0))
    say(f"simulating {len(x0)} trajectories for {t_final:.3g} s")
    # Tight tolerances to resolve the tail down to ~1e-8 of ||x0||. The Rosenbrock method Rodas5 (one Jacobian
    # per step, no Newton iterations) was 6x faster than the ESDIRK Kvaerno5 at rtol 1e-9 on PERA S1, with a
    # 40x smaller error against a Radau reference; the plain I controller is the fallback.
    rtol, atol = 1e-9, 1e-12
    bar = say.counter("simulated trajectories") if hasattr(say, "counter") else None
    if bar is not None:
        bar(0, len(x0))  # starts the clock: the batches report as they finish
    # the default PI step control first; the plain I controller (twice the step budget) if it fails
    attempts: tuple[dict[str, Any], ...] = (
        {"max_steps": 200_000},
        {"pcoeff": 0.0, "icoeff": 1.0, "max_steps": 400_000},
    )
    for i, step_control in enumerate(attempts):
        try:
            sim = simulate(
                cert.closed_loop,
                x0,
                t_final,
                n_points=801,
                rtol=rtol,
                atol=atol,
                solver="rodas5",
                progress=bar or False,
                **step_control,
            )
            break
        except PbcError as exc:
            if i + 1 < len(attempts):
                say(f"simulation failed ({exc}); retrying with the I step-size controller")
                continue
            raise PbcError(
                f"the empirical check of the certificate could not simulate the closed loop: {exc} "
                "The certificate itself does not depend on it: call certify(..., empirical=False) to "
                "skip the simulation, or simulate yourself with pbctune.simulate."
            ) from exc
    cert.simulation = sim
    en = sim.error_norm()
    rates = [empirical_rate(sim.t, e, lo=1e-8, hi=1e-3) for e in en]
    cert.empirical_rates = rates
    fin = [r for r in rates if np.isfinite(r)]
    cert.empirical_rate = float(min(fin)) if fin else float("nan")
    # ||x - x*|| is resolved only to about rtol ||x*|| + atol per step (the state is (q, p), not the error);
    # ten times that is the resolution below which the simulation cannot tell a violation from round-off
    resolution = 10.0 * (rtol * max(1.0, float(np.abs(np.asarray(cert.closed_loop.x_star)).max())) + atol)
    check = {}
    for w in ("corrected", "sharp", "optimized"):
        r = getattr(cert, w)
        if not (r.valid and np.isfinite(r.rate) and r.k1 and r.k1 > 0 and r.level is not None):
            continue
        S0 = cert.S(x0, w)
        bound = np.sqrt(S0[:, None] / r.k1) * np.exp(-r.rate * sim.t[None, :])
        inside0 = S0 <= r.level
        viol = (en > bound * (1 + 1e-6) + resolution) & inside0[:, None]
        check[w] = {
            "holds": bool(not viol.any()),
            "trajectories": int(inside0.sum()),
            "violations": int(viol.sum()),
            "resolution": resolution,
        }
    cert.envelope_check = check
