"""`certify`: exponential-stability certificates (Theorem 1, Proposition 3) over a region."""

from __future__ import annotations

import time

import jax.numpy as jnp
import numpy as np

from .._errors import CertificateError, InputError
from .._loop._spectra import local_rate
from .._util._options import STRUCTURE_CHOICES, check_choice
from .._util._progress import Progress
from ._canonical import canonical_form
from ._empirical import _empirical
from ._lyapunov import LyapunovFamily
from ._optimize import _optimize
from ._pointwise import (
    hessians_at_origin,
    jacobian_to_canonical,
    pointwise,
    region_terms,
)
from ._rates import _paper_and_corrected, _sharp
from ._region import Ball, Box, default_region
from ._result import Certificate, RateCertificate
from ._sampling import _boundary_min, draw_samples

__all__ = ["certify"]


def certify(
    closed_loop,
    region=None,
    *,
    phi="AT",
    structure="constant",
    n_samples=4096,
    n_boundary=2048,
    n_verify=16384,
    optimize=True,
    empirical=True,
    n_traj=6,
    require_conditions=True,
    seed=0,
    bisection_tol=1e-3,
    progress=False,
) -> Certificate:
    r"""Certify exponential stability of a closed loop over a region and compute its rates.

    Implements Theorem 1 / Proposition 3 with the corrections of ERRATA E6-E8:
    the Lyapunov function (2), its derivative (8) with ``Upsilon`` (9)-(10),
    the bounds (4)-(6), the rate (13) as printed and corrected, the sharp
    rate of the same ``S`` and an optimized ``S`` (see the module docstring).

    Parameters
    ----------
    closed_loop : ClosedLoop
        From `pid_pbc` or `ida_pbc`.
    region : Box or Ball, optional
        Default `default_region` (``|q - q*|_i <= 0.1`` rad, momenta of joint
        velocities up to 0.5 rad/s), in the coordinates of (16)-(17).
    phi : {"AT", "Ainv"}, array_like or callable
        ``Phi`` of (2) for the paper, corrected and sharp rates (Theorem 1's
        ``A^T`` by default; Remark 1's ``A^-1``; a constant; any ``Phi(q)``).
    structure : {"constant", "ATK"}
        Structure of the optimized ``eps Phi``: a constant ``n x n`` matrix, or
        ``A^T K`` with ``K`` constant.
    n_samples, n_boundary : int
        Interior and boundary (face) samples of the design set (scrambled
        Sobol, plus shells near ``x*``).
    n_verify : int
        Interior samples of the fresh verification set (a quarter as many on
        the faces, plus refinement around the worst design points).
    optimize : bool
        Compute the optimized certificate.
    empirical : bool
        Simulate ``n_traj`` trajectories from the edge of the certified
        sublevel set; fit the empirical rate and check the envelopes.
    require_conditions : bool
        Raise `CertificateError` when C1 or C3 of Proposition 3 fails on the region.
    seed : int
    bisection_tol : float
        Relative tolerance of the bisection on the optimized rate.
    progress : bool or callable
        Print progress to stderr (or pass each message to a callable).

    Returns
    -------
    Certificate

    Raises
    ------
    CertificateError
        The equilibrium is not locally exponentially stable; C1 (``U_d``
        strongly convex), C2 or C3 (``D_d > 0``) fails at a sampled point (the
        message gives the point and the remedy); or no ``eps`` makes ``S`` a
        certificate on the region.
    """
    say = Progress(progress, "certify")
    timings = {}
    t0 = time.perf_counter()

    def lap(key):
        timings[key] = time.perf_counter() - t0 - sum(timings.values())

    cl = closed_loop
    check_choice(structure, STRUCTURE_CHOICES, "structure")
    cf = canonical_form(cl)
    n = cf.n
    truth = _true_rate_or_raise(cl)
    region = default_region(cl) if region is None else region
    if not isinstance(region, (Box, Ball)):
        raise InputError(
            f"region must be a pbctune Box or Ball; got {type(region).__name__}. "
            "Build one with pb.Box(q_radius=..., p_radius=...) or pb.default_region(closed_loop)."
        )
    say(f"true local rate {truth:.6g} 1/s; sampling {region.describe(n)}")

    fam = LyapunovFamily(cf, "phi", phi)
    fam_opt = LyapunovFamily(cf, structure) if optimize else None
    samples = draw_samples(cf, region, n_samples, n_boundary, seed)
    # the equilibrium itself is appended: its Upsilon enters mu (the other statistics use the samples only)
    d = pointwise(region_terms, (fam, fam_opt), np.vstack([samples.x, np.zeros((1, 2 * n))]))
    origin = {k: v[-1] for k, v in d.items()}
    d = {k: v[:-1] for k, v in d.items()}
    lap("evaluate")
    say(f"evaluated {len(samples.x)} design samples")

    conditions = _conditions(d, samples, n, require_conditions)
    lamU_min, lamU_max = d["lamU"][:, 0], d["lamU"][:, -1]
    bounds = {
        "beta_min": float(min(1.0, lamU_min.min())),
        "beta_max": float(max(1.0, lamU_max.max())),
        "A_norm": float(d["normA"].max()),
        "Phi_norm": float(d["normPhi"].max()),
    }
    # the local Hessians at x* (exact)
    local = tuple(np.asarray(h) for h in hessians_at_origin(fam))
    Jc = np.asarray(jacobian_to_canonical(cf, jnp.asarray(cl.x_star)))
    dx2 = np.sum((samples.x_original - np.asarray(cl.x_star)) ** 2, axis=1)

    paper, corrected, mu_paper, eps_hi, eps_k1 = _paper_and_corrected(d, origin, samples.on_boundary, **bounds)
    lap("mu")
    say(f"paper (13): {paper.rate:.4g}, corrected: {corrected.rate:.4g}")

    sharp = _sharp(d, samples.on_boundary, local, Jc, dx2, phi)
    lap("sharp")
    say(f"sharp rate {sharp.rate:.6g} 1/s (eps = {sharp.epsilon:.4g})")

    optimized = RateCertificate("optimized", float("nan"), True, structure=structure, note="not computed")
    verify = None
    worst = {}
    if optimize:
        optimized, verify, worst = _optimize(
            cf, (fam, fam_opt), region, d, samples, Jc, truth, seed, n_verify, bisection_tol, say
        )
    lap("optimize")
    _cap_levels_at_boundary(cf, (fam, fam_opt), region, Jc, seed, sharp, corrected, optimized if optimize else None)

    cert = Certificate(
        closed_loop=cl,
        canonical=cf,
        region=region,
        true_local_rate=truth,
        paper=paper,
        corrected=corrected,
        sharp=sharp,
        optimized=optimized,
        mu=mu_paper,
        epsilon_range=(0.0, float(eps_hi)),
        epsilon_k1_max=float(eps_k1),
        conditions=conditions,
        samples=samples,
        verify_samples=verify,
        phi=phi if isinstance(phi, str) else "user",
        families=(fam, fam_opt),
        worst_points=worst,
        timings=timings,
        **bounds,
    )
    if empirical:
        _empirical(cert, n_traj, seed, say)
        lap("simulate")
    timings["total"] = time.perf_counter() - t0
    say(f"done in {timings['total']:.1f} s")
    return cert


def _true_rate_or_raise(cl) -> float:
    """The true local rate; `CertificateError` if the equilibrium is not locally exponentially stable."""
    truth = local_rate(cl)
    if not np.isfinite(truth) or truth <= 0:
        raise CertificateError(
            f"the closed loop is not locally exponentially stable at q* (true local rate {truth:.4g} 1/s <= 0): "
            "no certificate exists. Check the gains (K_P > 0 injects damping; (23) for K_I) or, for IDA-PBC, the "
            "damping injection K_v and the natural damping."
        )
    return truth


def _conditions(d, samples, n, require) -> dict:
    """Conditions C1-C3 of Proposition 3 on the samples (raise `CertificateError` if ``require`` and one fails)."""
    lamU_min = d["lamU"][:, 0]
    i1 = int(np.argmin(lamU_min))
    lamD = d["lamD"][:, 0]
    # C3 with a relative tolerance: rank-deficient damping (G K_v G^T alone) has lambda_min ~ 1e-17, not > 0
    c3_tol = 1e-9 * max(1.0, float(np.abs(d["lamD"]).max()))
    i3 = int(np.argmin(lamD))
    conditions = {
        "C1": {
            "holds": bool(lamU_min[i1] > 0),
            "min_eig_hess_U": float(lamU_min[i1]),
            "worst_state": samples.x_original[i1].tolist(),
        },
        "C2": {"holds": bool(np.all(np.isfinite(d["c2"]))), "max_norm_Minv_Md": float(np.max(d["c2"]))},
        "C3": {
            "holds": bool(lamD[i3] > c3_tol),
            "min_eig_D": float(lamD[i3]),
            "worst_state": samples.x_original[i3].tolist(),
        },
    }
    if not require:
        return conditions
    if not conditions["C1"]["holds"]:
        raise CertificateError(
            f"condition C1 (U_d strongly convex) fails on the region: the Hessian of U_d has eigenvalue "
            f"{lamU_min[i1]:.4g} <= 0 at q = {np.round(samples.x_original[i1, :n], 6).tolist()}. Shrink the "
            "region (smaller q_radius) or shape the potential more strongly (larger K_I for PID-PBC, larger "
            "energy-shaping gains for IDA-PBC)."
        )
    if not conditions["C2"]["holds"]:
        raise CertificateError("condition C2 fails: ||M^-1 M_d|| is not finite on the region (NaN/inf).")
    if not conditions["C3"]["holds"]:
        raise CertificateError(
            f"condition C3 (D_d > 0) fails on the region: the damping of the closed loop has eigenvalue "
            f"{lamD[i3]:.4g} <= 0 (up to rounding) at (q, p) = {np.round(samples.x_original[i3], 6).tolist()}. "
            "Underactuated IDA-PBC closed loops have D_d = Dbar + G K_v G^T of rank m < n unless natural "
            "damping acts on the unactuated coordinates (Section 3.4); add it to the model (damping=...), "
            "or for PID-PBC make K_P positive definite."
        )
    return conditions


def _cap_levels_at_boundary(cf, fams, region, Jc, seed, sharp, corrected, optimized) -> None:
    """Lower each certificate's level c to min S over the region's boundary.

    Sampled faces rarely hit a face's minimizer, so each face is also searched
    near the minimizer of the local quadratic model (`_boundary_min`).
    """
    fam, fam_opt = fams
    HH1, HC1, _, _ = hessians_at_origin(fam)
    for rc in (sharp, corrected):
        th = np.atleast_1d(rc.epsilon)
        if rc.level is not None and np.isfinite(rc.rate):
            rc.level = min(
                rc.level,
                _boundary_min(
                    cf, fams, region, HH1 + np.tensordot(th, HC1, 1), Jc, lambda dd, th=th: dd["H"] + dd["C"] @ th, seed
                ),
            )
    if optimized is not None and optimized.level is not None and np.isfinite(optimized.rate):
        HH2, HC2, _, _ = hessians_at_origin(fam_opt)
        th = np.asarray(optimized.theta).reshape(-1)
        optimized.level = min(
            optimized.level,
            _boundary_min(
                cf, fams, region, HH2 + np.tensordot(th, HC2, 1), Jc, lambda dd: dd["H"] + dd["C_opt"] @ th, seed
            ),
        )
