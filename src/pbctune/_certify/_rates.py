"""Scalar rates of Theorem 1 and Proposition 3: paper (13), corrected (E6-E7), sharp, and the constants k1, k2."""

from __future__ import annotations

import numpy as np
import scipy.linalg

from .._errors import CertificateError
from ._pointwise import min_eig_over, min_eig_values
from ._result import RateCertificate


def _gen_min_eig(A, B):
    """Smallest generalized eigenvalue of ``A v = lambda B v`` (``B`` positive definite)."""
    return float(scipy.linalg.eigh(0.5 * (A + A.T), 0.5 * (B + B.T), eigvals_only=True)[0])


def _local_rate_of(HH, HC, HHd, HCd, theta):
    """Exact rate of ``S`` at the equilibrium: ``(1/2) min eig(-Hess Sdot, Hess S)`` (-inf if Hess S not PD)."""
    HS = HH + np.tensordot(theta, HC, axes=1)
    HSd = HHd + np.tensordot(theta, HCd, axes=1)
    if np.linalg.eigvalsh(0.5 * (HS + HS.T))[0] <= 0:
        return -np.inf
    return 0.5 * _gen_min_eig(-HSd, HS)


def _sublevel_rate(H, C, Hd, Cd, onb, theta):
    """``(rate, level, inside)`` of ``S = H + C theta`` on samples: min of ``-Sdot/(2S)`` over ``{S < c}``.

    ``c`` is the smallest ``S`` on the region's boundary; ``-inf`` if ``S`` is
    not positive on the samples.
    """
    S = H + C @ theta
    Sd = Hd + Cd @ theta
    if np.any(S <= 0):
        return -np.inf, np.nan, None
    c = S[onb].min()
    inside = (S < c) & ~onb
    if not np.any(inside):
        return np.inf, c, inside
    return float(np.min(-Sd[inside] / (2 * S[inside]))), float(c), inside


def _k_constants(S, dx2, inside, HS_orig):
    """``k1, k2``: extremes of ``S / ||x - x*||^2`` over the sublevel set, with the exact limit at ``x*``."""
    lam = np.linalg.eigvalsh(0.5 * (HS_orig + HS_orig.T)) / 2
    r = S[inside] / dx2[inside] if inside is not None and np.any(inside) else np.array([])
    k1 = min([lam[0]] + ([r.min()] if len(r) else []))
    k2 = max([lam[-1]] + ([r.max()] if len(r) else []))
    return float(k1), float(k2)


def _golden_max(f, a, b, iters=40):
    """Maximize a unimodal ``f`` on ``[a, b]`` (golden section); returns ``(x, f(x))``."""
    g = (np.sqrt(5) - 1) / 2
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iters):
        if fc >= fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    return (c, fc) if fc >= fd else (d, fd)


#: Points per call of the vectorized searches over eps: one block of `min_eig_values` holds 16 eps values.
_GRID = 16


def _grid_max(f_many, a, b, rel_tol=4e-9):
    """Maximize a unimodal ``f`` on ``[a, b]`` by nested grids of 16 points; returns ``(x, f(x))``.

    ``f_many(xs)`` evaluates ``f`` at a vector of points in one call (``mu`` at 16 values of eps costs one
    block of `min_eig_values`, the price of one). Each call shrinks the bracket around the best point to two
    grid steps (a factor 7.5), so the golden section's 40 sequential calls become 10.
    """
    best_x, best_f = a, -np.inf
    width0 = b - a
    while b - a > rel_tol * width0:
        xs = np.linspace(a, b, _GRID)
        fs = np.asarray(f_many(xs), float)
        k = int(np.argmax(np.where(np.isnan(fs), -np.inf, fs)))
        if fs[k] > best_f:
            best_x, best_f = float(xs[k]), float(fs[k])
        a, b = xs[max(k - 1, 0)], xs[min(k + 1, _GRID - 1)]
    return best_x, best_f


def _last_positive(f_many, lo, hi, iters=10):
    """``lo`` moved up to (within ``(hi/lo)^(17^-iters)``) the end of the interval where a concave ``f > 0``.

    ``f(lo) > 0`` on entry; 16 geometric points per call (10 calls: the bracket shrinks by 17^10 ~ 2^41).
    """
    for _ in range(iters):
        xs = np.geomspace(lo, hi, _GRID + 2)[1:-1]
        pos = np.asarray(f_many(xs)) > 0
        k = int(np.argmin(pos)) if not pos.all() else _GRID  # first non-positive (concave: positives first)
        lo, hi = (xs[k - 1] if k > 0 else lo), (xs[k] if k < _GRID else hi)
    return lo


class _Mu:
    """``mu(eps) = min_k lambda_min(P0_k + eps P1_k)`` over the samples, with an active set.

    The search over ``eps`` runs on the samples that are worst somewhere on a
    coarse grid (``lambda_min`` of each sample is concave in ``eps``);
    `exact` evaluates all samples (used for every reported value).
    """

    def __init__(self, P0, P1, grid):
        self.P0, self.P1 = P0, P1
        lam = min_eig_values(P0, P1, grid)  # (grid, k)
        self.grid_values = lam.min(axis=1)
        act = np.unique(np.argsort(lam, axis=1)[:, :48].ravel())
        self.aP0, self.aP1 = P0[act], P1[act]

    def many(self, eps):
        """``mu`` on the active set at each value of the vector ``eps`` (one call per 16 values)."""
        return min_eig_over(self.aP0, self.aP1, np.asarray(eps, float))

    def exact(self, eps):
        return float(min_eig_over(self.P0, self.P1, eps)[0])

    def exact_many(self, eps):
        """`exact` at each value of ``eps`` (one pass over the samples for up to 16 values)."""
        return [float(v) for v in min_eig_over(self.P0, self.P1, np.asarray(eps, float))]


def _finish(rc, H, C, Hd, Cd, onb, th, HH, HC, Jc, dx2):
    """Fill the level and ``k1, k2`` of a rate certificate from the design samples."""
    _, level, inside = _sublevel_rate(H, C, Hd, Cd, onb, th)
    HS = HH + np.tensordot(th, HC, axes=1)
    rc.level = level
    rc.k1, rc.k2 = _k_constants(H + C @ th, dx2, inside, Jc.T @ HS @ Jc)
    return rc


def _paper_and_corrected(d, origin, on_boundary, *, beta_min, beta_max, A_norm, Phi_norm):
    """The paper's rate (13) as printed and the corrected rate (ERRATA E6-E7) of ``S`` with one scalar eps.

    Returns ``(paper, corrected, mu at the paper's eps, right end of the eps range with mu > 0, the largest eps
    with k1 > 0)``.
    """
    P0 = np.concatenate([d["P0"], origin["P0"][None]])
    P1 = np.concatenate([d["P1"], origin["P1"][None]])
    grid = np.logspace(-12, 3, 31)
    mu = _Mu(P0, P1, grid)
    pos = np.nonzero(mu.grid_values > 0)[0]
    paper = RateCertificate("paper", float("nan"), False, note="(13) as printed: not a valid bound (ERRATA E7)")
    corrected = RateCertificate(
        "corrected",
        float("nan"),
        True,
        structure="phi",
        note="mu beta_min^2 / (beta_max (1 + eps ||Phi|| beta_max)), ERRATA E7",
    )
    eps_k1 = beta_min / (Phi_norm * beta_max**2)
    if not len(pos):
        return paper, corrected, float("nan"), 0.0, eps_k1
    # mu is concave in eps: its positive set is an interval; refine its right end
    j = pos[-1]
    lo_e = _last_positive(mu.many, grid[j], grid[min(j + 1, len(grid) - 1)])
    while mu.exact(lo_e) <= 0 and lo_e > grid[pos[0]]:
        lo_e *= 0.98
    eps_hi = lo_e

    def paper_f(le):
        e = np.exp(le)
        return beta_max * mu.many(e) / (1 + e * A_norm * beta_max)

    le, _ = _grid_max(paper_f, np.log(grid[pos[0]]) - 2, np.log(eps_hi))
    paper.epsilon = float(np.exp(le))

    def corr_f(le):
        e = np.exp(le)
        return mu.many(e) * beta_min**2 / (beta_max * (1 + e * Phi_norm * beta_max))

    top = min(eps_hi, eps_k1 * (1 - 1e-9))
    le, _ = _grid_max(corr_f, np.log(top) - 30, np.log(top))
    e = float(np.exp(le))
    # both reported values on every sample, in one pass (one block of eps values)
    mu_paper, mu_corr = mu.exact_many([paper.epsilon, e])
    paper.rate = float(beta_max * mu_paper / (1 + paper.epsilon * A_norm * beta_max))
    val = mu_corr * beta_min**2 / (beta_max * (1 + e * Phi_norm * beta_max))
    if val > 0:
        corrected.rate, corrected.epsilon = float(val), e
        corrected.level = _sublevel_rate(d["H"], d["C"], d["Hdot"], d["Cdot"], on_boundary, np.array([e]))[1]
        corrected.k1 = (beta_min - e * Phi_norm * beta_max**2) / 2
        corrected.k2 = (beta_max + e * Phi_norm * beta_max**2) / 2
    return paper, corrected, mu_paper, eps_hi, eps_k1


def _sharp(d, onb, local, Jc, dx2, phi):
    """The sharp rate: best scalar eps for min ``-Sdot/(2S)`` on the largest sampled sublevel set in the region."""
    H, C, Hd, Cd = d["H"], d["C"], d["Hdot"], d["Cdot"]
    HH, HC, HHd, HCd = local

    def sharp_f(le):
        th = np.array([np.exp(le)])
        r_loc = _local_rate_of(HH, HC, HHd, HCd, th)
        r_s, _, _ = _sublevel_rate(H, C, Hd, Cd, onb, th)
        return min(r_loc, r_s)

    lgrid = np.linspace(np.log(1e-9), np.log(1e3), 97)
    vals = np.array([sharp_f(le) for le in lgrid])
    if not np.any(vals > 0):
        raise CertificateError(
            f"no eps found for the region: for every eps in [1e-9, 1e3], S = H + eps p^T Phi grad U (Phi = {phi}) "
            "either fails to be positive on the samples or does not decrease on its largest sublevel set in the "
            "region. Shrink the region (q_radius, v_radius) or try phi='Ainv'."
        )
    jb = int(np.argmax(vals))
    le, val = _golden_max(sharp_f, lgrid[max(jb - 1, 0)], lgrid[min(jb + 1, len(lgrid) - 1)])
    if val < vals[jb]:
        le, val = lgrid[jb], vals[jb]
    th = np.array([np.exp(le)])
    return _finish(
        RateCertificate(
            "sharp",
            float(val),
            True,
            epsilon=float(th[0]),
            structure="phi",
            note=f"min -Sdot/(2S) on the largest sublevel set in the region, Phi = {phi}",
        ),
        H,
        C,
        Hd,
        Cd,
        onb,
        th,
        HH,
        HC,
        Jc,
        dx2,
    )
