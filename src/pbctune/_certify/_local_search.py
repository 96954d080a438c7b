r"""The falsifier's local searches: batched values of one ``S`` and the searches that move on them.

`_Fn` evaluates ``S``, ``Sdot`` and ``||x - x*||^2`` (`LyapunovFamily.terms`, (2), (8)) of one
certificate in region coordinates with one compiled program, and their Jacobians by central
differences through it. Each search here (L-BFGS-B on a face of the box, BFGS on a sphere, SLSQP
in ``{S <= c}``) is one blocking call of SciPy; `_Fn.lockstep` runs many of them concurrently so
that one compiled call serves every search's evaluations at once (`run_lockstep`).
"""

from __future__ import annotations

import threading
import warnings
from typing import Optional, overload

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import minimize

from .._util._checks import rest_state
from .._util._lockstep import run_lockstep
from .._util._program_cache import cached_jit
from ._region import Box


def _xs(cf):
    return rest_state(cf.q_star, cf.n)


def _S_Sd(fam, z, th, coords):
    """``S``, ``Sdot`` and ``||x - x*||^2`` (original coordinates) at region coordinates ``z``."""
    cf = fam.cf
    xs = _xs(cf)
    if coords == "original":
        dx = z
        xc = cf.to_canonical(xs + z)
    else:
        xc = z
        dx = cf.from_canonical(z) - xs
    H, C, Hd, Cd, _ = fam.terms(xc)
    return H + C @ th, Hd + Cd @ th, dx @ dx


@cached_jit
def _batch(fam, Z, th, coords):
    return jax.vmap(lambda z: _S_Sd(fam, z, th, coords))(Z)


class _Fn:
    """One ``S`` (family, theta) on one region: batched values and single-point values with Jacobians.

    Inside `lockstep`, every evaluation of a search (`batch`, `vj`) is a request that waits for the
    other searches' requests and is served with them by one compiled call (`run_lockstep`).
    """

    def __init__(self, fam, theta, region):
        self.fam, self.th = fam, jnp.asarray(np.asarray(theta, float).reshape(-1))
        self.coords = region.coordinates
        self.evals = 0
        self._count = threading.Lock()
        self._local = threading.local()  # per thread: the lockstep's ask, the Jacobian cache

    def _evaluate(self, Z):
        """``(S, Sdot, |dx|^2)`` at the rows of ``Z`` by the batched program (one compiled size)."""
        out = [[], [], []]
        size = 512  # one compiled size
        for s in range(0, len(Z), size):
            Zc = Z[s : s + size]
            Zp = np.vstack([Zc, np.zeros((size - len(Zc), Z.shape[1]))]) if len(Zc) < size else Zc
            S, Sd, r2 = _batch(self.fam, Zp, self.th, self.coords)
            for o, a in zip(out, (S, Sd, r2)):
                o.append(np.asarray(a)[: len(Zc)])
        return tuple(np.concatenate(o) for o in out)

    def _add(self, k):
        with self._count:
            self.evals += k

    def batch(self, Z):
        Z = np.atleast_2d(np.asarray(Z, float))
        self._add(len(Z))
        ask = getattr(self._local, "ask", None)
        return ask(Z) if ask is not None else self._evaluate(Z)

    def lockstep(self, tasks):
        """Run the searches ``tasks`` (callables without arguments) concurrently; their results in order."""

        def bind(task):
            def run(ask):
                self._local.ask = ask
                return task()

            return run

        return run_lockstep([bind(t) for t in tasks], self._evaluate)

    def vj(self, z):
        """``[S, -Sdot/(2S), S/|dx|^2]`` at ``z`` and their Jacobian (3, d) by central differences.

        The 2d + 1 points go through the batched program (compiled once per structure, shared with
        `batch`), so the local searches need no compiled Jacobian of their own (a jacfwd of Sdot
        costs minutes of compilation per model on 2 cores). The searches only use the Jacobian to
        move; every value they report is re-evaluated exactly by `batch`.
        """
        z = np.asarray(z, float)
        key = z.tobytes()
        cache = getattr(self._local, "cache", None)
        if cache is None:
            cache = self._local.cache = {}
        hit = cache.get(key)
        if hit is None:
            d = len(z)
            h = 1e-6 * np.maximum(1.0, np.abs(z))
            Z = np.vstack([z, z + np.diag(h), z - np.diag(h)])
            S, Sd, r2 = self.batch(Z)
            with np.errstate(divide="ignore", invalid="ignore"):
                V = np.stack([S, -Sd / (2 * S), S / r2])  # (3, 2d + 1)
            J = (V[:, 1 : d + 1] - V[:, d + 1 :]) / (2 * h)
            hit = (V[:, 0], J)
            self._add(1 - len(Z))  # count one evaluation per point asked for (batch counted them all)
            if len(cache) > 64:
                cache.clear()
            cache[key] = hit
        return hit


@overload
def _half(region: Box, n) -> np.ndarray: ...
@overload
def _half(region: object, n) -> Optional[np.ndarray]: ...
def _half(region, n) -> Optional[np.ndarray]:
    return np.asarray(region.half_widths(n), float) if isinstance(region, Box) else None


def _in_region(region, n, Z):
    if isinstance(region, Box):
        return np.all(np.abs(Z) <= _half(region, n), axis=1)
    return np.linalg.norm(Z, axis=1) <= region.radius


def _face_search(fn: _Fn, h, j, s, z0, scale):
    """L-BFGS-B on the face ``z_j = s h_j`` of the box from ``z0``: ``(S, z)`` at the point reached."""
    d = len(h)
    free = np.array([k for k in range(d) if k != j])

    def full(u):
        z = np.empty(d)
        z[free] = u * h[free]
        z[j] = s * h[j]
        return z

    def fg(u):
        v, J = fn.vj(full(u))
        g = J[0][free] * h[free] / scale
        if not np.isfinite(v[0]) or not np.all(np.isfinite(g)):
            return 1e300, np.zeros_like(u)
        return float(v[0] / scale), g

    res = minimize(
        fg,
        z0[free] / h[free],
        jac=True,
        method="L-BFGS-B",
        bounds=[(-1.0, 1.0)] * len(free),
        options={"maxiter": 200, "ftol": 1e-16, "gtol": 1e-13},
    )
    z = full(np.clip(res.x, -1.0, 1.0))
    return float(fn.batch(z[None])[0][0]), z


def _sphere_search(fn: _Fn, r, z0, scale):
    """BFGS on the sphere ``|z| = r`` from ``z0``: ``(S, z)`` at the point reached."""

    def fg_ball(y):
        ny = np.linalg.norm(y)
        z = r * y / ny
        v, J = fn.vj(z)
        # d z / d y = r (I - y y^T / |y|^2) / |y|
        g = (r / ny) * (J[0] - (J[0] @ y) * y / ny**2)
        if not np.isfinite(v[0]):
            return 1e300, np.zeros_like(y)
        return float(v[0] / scale), g / scale

    res = minimize(fg_ball, z0 / r, jac=True, method="BFGS", options={"maxiter": 200, "gtol": 1e-12})
    z = r * res.x / np.linalg.norm(res.x)
    return float(fn.batch(z[None])[0][0]), z


def _repair(fn, region, n, level, z):
    """``z`` moved into ``{S <= c}`` and the region: clipped to the box, then shrunk along its ray."""
    z = np.asarray(z, float)
    if isinstance(region, Box):
        h = _half(region, n)
        z = np.clip(z, -h, h)
    else:
        nz = np.linalg.norm(z)
        if nz > region.radius:
            z = z * region.radius / nz
    S = fn.batch(z[None])[0][0]
    if S <= level:
        return z
    lo, hi = 0.0, 1.0
    for _ in range(3):  # 63 trial scalings per call: the largest prefix of the ray in the set
        t = np.linspace(lo, hi, 65)[1:-1]
        St = fn.batch(t[:, None] * z[None])[0]
        bad = ~(St <= level)
        k = int(np.argmax(bad)) if np.any(bad) else len(t)
        lo, hi = (t[k - 1] if k > 0 else lo), (t[k] if k < len(t) else hi)
    return lo * z


def _set_search(fn: _Fn, region, n, level, z0, which, sign, maxiter):
    """SLSQP on ``sign * vals[which]`` over ``{S <= c}`` and the region from ``z0``; the point reached, repaired."""
    d = 2 * n
    h = _half(region, n) if isinstance(region, Box) else np.full(d, region.radius)
    # scaled by the start's own size (a state far inside a large region is searched at its scale)
    a = np.abs(z0)
    sc = np.minimum(h, np.maximum(a, 0.1 * np.max(a / h) * h))
    sc = np.where(sc > 0, sc, h)

    def obj(u):
        v, _ = fn.vj(u * sc)
        return float(sign * v[which]) if np.isfinite(v[which]) else 1e300

    def jac(u):
        v, J = fn.vj(u * sc)
        g = sign * J[which] * sc
        return g if np.all(np.isfinite(g)) else np.zeros(d)

    cons = [
        {
            "type": "ineq",
            "fun": lambda u: float((level - fn.vj(u * sc)[0][0]) / level),
            "jac": lambda u: -fn.vj(u * sc)[1][0] * sc / level,
        }
    ]
    if isinstance(region, Box):
        bounds = [(-b, b) for b in h / sc]
    else:
        r2 = region.radius**2
        cons.append(
            {
                "type": "ineq",
                "fun": lambda u: 1.0 - float((u * sc) @ (u * sc)) / r2,
                "jac": lambda u: -2 * u * sc**2 / r2,
            }
        )
        bounds = None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            res = minimize(
                obj,
                z0 / sc,
                jac=jac,
                method="SLSQP",
                bounds=bounds,
                constraints=cons,
                options={"maxiter": maxiter, "ftol": 1e-12},
            )
            u = res.x
        except (ValueError, ArithmeticError):
            u = z0 / sc
    return _repair(fn, region, n, level, u * sc)
