"""Time of the PERA gain synthesis for a certified rate, against a naive optimizer in the same run.

Run ``python benchmarks/tune.py [--rate 15] [--cores 2] [--repeats 3] [--baseline-evals 25]``.

pbctune: `pbctune._tuning.synthesize` (the shifted-energy SDP for the true
rate, then one certificate with `pbctune.certify`'s default sampling, then the
simulation check), timed after a first call that compiles the programs (its
time is printed too). Baseline: what one would do without the SDP, namely
``scipy.optimize.minimize(method="COBYLA")`` over the six diagonal gains
(log-scaled) from Table 1's S1, minimizing the same cost
``||K_P||_F + ||K_I||_F`` subject to the certified rate >= alpha*, with a
fresh certificate (same settings as pbctune's final one) for every new gain
vector; it is stopped after ``--baseline-evals`` certificates. Both run in the
same process, on the same warm programs, and the ratio of wall times is
printed with the costs each reached. ``--cores`` pins the process (Linux) before JAX starts.
"""

from __future__ import annotations

import argparse
import os
import platform
import time


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=15.0, help="target certified rate alpha* (1/s)")
    ap.add_argument("--cores", type=int, default=2, help="pin to this many cores (0: no pinning)")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats of the synthesis (best reported)")
    ap.add_argument("--baseline-evals", type=int, default=25, help="certificates the naive baseline may use")
    args = ap.parse_args()
    if args.cores and hasattr(os, "sched_setaffinity"):
        avail = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, set(avail[: args.cores]))

    import numpy as np
    from scipy.optimize import minimize

    import pbctune
    from pbctune._tune._search import synthesize
    from pbctune.models import pera

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(
        f"pbctune {pbctune.__version__}, {platform.processor() or platform.machine()}, {cores} cores, "
        f"python {platform.python_version()}"
    )
    arm = pera()
    q_star = [-1.8, 1.57, 0.78]
    cl = pbctune.pid_pbc(arm, [5, 15, 20], [200, 250, 350], q_star=q_star)
    alpha = args.rate

    t0 = time.perf_counter()
    first = synthesize(cl, alpha)
    t_first = time.perf_counter() - t0
    print(f"first call (compiles the Jacobian, certificate and simulation programs): {t_first:.1f} s")
    times, res = [], None
    for _ in range(max(1, args.repeats)):
        t0 = time.perf_counter()
        res = synthesize(cl, alpha)
        times.append(time.perf_counter() - t0)
    t_ours = min(times)
    print(
        f"pbctune synthesize (certified {alpha:g} 1/s): {t_ours:.2f} s (best of {len(times)}; "
        + ", ".join(f"{k} {v:.2f} s" for k, v in res.timings.items() if k != "total")
        + ")"
    )
    print(
        f"  feasible {res.feasible}, certified {res.certified_rate:.5g} 1/s, true local {res.true_local_rate:.5g} "
        f"1/s, cost {res.cost:.5g}, gains kp = {np.round(np.diag(res.kp), 4).tolist()}, "
        f"ki = {np.round(np.diag(res.ki), 4).tolist()}"
    )
    assert first.feasible == res.feasible

    # ---- naive baseline: COBYLA with a fresh certificate per evaluation
    cache = {}
    evals = {"n": 0, "best": np.inf, "best_x": None}

    class Budget(Exception):
        pass

    def cert_rate(z):
        key = tuple(np.round(z, 12))
        if key not in cache:
            if evals["n"] >= args.baseline_evals:
                raise Budget
            kp, ki = np.exp(z[:3]), np.exp(z[3:])
            try:
                c = pbctune.certify(pbctune.pid_pbc(arm, kp, ki, q_star=q_star), empirical=False).rate
            except pbctune.PbcError:
                c = -1.0
            evals["n"] += 1
            cost = np.linalg.norm(kp) + np.linalg.norm(ki)
            if c >= alpha and cost < evals["best"]:
                evals["best"], evals["best_x"] = cost, (kp, ki, c)
            cache[key] = c
        return cache[key]

    z0 = np.log(np.array([5.0, 15.0, 20.0, 200.0, 250.0, 350.0]))
    t0 = time.perf_counter()
    try:
        minimize(
            lambda z: np.linalg.norm(np.exp(z[:3])) + np.linalg.norm(np.exp(z[3:])),
            z0,
            method="COBYLA",
            constraints=[{"type": "ineq", "fun": lambda z: cert_rate(z) - alpha}],
            options={"maxiter": 10 * args.baseline_evals, "rhobeg": 0.5},
        )
        stopped = "converged"
    except Budget:
        stopped = f"stopped at the budget of {args.baseline_evals} certificates"
    t_base = time.perf_counter() - t0
    per = t_base / max(evals["n"], 1)
    best = evals["best"]
    print(
        f"baseline COBYLA + fresh certificate per evaluation: {t_base:.1f} s, {evals['n']} certificates "
        f"({per:.2f} s each), {stopped}; best feasible cost {best:.5g}"
        + (f" (certified {evals['best_x'][2]:.5g} 1/s)" if evals["best_x"] else " (none feasible)")
    )
    print(
        f"ratio baseline / pbctune: {t_base / t_ours:.1f}x in wall time; cost reached: pbctune {res.cost:.5g}, "
        f"baseline {best:.5g} ({best / res.cost:.2f}x pbctune's)"
    )
    print(f"target: pbctune under 10 s on 2 cores -> {'met' if t_ours < 10 else 'NOT met'} ({t_ours:.2f} s)")


if __name__ == "__main__":
    main()
