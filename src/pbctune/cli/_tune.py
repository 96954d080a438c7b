"""Command line: ``pbctune tune`` (gains for a prescribed rate) and ``pbctune ratemap`` (rates over gain grids).

Both read the model and the design point through the shared registry of
`pbctune.cli._registry`; errors in the input raise pbctune errors, which
``pbctune.cli.main`` turns into a message and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from .._errors import OptionError, PbcError
from .._util._io import atomic_write_text, check_output_dir
from .._util._parse import parse_positive, parse_vector
from ._model_source import joint_table
from ._options import (
    EXIT_NOT_REACHED,
    add_force_argument,
    add_model_arguments,
    add_prove_arguments,
    save_plot,
    seed_type,
)
from ._registry import closed_loop_from_args, parameter_ranges_from_args

__all__ = ["register", "cmd_tune", "cmd_ratemap"]


def _progress(args):
    return not (getattr(args, "json", False) or getattr(args, "quiet", False))


def _bounds_from_args(args):
    b = {}
    for key, lo in (("kp", 0.0), ("ki", 1e-6), ("kd", 0.0), ("kv", 1e-6)):
        hi = getattr(args, f"{key}_max", None)
        if hi is not None:
            if not (np.isfinite(hi) and hi > lo):
                raise PbcError(f"--{key}-max must be a finite number > {lo:g}; got {hi!r}.")
            b[key] = (lo, float(hi))
    return b


def cmd_tune(args):
    """``pbctune tune``: gains that reach a prescribed rate at the least cost, with their certificate.

    Prints the gains, the certified and true local rates reached, the simulation
    check and which gain to turn next (sensitivities); ``--json`` prints one
    object with ``kp``, ``ki``, ``kd`` (matrices), ``certified_rate``,
    ``true_local_rate``, ``target_rate`` and ``feasible``. Exit code 3 when the
    target cannot be reached within the bounds (the best reachable rate is
    reported), 2 for invalid input.
    """
    from .._tune._search import synthesize
    from .._tune._sensitivities import sensitivities

    if args.rate is None or not np.isfinite(args.rate) or args.rate <= 0:
        raise PbcError(f"--rate must be a positive number of 1/s (the target exponential rate); got {args.rate!r}.")
    if args.out is not None:
        check_output_dir(args.out, outputs=TUNE_OUTPUTS, force=args.force)
    spec, system, cl = closed_loop_from_args(args, allow_ranges=True)
    ranges, builder = parameter_ranges_from_args(args, spec)  # --inertia lo:hi, --param NAME=lo:hi, --payload lo:hi
    free = None
    if args.free:
        free = tuple(f.strip() for f in args.free.split(",") if f.strip())
    torque = None
    if args.torque_limit is not None:
        t = args.torque_limit.strip()
        if "," in t or t.startswith("["):
            torque = parse_vector(t, system.m, "--torque-limit")
            if min(torque) <= 0:
                raise PbcError(f"--torque-limit: every limit must be > 0 N m; got {args.torque_limit!r}.")
        else:
            torque = parse_positive(t, "--torque-limit", unit="N m")
    say = (lambda msg: print(f"[tune] {msg}", flush=True, file=sys.stderr)) if _progress(args) else None
    if ranges:
        return _tune_robust(args, cl, ranges, builder, free, torque, say)
    res = synthesize(
        cl,
        args.rate,
        certified=not args.local,
        structure=args.structure,
        free=free,
        cost=args.cost,
        bounds=_bounds_from_args(args),
        torque_limit=torque,
        separation=args.separation,
        simulate=not args.no_simulate,
        seed=args.seed,
        prove=args.prove,
        prove_budget_s=args.prove_budget,
        progress=say or False,
    )
    if args.json:
        print(json.dumps(res.to_dict(), indent=2))
    else:
        print(res.summary())
        try:
            print(joint_table(res.space.at(res.theta)))  # the synthesized gains by joint name
            sens = sensitivities(res.space.at(res.theta))
            print("which gain to turn next (true local rate at the synthesized gains):")
            print(sens.table())
        except PbcError as exc:  # pragma: no cover - message path
            print(f"(sensitivities unavailable: {exc})")
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        atomic_write_text(os.path.join(args.out, "synthesis.json"), res.to_json() + "\n")
        if res.simulation is not None:
            save_plot(res.plot, os.path.join(args.out, "synthesis.png"))
        if not args.json:
            print(f"wrote {args.out}/synthesis.json" + (" and synthesis.png" if res.simulation is not None else ""))
    return 0 if res.feasible else EXIT_NOT_REACHED


def _tune_robust(args, cl, ranges, builder, free, torque, say):
    """``pbctune tune --rate A`` with parameter ranges: gains whose robust certified rate reaches A."""
    from .._tune._robust_tune import robust_synthesize

    refused = [f for f, given in (("--local", args.local), ("--torque-limit", torque is not None)) if given]
    if refused:
        raise OptionError(
            f"{', '.join(refused)} with parameter ranges: robust tuning asks the robust certified rate (every "
            "parameter of the box) to reach --rate and runs no simulation check; leave them out, or give single "
            "parameter values."
        )
    res = robust_synthesize(
        cl,
        args.rate,
        ranges,
        builder=builder,
        structure=args.structure,
        free=free,
        cost=args.cost,
        bounds=_bounds_from_args(args),
        separation=args.separation,
        seed=args.seed,
        progress=say or False,
    )
    d = res.to_dict()
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        print(res.summary())
        print(joint_table(res.closed_loop))
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        atomic_write_text(os.path.join(args.out, "synthesis.json"), json.dumps(d, indent=2) + "\n")
        if not args.json:
            print(f"wrote {args.out}/synthesis.json")
    return 0 if res.feasible else EXIT_NOT_REACHED


#: The files ``pbctune tune --out`` writes (the only ones it replaces, with --force).
TUNE_OUTPUTS = ("synthesis.json", "synthesis.png")


def _ratemap_outputs(names):
    """``ratemap_<gains>.png/.csv/.json`` for the canonical gain ``names`` (those `RateMap` uses)."""
    stem = "ratemap_" + "_".join(names)
    return tuple(stem + ext for ext in (".png", ".csv", ".json"))


def _grid(lo, hi, k, log):
    return np.geomspace(lo, hi, k) if log else np.linspace(lo, hi, k)


def cmd_ratemap(args):
    """``pbctune ratemap``: the true local and certified rates over a grid of one gain (curve) or two (heat map).

    Writes ``ratemap_<gains>.png``, ``.csv`` and ``.json`` to ``--out`` (default:
    the current folder) and prints the findings: where the true rate follows the
    paper's guideline (Section 4) and where it does not (ERRATA E10).
    """
    from .._tune._gain_space import gain_space
    from .._tune._rate_map import rate_map
    from .._util._parse import parse_range

    out = "." if args.out is None else args.out
    check_output_dir(out)
    _, _, cl = closed_loop_from_args(args)
    space = gain_space(cl)
    gains = [args.gain]
    if args.gain2:
        gains.append(args.gain2)
    for g in gains:
        space.index(g)  # unknown names fail here, with the valid ones listed
    # the files this run would write, under the canonical gain names (e.g. kp -> kp1), before computing
    check_output_dir(out, outputs=_ratemap_outputs([space.names[space.index(g)] for g in gains]), force=args.force)
    if args.gain2 and not args.range2:
        raise PbcError("--gain2 needs --range2 lo:hi.")
    if args.range2 and not args.gain2:
        raise PbcError("--range2 needs --gain2.")
    ranges = [parse_range(args.range, positive=not space.is_signed(args.gain), what="--range")]
    if args.gain2:
        ranges.append(parse_range(args.range2, positive=not space.is_signed(args.gain2), what="--range2"))
    k = args.points if args.points is not None else (41 if len(gains) == 1 else 31)
    if k < 2:
        raise PbcError(f"--points must be at least 2; got {k}.")
    if args.log and any(lo <= 0 for lo, _ in ranges):
        raise PbcError("--log needs a positive range.")
    values = [_grid(lo, hi, k, args.log) for lo, hi in ranges]
    cpts = args.certify_points if args.certify_points is not None else (5 if len(gains) == 1 else 3)
    if cpts < 0:
        raise PbcError(f"--certify-points must be >= 0; got {cpts}.")
    say = (lambda msg: print(f"[ratemap] {msg}", flush=True, file=sys.stderr)) if _progress(args) else False
    rm = rate_map(
        space,
        tuple(gains),
        tuple(values) if len(values) > 1 else values[0],
        certify_points=cpts,
        seed=args.seed,
        progress=say,
    )
    os.makedirs(out, exist_ok=True)
    stem = os.path.join(out, "ratemap_" + "_".join(rm.gains))
    atomic_write_text(stem + ".csv", rm.to_csv())
    atomic_write_text(stem + ".json", rm.to_json() + "\n")
    save_plot(rm.plot, stem + ".png")
    if args.json:
        d = rm.to_dict()
        d["files"] = [stem + ".png", stem + ".csv", stem + ".json"]
        print(json.dumps(d, indent=2))
    else:
        print(rm.summary())
        print(f"wrote {stem}.png, {stem}.csv, {stem}.json")
    return 0


def register(subparsers):
    """Add the ``tune`` and ``ratemap`` sub-commands to ``pbctune``'s parser."""
    t = subparsers.add_parser(
        "tune",
        help="synthesize gains for a prescribed rate (certified by default) at the least cost",
        description=cmd_tune.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="example: pbctune tune --model pera --rate 15 --json\n"
        "The model's gains (--kp, --ki, --kd, --kv) are the design point: K_D (and, for IDA-PBC, the "
        "parameters not freed) keep their values.",
    )
    add_model_arguments(t)
    t.add_argument("--rate", type=float, required=True, help="target exponential rate alpha* in 1/s (> 0)")
    which = t.add_mutually_exclusive_group()
    which.add_argument(
        "--certified",
        dest="local",
        action="store_false",
        default=False,
        help="the certified rate (pbctune certify, default settings) must reach alpha* (default)",
    )
    which.add_argument(
        "--local",
        dest="local",
        action="store_true",
        help="the true local rate (-max Re lambda of the Jacobian) must reach alpha*",
    )
    t.add_argument(
        "--structure",
        choices=["diagonal", "full"],
        default="diagonal",
        help="diagonal gains (default) or full symmetric matrices",
    )
    t.add_argument("--free", help="gains to choose, comma list (default kp,ki for PID-PBC; kv,potential for IDA-PBC)")
    t.add_argument(
        "--cost",
        choices=["size", "trace", "torque"],
        default="size",
        help="size: ||K_P||_F + ||K_I||_F (default); trace: sum of traces; torque: peak initial torque "
        "over the corners of |q - q*| <= 0.1 rad",
    )
    t.add_argument("--kp-max", dest="kp_max", type=float, help="upper bound of the K_P entries (default 1000)")
    t.add_argument("--ki-max", dest="ki_max", type=float, help="upper bound of the K_I entries (default 10000)")
    t.add_argument("--kd-max", dest="kd_max", type=float, help="upper bound of the K_D entries (default 100)")
    t.add_argument("--kv-max", dest="kv_max", type=float, help="IDA-PBC: upper bound of K_v (default 1000)")
    t.add_argument(
        "--torque-limit",
        dest="torque_limit",
        help="peak torque allowed per joint (one number, or a comma list), checked by simulation from "
        "the corners of |q - q*| <= 0.1 rad at rest",
    )
    t.add_argument(
        "--separation",
        type=float,
        help="pole separation eta of the damping margin (default 0.2 certified, 0.001 local)",
    )
    t.add_argument("--no-simulate", action="store_true", help="skip the simulation check")
    t.add_argument("--seed", type=seed_type(), default=0, help="seed of the certificate's samples (default 0)")
    add_prove_arguments(t, "the returned gains' certified rate")
    t.add_argument("--json", action="store_true", help="print one JSON object")
    t.add_argument("--quiet", action="store_true", help="no progress messages")
    t.add_argument("--out", help="also write synthesis.json and synthesis.png to this folder")
    add_force_argument(t, "synthesis.json and synthesis.png")
    t.set_defaults(func=cmd_tune)

    r = subparsers.add_parser(
        "ratemap",
        help="true local and certified rates over a grid of one or two gains, guideline marked",
        description=cmd_ratemap.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  pbctune ratemap --model pera --gain kp2 --range 0.5:40\n"
        "  pbctune ratemap --model pera --gain kp3 --range 1:40 --gain2 ki3 --range2 20:500\n"
        "Gain names: kp1..kpn, ki1..kin, kd1..kdn (diagonal entries, 1-based), kp12 (off-diagonal); "
        "IDA-PBC models: kv, kp, a1, a2, a3 (iwp), K (ball_and_beam). A negative range needs '=', e.g. "
        "--range=-0.2:-0.13.",
    )
    add_model_arguments(r)
    r.add_argument("--gain", required=True, help="the gain to vary, e.g. kp2")
    r.add_argument("--range", required=True, help="lo:hi of the gain, e.g. 0.5:40 (0 < lo < hi for gains)")
    r.add_argument("--gain2", help="a second gain: heat map")
    r.add_argument("--range2", help="lo:hi of the second gain")
    r.add_argument("--points", type=int, help="grid points per gain (default 41; 31 per axis for a heat map)")
    r.add_argument("--log", action="store_true", help="logarithmic spacing")
    r.add_argument(
        "--certify-points",
        dest="certify_points",
        type=int,
        help="certificates at this many evenly spaced points (per axis; default 5, 3 for a heat map; 0 for none)",
    )
    r.add_argument("--seed", type=seed_type(), default=0, help="seed of the certificates' samples (default 0)")
    r.add_argument("--out", help="folder for ratemap_<gain>.png/.csv/.json (default: the current folder)")
    r.add_argument("--json", action="store_true", help="print the data as one JSON object")
    r.add_argument("--quiet", action="store_true", help="no progress messages")
    add_force_argument(r, "ratemap_<gains>.png/.csv/.json")
    r.set_defaults(func=cmd_ratemap)
