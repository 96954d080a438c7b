"""Evaluation of one batch of configurations (runs on a Dask worker or in-process).

Per batch: the system of its model parameters is built once per process
(`build_system`); every configuration's closed loop is built by `pid_pbc`
with all its checks (an inadmissible one is recorded with the reason); the
true local rates of all admissible ones come from one jitted, vmapped
Jacobian program over (K_P, K_I, K_D, q*), padded to a fixed batch shape and
sharded over the local JAX devices; the sampled certified rate is one
`certify` per configuration (reduced sample counts as asked), the proven
rate one ``certify(..., prove=True)`` where that exists. A configuration
that raises is recorded with its error; nothing here stops the sweep.
"""

from __future__ import annotations

import dataclasses
import inspect
from dataclasses import dataclass, field
from typing import Any

import jax
import numpy as np

from .._errors import CertificateError, EquilibriumError, GainError
from .._util._batch import pad_rows, pow2_bucket
from .._util._program_cache import cached_jit
from ._models import ModelRecipe, build_system
from ._plan import Batch

__all__ = ["Job", "evaluate_batch", "FIGURES", "prove_available"]

#: The per-configuration figures (float64 variables of the result).
FIGURES = ("true_local_rate", "certified_rate", "proven_rate")

NOT_COMPUTED = "not computed"


@dataclass(frozen=True)
class Job:
    """Everything a worker needs besides the batch (picklable; no system objects).

    Attributes
    ----------
    model : ModelRecipe
    gains : dict
        Base ``{"kp", "ki", "kd"}`` as ``(m, m)`` arrays.
    gain_layout : tuple
        ``(matrix, i, j)`` of each gain-vector entry (`pbctune.gain_space` order).
    q_star : ndarray
    gravity_compensation : bool
    certified, prove : bool
    certify_options : dict
        ``n_samples``, ``n_boundary``, ``n_verify``, ``optimize``, ``seed``, ``prove_budget_s`` of `certify`.
    q_radius, v_radius : float
        The region `default_region(closed_loop, q_radius, v_radius)` of each configuration.
    varies : tuple of (name, kind, index)
    pad : int
        Rows of the vmapped Jacobian program (one compiled shape for every batch).
    """

    model: ModelRecipe
    gains: dict
    gain_layout: tuple
    q_star: np.ndarray
    gravity_compensation: bool
    certified: bool
    prove: bool
    certify_options: dict
    q_radius: float
    v_radius: float
    varies: tuple
    pad: int
    pose_names: tuple = field(default=())


def prove_available() -> bool:
    """Whether `certify` takes ``prove=True`` (the rigorous prover of `pbctune._certify._proof`)."""
    from .._certify._certify import certify

    return "prove" in inspect.signature(certify).parameters


def _config(job: Job, batch: Batch, r: int):
    """``(model overrides, KP, KI, KD, q*)`` of row ``r`` of a batch."""
    mats = {k: np.array(v, dtype=np.float64) for k, v in job.gains.items()}
    q = np.array(job.q_star, dtype=np.float64)
    params = {}
    for name, kind, index in job.varies:
        v = float(batch.columns[name][r])
        if kind == "gain":
            mat, i, j = job.gain_layout[index]
            mats[mat][i, j] = mats[mat][j, i] = v
        elif kind == "q":
            q[index] = v
        else:
            params[index] = v
    for j, name in enumerate(job.pose_names):
        q[j] = float(batch.columns[name][r])
    return params, mats["kp"], mats["ki"], mats["kd"], q


@cached_jit
def _jacobians(system, gc, kd_zero, KP, KI, KD, Q):
    from .._loop._pid import pid_pbc

    def one(kp, ki, kd, q):
        cl = pid_pbc(system, kp, ki, kd, q_star=q, gravity_compensation=gc)
        # the static PI-PBC structure that pid_pbc picks for a concrete zero K_D (as pbctune.local_rate sees it)
        cl = dataclasses.replace(cl, controller=dataclasses.replace(cl.controller, kd_zero=kd_zero))
        return cl.jacobian()

    return jax.vmap(one)(KP, KI, KD, Q)


@cached_jit
def _hessians(system, Q):
    return jax.vmap(system.hess_U)(Q)


def _sharded(arrays, pad):
    """The stacked inputs placed across the local devices (one shard of rows each) when there are several."""
    devs = jax.local_devices()
    if len(devs) < 2 or pad % len(devs):
        return arrays
    mesh = jax.sharding.Mesh(np.array(devs), ("batch",))
    spec = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    return [jax.device_put(a, spec) for a in arrays]


def padded_rows(batch_size: int) -> int:
    """Rows of the compiled Jacobian program: a power of two >= the batch, a multiple of the local devices."""
    nd = len(jax.local_devices())
    p = pow2_bucket(batch_size)
    return int(-(-p // nd) * nd)


def true_rates(system, gc, KP, KI, KD, Q, pad) -> np.ndarray:
    """``-max Re lambda`` of the closed-loop Jacobians of stacked configurations (one compiled program per K_D kind).

    Rows with a zero ``K_D`` use the PI-PBC structure, as `pid_pbc` does for them.
    """
    k = len(KP)
    out = np.empty(k)
    zero = ~np.any(KD.reshape(k, -1), axis=1)
    for kd_zero in (True, False):
        rows = np.nonzero(zero == kd_zero)[0]
        for s in range(0, len(rows), pad):
            r = rows[s : s + pad]
            blocks = [pad_rows(np.asarray(a[r]), pad)[0] for a in (KP, KI, KD, Q)]
            J = np.asarray(_jacobians(system, gc, kd_zero, *_sharded(blocks, pad)))[: len(r)]
            out[r] = -np.linalg.eigvals(J).real.max(axis=1)
    return out


def _message(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def evaluate_batch(job: Job, batch: Batch) -> dict:
    """The figures of one batch.

    Returns
    -------
    dict
        ``id``, ``index`` (flat configuration numbers), the `FIGURES` (float
        lists, NaN where not computed), ``status``, ``reason`` and ``proof_status`` (str lists).
    """
    k = len(batch.index)
    res: dict[str, Any] = {f: [float("nan")] * k for f in FIGURES}
    res.update(id=int(batch.id), index=[int(i) for i in batch.index], status=["ok"] * k, reason=[""] * k)
    res["proof_status"] = [NOT_COMPUTED] * k

    def fail(r, status, why):
        res["status"][r], res["reason"][r] = status, why

    loops = _admissible(job, batch, fail)
    ok = [r for r in range(k) if loops[r] is not None]
    if ok:
        _fill_true_rates(job, loops, ok, res, fail)
    for r in ok:
        if res["status"][r] != "ok":
            continue
        tr = res["true_local_rate"][r]
        if not tr > 0:
            fail(
                r, "unstable", f"true local rate {tr:.6g} 1/s <= 0: the equilibrium is not locally exponentially stable"
            )
            continue
        if job.certified or job.prove:
            _certify_one(job, loops[r], r, res, fail)
    return res


def _admissible(job, batch, fail) -> list:
    """Per row: ``(system, KP, KI, KD, q*)``, or None with the reason recorded.

    The checks of `pid_pbc` (gain definiteness, assignable q*, condition (23)), with the Hessians of ``U`` at
    all the batch's equilibria from one vmapped program instead of one closed loop at a time.
    """
    from .._util._checks import as_gain

    rows = []
    for r in range(len(batch.index)):
        try:
            params, KP, KI, KD, q = _config(job, batch, r)
            system = build_system(job.model, params)
            m, n = system.m, system.n
            KP, KD = as_gain(KP, m, "K_P", definite="psd"), as_gain(KD, m, "K_D", definite="psd")
            KI = as_gain(KI, m, "K_I", definite="pd")
            system.check_assignable(q)
            if job.gravity_compensation and m != n:
                raise GainError(
                    "the gravity-compensated law (35) needs a fully actuated system (m = n); "
                    f"this one has m = {m} < n = {n}. Use gravity_compensation=False."
                )
            rows.append((system, KP, KI, KD, q))
        except (GainError, EquilibriumError) as exc:
            fail(r, "inadmissible", str(exc))
            rows.append(None)
        except Exception as exc:  # noqa: BLE001 - a configuration that raises is recorded, never stops the sweep
            fail(r, "error", _message(exc))
            rows.append(None)
    ok = [r for r in range(len(rows)) if rows[r] is not None]
    if not ok:
        return rows
    system = rows[ok[0]][0]
    G = np.asarray(system.G)
    if job.gravity_compensation:
        hess = np.zeros((len(ok), system.n, system.n))
    else:
        Q = np.stack([rows[r][4] for r in ok])
        hess = np.asarray(_hessians(system, pad_rows(Q, job.pad)[0]))[: len(ok)]
    for t, r in enumerate(ok):
        cond = hess[t] + G @ rows[r][2] @ G.T
        lam = np.linalg.eigvalsh(0.5 * (cond + cond.T)).min()
        if lam <= 0:
            which = "G K_I G^T" if job.gravity_compensation else "grad^2 U(q*) + G K_I G^T"
            fail(
                r,
                "inadmissible",
                f"condition (23) fails: {which} has smallest eigenvalue {lam:.3g} <= 0, so q* is not a strict "
                "minimum of U_d. Increase K_I (or, for an underactuated system, choose q* where the unactuated "
                "part of grad^2 U is positive definite).",
            )
            rows[r] = None
    return rows


def _fill_true_rates(job, loops, ok, res, fail) -> None:
    """The vmapped true local rates of the admissible rows (one program per model-parameter set)."""
    system = loops[ok[0]][0]
    stack = [np.stack([loops[r][i] for r in ok]) for i in (1, 2, 3, 4)]
    try:
        rates = true_rates(system, job.gravity_compensation, *stack, pad=job.pad)
    except Exception:  # noqa: BLE001 - fall back to one configuration at a time, recording each error
        rates = None
    for t, r in enumerate(ok):
        if rates is not None and np.isfinite(rates[t]):
            res["true_local_rate"][r] = float(rates[t])
            continue
        try:
            from .._loop._pid import pid_pbc
            from .._loop._spectra import local_rate

            system, KP, KI, KD, q = loops[r]
            cl = pid_pbc(system, KP, KI, KD, q_star=q, gravity_compensation=job.gravity_compensation)
            res["true_local_rate"][r] = float(local_rate(cl))
            if not np.isfinite(res["true_local_rate"][r]):
                fail(r, "error", "the closed-loop Jacobian at the equilibrium is not finite (NaN or inf)")
        except Exception as exc:  # noqa: BLE001 - recorded, never stops the sweep
            fail(r, "error", _message(exc))


def _certify_one(job, row, r, res, fail) -> None:
    """Sampled certified rate (and proven rate) of one configuration."""
    from .._certify._certify import certify
    from .._certify._region import default_region
    from .._loop._pid import pid_pbc

    o = job.certify_options
    kw: dict[str, Any] = dict(
        n_samples=o["n_samples"],
        n_boundary=o["n_boundary"],
        n_verify=o["n_verify"],
        optimize=o["optimize"],
        empirical=False,
        seed=o["seed"],
    )
    if job.prove and prove_available():
        kw["prove"] = True
        kw["prove_budget_s"] = o["prove_budget_s"]
    try:
        system, KP, KI, KD, q = row
        cl = pid_pbc(system, KP, KI, KD, q_star=q, gravity_compensation=job.gravity_compensation)
        cert = certify(cl, default_region(cl, q_radius=job.q_radius, v_radius=job.v_radius), **kw)
    except CertificateError as exc:
        fail(r, "not certified", str(exc))
        return
    except Exception as exc:  # noqa: BLE001 - recorded, never stops the sweep
        fail(r, "error", _message(exc))
        return
    if job.certified:
        res["certified_rate"][r] = float(cert.rate)
    if "prove" in kw:
        _record_proof(cert, r, res)


def _record_proof(cert, r, res) -> None:
    """The proof's rate and status: ``cert.proven_rate`` and ``cert.proof["status"]`` (see `certify`'s ``prove``)."""
    proof = getattr(cert, "proof", None)
    rate = float(getattr(cert, "proven_rate", float("nan")))
    status = proof.get("status") if isinstance(proof, dict) else getattr(proof, "status", None)
    res["proven_rate"][r] = rate
    res["proof_status"][r] = str(status) if status else NOT_COMPUTED
