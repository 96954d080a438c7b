r"""Adversarial falsifier of a sampled certificate (issue 10, item 4): local searches for counterexamples.

A sampled certificate claims, for ``S`` (its ``eps`` or ``theta``), a level ``c`` and a rate ``alpha``:

* ``{S <= c}`` stays inside the region: ``c <= min S`` over the region's faces;
* ``-Sdot / (2 S) >= alpha`` on ``{S <= c}``;
* ``k1 <= S / ||x - x*||^2 <= k2`` there.

Samples only find candidates. `falsify_certificates` attacks each claim with
local optimizers started from the worst samples, from points on the level
set's boundary (radial bisection of ``S = c`` along quasi-random directions) and
from the worst of `FRESH_POINTS` uniform states of the region at several scales:

* per face of a `Box` (every ``z_j = +-h_j``), L-BFGS-B minimizes ``S`` on the face
  (a `Ball`: BFGS on the sphere); the level is lowered below the smallest value found;
* SLSQP minimizes ``-Sdot / (2 S)`` subject to ``S <= c`` and the box; the final
  points are repaired into the set (clipped, then shrunk along their ray until
  ``S <= c``) and re-evaluated; the rate is lowered to the smallest value found
  (then searched again from there: the rate reported is one the search cannot refute);
* likewise ``S / ||x - x*||^2`` (``k1`` lowered, ``k2`` raised).

Everything is evaluated with the package's own ``S`` and ``Sdot`` (`LyapunovFamily.terms`,
(8)), the functions behind the sampled rates. What the falsifier did is recorded
per certificate (``Certificate.falsifier``). This is a search, not a proof: `prove_rate` proves.
"""

from __future__ import annotations

import functools
import time
from typing import Any

import jax.numpy as jnp
import numpy as np

from .._errors import SamplePlanError
from .._util._concurrent import run_concurrently
from ._local_search import _face_search, _Fn, _half, _in_region, _set_search, _sphere_search, _xs
from ._region import Box

__all__ = ["SamplePlanError", "check_sample_plan", "falsify_certificates", "face_minimum"]

#: Points of the design plan per dimension of the state (``d = 2n``): interior, boundary (two per face), verification.
MIN_PER_DIMENSION = {"n_samples": 16, "n_boundary": 4, "n_verify": 16}


def check_sample_plan(n, n_samples, n_boundary, n_verify, optimize) -> None:
    """Refuse sample plans with fewer than 16 d interior, 4 d boundary (2 per face) or 16 d verification points.

    ``d = 2n`` is the dimension of the region. Raises `SamplePlanError`.
    """
    d = 2 * int(n)
    plan = {"n_samples": n_samples, "n_boundary": n_boundary}
    if optimize:
        plan["n_verify"] = n_verify
    for key, value in plan.items():
        need = MIN_PER_DIMENSION[key] * d
        if isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value < need:
            what = {
                "n_samples": "interior design samples",
                "n_boundary": f"boundary samples (the region has {2 * d} faces)",
                "n_verify": "verification samples",
            }[key]
            raise SamplePlanError(
                f"{key}={value} is too thin a sample plan for a region of dimension 2n = {d}: at least "
                f"{MIN_PER_DIMENSION[key]} x {d} = {need} {what} are needed for the sampled rate and its "
                f"falsifier to mean anything (defaults: n_samples=4096, n_boundary=2048, n_verify=16384). "
                f"Give {key} >= {need}."
            )


# ----------------------------------------------------------------------------- faces: min S
def face_model_minima(HS, h):
    """The minimizer of ``z^T HS z`` on each face ``z_j = +-h_j`` of the box ``|z| <= h``, clipped to the box:
    ``2 d`` rows, face ``(j, -)`` then ``(j, +)``. A certificate's level is found near these points."""
    d = len(h)
    try:
        G = np.linalg.inv(0.5 * (HS + HS.T))
    except np.linalg.LinAlgError:
        G = np.eye(d)
    rows = []
    for j in range(d):
        for s in (-1.0, 1.0):
            z = np.clip(s * h[j] * G[:, j] / G[j, j], -h, h) if G[j, j] > 0 else np.zeros(d)
            z[j] = s * h[j]
            rows.append(z)
    return np.array(rows)


def _face_candidates(region, n, Z, rng, HS):
    """Points on the faces: given boundary samples, plus the minimizers of ``S``'s quadratic model per face."""
    d = 2 * n
    pts = [np.asarray(Z, float)] if Z is not None and len(Z) else []
    Ho = 0.5 * (HS + HS.T)
    if isinstance(region, Box):
        h = _half(region, n)
        for k, base in enumerate(face_model_minima(HS, h)):
            j = k // 2
            cloud = np.clip(base + rng.normal(scale=0.05, size=(8, d)) * h, -h, h)
            P = np.vstack([base, cloud])
            P[:, j] = base[j]
            pts.append(P)
    else:
        r = region.radius
        _, V = np.linalg.eigh(Ho)
        P = np.vstack([V.T, -V.T]) * r
        pts.append(P)
    return np.vstack(pts)


def face_minimum(fn: _Fn, region, n, boundary_points, rng, HS, *, per_face=1, deadline=np.inf):
    """``(min S found on the region's boundary, its point z, local searches run)``: L-BFGS-B per face of a box."""
    cand = _face_candidates(region, n, boundary_points, rng, HS)
    S, _, _ = fn.batch(cand)
    best_v, best_z = np.inf, None
    ok = np.isfinite(S)
    if np.any(ok):
        i = int(np.argmin(np.where(ok, S, np.inf)))
        best_v, best_z = float(S[i]), cand[i]
    scale = max(abs(best_v), 1e-300) if np.isfinite(best_v) else 1.0
    tasks = []
    if isinstance(region, Box):
        h = _half(region, n)
        d = 2 * n
        for j in range(d):
            for s in (-1.0, 1.0):
                on = np.abs(cand[:, j] - s * h[j]) <= 1e-12 * h[j]
                idx = np.nonzero(on & ok)[0]
                if not len(idx):
                    continue
                starts = cand[idx[np.argsort(S[idx])[:per_face]]]
                for i0, z0 in enumerate(starts):
                    if i0 > 0 and time.perf_counter() > deadline:
                        break  # the best start of every face is always searched
                    tasks.append(functools.partial(_face_search, fn, h, j, s, z0, scale))
    else:
        idx = np.argsort(np.where(ok, S, np.inf))[: 2 * per_face]
        for i0, z0 in enumerate(cand[idx]):
            if i0 > 0 and time.perf_counter() > deadline:
                break
            tasks.append(functools.partial(_sphere_search, fn, region.radius, z0, scale))
    for v, z in fn.lockstep(tasks):  # in task order: the same minimum as one search after the other
        if np.isfinite(v) and v < best_v:
            best_v, best_z = v, z
    runs = len(tasks)
    return best_v, best_z, runs


# ----------------------------------------------------------------------------- the set {S <= c}
def _level_boundary_points(fn: _Fn, region, n, level, rng, count=512):
    """Points on ``S = c`` (inside the region) by radial bisection along quasi-random directions, and inside it."""
    from scipy.stats import qmc

    d = 2 * n
    # scipy's @_transition_to_rng wrapper still accepts ``seed=``; its signature (what pyright sees) names only ``rng``
    u = qmc.Sobol(d, scramble=True, seed=rng).random(count) * 2 - 1  # pyright: ignore[reportCallIssue]
    if isinstance(region, Box):
        h = _half(region, n)
        u = u / np.max(np.abs(u), axis=1, keepdims=True)  # on the unit box's boundary
        D = u * h
    else:
        D = region.radius * u / np.linalg.norm(u, axis=1, keepdims=True)
    ts = np.geomspace(1e-7, 1.0, 36)
    S, _, _ = fn.batch((ts[:, None, None] * D[None]).reshape(-1, d))
    S = S.reshape(len(ts), count)
    above = ~(S <= level)  # NaN counts as above
    first = np.where(above.any(axis=0), np.argmax(above, axis=0), len(ts))
    lo = np.where(first > 0, ts[np.maximum(first - 1, 0)], 0.0)
    hi = np.where(first < len(ts), ts[np.minimum(first, len(ts) - 1)], 1.0)
    inner = first == len(ts)  # the whole ray is in the set (up to the region's boundary)
    lo[inner] = 1.0
    sel = (first > 0) & ~inner
    for _ in range(40):
        if not np.any(sel):
            break
        mid = 0.5 * (lo + hi)
        Sm, _, _ = fn.batch(mid[sel, None] * D[sel])
        okm = Sm <= level
        lo[sel] = np.where(okm, mid[sel], lo[sel])
        hi[sel] = np.where(okm, hi[sel], mid[sel])
    keep = lo > 0
    T = lo[keep]
    Dk = D[keep]
    # the set at every scale along the rays (a large region's worst states may lie far inside its level set)
    fr = np.concatenate([[1.0, 0.98, 0.9, 0.7, 0.5], np.geomspace(1e-7, 0.3, 24)])
    return np.vstack([(f * T)[:, None] * Dk for f in fr])


def _minimize_in_set(fn: _Fn, region, n, level, searches, deadline, min_starts=4):
    """Local minimizations on ``{S <= c}``, all in lockstep (`_Fn.lockstep`).

    ``searches`` lists ``(start, which, sign, maxiter)``: minimize ``sign * vals[which]`` (1:
    ``-Sdot/(2S)``, 2: ``S/|dx|^2``). Returns the final points (repaired into the set) in that order;
    past ``deadline``, only the first ``min_starts`` searches run.
    """
    tasks = []
    for i0, (z0, which, sign, maxiter) in enumerate(searches):
        if i0 >= min_starts and time.perf_counter() > deadline:
            break  # the first min_starts starts are always searched
        tasks.append(functools.partial(_set_search, fn, region, n, level, np.asarray(z0, float), which, sign, maxiter))
    return np.array(fn.lockstep(tasks)).reshape(-1, 2 * n)


def _tiny(region, n, Z):
    """Points too close to ``x*`` for a float ``-Sdot/(2S)`` (there the exact local rate of the certificate rules)."""
    h = _half(region, n) if isinstance(region, Box) else np.full(2 * n, region.radius)
    return np.max(np.abs(Z) / np.minimum(h, 1.0), axis=1) < 1e-5


def _attack_rate(fn, region, n, level, rate, pool, pool_values, rng, deadline, n_starts=8):
    """Smallest ``-Sdot/(2S)`` found on ``{S <= c}``: ``(value, point, local searches)``.

    ``pool_values``: ``fn.batch(pool)`` (shared with `_attack_envelope`).
    """
    S, Sd, _ = pool_values
    inside = (S <= level) & _in_region(region, n, pool) & ~_tiny(region, n, pool) & (S > 0)
    r = np.where(inside, -Sd / (2 * np.where(S > 0, S, 1.0)), np.inf)
    best = np.argsort(r)[:n_starts]
    starts = pool[best[np.isfinite(r[best])]]
    best_v = float(np.min(r)) if np.any(np.isfinite(r)) else np.inf
    best_z = pool[int(np.argmin(r))] if np.isfinite(best_v) else None
    runs = 0
    for rnd in range(2):
        if not len(starts) or (rnd > 0 and time.perf_counter() > deadline):
            break
        Z = _minimize_in_set(fn, region, n, level, [(z0, 1, 1.0, 40) for z0 in starts], deadline)
        runs += len(Z)
        if not len(Z):
            break
        S, Sd, _ = fn.batch(Z)
        ok = (S <= level) & (S > 0) & _in_region(region, n, Z) & ~_tiny(region, n, Z)
        rz = np.where(ok, -Sd / (2 * np.where(S > 0, S, 1.0)), np.inf)
        i = int(np.argmin(rz))
        improved = rz[i] < best_v * (1 - 1e-12)
        if improved:
            best_v, best_z = float(rz[i]), Z[i]
        if not improved or best_v >= rate:
            break
        # search again around what was found (the rate reported must survive a second attack)
        h = _half(region, n) if isinstance(region, Box) else np.full(2 * n, region.radius)
        assert best_z is not None  # improved: best_z = Z[i] above
        starts = np.vstack([best_z, best_z + rng.normal(scale=0.02, size=(3, 2 * n)) * h])
    return best_v, best_z, runs


def _attack_envelope(fn, region, n, level, pool, pool_values, deadline):
    """``(min, max)`` of ``S/|dx|^2`` found on ``{S <= c}`` (local searches from the extreme samples)."""
    S, _, r2 = pool_values
    inside = (S <= level) & _in_region(region, n, pool) & ~_tiny(region, n, pool) & (r2 > 0)
    if not np.any(inside):
        return np.inf, 0.0
    k = np.where(inside, S / np.where(r2 > 0, r2, 1.0), np.nan)
    lo_i = np.argsort(np.where(inside, k, np.inf))[:2]
    hi_i = np.argsort(np.where(inside, -k, np.inf))[:2]
    kmin, kmax = float(np.nanmin(k)), float(np.nanmax(k))
    # both directions in one lockstep (the first two starts of each always run)
    searches = [(z0, 2, 1.0, 20) for z0 in pool[lo_i]] + [(z0, 2, -1.0, 20) for z0 in pool[hi_i]]
    Z = _minimize_in_set(fn, region, n, level, searches, deadline, min_starts=len(searches))
    if len(Z):
        S2, _, r22 = fn.batch(Z)
        ok = (S2 <= level) & (r22 > 0) & ~_tiny(region, n, Z)
        if np.any(ok):
            kk = S2[ok] / r22[ok]
            kmin, kmax = min(kmin, float(kk.min())), max(kmax, float(kk.max()))
    return kmin, kmax


def _to_state(fn, region, z):
    cf = fn.fam.cf
    xs = np.asarray(_xs(cf))
    if region.coordinates == "original":
        return (xs + np.asarray(z)).tolist()
    return np.asarray(cf.from_canonical(jnp.asarray(z))).tolist()


#: Uniform states of the region added to the rate attack's starting pool, at the scales of `FRESH_SCALES`
FRESH_POINTS = 16384
FRESH_SCALES = (1.0, 0.6, 0.3, 0.1)


def _fresh_points(region, n, rng, count=FRESH_POINTS):
    """Uniform states of the region, each shrunk by a scale drawn from `FRESH_SCALES`.

    The design and verification samples can miss the basin of the slowest state. The slow soundness job
    found one such basin: a random 2-DoF loop sampled with 512 points, whose optimized certificate claimed
    0.319508 while a state at 0.6 of its level decays at 0.319174. These points cost one batched
    evaluation, and the local searches start from the worst of the whole pool.
    """
    d = 2 * n
    if isinstance(region, Box):
        U = rng.uniform(-1.0, 1.0, (count, d)) * _half(region, n)
    else:
        G = rng.normal(size=(count, d))
        U = region.radius * G / np.linalg.norm(G, axis=1, keepdims=True) * rng.uniform(size=(count, 1)) ** (1 / d)
    return U * rng.choice(FRESH_SCALES, size=(count, 1))


def _region_points(cf, region, sample_sets):
    """The sample sets' points in region coordinates, and which are on the boundary."""
    Z, onb = [], []
    xs = np.asarray(_xs(cf))
    for s in sample_sets:
        if s is None:
            continue
        Z.append(s.x_original - xs if region.coordinates == "original" else s.x)
        onb.append(s.on_boundary)
    return np.vstack(Z), np.concatenate(onb)


def falsify_certificates(cf, fams, region, sample_sets, certificates, local_hessians, seed, *, budget_s=None, say=None):
    """Attack each valid rate certificate's level, rate and envelope; lower what the searches refute.

    Parameters
    ----------
    cf : CanonicalForm
    fams : (LyapunovFamily, LyapunovFamily or None)
        The given-Phi family (sharp, corrected) and the optimized structure's.
    region : Box or Ball
    sample_sets : sequence of SampleSet
        Where the searches start (the worst points, and the boundary points for the faces).
    certificates : sequence of RateCertificate
        Modified in place (``level``, ``rate``, ``k1``, ``k2``, ``note``).
    local_hessians : callable
        ``local_hessians(rc) -> Hess S(x*)`` in region coordinates (face model points).

    budget_s : float or None
        None (the default): every start runs; the work is bounded by the fixed numbers of
        starts, and the result depends only on the inputs and ``seed`` (reproducible). A
        number: a wall-clock budget of the optional extra starts (the best start of every
        face, four rate starts and two envelope starts per direction run whatever the budget;
        ``complete`` is False where extra starts were skipped); results then depend on timing.

    Returns
    -------
    dict
        Per certificate name: what was searched and what changed.
    """
    n = cf.n
    Z, onb = _region_points(cf, region, sample_sets)
    live = [rc for rc in certificates if rc is not None and rc.valid and np.isfinite(rc.rate) and rc.level is not None]
    per = np.inf if budget_s is None else budget_s / max(len(live), 1)
    # The certificates are attacked concurrently, in threads (the searches' compiled programs release the
    # GIL): each attack has its own seed and touches only its own certificate, so each result is the one
    # it gives alone.
    tasks = [
        functools.partial(_falsify_one, k, rc, fams, region, n, Z, onb, local_hessians, seed, per)
        for k, rc in enumerate(live)
    ]
    report = {}
    for rc, info in zip(live, run_concurrently(tasks)):
        report[rc.name] = info
        if say is not None:
            say(
                f"falsifier on {rc.name}: level {info['claimed_level']:.7g} -> {rc.level:.7g}, rate "
                f"{info['claimed_rate']:.7g} -> {rc.rate:.7g} ({info['evaluations']} evaluations, {info['seconds']} s)"
            )
    return report


def _falsify_one(k, rc, fams, region, n, Z, onb, local_hessians, seed, per) -> dict:
    """Attack certificate ``rc`` (the ``k``-th live one): lower its level, rate and envelope in place."""
    t0 = time.perf_counter()
    deadline = t0 + per
    rng = np.random.default_rng(seed + 5000 + k)
    if rc.structure in ("constant", "ATK"):
        fam, th = fams[1], np.asarray(rc.theta, float).reshape(-1)
    else:
        fam, th = fams[0], np.atleast_1d(np.asarray(rc.epsilon, float))
    fn = _Fn(fam, th, region)
    info: dict[str, Any] = {"claimed_rate": float(rc.rate), "claimed_level": float(rc.level)}
    # (1) the level: min S over the faces
    fmin, fz, fr = face_minimum(fn, region, n, Z[onb], rng, local_hessians(rc), deadline=deadline)
    info["face_min_S"] = float(fmin)
    info["face_searches"] = int(fr)
    new_level = float(rc.level)
    if np.isfinite(fmin) and fmin * (1 - 1e-9) < new_level:
        new_level = float(fmin * (1 - 1e-9))
        info["face_witness"] = _to_state(fn, region, fz)
    info["level_lowered"] = bool(new_level < rc.level)
    rc.level = new_level
    # (2) the rate on {S <= c}
    pool = np.vstack([Z[~onb], _level_boundary_points(fn, region, n, rc.level, rng), _fresh_points(region, n, rng)])
    pool_values = fn.batch(pool)
    vmin, vz, rr = _attack_rate(fn, region, n, rc.level, rc.rate, pool, pool_values, rng, deadline + per)
    info["rate_searches"] = int(rr)
    info["min_rate_found"] = float(vmin) if np.isfinite(vmin) else None
    if vz is not None and np.isfinite(vmin):
        info["min_rate_state"] = _to_state(fn, region, vz)
    lowered = bool(np.isfinite(vmin) and vmin < rc.rate)
    info["rate_lowered"] = lowered
    if lowered:
        rc.rate = float(vmin)
        rc.note = (rc.note + "; " if rc.note else "") + (
            f"lowered from {info['claimed_rate']:.7g} by the falsifier (a state of the set decays at {vmin:.7g})"
        )
    # (3) the envelope constants
    if rc.k1 is not None and rc.k2 is not None:
        kmin, kmax = _attack_envelope(fn, region, n, rc.level, pool, pool_values, deadline + per)
        info["k1_claimed"], info["k2_claimed"] = float(rc.k1), float(rc.k2)
        if kmin < rc.k1:
            rc.k1 = float(kmin)
        if kmax > rc.k2:
            rc.k2 = float(kmax)
        info["envelope_changed"] = bool(rc.k1 < info["k1_claimed"] or rc.k2 > info["k2_claimed"])
    info["complete"] = bool(time.perf_counter() <= deadline + per)
    info["evaluations"] = int(fn.evals)
    info["seconds"] = round(time.perf_counter() - t0, 3)
    return info
