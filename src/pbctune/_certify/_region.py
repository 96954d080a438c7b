"""Regions around the equilibrium on which certificates are computed (boxes and balls)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc

from .._errors import EquilibriumError, InputError
from .._util._options import COORDINATE_CHOICES, check_choice

__all__ = ["Box", "Ball", "default_region", "check_joint_limits"]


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

    def __post_init__(self):
        check_choice(self.coordinates, COORDINATE_CHOICES, "Box coordinates")
        _radius(self.q_radius, "Box q_radius", None)
        _radius(self.p_radius, "Box p_radius", None)

    def half_widths(self, n):
        qr = _radius(self.q_radius, "Box q_radius", n)
        pr = _radius(self.p_radius, "Box p_radius", n)
        return np.concatenate([qr, pr])

    def sample_unit(self, n, count, rng, boundary=False):
        """Points of the unit box ``[-1, 1]^(2n)`` (interior, or on its faces)."""
        d = 2 * n
        m = int(np.ceil(np.log2(max(count, 2))))
        pts = qmc.Sobol(d, scramble=True, seed=rng).random_base2(m)[:count] * 2 - 1  # pyright: ignore[reportCallIssue]  # scipy's rng-transition decorator still accepts seed=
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

    def __post_init__(self):
        check_choice(self.coordinates, COORDINATE_CHOICES, "Ball coordinates")
        r = _radius(self.radius, "Ball radius", None)
        if r.ndim:
            raise InputError(f"Ball radius must be one positive number; got {self.radius!r}.")

    def sample_unit(self, n, count, rng, boundary=False):
        d = 2 * n
        m = int(np.ceil(np.log2(max(count, 2))))
        u = qmc.Sobol(d, scramble=True, seed=rng).random_base2(m)[:count]  # pyright: ignore[reportCallIssue]  # scipy's rng-transition decorator still accepts seed=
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
    n = closed_loop.n
    qr = _radius(q_radius, "q_radius", n)
    vr = _radius(v_radius, "v_radius", None)
    if vr.ndim:
        raise InputError(f"v_radius must be one positive number (a joint speed); got {v_radius!r}.")
    M = np.asarray(closed_loop.system.M(closed_loop.q_star))
    if not np.all(np.isfinite(M)):
        raise InputError(f"M(q*) is not finite at q* = {np.asarray(closed_loop.q_star).tolist()}: {M.tolist()}.")
    return Box(q_radius=qr if np.ndim(q_radius) else float(qr[0]), p_radius=float(vr) * np.abs(M).sum(axis=1))


def _radius(value, what, n):
    """A radius (one number, or ``n`` numbers when ``n`` is given): finite and > 0, else `InputError`."""
    if isinstance(value, (str, bytes, bool, np.bool_)) or value is None:
        raise InputError(f"{what} must be a positive number (or one per coordinate); got {value!r}.")
    try:
        r = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a positive number (or one per coordinate); got {value!r}.") from None
    if r.ndim > 1 or (r.ndim == 1 and (len(r) == 0 or (n is not None and len(r) not in (1, n)))):
        need = f"one number or {n} (one per coordinate)" if n is not None else "one number or one per coordinate"
        raise InputError(f"{what} has shape {r.shape}, the model needs {need}; got {value!r}.")
    if not np.all(np.isfinite(r)):
        raise InputError(f"{what} must be finite; got {value!r}. Give radii > 0 such as 0.1.")
    if np.any(r <= 0):
        raise InputError(
            f"{what} must be > 0 (a region of zero or negative width has no interior); got {value!r}. "
            "Give radii > 0 such as 0.1."
        )
    return r if n is None else np.broadcast_to(r, (n,)).astype(float)


def check_joint_limits(closed_loop, region=None):
    """Check ``q*`` (and the region) against the joint limits ``params["q_lower"/"q_upper"]`` where the model has them.

    Returns
    -------
    list of str
        Warnings: joints whose region ``q* +- q_radius`` (original-coordinate boxes) crosses a limit.

    Raises
    ------
    EquilibriumError
        ``q*`` lies outside a joint's limits (the robot cannot hold it).
    """
    params = getattr(closed_loop.system, "params", None) or {}
    lo, hi = params.get("q_lower"), params.get("q_upper")
    if lo is None or hi is None:
        return []
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    qs = np.asarray(closed_loop.q_star, dtype=float)
    if lo.shape != qs.shape or hi.shape != qs.shape:
        return []
    names = list(params.get("joint_names") or [f"q{i + 1}" for i in range(len(qs))])
    out = np.nonzero((qs < lo) | (qs > hi))[0]
    if len(out):
        bad = "; ".join(f"{names[i]} (q{i + 1}) = {qs[i]:.6g} not in [{lo[i]:.6g}, {hi[i]:.6g}]" for i in out)
        raise EquilibriumError(
            f"q* lies outside the joint limits of {closed_loop.system.name}: {bad}. Choose q* inside the limits "
            "(pbctune models lists them in the model's parameters)."
        )
    warn = []
    if isinstance(region, Box) and region.coordinates == "original":
        h = region.half_widths(len(qs))[: len(qs)]
        for i in np.nonzero((qs - h < lo) | (qs + h > hi))[0]:
            warn.append(
                f"the region |q{i + 1} - q*| <= {h[i]:.4g} crosses the limits [{lo[i]:.6g}, {hi[i]:.6g}] of "
                f"{names[i]}: part of it cannot be reached"
            )
    return warn
