"""`reproduce`: the paper's Section 5 from one call (certificates, simulations, claims, report)."""

from __future__ import annotations

import functools
import math
import os
import time
from typing import Optional, Sequence

import numpy as np
from threadpoolctl import threadpool_limits

from .._errors import OutputError, PbcError
from .._loop._spectra import joint_true_rates
from .._simulate._decay import _tail_envelope, joint_empirical_rates
from .._util._concurrent import run_concurrently
from .._util._io import MANIFEST, check_output_dir, folder_state, new_run_id, write_manifest
from .._util._json import finite_or_none, jsonable, write_json
from .._util._progress import Progress
from ._claims import check_claims
from ._results import GainSetResult, ReproduceResult, _g
from ._section5 import ENVELOPES, PERA_REST_POSE

__all__ = ["reproduce", "outputs"]


def _simulate_like(cert, cl, x0, t_final):
    """Simulate one trajectory with the solver settings and shapes of the certificate's own simulation.

    Matching the batch size, number of saved points and tolerances of the simulation run inside
    `certify` lets the trajectory reuse its compiled program (``jax`` recompiles for new shapes and
    for new static tolerances). The extra rows are copies of ``x0`` and are dropped.
    """
    from .._simulate._simulate import SimulationResult, simulate

    ref = cert.simulation
    k, n_points, rtol, atol = 1, 801, 1e-10, 1e-13
    solver = "rodas5"
    control = {}
    if ref is not None:
        k = int(ref.stats.get("batch", ref.x.shape[0]))  # the compiled batch size (simulate pads batches)
        n_points = int(len(ref.t))
        rtol = ref.stats.get("rtol", rtol)
        atol = ref.stats.get("atol", atol)
        solver = str(ref.stats.get("solver", solver)).lower()
        # the step control and the step budget are static in the compiled program too
        control = {key: ref.stats[key] for key in ("pcoeff", "icoeff", "max_steps") if key in ref.stats}
    X0 = np.repeat(np.asarray(x0, dtype=float)[None], k, axis=0)
    try:
        sim = simulate(cl, X0, t_final, n_points=n_points, rtol=rtol, atol=atol, solver=solver, **control)
    except ValueError:  # an unknown solver name in the stats: use the default one
        sim = simulate(cl, X0, t_final, n_points=n_points, rtol=rtol, atol=atol, **control)
    return SimulationResult(
        t=sim.t,
        x=sim.x[:1],
        u=sim.u[:1],
        Hd=sim.Hd[:1],
        x_star=sim.x_star,
        field=sim.field,
        stats=dict(sim.stats, trajectories=1),
    )


def _entries(cert, sim):
    """Where the trajectory enters each certified sublevel set, and whether it stays under the envelope."""
    x = sim.x[0]
    en = sim.error_norm()[0]
    out = {}
    for w in ENVELOPES:
        rc = getattr(cert, w)
        if not (rc.valid and np.isfinite(rc.rate) and rc.level is not None and rc.k1 is not None and rc.k1 > 0):
            out[w] = None
            continue
        inside = np.asarray(cert.contains(x, w))
        if not inside.any():
            out[w] = None
            continue
        j = int(np.argmax(inside))
        tt = sim.t[j:] - sim.t[j]
        env = cert.envelope(tt, x[j], w)
        # the simulated state is accurate to the solver's tolerances only: compare above an absolute floor
        floor = 1e-10
        holds = bool(np.all(en[j:] <= env * (1 + 1e-6) + floor))
        above = env > floor
        ratio = en[j:][above] / env[above] if above.any() else np.array([np.nan])
        left = np.nonzero(~inside[j:])[0]
        Sj = np.asarray(cert.S(x[j:], w))
        # S along the trajectory: non-increasing up to the solver's accuracy?
        s_ok = bool(np.all(np.diff(Sj) <= 1e-9 * max(Sj[0], 1e-300) + 1e-15))
        below = bool(np.all(Sj <= rc.level))
        out[w] = {
            "index": j,
            "time": float(sim.t[j]),
            "state": x[j].tolist(),
            "norm_at_entry": float(en[j]),
            "rate": float(rc.rate),
            "envelope_constant": finite_or_none(rc.envelope_constant),
            "holds": holds,
            "max_ratio": float(np.nanmax(ratio)),
            "stays_inside": not len(left),
            "leaves_at": float(sim.t[j + left[0]]) if len(left) else None,
            "S_nonincreasing": s_ok,
            "S_stays_below_level": below,
        }
    return out


def reproduce(
    out_dir="pbctune-out",
    *,
    inertia: Optional[Sequence[float]] = None,
    inertia_range: float = 2.0,
    q0=None,
    t_final=None,
    n_samples=4096,
    n_verify=16384,
    seed=0,
    optimize=True,
    rel_tol=0.02,
    participation_threshold=1e-3,
    figures=True,
    progress=True,
    verbose=False,
    force=False,
    prove=False,
    prove_budget_s=180.0,
) -> ReproduceResult:
    r"""Reproduce Section 5 of the paper: PERA with the gain sets S1-S3 of Table 1.

    Builds ``pbctune.models.pera()`` (one system object for the three sets, so
    that they share compiled programs), closes the loop with PID-PBC (21) at
    ``q* = (-1.8, 1.57, 0.78)``, certifies each closed loop (`certify` with
    its default region), simulates it from ``(q0, 0)``, checks the claims of
    Section 5 and writes into ``out_dir``:

    * ``rates.json``: per set the fields of ``pbctune certify --json`` plus
      per-joint true and empirical rates and settling times; the model used;
    * ``claims.json``: each claim of Section 5, ``holds`` or ``fails``, with its numbers, and
      (``inertia_range`` > 1) whether it holds for every inertia of the box, for none or for some;
    * ``fig2_q1_S1_vs_S2.png``, ``fig3_q2_S1_vs_S3.png`` (in the spirit of the
      paper's Figs. 2 and 3), ``joints.png``, ``joint_errors_log.png``,
      ``decay_envelopes.png``, ``rate_bands.png`` (the true rates over the inertia box);
    * ``report.md`` (figures linked) and ``report.html`` (self-contained).

    Parameters
    ----------
    out_dir : str or path
        Created if missing.
    inertia : sequence of 3 float, optional
        ``I1, I2, I3`` in kg m^2. Default: `pbctune.models.pera`'s estimate
        (the paper omits them; see `pbctune.models.PERA_INERTIA_ASSUMPTION`).
    inertia_range : float
        ``F >= 1``: the claims are also decided for every inertia ``I_k`` in
        ``[I_k / F, F I_k]`` (each independently), on true rates
        (`pbctune._paper._inertia_box`); ``1`` skips it. Default 2.
    q0 : sequence of 3 float, optional
        Initial configuration (at rest). Default `PERA_REST_POSE`.
    t_final : float, optional
        Horizon of the simulations. Default ``28 / min(true local rates)``
        rounded up to 0.5 s (long enough for the tail fits).
    n_samples, n_verify, seed, optimize :
        Passed to `certify` (its defaults are those of ``pbctune certify``).
    rel_tol : float
        Margin for "faster" in the claims (see `check_claims`).
    participation_threshold : float
        See `joint_true_rates`.
    figures : bool
        Write the figures (and embed them in the report).
    progress : bool or callable
        Print progress lines to stderr (or pass each to a callable).
    verbose : bool
        Also forward `certify`'s own progress messages.
    prove : bool
        Also prove each set's best certificate with rigorous arithmetic (`certify`'s ``prove``): its
        ``proven_rate`` and ``proof`` go into ``rates.json`` and a "proven" column into the report.
    prove_budget_s : float
        Wall-clock budget of each set's proof. Default 180 s: alone on 2 cores, PERA S1's faces take about
        65 s and its proof reaches 0.95 of the sampled rate in 180 s. The three sets run concurrently, so
        on 2 cores each proof gets less of the machine: give more time where a set ends inconclusive.
    force : bool
        Replace an earlier run in ``out_dir`` (complete or not). Without it, a folder that holds
        any of the files listed in `OUTPUTS` is refused before anything is computed. Only those
        files are removed or replaced; nothing else in ``out_dir`` is touched.

    Every file is written atomically (temporary file, then rename), and ``manifest.json`` last
    (run id, version, inputs, files with SHA-256). ``rates.json``, ``claims.json`` and the report
    carry the same run id. A folder whose manifest is missing or does not match its files holds an
    interrupted run: the next `reproduce` reports it as incomplete.

    Returns
    -------
    ReproduceResult
    """
    from .._loop._pid import pid_pbc
    from .._util._checks import check_flag
    from .._util._parse import parse_count, parse_positive, parse_seed, parse_vector
    from ..models import pera
    from ._section5 import PERA_GAIN_SETS, PERA_Q_STAR

    say = Progress(progress)
    T0 = time.perf_counter()
    timings = {}
    inertia = parse_vector(inertia, 3, "inertia")
    if inertia is not None and any(v <= 0 for v in inertia):
        raise PbcError(f"inertia: the moments of inertia must be positive; got {inertia}.")
    q0 = list(PERA_REST_POSE) if q0 is None else parse_vector(q0, 3, "q0")
    try:
        inertia_range = float(inertia_range)
    except (TypeError, ValueError):
        inertia_range = float("nan")
    if not (np.isfinite(inertia_range) and inertia_range >= 1):
        raise PbcError(
            "inertia_range must be a factor F >= 1 (each inertia within [I / F, F I]; 1: no range); "
            f"got {inertia_range!r}."
        )
    if t_final is not None and not (np.isfinite(t_final) and t_final > 0):
        raise PbcError(f"t_final must be a positive number of seconds; got {t_final}.")
    n_samples = parse_count(n_samples, "n_samples")
    n_verify = parse_count(n_verify, "n_verify")
    seed = parse_seed(seed, "seed")
    force, prove = check_flag(force, "force"), check_flag(prove, "prove")
    prove_budget_s = parse_positive(prove_budget_s, "prove_budget_s", unit="of seconds")
    out_dir = _check_out_dir(out_dir, force)
    run_id = new_run_id()
    inputs = {
        "inertia": inertia,
        "inertia_range": inertia_range,
        "q0": list(map(float, q0)),
        "t_final": t_final,
        "n_samples": n_samples,
        "n_verify": n_verify,
        "seed": seed,
        "optimize": bool(optimize),
        "figures": bool(figures),
        "rel_tol": rel_tol,
        "participation_threshold": participation_threshold,
        "prove": prove,
        "prove_budget_s": prove_budget_s if prove else None,
    }

    system = pera() if inertia is None else pera(I1=inertia[0], I2=inertia[1], I3=inertia[2])
    q_star = list(PERA_Q_STAR)
    x0 = np.concatenate([np.asarray(q0, dtype=float), np.zeros(3)])
    say(
        f"pbctune reproduce: PERA, I = ({system.params['I1']:g}, {system.params['I2']:g}, "
        f"{system.params['I3']:g}) kg m^2 (assumed, see the report), q* = {tuple(q_star)}, q0 = {tuple(q0)} at rest"
    )

    loops = {}
    for name, g in PERA_GAIN_SETS.items():
        loops[name] = pid_pbc(system, np.diag(g["kp"]), np.diag(g["ki"]), np.diag(g["kd"]), q_star=q_star)
    truth = {}
    t1 = time.perf_counter()
    for name, cl in loops.items():
        truth[name] = joint_true_rates(cl, participation_threshold)
    timings["linearization"] = time.perf_counter() - t1
    if t_final is None:
        from .._loop._spectra import local_rate

        slowest = min(local_rate(cl) for cl in loops.values())
        if not slowest > 0:
            raise PbcError(f"a gain set is not locally exponentially stable (rate {slowest:.4g} 1/s).")
        t_final = math.ceil(2 * 28.0 / slowest) / 2
    t_final = float(t_final)

    # The gain sets are independent: they run concurrently, in threads (their compiled programs release
    # the GIL; a warm run of the three took 7.5 s against 9.4 s one after the other on 2 cores). Each
    # certificate is the one it is alone: certify is deterministic, and one BLAS thread is set here for
    # all of them (certify's own limit, nested in threads, would restore another thread's setting).
    certify_kw = {"n_samples": n_samples, "n_verify": n_verify, "optimize": optimize, "seed": seed}
    if prove:
        certify_kw.update(prove=True, prove_budget_s=prove_budget_s)
    tasks = [
        functools.partial(
            _run_gain_set,
            name,
            cl,
            truth[name],
            x0,
            t_final,
            certify_kw,
            say,
            f"[{i + 1}/{len(loops)}] {name}",
            first=i == 0,
            verbose=verbose and progress,
        )  # fmt: skip
        for i, (name, cl) in enumerate(loops.items())
    ]
    with threadpool_limits(limits=1, user_api="blas"):
        sets = dict(zip(loops, run_concurrently(tasks)))
    for name, res in sets.items():
        timings[name] = res.timings["certify"] + res.timings["simulate"]

    claims = check_claims(sets, rel_tol)
    box = None
    if inertia_range > 1:
        from ._inertia_box import claims_over_inertia_box

        t1 = time.perf_counter()
        box = claims_over_inertia_box(
            system, q_star, inertia_range, rel_tol, participation_threshold, claims,
            progress=say.counter(f"claims over the inertia box [I / {inertia_range:g}, {inertia_range:g} I]"),
        )  # fmt: skip
        timings["inertia_box"] = time.perf_counter() - t1
    result = _write_outputs(
        out_dir, run_id, inputs, system, sets, claims, q_star, q0, t_final, timings, say, figures=figures, T0=T0,
        inertia_box=box,
    )  # fmt: skip
    say(f"done in {timings['total']:.1f} s (run {run_id})")
    return result


def _run_gain_set(name, cl, truth, x0, t_final, certify_kw, say, tag, *, first, verbose) -> GainSetResult:
    """Certify one gain set of Table 1, simulate it from ``(q0, 0)`` and collect its per-joint figures."""
    from .._certify._certify import certify
    from .._simulate._decay import empirical_rate
    from ._section5 import PERA_GAIN_SETS

    g = PERA_GAIN_SETS[name]
    say(
        f"{tag}: kp = {g['kp']}, ki = {g['ki']}: certifying"
        + (" (compiles the certificate once, ~20-60 s)" if first else "")
        + " ..."
    )
    ts = time.perf_counter()
    cprog = (lambda m, _t=tag: say(f"{_t}:     certify: {m}")) if verbose else False
    cert = certify(
        cl,
        **certify_kw,
        empirical=True,
        progress=cprog,  # pyright: ignore[reportArgumentType]  # certify's progress also takes a callable (its default False is not annotated)
    )
    tc = time.perf_counter() - ts
    say(
        f"{tag}: certified in {tc:.1f} s: true {cert.true_local_rate:.4g}, optimized "
        f"{_g(cert.optimized.rate, 4)}, sharp {_g(cert.sharp.rate, 4)} 1/s; simulating {t_final:g} s from q0 ..."
    )
    ts = time.perf_counter()
    sim = _simulate_like(cert, cl, x0, t_final)
    tsim = time.perf_counter() - ts
    rates, modes = truth
    res = GainSetResult(
        name=name,
        gains=dict(g),
        closed_loop=cl,
        certificate=cert,
        simulation=sim,
        joint_true_rates=rates,
        joint_modes=modes,
        joint_empirical_rates=joint_empirical_rates(sim),
        settling_times=sim.settling_times(tol=0.02)[0],
        empirical_rate=empirical_rate(sim.t, _tail_envelope(sim.error_norm()[0]), lo=1e-8, hi=1e-3),
        entry=_entries(cert, sim),
        timings={"certify": tc, "simulate": tsim},
    )
    ent = res.entry.get("optimized") or res.entry.get("sharp")
    say(
        f"{tag}: done ({tc + tsim:.1f} s; simulation {tsim:.1f} s"
        + (f"; enters the certified set at t = {ent['time']:.3g} s" if ent else "; never enters the certified set")
        + ")"
    )
    return res


def _write_outputs(
    out_dir, run_id, inputs, system, sets, claims, q_star, q0, t_final, timings, say, *, figures, T0, inertia_box=None
) -> ReproduceResult:
    """Write rates.json, claims.json, the figures, the report and, last, manifest.json."""
    rel_tol, threshold, seed = inputs["rel_tol"], inputs["participation_threshold"], inputs["seed"]
    rates = _rates_json(system, sets, q_star, q0, t_final, threshold, rel_tol, seed)
    rates = {"run_id": run_id, **rates}
    if inertia_box is not None:
        rates["inertia_box"] = {k: inertia_box[k] for k in ("factor", "box", "basis", "bands")}
    # the run starts writing: an earlier run's files go first (documented names only), its manifest first of all,
    # so that a folder interrupted from here on has no manifest and is reported as incomplete
    os.makedirs(out_dir, exist_ok=True)
    _remove_outputs(out_dir)
    paths = {}
    paths["rates"] = os.path.join(out_dir, "rates.json")
    paths["claims"] = os.path.join(out_dir, "claims.json")
    _write_json(paths["rates"], rates)
    _write_json(
        paths["claims"],
        {
            "run_id": run_id,
            "rel_tol": rel_tol,
            "verdict_basis": "true local rates of the model",
            "claims": claims,
            "inertia_box": inertia_box,
            "model_parameters": dict(system.params),
            "assumptions": list(system.assumptions),
        },
    )
    result = ReproduceResult(
        out_dir=out_dir,
        paths=paths,
        sets=sets,
        claims=claims,
        rates=rates,
        system=system,
        q_star=q_star,
        q0=list(map(float, q0)),
        t_final=t_final,
        timings=timings,
        inertia_box=inertia_box,
    )
    ts = time.perf_counter()
    from ._figures import write_figures
    from ._report import write_report

    if figures:
        say("writing figures and the report ...")
        paths.update(write_figures(result, out_dir))
    timings["figures"] = time.perf_counter() - ts
    timings["total"] = time.perf_counter() - T0  # as printed in the report (writing it takes well under 1 s)
    paths.update(write_report(result, out_dir))
    timings["total"] = time.perf_counter() - T0
    from .._version import __version__

    paths["manifest"] = write_manifest(
        out_dir,
        run_id,
        command="pbctune reproduce",
        version=__version__,
        inputs=jsonable(inputs),
        files=[v for k, v in paths.items() if k != "manifest"],
    )
    return result


def _rates_json(system, sets, q_star, q0, t_final, threshold, rel_tol, seed):
    from ..models import PERA_INERTIA_ASSUMPTION

    d = {name: r.to_dict() for name, r in sets.items()}
    d["model"] = {
        "name": system.name,
        "parameters": dict(system.params),
        "assumptions": list(system.assumptions),
        "inertia_assumption": PERA_INERTIA_ASSUMPTION.format(**system.params),
        "q_star": list(map(float, q_star)),
        "q0": list(map(float, q0)),
        "initial_velocity": [0.0] * 3,
        "law": "PID-PBC (21), K_D = 0 (PI-PBC)",
    }
    d["settings"] = {
        "t_final": t_final,
        "participation_threshold": threshold,
        "rel_tol": rel_tol,
        "seed": seed,
        "empirical_window": [1e-8, 1e-3],
        "settling_tolerance": 0.02,
    }
    d["definitions"] = {
        "true_rate": "-max Re(lambda) of the closed-loop Jacobian at (q*, 0), state x = (q, p)",
        "joint_true_rate": (
            "-Re(lambda_k) of the slowest mode k whose participation a_ik = |V_ik| ||w_k|| / "
            "sum_l |V_il| ||w_l|| in joint i is >= participation_threshold (V right, w_k left "
            "eigenvectors)"
        ),
        "joint_empirical_rate": (
            "pbctune.empirical_rate on the tail envelope max_{s>=t} |q_i(s) - q*_i| of the "
            "trajectory from (q0, 0), window 1e-8 < e/e(0) < 1e-3"
        ),
        "settling_time_2pct": "last time |q_i - q*_i| exceeds 2 % of |q_i(0) - q*_i|",
        "paper_rate": "(13) as printed, maximized over eps: NOT a valid bound (ERRATA E7)",
        "corrected_rate": "corrected (13) of ERRATA E7 (valid, very conservative)",
        "sharp_rate": "min -Sdot/(2S) on the certified sublevel set, S of (2) with Phi = A^T and the best eps",
        "optimized_rate": "constant eps*Phi chosen by LP bisection, re-verified on fresh samples",
        "envelope": (
            "sqrt(S(x_e)/k1) exp(-alpha (t - t_e)) from the first time t_e the trajectory lies in the "
            "certified sublevel set {S <= c}"
        ),
    }
    return d


def _write_json(path, obj):
    write_json(path, obj)


def outputs() -> tuple:
    """The file names `reproduce` writes into its folder (the only ones it removes or replaces)."""
    from ._figures import FIGURES

    return ("rates.json", "claims.json", *(f for f, _ in FIGURES.values()), "report.md", "report.html", MANIFEST)


def _check_out_dir(out_dir, force):
    """The output folder, checked before any computation (see `reproduce`'s ``force``)."""
    path = check_output_dir(out_dir, "out_dir", force=True)
    # absolute from here on: the files written, the manifest and the result all name one folder,
    # whatever the working directory is later
    if not os.path.isdir(path):
        return os.path.abspath(path)
    state, detail = folder_state(path, outputs())
    if state == "empty" or force:
        return os.path.abspath(path)
    if state == "complete":
        raise OutputError(
            f"out_dir: {path!r} holds a complete earlier run ({detail}); replace it with --force (force=True), "
            "or choose another folder."
        )
    raise OutputError(
        f"out_dir: {path!r} holds an INCOMPLETE earlier run ({detail}): its files do not belong together. "
        "Replace it with --force (force=True), or choose another folder."
    )


def _remove_outputs(out_dir):
    """Remove the documented outputs of an earlier run (the manifest first); other files stay."""
    names = outputs()
    for name in (MANIFEST, *names):
        path = os.path.join(out_dir, name)
        if os.path.isfile(path) or os.path.islink(path):
            os.unlink(path)
