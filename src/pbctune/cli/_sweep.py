"""Command line: ``pbctune sweep`` (rates over grids or samples of gains, equilibria and model parameters, on Dask).

The model, its fixed gains and equilibrium come from the shared registry
(`pbctune.cli._registry`); the work is `pbctune.sweep`. Errors in the input
raise pbctune errors, which ``pbctune.cli.main`` turns into a message and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from .._errors import InputError
from ._options import add_model_arguments, add_prove_arguments
from ._registry import closed_loop_from_args, model_spec

__all__ = ["register", "cmd_sweep"]

_EPILOG = """examples:
  pbctune sweep --model pera --kp 5,15,20 --ki 200,250,350 --vary kp2=1:20:8 --vary q2=1.0:2.0:5 --out DIR
  pbctune sweep --model pera --vary I3=0.004:0.008:3 --vary ki3=100,200,350 --workers 2 --out DIR
  pbctune sweep --model pera --sample 256 --vary kp2=1:20 --vary ki3=50:400 --no-certify --out DIR
  pbctune sweep --model panda --gravity-compensation --poses poses.csv --scheduler tcp://HOST:8786 --out DIR
  pbctune sweep --model robot:ur10 --vary payload=0:5:6 --vary q2=-2:-1:5 --workers 2 --out DIR
  pbctune sweep --urdf arm.urdf --lock gripper=0 --vary kp1=5:50:10 --out DIR
  pbctune sweep --model my_arm.py:build --vary mass=0.5:2:4 --out DIR

--vary NAME=lo:hi:count (evenly spaced, endpoints included), NAME=v1,v2,... (a list), or NAME=lo:hi with
--sample N. Names: gain entries kp1..kpm, ki1..kim, kd1..kdm (1-based; off-diagonal kp12), equilibrium
coordinates q1..qn, model parameters (PERA: I1, I2, I3, m2, dc2, g; pendulum: m, l, g, b; URDF arms:
payload, at the last joint's link or --payload-link; a factory: its keyword arguments). --poses FILE:
one equilibrium a row (csv/txt, json, npy). An interrupted sweep continues with the same command and --resume.
Writes DIR/sweep.nc (or sweep.zarr), DIR/sweep.csv, figures, and DIR/parts/ (one file per finished batch)."""


def _params_from_args(args, name: str) -> dict:
    """Fixed model parameters given by options (PERA's --inertia); ``name`` is the resolved model name."""
    inertia = getattr(args, "inertia", None)
    if name == "pera" and inertia is not None:
        from .._util._parse import parse_vector

        i1, i2, i3 = parse_vector(inertia, 3, "--inertia")
        return {"I1": i1, "I2": i2, "I3": i3}
    if inertia is not None:
        raise InputError(f"--inertia applies to --model pera only; got --model {name}.")
    return {}


def _recipe_from_args(args, spec) -> tuple:
    """``(model, params)`` for `pbctune.sweep`: how every worker rebuilds this command line's model.

    Built-in models by name; ``--urdf FILE`` as ``urdf:/abs/FILE`` and ``robot:NAME`` with their
    ``--lock``/``--gravity``/``--urdf-damping``/``--payload`` options; ``file.py:factory`` with the file's
    absolute path (workers on other machines need the same file there).
    """
    from ._model_source import _urdf_kw
    from ._registry import _payload_parameter

    if spec.source == "built-in":
        params = _params_from_args(args, spec.name)
        name = spec.name
    elif spec.source == "urdf":
        name, params = "urdf:" + os.path.abspath(args.urdf), {}
    elif spec.source == "robot":
        name, params = str(args.model).lower(), {}
    else:
        where, _, attr = str(args.model).rpartition(":")
        if where.endswith(".py") or "/" in where or os.sep in where:
            where = os.path.abspath(where)
        name, params = f"{where}:{attr}", {}
    if spec.urdf is not None:
        params.update(_urdf_kw(args))
        if getattr(args, "payload", None) is not None:  # one value: closed_loop_from_args refused a range
            params.update(_payload_parameter(args, spec))
        if getattr(args, "payload_link", None) is not None:
            params["payload_link"] = args.payload_link
        from ._ranges import parameter_ranges

        # fixed link parameters (--param LINK.KIND=V; closed_loop_from_args refused ranges)
        given = parameter_ranges(args, spec.name, spec.source, urdf=True)
        params.update({k: float(v) for k, v in given.items() if not isinstance(v, tuple)})
    return name, params


def _progress_mode(args):
    if args.json or args.quiet:
        return False
    return "auto"


def cmd_sweep(args):
    """``pbctune sweep``: true local, sampled certified and (asked) proven rates over many configurations.

    Varies gain entries, equilibrium coordinates (or poses from a file) and
    model parameters over their Cartesian product (or a quasi-random sample);
    runs in this process, on ``--workers N`` local processes, or on an existing
    Dask cluster (``--scheduler``). A configuration without a rate is recorded
    with the reason; an interrupted sweep continues with ``--resume``.
    """
    from .._loop._pid import PIDPBC
    from .._sweep._sweep import sweep

    spec = model_spec(args)
    if spec.controller != "pid":
        raise InputError(
            f"pbctune sweep varies PID-PBC closed loops; --model {args.model} is an IDA-PBC design. "
            "Use pera, pendulum, pelican, panda or ur5."
        )
    if not args.vary and not args.poses:
        raise InputError("give at least one --vary NAME=VALUES (e.g. --vary kp2=1:20:8) or --poses FILE.")
    varied = {str(v).partition("=")[0].strip() for v in args.vary or []}
    if spec.urdf is not None and "payload" in varied and getattr(args, "payload", None) is None:
        args.payload = "0"  # the payload's values come from --vary; the fixed model (shapes, defaults) holds 0 kg
    _, system, cl = closed_loop_from_args(args)
    ctrl = cl.controller
    assert isinstance(ctrl, PIDPBC)  # spec.controller == "pid"
    model, params = _recipe_from_args(args, spec)
    ds = sweep(
        model,
        list(args.vary or []),
        kp=np.asarray(ctrl.KP),
        ki=np.asarray(ctrl.KI),
        kd=np.asarray(ctrl.KD),
        q_star=np.asarray(cl.q_star),
        params=params,
        gravity_compensation=bool(ctrl.gravity_compensation),
        poses=args.poses,
        sample=args.sample,
        seed=args.seed,
        certified=not args.no_certify,
        prove=args.prove,
        prove_budget_s=args.prove_budget,
        n_samples=args.samples,
        n_boundary=args.boundary_samples,
        n_verify=args.verify_samples,
        optimize=not args.no_optimize,
        q_radius=args.q_radius,
        v_radius=args.v_radius,
        batch_size=args.batch_size,
        out=args.out,
        format=args.format,
        figures=not args.no_figures,
        resume=args.resume,
        workers=args.workers,
        scheduler=args.scheduler,
        progress=_progress_mode(args),
    )
    summary = _summary(ds, args.out)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(_text(summary))
    return 0


def _summary(ds, out) -> dict:
    status = ds["status"].values.reshape(-1)
    counts = {s: int(c) for s, c in zip(*np.unique(status.astype(str), return_counts=True))}
    d = {"configurations": int(status.size), "dims": {k: int(v) for k, v in ds.sizes.items()}, "status": counts}
    for f in ("true_local_rate", "certified_rate", "proven_rate"):
        v = ds[f].values
        if np.isfinite(v).any():
            i = np.unravel_index(int(np.nanargmax(v)), v.shape)
            best = {dim: _plain(ds[dim].values[j]) for dim, j in zip(ds[f].dims, i)}
            d[f] = {"min": float(np.nanmin(v)), "max": float(np.nanmax(v)), "argmax": best}
    files = sorted(os.listdir(out))
    d["out"] = out
    d["files"] = [os.path.join(out, f) for f in files if f != "parts" and not f.startswith(".")]
    return d


def _plain(v):
    return v.item() if hasattr(v, "item") else v


def _text(s) -> str:
    lines = [f"{s['configurations']} configurations ({', '.join(f'{k} {v}' for k, v in s['dims'].items())})"]
    lines.append("status: " + ", ".join(f"{k} {v}" for k, v in s["status"].items()))
    for f in ("true_local_rate", "certified_rate", "proven_rate"):
        if f in s:
            r = s[f]
            lines.append(f"{f}: {r['min']:.6g} .. {r['max']:.6g} 1/s, largest at {r['argmax']}")
    lines.append("wrote " + ", ".join(s["files"]))
    return "\n".join(lines)


def register(subparsers):
    """Add the ``sweep`` sub-command to ``pbctune``'s parser."""
    p = subparsers.add_parser(
        "sweep",
        help="rates over grids or samples of gains, equilibria (poses) and model parameters, on Dask",
        description=cmd_sweep.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=_EPILOG,
    )
    add_model_arguments(p)
    p.add_argument("--vary", action="append", metavar="NAME=VALUES", help="a varied quantity (repeat the option)")
    p.add_argument("--poses", help="file of equilibria, one pose a row (a dimension 'pose')")
    p.add_argument("--sample", type=int, help="N configurations of a scrambled Sobol sample instead of the grid")
    p.add_argument("--seed", type=int, default=0, help="seed of the sample and of the certificates (default 0)")
    p.add_argument("--no-certify", action="store_true", help="true local rates only (no certificates)")
    add_prove_arguments(p, "each configuration's rate on its certified set")
    p.add_argument("--samples", type=int, default=4096, help="design samples per certificate (default 4096)")
    p.add_argument(
        "--boundary-samples", dest="boundary_samples", type=int, default=2048, help="face samples (default 2048)"
    )
    p.add_argument(
        "--verify-samples", dest="verify_samples", type=int, default=16384, help="verification samples (default 16384)"
    )
    p.add_argument("--no-optimize", action="store_true", help="skip the optimized certificate (sharp rate only)")
    p.add_argument("--q-radius", type=float, default=0.1, help="region half-width in q - q*, rad (default 0.1)")
    p.add_argument("--v-radius", type=float, default=0.5, help="region half-width in joint speed, rad/s (default 0.5)")
    p.add_argument("--batch-size", type=int, default=8, help="configurations per task and part file (default 8)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, help="start a local Dask cluster of N worker processes")
    where.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://10.0.0.5:8786")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--resume", action="store_true", help="continue the sweep in --out (compute the missing batches)")
    p.add_argument("--format", choices=["netcdf", "zarr"], default="netcdf", help="dataset format (default netcdf)")
    p.add_argument("--no-figures", action="store_true", help="do not write the PNG figures")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=cmd_sweep)
