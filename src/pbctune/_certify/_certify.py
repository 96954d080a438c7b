"""`certify`: exponential-stability certificates (Theorem 1, Proposition 3) over a region."""

from __future__ import annotations

import functools
import time

import jax.numpy as jnp
import numpy as np

from .._errors import CertificateError, InputError
from .._loop._spectra import local_rate
from .._util._checks import check_flag
from .._util._concurrent import run_concurrently
from .._util._options import STRUCTURE_CHOICES, check_choice
from .._util._progress import Progress
from .._util._threads import one_blas_thread
from ._canonical import canonical_form
from ._empirical import _empirical
from ._falsify import check_sample_plan, falsify_certificates
from ._guards import check_certify_arguments, check_finite_terms, check_region_limits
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

#: ``certify(..., prove="auto")`` proves loops with at most this many degrees of freedom.
AUTO_PROVE_MAX_DOF = 1


@one_blas_thread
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
    prove=False,
    prove_budget_s=60.0,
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
    prove : {False, True, "auto"}
        Prove the best certificate's claim with rigorous arithmetic (`prove_rate`:
        interval branch and bound, every leaf re-proven in arb) and report
        ``proven_rate`` and ``proof``. Not the default: on 2 cores proving takes
        tens of seconds to minutes for a 2-state loop (the pendulum) and minutes
        to build for 4 states. ``"auto"`` proves loops of at most
        ``AUTO_PROVE_MAX_DOF`` (1) degrees of freedom; ``True`` tries any loop.
        Either way the proof stops at ``prove_budget_s`` ("inconclusive").
        Without proving, ``proven_rate`` is NaN and ``proof`` None ("not computed").
    prove_budget_s : float
        Wall-clock budget of the proof (seconds).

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

    Notes
    -----
    Every valid rate is attacked by the falsifier (`falsify_certificates`): local
    searches from the worst samples and from the level set's boundary lower the
    level to the smallest ``S`` found on the region's faces and the rate (and
    ``k1``, ``k2``) to what they cannot refute; ``Certificate.falsifier`` records
    them. The searches use fixed numbers of starts, so a certificate depends only
    on its inputs and ``seed``.
    """
    say = Progress(progress, "certify")
    timings = {}
    t0 = time.perf_counter()
    mark = [t0]

    def lap(key):
        now = time.perf_counter()
        timings[key] = now - mark[0]
        mark[0] = now

    cl = closed_loop
    check_choice(structure, STRUCTURE_CHOICES, "structure")
    n_samples, n_boundary, n_verify, n_traj, seed = check_certify_arguments(
        n_samples, n_boundary, n_verify, n_traj, seed, optimize, empirical, bisection_tol
    )
    check_flag(require_conditions, "require_conditions")
    check_region_limits(cl, region)
    check_sample_plan(cl.n, n_samples, n_boundary, n_verify, optimize)
    check_prove_arguments(prove, prove_budget_s)
    cf = canonical_form(cl)
    n = cf.n
    truth = _true_rate_or_raise(cl)
    region = _region_or_default(cl, region)
    say(f"true local rate {truth:.6g} 1/s; sampling {region.describe(n)}")

    fam = LyapunovFamily(cf, "phi", phi)
    fam_opt = LyapunovFamily(cf, structure) if optimize else None
    samples, d, origin = _design_terms(cf, region, (fam, fam_opt), n_samples, n_boundary, seed, say)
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

    # mu (the paper's and the corrected rate) and the sharp and optimized rates are independent: they run
    # concurrently, in threads (their compiled programs release the GIL). Their timings then overlap.
    (paper, corrected, mu_paper, eps_hi, eps_k1), (sharp, optimized, verify, worst) = run_concurrently(
        [
            functools.partial(_mu_rates, d, origin, samples, bounds, timings, say),
            functools.partial(
                _sharp_and_optimized,
                cf,
                (fam, fam_opt),
                region,
                d,
                samples,
                local,
                Jc,
                dx2,
                phi,
                truth,
                seed,
                n_verify,
                bisection_tol,
                optimize,
                structure,
                timings,
                say,
            ),  # fmt: skip
        ]
    )
    mark[0] = time.perf_counter()
    _cap_levels_at_boundary(cf, (fam, fam_opt), region, Jc, seed, sharp, corrected, optimized if optimize else None)
    falsifier = falsify_certificates(
        cf,
        (fam, fam_opt),
        region,
        (samples, verify),
        (sharp, corrected, optimized if optimize else None),
        _region_hessian(fam, fam_opt, Jc, region),
        seed,
        say=say,
    )
    lap("falsify")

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
        falsifier=falsifier,
        beta_min=bounds["beta_min"],
        beta_max=bounds["beta_max"],
        A_norm=bounds["A_norm"],
        Phi_norm=bounds["Phi_norm"],
    )
    if wants_proof(prove, n):
        prove_certificate(cert, prove_budget_s, seed, say)
        lap("prove")
    if empirical:
        _empirical(cert, n_traj, seed, say)
        lap("simulate")
    timings["total"] = time.perf_counter() - t0
    say(f"done in {timings['total']:.1f} s")
    return cert


def _design_terms(cf, region, fams, n_samples, n_boundary, seed, say):
    """The design samples and the pointwise terms on them: ``(samples, terms, terms at x*)``."""
    n = cf.n
    samples = draw_samples(cf, region, n_samples, n_boundary, seed)
    # the equilibrium itself is appended: its Upsilon enters mu (the other statistics use the samples only)
    d = pointwise(
        region_terms, fams, np.vstack([samples.x, np.zeros((1, 2 * n))]), progress=say.counter("design samples")
    )
    origin = {k: v[-1] for k, v in d.items()}
    d = {k: v[:-1] for k, v in d.items()}
    check_finite_terms(d, samples.x_original, n)
    return samples, d, origin


def _region_or_default(cl, region):
    """``region``, or the default region of ``cl`` when it is None; `InputError` for anything else."""
    region = default_region(cl) if region is None else region
    if not isinstance(region, (Box, Ball)):
        raise InputError(
            f"region must be a pbctune Box or Ball; got {type(region).__name__}. "
            "Build one with pb.Box(q_radius=..., p_radius=...) or pb.default_region(closed_loop)."
        )
    return region


def _mu_rates(d, origin, samples, bounds, timings, say):
    """The paper's rate (13) and the corrected one, with mu (timed as ``mu``)."""
    ts = time.perf_counter()
    out = _paper_and_corrected(d, origin, samples.on_boundary, **bounds)
    timings["mu"] = time.perf_counter() - ts
    say(f"paper (13): {out[0].rate:.4g}, corrected: {out[1].rate:.4g}")
    return out


def _sharp_and_optimized(
    cf, fams, region, d, samples, local, Jc, dx2, phi, truth, seed, n_verify, tol, optimize, structure, timings, say
):
    """The sharp rate, then the optimized certificate (`_optimize`) when asked: ``(sharp, optimized, verify, worst)``."""
    ts = time.perf_counter()
    sharp = _sharp(d, samples.on_boundary, local, Jc, dx2, phi)
    timings["sharp"] = time.perf_counter() - ts
    say(f"sharp rate {sharp.rate:.6g} 1/s (eps = {sharp.epsilon:.4g})")
    ts = time.perf_counter()
    optimized = RateCertificate("optimized", float("nan"), True, structure=structure, note="not computed")
    verify, worst = None, {}
    if optimize:
        optimized, verify, worst = _optimize(cf, fams, region, d, samples, Jc, truth, seed, n_verify, tol, say)
    timings["optimize"] = time.perf_counter() - ts
    return sharp, optimized, verify, worst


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


def wants_proof(prove, n: int) -> bool:
    """Whether ``prove`` (True, False or "auto") asks for a proof of a loop of ``n`` degrees of freedom."""
    return prove is True or (prove == "auto" and n <= AUTO_PROVE_MAX_DOF)


def check_prove_arguments(prove, budget) -> None:
    if prove not in (False, True, "auto"):
        raise InputError(f"prove must be False, True or 'auto'; got {prove!r}.")
    if isinstance(budget, bool) or not isinstance(budget, (int, float, np.floating)) or not float(budget) > 0:
        raise InputError(f"prove_budget_s must be a positive number of seconds, e.g. 60; got {budget!r}.")


def _region_hessian(fam, fam_opt, Jc, region):
    """``rc -> Hess S(x*)`` in the region's coordinates (the falsifier's face models)."""
    H1 = hessians_at_origin(fam)
    H2 = hessians_at_origin(fam_opt) if fam_opt is not None else None

    def hess(rc):
        if rc.structure in ("constant", "ATK"):
            assert H2 is not None  # such certificates with a finite rate come from fam_opt
            HH, HC = H2[0], H2[1]
            th = np.asarray(rc.theta, float).reshape(-1)
        else:
            HH, HC = H1[0], H1[1]
            th = np.atleast_1d(np.asarray(rc.epsilon, float))
        HS = np.asarray(HH) + np.tensordot(th, np.asarray(HC), 1)
        return Jc.T @ HS @ Jc if region.coordinates == "original" else HS

    return hess


def prove_certificate(cert, budget_s, seed, say) -> None:
    """`prove_rate` of the best certificate (the sharp one too if time is left); fills ``proven_rate``, ``proof``."""
    from .._errors import PbcError
    from ._proof_rate import prove_rate

    t0 = time.perf_counter()
    names = [cert.best.name] + (["sharp"] if cert.best.name != "sharp" else [])
    for name in names:
        left = budget_s - (time.perf_counter() - t0)
        if left < 1.0:
            break
        say(f"proving the {name} certificate (budget {left:.0f} s)")
        # the set {S <= c (1 - 1e-6)}: the falsifier puts c within 1e-9 of min S on the faces, where (a) would need
        # boxes of 1e-6 of the region; the proof's level is reported with it
        level = float(getattr(cert, name).level) * (1 - 1e-6)
        try:
            pf = prove_rate(cert, name, level=level, budget_s=left, seed=seed, method="split")
        except PbcError as exc:  # e.g. a primitive the interval interpreter does not cover, or a Ball region
            cert.proof = {"status": "inconclusive", "certificate": name, "reason": str(exc)}
            continue
        d = dict(pf.to_dict(), certificate=name)
        if (
            cert.proof is None
            or "reason" in cert.proof
            or (np.isfinite(pf.proven_rate) and not pf.proven_rate <= cert.proven_rate)
        ):
            cert.proof = d
            if np.isfinite(pf.proven_rate):
                cert.proven_rate = float(pf.proven_rate)
        say(f"proof of {name}: {pf.status}, proven rate {pf.proven_rate:.6g} 1/s in {pf.seconds:.1f} s")
        if np.isfinite(cert.proven_rate):
            break
