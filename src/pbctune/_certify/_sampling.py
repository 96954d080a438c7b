"""Sample sets of a region: quasi-random interior, boundary faces, shells, and refinement near worst points."""

from __future__ import annotations

from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np

from .._util._options import COORDINATE_CHOICES, check_choice
from ._guards import check_finite_terms
from ._pointwise import (
    from_canonical_batch,
    pointwise,
    region_terms,
    to_canonical_batch,
)
from ._region import Box

__all__ = ["SampleSet"]


def _boundary_min(cf, fams, region, HS, Jc, S_of, seed, per_face=48):
    """``min S`` over points placed at and around each face's minimizer of ``S``'s quadratic model.

    For a box, the minimizer of ``x^T H x / 2`` on the hyperplane ``x_j = +-h_j`` is
    ``+-h_j H^-1 e_j / (H^-1)_jj``; it is clipped into the face and perturbed
    (``per_face`` points within 10 % of the box). For a ball: ``+-r`` times the
    eigenvectors of ``H``. ``H`` is ``Hess S`` in the region's coordinates.
    Lowering the certificate's level to this minimum keeps ``{S <= c}`` inside the
    region where the decrease was checked; the rate and ``k1, k2`` computed on
    the larger set remain valid on the smaller one.
    """
    n = cf.n
    rng = np.random.default_rng(seed + 3000)
    Ho = Jc.T @ HS @ Jc if region.coordinates == "original" else HS
    Ho = 0.5 * (Ho + Ho.T)
    pts = []
    if isinstance(region, Box):
        h = region.half_widths(n)
        G = np.linalg.inv(Ho)
        for j in range(2 * n):
            for s in (-1.0, 1.0):
                base = np.clip(s * h[j] * G[:, j] / G[j, j], -h, h)
                cloud = base + rng.normal(scale=0.1, size=(per_face, 2 * n)) * h
                cloud = np.clip(np.vstack([base, cloud]), -h, h)
                cloud[:, j] = s * h[j]
                pts.append(cloud)
    else:
        r = region.radius
        w, V = np.linalg.eigh(Ho)
        for k in range(min(3, 2 * n)):
            for s in (-1.0, 1.0):
                base = s * r * V[:, k]
                cloud = base + rng.normal(scale=0.1 * r, size=(per_face, 2 * n))
                cloud = np.vstack([base, cloud])
                pts.append(r * cloud / np.linalg.norm(cloud, axis=1, keepdims=True))
    D = np.vstack(pts)
    if region.coordinates == "original":
        xo = np.asarray(cf.closed_loop.x_star) + D
        xc = to_canonical_batch(cf, xo)
    else:
        xc = D
        xo = np.asarray(from_canonical_batch(cf, jnp.asarray(D)))
    dd = pointwise(region_terms, fams, xc)
    check_finite_terms(dd, xo, n, "boundary-search points")
    return float(np.min(S_of(dd)))


def _refine(cf, region, centers, per, seed) -> SampleSet:
    """Points near ``centers`` (original coordinates), perturbed by 5 % of the region and clipped to it."""
    n = cf.n
    rng = np.random.default_rng(seed)
    xs = np.concatenate([np.asarray(cf.q_star), np.zeros(n)])
    if isinstance(region, Box) and region.coordinates == "original":
        h = region.half_widths(n)
        pts = np.repeat(centers, per, axis=0) + rng.normal(scale=0.05, size=(len(centers) * per, 2 * n)) * h
        pts = xs + np.clip(pts - xs, -h, h)
    else:  # canonical box or ball: perturb in canonical coordinates, then map back
        c = np.asarray(to_canonical_batch(cf, jnp.asarray(centers)))
        scale = region.half_widths(n) if isinstance(region, Box) else np.full(2 * n, region.radius)
        pc = np.repeat(c, per, axis=0) + rng.normal(scale=0.05, size=(len(c) * per, 2 * n)) * scale
        if isinstance(region, Box):
            pc = np.clip(pc, -scale, scale)
        else:
            nr = np.linalg.norm(pc, axis=1, keepdims=True)
            pc = pc * np.minimum(1.0, region.radius / np.maximum(nr, 1e-300))
        if region.coordinates == "original":
            pts = xs + pc
        else:
            pts = np.asarray(from_canonical_batch(cf, jnp.asarray(pc)))
    xc = np.asarray(to_canonical_batch(cf, jnp.asarray(pts)))
    return SampleSet(x_original=pts, x=xc, on_boundary=np.zeros(len(pts), dtype=bool), method="refinement", seed=seed)


@dataclass
class SampleSet:
    """The points a certificate was checked on.

    Attributes
    ----------
    x_original : ndarray (k, 2n)
        States in the coordinates of (16)-(17) (``qq, pp``).
    x : ndarray (k, 2n)
        The same states in the coordinates of (1).
    on_boundary : ndarray of bool (k,)
        Points on the region's boundary (they fix the sublevel set).
    method : str
        How the points were drawn.
    """

    x_original: np.ndarray
    x: np.ndarray
    on_boundary: np.ndarray
    method: str
    seed: int
    info: dict = field(default_factory=dict)

    def __len__(self):
        return len(self.x)

    def describe(self):
        return {
            "method": self.method,
            "count": int(len(self)),
            "boundary_points": int(self.on_boundary.sum()),
            "seed": int(self.seed),
            **self.info,
        }


def draw_samples(cf, region, n_interior, n_boundary, seed, shells=(0.3, 0.1, 0.03)) -> SampleSet:
    """Scrambled-Sobol samples of ``region`` (interior, faces, and shrunken copies near the origin).

    Interior points are also scaled by each factor in ``shells`` to cover the
    neighbourhood of the equilibrium (the limit at the equilibrium itself is
    handled exactly by the local analysis of the certificate).
    """
    n = cf.n
    rng = np.random.default_rng(seed)
    ui = region.sample_unit(n, n_interior, rng)
    ub = region.sample_unit(n, n_boundary, rng, boundary=True)
    ns = max(n_interior // 4, 1)
    shell_pts = [ui[:ns] * s for s in shells]
    unit = np.vstack([ui, ub] + shell_pts)
    onb = np.zeros(len(unit), dtype=bool)
    onb[len(ui) : len(ui) + len(ub)] = True
    dx = region.scale(n, unit)
    xs = np.concatenate([np.asarray(cf.q_star), np.zeros(n)])
    from ._pointwise import from_canonical_batch, to_canonical_batch

    to_can = lambda X: to_canonical_batch(cf, X)  # noqa: E731
    from_can = lambda X: from_canonical_batch(cf, X)  # noqa: E731
    if region.coordinates == "original":
        xo = dx + xs
        xc = np.asarray(to_can(jnp.asarray(xo)))
    elif region.coordinates == "canonical":
        xc = dx
        xo = np.asarray(from_can(jnp.asarray(xc)))
    else:
        check_choice(region.coordinates, COORDINATE_CHOICES, "region.coordinates")
    method = (
        f"scrambled Sobol: {len(ui)} interior, {len(ub)} on the faces, {ns} x {len(shells)} in shells "
        f"scaled by {list(shells)}"
    )
    return SampleSet(x_original=xo, x=xc, on_boundary=onb, method=method, seed=seed)
