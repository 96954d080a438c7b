"""Command line: ``pbctune {reproduce, certify, tune, ratemap, simulate, models}``.

Each command lives in its own function; `main` dispatches. Errors in the input
(bad gains, unknown model, no certificate) end with a message and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys

from .._errors import PbcError
from ._options import add_model_arguments
from ._registry import MODELS, closed_loop_from_args

__all__ = ["main", "build_parser"]


def _region_from_args(args, cl):
    from .._certify._region import Box, default_region

    if args.q_radius is None and args.v_radius is None:
        return default_region(cl)
    base = default_region(cl, q_radius=args.q_radius or 0.1, v_radius=args.v_radius or 0.5)
    return Box(base.q_radius, base.p_radius)


def cmd_certify(args):
    """``pbctune certify``: certificate of one closed loop (table, or JSON with --json)."""
    from .._certify._certify import certify

    _, _, cl = closed_loop_from_args(args)
    cert = certify(
        cl,
        _region_from_args(args, cl),
        phi=args.phi,
        structure=args.structure,
        n_samples=args.samples,
        n_verify=args.verify_samples,
        optimize=not args.no_optimize,
        empirical=not args.no_simulate,
        seed=args.seed,
        progress=not args.json and not args.quiet,
    )
    if args.json:
        print(json.dumps(cert.to_dict(), indent=2))
    else:
        print(cert.summary())
    if args.out:
        import os

        os.makedirs(args.out, exist_ok=True)
        cert.to_json(os.path.join(args.out, "certificate.json"))
        if cert.simulation is not None:
            from ._options import save_plot

            save_plot(cert.plot, os.path.join(args.out, "certificate.png"))
        if not args.json:
            print(f"wrote {args.out}/certificate.json")
    return 0


def cmd_models(args):
    """``pbctune models``: the built-in models, their defaults and parameters."""
    rows = []
    for name, spec in MODELS.items():
        entry = {"name": name, "description": spec.description, "controller": spec.controller, "q_star": spec.q_star}
        if spec.controller == "pid":
            entry.update(
                {
                    "kp": spec.kp,
                    "ki": spec.ki,
                    "kd": spec.kd,
                    "law": "(35) gravity-compensated" if spec.gravity_compensation else "(21)",
                }
            )
        if not args.no_params:
            try:
                system = spec.build(argparse.Namespace())
                entry["n"] = system.n
                entry["parameters"] = _short_params(system.params)
                entry["assumptions"] = list(system.assumptions)
            except ImportError as exc:
                entry["parameters"] = f"unavailable: {exc}"
        rows.append(entry)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for e in rows:
        print(f"{e['name']:14s} {e['description']}")
        print(
            f"{'':14s} q* = {e['q_star']}"
            + (
                f", default kp = {e['kp']}, ki = {e['ki']}, law {e['law']}"
                if e["controller"] == "pid"
                else ", IDA-PBC design"
            )
        )
        if "parameters" in e:
            print(f"{'':14s} parameters: {e['parameters']}")
        for a in e.get("assumptions", []):
            print(f"{'':14s} assumption: {a}")
    return 0


def _short_params(params):
    out = {}
    for k, v in params.items():
        if isinstance(v, (list, tuple)) and len(v) > 8:
            continue
        if isinstance(v, str) and len(v) > 80:
            continue
        out[k] = v
    return out


def build_parser():
    """The argument parser of ``pbctune`` (all sub-commands)."""
    p = argparse.ArgumentParser(
        prog="pbctune",
        description="Exponential-stability certificates and gain tuning for passivity-based control "
        "(PID-PBC, IDA-PBC) of mechanical systems.",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    c = sub.add_parser(
        "certify",
        help="certify a closed loop: true, empirical, paper, corrected, sharp and optimized rates",
        description=cmd_certify.__doc__,
    )
    add_model_arguments(c)
    c.add_argument("--q-radius", type=float, help="region half-width in q - q* per joint, rad (default 0.1)")
    c.add_argument("--v-radius", type=float, help="region half-width in joint velocity, rad/s (default 0.5)")
    c.add_argument("--phi", default="AT", choices=["AT", "Ainv"], help="Phi of (2) for the paper/sharp rates")
    c.add_argument(
        "--structure", default="constant", choices=["constant", "ATK"], help="structure of the optimized eps*Phi"
    )
    c.add_argument("--samples", type=int, default=4096, help="interior design samples (default 4096)")
    c.add_argument("--verify-samples", type=int, default=16384, help="fresh verification samples (default 16384)")
    c.add_argument("--no-optimize", action="store_true", help="skip the optimized certificate")
    c.add_argument("--no-simulate", action="store_true", help="skip the empirical rate (simulation)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.add_argument("--quiet", action="store_true", help="no progress messages")
    c.add_argument("--out", help="also write certificate.json and certificate.png to this folder")
    c.set_defaults(func=cmd_certify)

    m = sub.add_parser("models", help="list the built-in models and their parameters", description=cmd_models.__doc__)
    m.add_argument("--json", action="store_true")
    m.add_argument("--no-params", action="store_true", help="do not build the models (faster)")
    m.set_defaults(func=cmd_models)

    for register in _extra_commands():
        register(sub)
    return p


def _extra_commands():
    """Commands defined in their own modules (reproduce, simulate, tune, ratemap)."""
    regs = []
    try:
        from ._reproduce import register as r1

        regs.append(r1)
    except ImportError:  # pragma: no cover - during development only
        pass
    try:
        from ._tune import register as r2

        regs.append(r2)
    except ImportError:  # pragma: no cover
        pass
    return regs


def _join_negative_values(argv):
    """``--q-star -1.8,1.57,0.78`` -> ``--q-star=-1.8,1.57,0.78``.

    argparse takes a value that starts with ``-`` and is not a plain number
    for an option; comma lists of joint values often start with a minus sign.
    """
    out = []
    i = 0
    while i < len(argv):
        a = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if (
            a.startswith("--")
            and "=" not in a
            and nxt is not None
            and len(nxt) > 1
            and nxt[0] == "-"
            and (nxt[1].isdigit() or nxt[1] == ".")
        ):
            out.append(f"{a}={nxt}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def main(argv=None) -> int:
    """Entry point of the ``pbctune`` command."""
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(_join_negative_values(argv))
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except PbcError as exc:
        print(f"pbctune {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:
        print(f"pbctune {args.command}: error: {exc}", file=sys.stderr)
        return 3


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
