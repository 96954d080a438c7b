"""Throughput of `pbctune.sweep` in-process, on 1 and on 2 local Dask workers, and a Panda workspace-map estimate.

Run ``python benchmarks/sweep.py [--configs 200] [--repeats 3] [--samples 256] [--no-optimize]``.

A PERA grid of ``--configs`` configurations (K_P2 x K_I3 around Table 1's S1)
is swept three ways in the same run, on warm programs: in this process; on a
LocalCluster of 1 worker; on one of 2 workers (one thread each). Each cluster
is started and warmed (its workers import pbctune and compile) before the
timed repeats; that start-up is printed separately. Reported: the best of
``--repeats`` wall times, configurations per second, the ratios, and the load
average of the machine before and after each measurement (other processes on
the machine distort the ratios: read them with the load).

Panda estimate: the per-configuration cost of the Panda
(`pbctune.models.robot("panda")`, gravity compensation (35), its default pose)
is measured in this process for the true local rate and for one certificate
with the same settings; a 10^4-pose workspace map then costs about
``10^4 x cost / speedup`` on one machine and ``10^4 x cost / (50 x efficiency)``
plus one worker start-up on a 50-worker cluster, with the efficiency measured
here (2-worker ratio / 2). Needs ``pip install "pbctune[robots]"``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.2f} (1 min), {five:.2f} (5 min)"


def _best(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def _grid(k):
    """kp2 x ki3 with about k configurations (10 values of kp2)."""
    a = 10 if k >= 10 else k
    b = max(1, k // a)
    return [f"kp2=1:20:{a}", f"ki3=100:400:{b}"], a * b


def _panda(opts, say):
    import pbctune as pb

    try:
        arm = pb.models.robot("panda")
    except ImportError as exc:
        say(f"Panda: not measured ({exc})")
        return None
    q = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
    kw = dict(kp=[20.0] * 7, ki=[400.0] * 7, q_star=q, gravity_compensation=True)
    vary = ["kp1=18,20"]
    t = time.perf_counter()
    pb.sweep("panda", vary, certified=True, **opts, **kw)
    warm = time.perf_counter() - t
    t_true, _ = _best(lambda: pb.sweep("panda", ["q1=-0.2:0.2:16"], certified=False, batch_size=16, **kw), 2)
    t_cert, _ = _best(lambda: pb.sweep("panda", vary, certified=True, **opts, **kw), 1)
    say(f"Panda ({arm.n} DoF): first sweep (compiles) {warm:.1f} s")
    return {"true_per_config": t_true / 16, "cert_per_config": t_cert / 2, "warm": warm}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", type=int, default=200, help="PERA configurations (default 200)")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats of each mode (best reported)")
    ap.add_argument("--samples", type=int, default=256, help="design samples per certificate (default 256)")
    ap.add_argument("--verify-samples", type=int, default=1024, help="verification samples (default 1024)")
    ap.add_argument("--no-optimize", action="store_true", help="sharp certificate only (faster)")
    ap.add_argument("--true-only", action="store_true", help="true local rates only (no certificates)")
    ap.add_argument("--batch-size", type=int, default=4, help="configurations per task (default 4)")
    ap.add_argument("--no-panda", action="store_true", help="skip the Panda measurement")
    args = ap.parse_args()

    from distributed import Client, LocalCluster

    import pbctune as pb

    def say(msg):
        print(msg, flush=True)

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    say(f"pbctune {pb.__version__}, {platform.processor() or platform.machine()}, {cores} cores, {_load()}")
    vary, k = _grid(args.configs)
    opts = dict(
        n_samples=args.samples,
        n_boundary=max(1, args.samples // 2),
        n_verify=args.verify_samples,
        optimize=not args.no_optimize,
    )
    base = dict(kp=[5.0, 15.0, 20.0], ki=[200.0, 250.0, 350.0], q_star=[-1.8, 1.57, 0.78])
    run = dict(certified=not args.true_only, batch_size=args.batch_size, **opts, **base)
    what = "true local rates" if args.true_only else f"certificates ({opts})"
    say(f"PERA sweep: {k} configurations ({' x '.join(vary)}), {what}, batches of {args.batch_size}")

    t = time.perf_counter()
    pb.sweep("pera", [vary[0].rsplit(":", 1)[0] + ":1", "ki3=350,351"], **run)  # compiles
    say(f"in-process warm-up (compiles): {time.perf_counter() - t:.1f} s")
    rows = {}
    say(f"  before: {_load()}")
    rows["in-process"], ref = _best(lambda: pb.sweep("pera", vary, **run), args.repeats)
    say(f"in-process: best {rows['in-process']:.2f} s, {k / rows['in-process']:.2f} configurations/s; {_load()}")

    for w in (1, 2):
        t = time.perf_counter()
        with LocalCluster(n_workers=w, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
            with Client(cluster) as client:
                warm = [vary[0].rsplit(":", 1)[0] + ":" + str(w * args.batch_size), "ki3=350"]
                pb.sweep("pera", warm, scheduler=client, **run)
                say(f"{w} worker(s): start and warm-up {time.perf_counter() - t:.1f} s; before: {_load()}")
                rows[f"{w} worker"], ds = _best(lambda: pb.sweep("pera", vary, scheduler=client, **run), args.repeats)
        d_true = np.nanmax(np.abs(ds.true_local_rate.values - ref.true_local_rate.values))
        c, c0 = ds.certified_rate.values, ref.certified_rate.values
        d_cert = np.nanmax(np.abs(c - c0) / np.abs(c0)) if np.isfinite(c0).any() else 0.0
        same = f"true rates within {d_true:.1e}, certified within {d_cert:.1e} (relative)"
        say(
            f"{w} worker(s): best {rows[f'{w} worker']:.2f} s, {k / rows[f'{w} worker']:.2f} configurations/s; "
            f"vs in-process: {same}; {_load()}"
        )
    r21 = rows["1 worker"] / rows["2 worker"]
    say(f"ratio 2 workers / 1 worker: {r21:.2f}x (target >= 1.7x on 2 idle cores)")
    say(f"ratio 1 worker / in-process: {rows['in-process'] / rows['1 worker']:.2f}x (Dask overhead)")

    if args.no_panda:
        return
    p = _panda(opts, say)
    if p is None:
        return
    eff = r21 / 2
    for name, c in (("true local rate", p["true_per_config"]), ("certificate", p["cert_per_config"])):
        one = 1e4 * c / max(r21, 1.0)
        fifty = 1e4 * c / (50 * eff) + p["warm"]
        say(
            f"Panda {name}: {c:.3g} s per configuration here; 10^4 poses: ~{one / 3600:.2f} h on this machine "
            f"({cores} cores), ~{fifty / 60:.1f} min on 50 workers (efficiency {eff:.2f}, one warm-up "
            f"{p['warm']:.0f} s)"
        )


if __name__ == "__main__":
    main()
