"""Command line: ``pbctune {reproduce, certify, tune, ratemap, simulate, models}``.

Each command lives in its own function; `main` dispatches. Errors in the input
(bad gains, unknown model, no certificate) end with a message and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from typing import Any

import numpy as np

from .._errors import OptionError, PbcError
from ._model_source import joint_names, joint_table, robot_rows
from ._options import add_force_argument, add_model_arguments, add_prove_arguments, count, positive_float, seed_type
from ._registry import MODELS, closed_loop_from_args, parameter_ranges_from_args

__all__ = ["main", "build_parser"]


def _region_from_args(args, cl):
    """The region of ``--q-radius``/``--v-radius`` (each validated > 0 by the parser; the other one its default)."""
    from .._certify._region import default_region

    q_radius = 0.1 if args.q_radius is None else args.q_radius
    v_radius = 0.5 if args.v_radius is None else args.v_radius
    return default_region(cl, q_radius=q_radius, v_radius=v_radius)


#: The files ``pbctune certify --out`` writes (the only ones it replaces, with --force).
CERTIFY_OUTPUTS = ("certificate.json", "certificate.png")


def rate_table(cert) -> str:
    """The rate table of `Certificate.summary`, where a rate that was not computed says so.

    A skipped or failed rate is NaN in the certificate; the table prints "not computed" (and
    why) instead of ``nan`` next to "certified". The lines below the table are the summary's.
    """
    tr = cert.true_local_rate
    rows = [("true local rate (linearization)", tr, "truth", "")]
    if np.isfinite(cert.empirical_rate):
        rows.append(("empirical rate (simulation)", cert.empirical_rate, "truth", ""))
    else:
        why = "--no-simulate" if cert.simulation is None else "no decay fit"
        rows.append(("empirical rate (simulation)", float("nan"), "not computed", why))
    labels = {
        "paper": "paper (13) as printed",
        "corrected": "corrected (13), ERRATA E7",
        "sharp": f"sharp, Phi = {cert.phi}, best eps",
        "optimized": f"optimized, Phi {cert.optimized.structure}",
    }
    for rc in (cert.paper, cert.corrected, cert.sharp, cert.optimized):
        if np.isfinite(rc.rate):
            rows.append((labels[rc.name], rc.rate, "NOT a bound" if not rc.valid else "certified", ""))
        else:
            note = rc.note or ""
            status = "not computed" if (not note or "not computed" in note) else "no certificate"
            why = "--no-optimize" if note == "not computed" and rc.name == "optimized" else note
            rows.append((labels[rc.name], float("nan"), status, why if why != "not computed" else ""))
    proof = getattr(cert, "proof", None)
    if np.isfinite(getattr(cert, "proven_rate", float("nan"))):
        rows.append(("proven (rigorous, arb)", cert.proven_rate, "proven", ""))
    else:
        status = "not computed" if proof is None else str(proof.get("status", "not proven"))
        why = "--prove" if proof is None else str((proof.get("info") or {}).get("bottleneck", ""))
        rows.append(("proven (rigorous, arb)", float("nan"), status, why))
    summary = cert.summary().splitlines()
    tail = next((i for i, line in enumerate(summary) if line.startswith("beta_min")), len(summary))
    lines = summary[:2] + [f"{'rate':38s} {'1/s':>12s} {'% of true':>10s}  status"]
    for lab, v, st, why in rows:
        if np.isfinite(v):
            pct = f"{100 * v / tr:9.2f}%" if tr > 0 else f"{'-':>10s}"
            lines.append(f"{lab:38s} {v:12.6g} {pct}  {st}")
        else:
            lines.append(f"{lab:38s} {'-':>12s} {'-':>10s}  {st}" + (f" ({why})" if why else ""))
    return "\n".join(lines + summary[tail:])


def cmd_certify(args):
    """``pbctune certify``: certificate of one closed loop (table, or JSON with --json)."""
    from .._certify._certify import certify
    from .._util._io import atomic_write_text, check_output_dir

    if args.out is not None:
        check_output_dir(args.out, outputs=CERTIFY_OUTPUTS, force=args.force)
    spec, _, cl = closed_loop_from_args(args, allow_ranges=True)
    ranges, builder = parameter_ranges_from_args(args, spec)  # --inertia lo:hi, --param NAME=lo:hi
    options: dict[str, Any] = dict(
        phi=args.phi,
        structure=args.structure,
        n_samples=args.samples,
        n_verify=args.verify_samples,
        optimize=not args.no_optimize,
        empirical=not args.no_simulate,
        seed=args.seed,
        prove=args.prove,
        prove_budget_s=args.prove_budget,
    )
    if ranges:
        return _certify_robust(args, cl, ranges, builder, options)
    cert = certify(cl, _region_from_args(args, cl), progress=not args.json and not args.quiet, **options)
    if args.json:
        print(json.dumps({**cert.to_dict(), "joint_names": joint_names(cl.system)}, indent=2))
    else:
        print(joint_table(cl))  # joint names, q*, limits, gains (cli/_model_source.py)
        print(rate_table(cert))
    if args.out:
        import os

        os.makedirs(args.out, exist_ok=True)
        atomic_write_text(os.path.join(args.out, "certificate.json"), cert.to_json() + "\n")
        if cert.simulation is not None:
            from ._options import save_plot

            save_plot(cert.plot, os.path.join(args.out, "certificate.png"))
        if not args.json:
            print(f"wrote {args.out}/certificate.json")
    return 0


def _certify_robust(args, cl, ranges, builder, options):
    """``pbctune certify`` with parameter ranges: the robust certificate (JSON keys of the nominal one, plus
    ``parameter_box``, ``worst_true_local_rate``, ``worst_parameters``, ``worst_steady_state_error``)."""
    from .._certify._robust import robust_certify
    from .._util._io import atomic_write_text

    if args.prove:
        raise OptionError(
            "--prove with parameter ranges: the prover treats the state as its box variables, not the "
            "parameters, so a proof over the parameter box is not available; leave --prove out."
        )

    rob = robust_certify(
        cl,
        ranges,
        builder=builder,
        q_radius=0.1 if args.q_radius is None else args.q_radius,
        v_radius=0.5 if args.v_radius is None else args.v_radius,
        progress=not args.json and not args.quiet,
        **options,
    )
    base = rob.nominal_certificate or rob.worst_rate_point.certificate
    robust = rob.to_dict()
    d = {**(base.to_dict() if base is not None else {}), **robust, "joint_names": joint_names(cl.system)}
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        print(joint_table(cl))
        if base is not None:
            print(rate_table(base))
        print(rob.summary())
    if args.out:
        import os

        os.makedirs(args.out, exist_ok=True)
        atomic_write_text(os.path.join(args.out, "certificate.json"), json.dumps(d, indent=2) + "\n")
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
    rows += robot_rows(check=not args.no_params)  # robot:NAME (cli/_model_source.py)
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
    c.add_argument(
        "--q-radius",
        type=positive_float("--q-radius", "rad"),
        help="region half-width in q - q* per joint, rad, > 0 (default 0.1)",
    )
    c.add_argument(
        "--v-radius",
        type=positive_float("--v-radius", "rad/s"),
        help="region half-width in joint velocity, rad/s, > 0 (default 0.5)",
    )
    c.add_argument("--phi", default="AT", choices=["AT", "Ainv"], help="Phi of (2) for the paper/sharp rates")
    c.add_argument(
        "--structure", default="constant", choices=["constant", "ATK"], help="structure of the optimized eps*Phi"
    )
    c.add_argument(
        "--samples", type=count("--samples"), default=4096, help="interior design samples, >= 1 (default 4096)"
    )
    c.add_argument(
        "--verify-samples",
        type=count("--verify-samples"),
        default=16384,
        help="fresh verification samples, >= 1 (default 16384)",
    )
    c.add_argument("--no-optimize", action="store_true", help="skip the optimized certificate")
    c.add_argument("--no-simulate", action="store_true", help="skip the empirical rate (simulation)")
    c.add_argument("--seed", type=seed_type(), default=0, help="sampling seed, >= 0 (default 0)")
    add_prove_arguments(c)
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.add_argument("--quiet", action="store_true", help="no progress messages")
    c.add_argument("--out", help="also write certificate.json and certificate.png to this folder")
    add_force_argument(c, "certificate.json and certificate.png")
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
    from ._cache import register as r_cache  # pbctune cache info|clear (issue 12)

    regs.append(r_cache)
    from ._sweep import register as r_sweep  # pbctune sweep (issue 14)

    regs.append(r_sweep)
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


#: Exit codes of ``pbctune`` (README, "Errors and exit codes").
EXIT_OK, EXIT_INTERNAL, EXIT_INPUT, EXIT_INTERRUPT = 0, 1, 2, 130
#: Where to report an internal failure.
REPORT_URL = "the pbctune issue tracker"


def _one_line_warning(command):
    """``warnings.showwarning`` that prints ``pbctune CMD: warning: message`` (no source line)."""

    def show(message, category, filename, lineno, file=None, line=None):
        print(f"pbctune {command}: warning: {message}", file=file or sys.stderr)

    return show


def main(argv=None) -> int:
    """Entry point of the ``pbctune`` command.

    Exit codes: 0 success; 2 invalid input or no certificate (one line ``pbctune CMD: error: ...``,
    no traceback; also argparse's usage errors); 130 interrupted (Ctrl-C); 1 an internal failure
    (a line asking to report it; set ``PBCTUNE_DEBUG=1`` for the traceback). ``pbctune tune`` also
    ends with 1 when the target rate is out of reach (the best rate is reported).
    """
    command = "?"
    try:
        parser = build_parser()
        argv = sys.argv[1:] if argv is None else list(argv)
        args = parser.parse_args(_join_negative_values(argv))
        if not getattr(args, "func", None):
            parser.print_help()
            return EXIT_INPUT
        command = args.command
        with warnings.catch_warnings():
            warnings.showwarning = _one_line_warning(command)
            return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(
            f"pbctune {command}: interrupted (Ctrl-C); files already written are complete, the run is not.",
            file=sys.stderr,
        )
        return EXIT_INTERRUPT
    except PbcError as exc:
        print(f"pbctune {command}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except ImportError as exc:
        print(
            f"pbctune {command}: error: {exc} (an optional dependency is missing: pip install 'pbctune[all]')",
            file=sys.stderr,
        )
        return EXIT_INPUT
    except BrokenPipeError:  # pragma: no cover - `pbctune ... | head`
        return EXIT_OK
    except (SystemExit, GeneratorExit):
        raise
    except Exception as exc:  # an internal failure: one line, and how to report it
        if os.environ.get("PBCTUNE_DEBUG"):
            raise
        print(f"pbctune {command}: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        print(
            f"pbctune {command}: this is a bug in pbctune, not in your input: please report it to {REPORT_URL} "
            "with the command line and the output of `pip show pbctune` (PBCTUNE_DEBUG=1 shows the traceback).",
            file=sys.stderr,
        )
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
