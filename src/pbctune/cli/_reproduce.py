"""Command line: ``pbctune reproduce`` (Section 5 of the paper) and ``pbctune simulate``.

`register` adds both sub-commands to the parser of `pbctune.cli`.
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

from .._errors import OutputError, PbcError
from .._util._io import atomic_write_text, check_output_dir
from .._util._json import jsonable
from .._util._options import SOLVER_CHOICES
from .._util._parse import parse_count, parse_positive, parse_vector
from ._model_source import joint_names, joint_table
from ._options import add_force_argument, add_model_arguments, seed_type
from ._registry import closed_loop_from_args

__all__ = ["register", "cmd_reproduce", "cmd_simulate", "last_result"]

#: The `ReproduceResult` of the last ``pbctune reproduce`` run in this process (None before the first): lets
#: tests and notebooks that call `pbctune.cli.main` reach the closed loops and certificates behind the files.
last_result = None


def _desc(fn):
    """A command's docstring as its --help description (dedented, without the reST markup)."""
    import textwrap

    doc = fn.__doc__ or ""
    first, _, rest = doc.partition("\n")
    return (first.strip() + "\n\n" + textwrap.dedent(rest).strip()).replace("``", "")


def _positive(text, what):
    return parse_positive(text, what)


def _positive_int(text, what):
    return parse_count(text, what, minimum=1)


# ----------------------------------------------------------------------------- reproduce
def cmd_reproduce(args):
    """``pbctune reproduce``: Section 5 of the paper (PERA, gain sets S1-S3 of Table 1) in one command.

    Certifies and simulates the three gain sets, checks the paper's claims in the model, and writes
    rates.json, claims.json, the figures, report.md and a self-contained report.html into --out.
    """
    from .._paper._reproduce import reproduce

    inertia = parse_vector(args.inertia, 3, "--inertia")
    q0 = parse_vector(args.q0, 3, "--q0")
    t_final = None if args.t is None else _positive(args.t, "--t")
    inertia_range = _positive(args.inertia_range, "--inertia-range")
    if inertia_range < 1:
        raise PbcError(f"--inertia-range: a factor >= 1 (each inertia in [I / F, F I]); got {args.inertia_range!r}.")
    samples = _positive_int(args.samples, "--samples")
    verify = _positive_int(args.verify_samples, "--verify-samples")
    t0 = time.perf_counter()
    try:
        res = _reproduce_into(reproduce, args, inertia, q0, t_final, samples, verify, inertia_range)
    except OutputError as exc:
        raise OutputError(str(exc).replace("out_dir:", "--out:").replace(" (force=True)", "")) from None
    wall = time.perf_counter() - t0
    global last_result
    last_result = res
    print(res.table())
    print("")
    print("wrote:")
    for key, path in res.paths.items():
        print(f"  {key:13s} {path}")
    print(f"run id {res.rates.get('run_id')}, total {wall:.1f} s")
    return 0


def _reproduce_into(reproduce, args, inertia, q0, t_final, samples, verify, inertia_range=2.0):
    return reproduce(
        args.out,
        inertia=inertia,
        inertia_range=inertia_range,
        q0=q0,
        t_final=t_final,
        n_samples=samples,
        n_verify=verify,
        seed=args.seed,
        optimize=not args.no_optimize,
        figures=not args.no_figures,
        progress=not args.quiet,
        verbose=args.verbose,
        force=args.force,
        prove=bool(getattr(args, "prove", False)),
        prove_budget_s=_positive(getattr(args, "prove_budget", "180"), "--prove-budget"),
    )


# ----------------------------------------------------------------------------- simulate
def _default_initial_state(spec, cl):
    """Default initial state: PERA's rest pose at rest; otherwise q* + 0.1 rad in every joint, at rest."""
    n = cl.n
    if spec.name == "pera":
        from .._paper._section5 import PERA_REST_POSE

        q = np.asarray(PERA_REST_POSE, dtype=float)
    else:
        q = np.asarray(cl.q_star, dtype=float) + 0.1
    return np.concatenate([q, np.zeros(n)])


def _parse_x0(text, n, model):
    """``--x0``: n numbers (q, at rest) or 2n numbers (q, p)."""
    for k in (n, 2 * n):
        try:
            vals = parse_vector(text, k, "--x0")
        except PbcError:
            continue
        return np.concatenate([vals, np.zeros(n)]) if k == n else np.asarray(vals, dtype=float)
    raise PbcError(
        f"--x0: expected {n} finite numbers (q, at rest) or {2 * n} (q, p) for model {model!r}; got {text!r}."
    )


#: Relative resolution a derived time (settling time) must reach on the saved grid before it is printed.
SETTLING_RESOLUTION = 0.01


def _settling(sim, cl, x0, t_final, n_points, kw, rtol, atol):
    """2 % settling times, resolved to `SETTLING_RESOLUTION` of their value.

    A settling time read off the saved grid is only known to one grid step ``dt``
    (``t_final / (points - 1)``). Where ``dt`` exceeds 1 % of it, the trajectory is simulated
    again over ``[0, settling time]`` with as many saved points (at most 4 times). Returns
    ``(times, resolution)``: per joint the settling time and the grid step it was read on.
    """
    from .._simulate._simulate import simulate

    settle = np.asarray(sim.settling_times(tol=0.02)[0], dtype=float)
    dt = float(sim.t[1] - sim.t[0])
    res = np.full(settle.shape, dt)
    e0 = np.abs(sim.joint_errors()[0][0])
    for _ in range(4):
        todo = np.isfinite(settle) & (settle > 0) & (res > SETTLING_RESOLUTION * settle)
        if not todo.any():
            break
        horizon = float(settle[todo].max())
        fine = simulate(cl, x0, horizon, n_points=n_points, rtol=rtol, atol=atol, **kw)
        e = np.abs(fine.joint_errors()[0])  # (T, n)
        above = e > 0.02 * np.maximum(e0, 1e-300)
        T = len(fine.t)
        last = T - 1 - np.argmax(above[::-1], axis=0)
        new = np.where(above.any(axis=0), fine.t[np.minimum(last + 1, T - 1)], 0.0)
        dt_fine = float(fine.t[1] - fine.t[0])
        settle = np.where(todo, new, settle)
        res = np.where(todo, dt_fine, res)
    return settle, res


def _fmt_settle(v, r):
    if not np.isfinite(v):
        return "not settled"
    if v > 0 and r > SETTLING_RESOLUTION * v:
        return f"<= {v:.3g} (not resolved: grid step {r:.3g} s)"
    return f"{v:.3g}"


def cmd_simulate(args):
    """``pbctune simulate``: simulate one closed loop from x0; write a figure and a CSV of the trajectory.

    The state is x = (q, p), p the momenta. --x0 takes n numbers (q, at rest) or 2n numbers (q, p).
    Default x0: PERA's rest pose (-2.9, -0.45, 0.01) at rest; for the other models q* + 0.1 rad, at rest.
    Settling times are resolved to 1 % (re-simulated on a finer grid where the saved one is too coarse);
    the empirical rate needs 5 saved points in its fit window and is reported as not resolved otherwise.
    """
    from .._loop._spectra import local_rate
    from .._simulate._decay import empirical_rate
    from .._simulate._simulate import simulate
    from ._registry import model_spec

    t_final = _positive(args.t, "--t")
    n_points = _positive_int(args.points, "--points")
    if n_points < 2:
        raise PbcError("--points: at least 2 saved points are needed.")
    rtol = parse_positive(args.rtol, "--rtol")
    atol = parse_positive(args.atol, "--atol")
    if rtol >= 1:
        raise PbcError(f"--rtol: a relative tolerance must be < 1 (e.g. 1e-8); got {args.rtol!r}.")
    name = model_spec(args).name
    outputs = (f"simulation_{name}.csv", f"simulation_{name}.png")
    check_output_dir(args.out, outputs=outputs, force=args.force)
    spec, system, cl = closed_loop_from_args(args)
    n = cl.n
    if args.x0 is None:
        x0 = _default_initial_state(spec, cl)
    else:
        x0 = _parse_x0(args.x0, n, spec.name)
    say = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    truth = local_rate(cl)
    say(
        f"pbctune simulate: {system.name}, {cl.describe().get('controller', '')}, true local rate {truth:.6g} 1/s; "
        f"simulating {t_final:g} s from x0 = {np.round(x0, 6).tolist()} ..."
    )
    ts = time.perf_counter()
    kw = {} if args.solver is None else {"solver": args.solver}
    try:
        sim = simulate(cl, x0, t_final, n_points=n_points, rtol=rtol, atol=atol, **kw)
        en = sim.error_norm()[0]
        settle, settle_res = _settling(sim, cl, x0, t_final, n_points, kw, rtol, atol)
    except ValueError as exc:
        if isinstance(exc, PbcError):
            raise
        raise PbcError(str(exc)) from exc
    wall = time.perf_counter() - ts
    emp = empirical_rate(sim.t, np.flip(np.maximum.accumulate(np.flip(en))), lo=1e-6, hi=1e-3)
    emp_note = (
        None
        if np.isfinite(emp)
        else "not resolved: fewer than 5 saved points where ||x - x*|| is between 1e-6 and 1e-3 of its start "
        "(give a shorter --t or more --points)"
    )
    os.makedirs(args.out, exist_ok=True)
    base = os.path.join(args.out, f"simulation_{spec.name}")
    m = sim.u.shape[-1]
    header = (
        ["t"]
        + [f"q{i + 1}" for i in range(n)]
        + [f"p{i + 1}" for i in range(n)]
        + [f"u{i + 1}" for i in range(m)]
        + ["Hd"]
    )
    table = np.column_stack([sim.t, sim.x[0], sim.u[0], sim.Hd[0]])
    import io

    buf = io.StringIO()
    np.savetxt(buf, table, delimiter=",", header=",".join(header), comments="", fmt="%.17g")
    atomic_write_text(base + ".csv", buf.getvalue())
    _simulation_figure(sim, cl, truth, base + ".png", system.name)
    summary = {
        "model": system.name,
        "closed_loop": cl.describe(),
        "x0": x0.tolist(),
        "t_final": t_final,
        "saved_points": n_points,
        "true_local_rate": truth,
        "empirical_rate": emp if np.isfinite(emp) else None,
        "empirical_rate_note": emp_note,
        "settling_time_2pct": [None if not np.isfinite(v) else float(v) for v in settle],
        "settling_time_resolution_s": [float(r) for r in settle_res],
        "final_error_norm": float(en[-1]),
        "solver": sim.stats,
        "wall_s": wall,
        "files": {"csv": base + ".csv", "figure": base + ".png"},
    }
    if args.json:
        print(json.dumps(jsonable(summary), indent=2))
        return 0
    emp_text = f"{emp:.6g} 1/s" if np.isfinite(emp) else emp_note
    print(joint_table(cl))  # joint names, q*, limits, gains (cli/_model_source.py)
    print(
        f"model {system.name}: true local rate {truth:.6g} 1/s, empirical (tail of ||x - x*||) "
        f"{emp_text}, final ||x - x*|| = {en[-1]:.3g}"
    )
    print(
        "2 % settling times [s]: "
        + ", ".join(f"{nm} {_fmt_settle(v, r)}" for nm, v, r in zip(joint_names(system), settle, settle_res))
    )
    print(f"simulated in {wall:.1f} s ({sim.stats.get('solver')}, rtol {rtol:g}, atol {atol:g})")
    print(f"wrote {base}.csv\nwrote {base}.png")
    return 0


def _simulation_figure(sim, cl, truth, path, name):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = cl.n
    fig, axs = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    qs = np.asarray(cl.q_star)
    for i in range(n):
        (line,) = axs[0].plot(sim.t, sim.q[0, :, i], lw=1.4, label=joint_names(cl.system)[i])
        axs[0].axhline(qs[i], color=line.get_color(), ls="--", lw=0.8)
    axs[0].set_ylabel("q [rad] (dashed: q*)")
    axs[0].legend(fontsize=8)
    en = sim.error_norm()[0]
    axs[1].semilogy(sim.t, en, "k", lw=1.3, label="||x(t) - x*||")
    if truth > 0:
        axs[1].semilogy(sim.t, en[0] * np.exp(-truth * sim.t), "k--", lw=0.8, label=f"slope of true rate {truth:.4g}/s")
    axs[1].set_ylim(max(en.min(), en.max() * 1e-12), en.max() * 3)
    axs[1].set_ylabel("||x - x*||")
    axs[1].legend(fontsize=8)
    for i in range(sim.u.shape[-1]):
        axs[2].plot(sim.t, sim.u[0, :, i], lw=1.2, label=f"u{i + 1}")
    axs[2].set_ylabel("u")
    axs[2].set_xlabel("t [s]")
    axs[2].legend(fontsize=8)
    for ax in axs:
        ax.grid(True, which="both", alpha=0.3)
    axs[0].set_title(f"{name}: {cl.describe().get('controller', '')}", fontsize=9)
    from .._util._io import atomic_savefig

    atomic_savefig(fig, path, dpi=120, bbox_inches="tight")
    plt.close(fig)


# ----------------------------------------------------------------------------- parser
def register(subparsers):
    """Add the ``reproduce`` and ``simulate`` sub-commands to ``pbctune``'s parser."""
    import argparse

    r = subparsers.add_parser(
        "reproduce",
        help="reproduce Section 5 of the paper (PERA, Table 1): rates, claims, figures, report",
        description=_desc(cmd_reproduce),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    r.add_argument("--out", default="pbctune-out", help="output folder (default ./pbctune-out)")
    r.add_argument("--inertia", help="I1,I2,I3 in kg m^2 (default 0.03,0.016,0.006: an estimate, the paper omits them)")
    r.add_argument(
        "--q0", help="initial configuration q1,q2,q3 in rad, at rest (default -2.9,-0.45,0.01, the arm's rest pose)"
    )
    r.add_argument(
        "--inertia-range",
        dest="inertia_range",
        default="2",
        metavar="FACTOR",
        help="also decide each claim for every inertia I_k in [I_k / FACTOR, FACTOR I_k] (default 2; 1: skip)",
    )
    r.add_argument("--t", help="simulation horizon in s (default 28 / slowest true rate, rounded up to 0.5 s)")
    r.add_argument("--samples", default="4096", help="interior design samples of each certificate (default 4096)")
    r.add_argument(
        "--verify-samples",
        dest="verify_samples",
        default="16384",
        help="fresh verification samples of each certificate (default 16384)",
    )
    r.add_argument("--seed", type=seed_type(), default=0, help="sampling seed of the certificates (default 0)")
    r.add_argument("--no-optimize", action="store_true", help="skip the optimized certificates (faster)")
    r.add_argument("--no-figures", action="store_true", help="write no figures (report without them)")
    r.add_argument(
        "--prove",
        action="store_true",
        help="also prove each set's certified rate with rigorous arithmetic (rates.json: proven_rate, proof)",
    )
    r.add_argument("--prove-budget", default="180", help="seconds for each set's proof with --prove (default 180)")
    r.add_argument("--quiet", action="store_true", help="no progress messages")
    r.add_argument("--verbose", action="store_true", help="also show the certificate's own progress messages")
    add_force_argument(r, "the files (rates.json, claims.json, figures, report, manifest.json)")
    r.set_defaults(func=cmd_reproduce)

    s = subparsers.add_parser(
        "simulate",
        help="simulate a closed loop from x0: figure and CSV of the trajectory",
        description=_desc(cmd_simulate),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_model_arguments(s)
    s.add_argument(
        "--x0",
        help="initial state: n numbers (q, at rest) or 2n numbers (q, p); default: PERA's rest pose, else q* + 0.1 rad",
    )
    s.add_argument("--t", default="5", help="horizon in s (default 5)")
    s.add_argument("--points", default="1001", help="saved, evenly spaced times (default 1001)")
    s.add_argument(
        "--solver",
        default=None,
        choices=SOLVER_CHOICES,
        help="integrator (default: pbctune.simulate's, an implicit one: robot closed loops are stiff)",
    )
    s.add_argument("--rtol", default="1e-8", help="relative tolerance, 0 < rtol < 1 (default 1e-8)")
    s.add_argument("--atol", default="1e-10", help="absolute tolerance, > 0 (default 1e-10)")
    s.add_argument("--out", default="pbctune-out", help="output folder (default ./pbctune-out)")
    s.add_argument("--json", action="store_true", help="print a JSON summary")
    s.add_argument("--quiet", action="store_true", help="no progress messages")
    add_force_argument(s, "simulation_<model>.csv and .png")
    s.set_defaults(func=cmd_simulate)
    return r, s
