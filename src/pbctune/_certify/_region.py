"""Regions around the equilibrium on which certificates are computed (boxes and balls)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc

from .._errors import InputError

__all__ = ["Box", "Ball", "default_region"]


@dataclass(frozen=True)
class Box:
    """Axis-aligned box ``|q - q*|_i <= q_radius_i``, ``|p|_i <= p_radius_i``.

    Parameters
    ----------
    q_radius, p_radius : float or array_like (n,)
        Half-widths for the configuration error and the momenta.
    coordinates : {"original", "canonical"}
        ``"original"``: the coordinates ``(qq - q*, pp)`` of (16)-(17) (default);
        ``"canonical"``: ``(q, p)`` of (1) after (36).
    """

    q_radius: object
    p_radius: object
    coordinates: str = "original"

    def half_widths(self, n):
        qr = np.broadcast_to(np.asarray(self.q_radius, dtype=float), (n,))
        pr = np.broadcast_to(np.asarray(self.p_radius, dtype=float), (n,))
        if np.any(qr <= 0) or np.any(pr <= 0):
            raise InputError(
                f"Box: every half-width must be a positive, finite number; got q_radius={self.q_radius!r}, "
                f"p_radius={self.p_radius!r}. Give radii > 0 (one per coordinate, or one for all)."
            )
        return np.concatenate([qr, pr])

    def sample_unit(self, n, count, rng, boundary=False):
        """Points of the unit box ``[-1, 1]^(2n)`` (interior, or on its faces)."""
        d = 2 * n
        m = int(np.ceil(np.log2(max(count, 2))))
        pts = qmc.Sobol(d, scramble=True, seed=rng).random_base2(m)[:count] * 2 - 1
        if boundary:
            axis = rng.integers(0, d, size=count)
            sign = rng.choice([-1.0, 1.0], size=count)
            pts[np.arange(count), axis] = sign
        return pts

    def scale(self, n, unit):
        return unit * self.half_widths(n)

    def describe(self, n):
        h = self.half_widths(n)
        return {"type": "box", "coordinates": self.coordinates, "q_radius": h[:n].tolist(), "p_radius": h[n:].tolist()}


@dataclass(frozen=True)
class Ball:
    """Euclidean ball ``||(q - q*, p)|| <= radius`` (weighted by ``scale`` if given).

    Parameters
    ----------
    radius : float
    coordinates : {"original", "canonical"}
    """

    radius: float
    coordinates: str = "original"

    def sample_unit(self, n, count, rng, boundary=False):
        d = 2 * n
        m = int(np.ceil(np.log2(max(count, 2))))
        u = qmc.Sobol(d, scramble=True, seed=rng).random_base2(m)[:count]
        from scipy.special import ndtri

        z = ndtri(np.clip(u, 1e-12, 1 - 1e-12))
        z /= np.linalg.norm(z, axis=1, keepdims=True)
        if boundary:
            return z
        r = rng.uniform(size=(count, 1)) ** (1.0 / d)
        return z * r

    def scale(self, n, unit):
        return unit * self.radius

    def describe(self, n):
        return {"type": "ball", "coordinates": self.coordinates, "radius": float(self.radius)}


def default_region(closed_loop, q_radius=0.1, v_radius=0.5) -> Box:
    """A box of ``|q - q*|_i <= 0.1`` rad and momenta of velocities up to ``0.5`` per joint.

    The momentum half-widths are ``v_radius * sum_j |M_ij(q*)|`` so that the box
    is meaningful in physical units whatever the inertias.

    Parameters
    ----------
    closed_loop : ClosedLoop
    q_radius : float or array_like (n,)
        Half-width in ``q - q*`` per joint (rad or m).
    v_radius : float
        Joint speed (rad/s or m/s) that sets the momentum half-widths.

    Returns
    -------
    Box
        In the coordinates of (16)-(17).
    """
    M = np.asarray(closed_loop.system.M(closed_loop.q_star))
    return Box(q_radius=q_radius, p_radius=v_radius * np.abs(M).sum(axis=1))
