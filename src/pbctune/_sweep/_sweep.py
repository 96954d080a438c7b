"""`sweep`: rates of a PID-PBC closed loop over a grid or a quasi-random sample of gains, equilibria and parameters."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any, Callable, Mapping, Optional, Sequence, Union

import numpy as np

from .._certify._falsify import check_sample_plan
from .._errors import InputError
from .._util._checks import as_gain, check_flag, real_array
from .._util._parse import parse_seed
from ._dataset import FORMATS, assemble, write_csv, write_dataset
from ._evaluate import Job, padded_rows, prove_available
from ._execute import run_batches
from ._models import build_system, recipe
from ._plan import make_plan
from ._progress import SweepProgress
from ._spec import parse_vary, read_poses
from ._store import Store

if TYPE_CHECKING:  # xarray costs about 0.4 s to import: only sweeps load it
    import xarray as xr

__all__ = ["sweep"]


def _positive_int(v, name):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise InputError(f"{name} must be a positive integer; got {v!r}.")
    return int(v)


def _positive(v, name):
    try:
        x = float(v)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a positive number; got {v!r}.") from exc
    if not (np.isfinite(x) and x > 0):
        raise InputError(f"{name} must be a positive, finite number; got {v!r}.")
    return x


def sweep(
    model: Union[str, Callable],
    vary: Union[Mapping[str, Any], Sequence[str]] = (),
    *,
    kp: Any,
    ki: Any,
    q_star: Any,
    kd: Any = None,
    params: Optional[Mapping[str, float]] = None,
    gravity_compensation: bool = False,
    poses: Any = None,
    sample: Optional[int] = None,
    seed: int = 0,
    certified: bool = True,
    prove: bool = False,
    prove_budget_s: float = 60.0,
    n_samples: int = 4096,
    n_boundary: int = 2048,
    n_verify: int = 16384,
    optimize: bool = True,
    q_radius: float = 0.1,
    v_radius: float = 0.5,
    batch_size: int = 8,
    out: Union[str, os.PathLike, None] = None,
    format: str = "netcdf",
    figures: bool = True,
    resume: bool = False,
    workers: Optional[int] = None,
    scheduler: Any = None,
    progress: Any = False,
) -> xr.Dataset:
    """Rates of PID-PBC closed loops over a grid or a quasi-random sample of varied quantities.

    Each configuration's true local rate (`pbctune.local_rate`), sampled
    certified rate (`pbctune.certify`) and, when asked, proven rate, with
    its status and the reason where it has no rate.

    Parameters
    ----------
    model : str or callable
        ``"pera"``, ``"pendulum"``, ``"pelican"``, ``"panda"``, ``"ur5"``, a
        ``"module:function"`` name, or a module-level builder function
        (``builder(**params) -> MechanicalSystem``, importable on every worker).
    vary : mapping or sequence of str
        The varied quantities: ``{"kp2": values, "q2": values}`` or strings
        ``"kp2=1:20:8"`` (8 points), ``"kp2=1,5,10"``; with ``sample``, bounds
        ``{"kp2": (1, 20)}`` or ``"kp2=1:20"``. Names: gain entries as in
        `pbctune.gain_space` (``kp1``, ``ki3``, ``kp12``), equilibrium coordinates
        ``q1..qn``, builder keywords (``I3`` of `pbctune.models.pera`).
    kp, ki : array_like
        The fixed gains (length-m diagonal or m x m), entries overridden by ``vary``.
    q_star : array_like (n,)
        The fixed equilibrium.
    kd : array_like, optional
        Default zero (PI-PBC), as in `pbctune.pid_pbc`.
    params : mapping, optional
        Fixed builder keywords (e.g. ``{"I1": 0.03}``); default the builder's defaults.
    gravity_compensation : bool
        The law (35) instead of (21).
    poses : array_like (k, n) or path, optional
        Equilibria (a dimension ``pose``): an array or a ``.csv``/``.txt``/``.json``/``.npy`` file.
    sample : int, optional
        Draw this many configurations from a scrambled Sobol sample of the bounds
        (a dimension ``sample``) instead of the Cartesian product.
    seed : int
        Seed of the sample and of the certificates' samples.
    certified : bool
        Compute the sampled certified rate (False: true local rates only, all vmapped).
    prove : bool
        Also the proven rate, via ``certify(..., prove=True)``; where this pbctune has
        no prover yet, ``proven_rate`` is NaN and ``proof_status`` "not computed".
    prove_budget_s : float
        Wall-clock budget of each configuration's proof (``certify``'s ``prove_budget_s``).
    n_samples, n_boundary, n_verify, optimize : int, int, int, bool
        Passed to `certify` (reduce them for faster, coarser certificates).
    q_radius, v_radius : float
        Region of each certificate: ``default_region(closed_loop, q_radius, v_radius)``.
    batch_size : int
        Configurations per task (one vmapped program, one part file).
    out : str or path-like, optional
        Folder: ``plan.json``, ``parts/`` (one file per finished batch), then
        ``sweep.nc`` (or ``sweep.zarr``), ``sweep.csv`` and the figures.
    format : {"netcdf", "zarr"}
    figures : bool
        Write the PNG figures (heat maps, workspace maps) to ``out``.
    resume : bool
        Continue the sweep in ``out``, recomputing only the batches without a part.
    workers : int, optional
        Run on a `distributed.LocalCluster` of this many processes (one thread each).
    scheduler : str or distributed.Client, optional
        Run on an existing Dask cluster (address such as ``tcp://host:8786``).
    progress : bool, callable or {"rich", "lines", "auto"}
        Report finished batches on stderr, or pass each message to a callable.

    Returns
    -------
    xarray.Dataset
        Dimensions: one per varied quantity (``pose`` for poses, ``sample`` for a
        sample); variables ``true_local_rate``, ``certified_rate``, ``proven_rate``
        (1/s, NaN where not computed), ``status`` ("ok", "inadmissible", "unstable",
        "not certified", "error"), ``reason`` and ``proof_status``; attributes with
        the model, the fixed gains, the region, the version and the inputs.

    Raises
    ------
    InputError
        Malformed or unknown varied quantities, bad options, ``out`` holding another sweep.
    GainError
        Malformed fixed gains.

    Examples
    --------
    >>> import pbctune as pb
    >>> ds = pb.sweep("pendulum", ["kp=0.5,1,2"], kp=[1.0], ki=[10.0], q_star=[0.5], certified=False)  # doctest: +SKIP
    >>> ds.true_local_rate.values.round(6).tolist()  # doctest: +SKIP
    [1.0, 2.0, 4.0]
    """
    from .._tune._builders import _pid_layout

    if format not in FORMATS:
        raise InputError(f"format must be 'netcdf' or 'zarr'; got {format!r}.")
    batch_size = _positive_int(batch_size, "batch_size")
    n_samples, n_boundary, n_verify = (
        _positive_int(v, name)
        for v, name in ((n_samples, "n_samples"), (n_boundary, "n_boundary"), (n_verify, "n_verify"))
    )
    q_radius, v_radius = _positive(q_radius, "q_radius"), _positive(v_radius, "v_radius")
    prove_budget_s = _positive(prove_budget_s, "prove_budget_s")
    seed = parse_seed(seed, "seed")
    given = dict(gravity_compensation=gravity_compensation, certified=certified, prove=prove, optimize=optimize)
    flags = {k: check_flag(v, k) for k, v in given.items()}
    if flags["prove"] and not flags["certified"]:
        raise InputError(
            "prove=True needs certified=True (a proof is of a certificate's rate); drop prove or certify (CLI: "
            "--prove without --no-certify)."
        )
    if isinstance(vary, (str, bytes)):
        raise InputError(f"vary must be a list of NAME=VALUES strings, e.g. ['kp=0.5,1,2']; got the string {vary!r}.")
    rec = recipe(model, params)
    system = build_system(rec)
    n, m = system.n, system.m
    if flags["certified"]:  # the certificate's sample plan, once (else every configuration would fail alike)
        check_sample_plan(n, n_samples, n_boundary, n_verify, flags["optimize"])
    layout, gain_names = _pid_layout(m)
    gains = {
        "kp": as_gain(kp, m, "kp", definite="psd"),
        "ki": as_gain(ki, m, "ki", definite="pd"),
        "kd": as_gain(np.zeros(m) if kd is None else kd, m, "kd", definite="psd"),
    }
    q0 = _vector(q_star, n, "q_star")
    varies = parse_vary(vary, gain_names=gain_names, n=n, m=m, params=rec.varying, sample=sample is not None)
    pose_arr = None if poses is None else read_poses(poses, n)
    plan = make_plan(varies, pose_arr, n, sample=sample, seed=seed, batch_size=batch_size)
    opts = dict(
        gravity_compensation=flags["gravity_compensation"],
        certified=flags["certified"],
        prove=flags["prove"],
        certify={
            "n_samples": n_samples,
            "n_boundary": n_boundary,
            "n_verify": n_verify,
            "optimize": flags["optimize"],
            "seed": seed,
            "prove_budget_s": prove_budget_s,
        },
        region={"q_radius": q_radius, "v_radius": v_radius},
        batch_size=batch_size,
        seed=seed,
    )
    job, inputs = _job(rec, gains, layout, q0, plan, opts)
    digest = plan.digest(inputs)
    store = Store(out, digest, {"inputs": inputs, "plan": plan.describe()}, resume)
    results = _run(job, plan, store, progress, workers, scheduler, prove)
    attrs = _attrs(inputs, plan, digest, prove)
    ds = assemble(plan, results, attrs)
    if out is not None:
        write_dataset(ds, os.fspath(out), format)
        write_csv(plan, ds, os.path.join(os.fspath(out), "sweep.csv"))
        if figures:
            from ._figures import plot_sweep

            plot_sweep(ds, os.fspath(out))
    return ds


def _job(rec, gains, layout, q0, plan, opts) -> tuple:
    """The workers' `Job` and the plain-JSON inputs (attributes, plan digest) of a sweep."""
    from .._version import __version__

    varies = plan.varies
    job = Job(
        model=rec,
        gains=gains,
        gain_layout=layout,
        q_star=q0,
        gravity_compensation=opts["gravity_compensation"],
        certified=opts["certified"],
        prove=opts["prove"],
        certify_options=opts["certify"],
        q_radius=opts["region"]["q_radius"],
        v_radius=opts["region"]["v_radius"],
        varies=tuple((v.name, v.kind, v.index) for v in varies),
        pad=padded_rows(opts["batch_size"]),
        pose_names=tuple(c for c in plan.columns if c not in {v.name for v in varies} and c != "pose"),
    )
    inputs = {
        **rec.describe(),
        "kp": gains["kp"].tolist(),
        "ki": gains["ki"].tolist(),
        "kd": gains["kd"].tolist(),
        "q_star": q0.tolist(),
        **opts,
        "version": __version__,
    }
    return job, inputs


def _vector(v, n, name) -> np.ndarray:
    arr = real_array(v, name, f"give {n} finite numbers (one per joint)").ravel()
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be {n} finite numbers (one per joint); got {v!r}.")
    return arr


def _run(job, plan, store, progress, workers, scheduler, prove) -> dict:
    done = store.done()
    todo = [b for b in plan.batches if b.id not in done]
    results = dict(done)
    with SweepProgress(progress, plan.size) as say:
        if prove and not prove_available():
            say.message(
                "proven rates requested, but this pbctune's certify has no prove=True yet: proven_rate is NaN, "
                "proof_status 'not computed'"
            )
        where = (
            f"a LocalCluster of {workers} workers"
            if workers
            else ("the cluster at " + str(scheduler) if scheduler else "this process")
        )
        say.message(
            f"{plan.size} configurations in {len(plan.batches)} batches; {len(done)} batches already done, "
            f"{len(todo)} to compute on {where}"
        )
        left = [len(todo)]

        def on_done(res):
            if not res.get("task_failed"):
                store.write(res)
            results[int(res["id"])] = res
            left[0] -= 1
            say.batch(res, left[0])

        run_batches(job, todo, on_done, workers=workers, scheduler=scheduler)
        say.message(f"computed {len(todo)} batches, reused {len(done)}")
    return results


def _attrs(inputs, plan, digest, prove) -> dict:
    figures = ["true_local_rate"] + (["certified_rate"] if inputs["certified"] else [])
    if prove:
        figures.append("proven_rate" if prove_available() else "proven_rate (not computed: no prover in certify)")
    return {
        "title": "pbctune sweep",
        "model": inputs["model"],
        "model_parameters": inputs["parameters"],
        "model_options": inputs.get("model_options", {}),
        "controller": "PID-PBC " + ("(35) gravity-compensated" if inputs["gravity_compensation"] else "(21)"),
        "kp": inputs["kp"],
        "ki": inputs["ki"],
        "kd": inputs["kd"],
        "q_star": inputs["q_star"],
        "region": {"type": "box", "definition": "default_region(closed_loop, q_radius, v_radius)", **inputs["region"]},
        "figures": figures,
        "design": "Cartesian product" if plan.mode == "grid" else "quasi-random sample (scrambled Sobol)",
        "pbctune_version": inputs["version"],
        "plan_digest": digest,
        "inputs": {**inputs, "vary": [v.describe() for v in plan.varies]},
    }
