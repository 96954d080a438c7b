"""Proven rates (issue 10): the rate proved on the whole certified set, against the sampled and the true rate.

Run ``python benchmarks/prove.py [--cases pendulum,pelican,...] [--budget 120]``.

For each case: `pbctune.certify` (sampled, ``optimize=False``: the sharp
certificate ``S = H + eps p^T A^T grad U``), then `prove_rate` of that ``S``
on its level set (bisection on alpha, every leaf re-proven in arb; the level
is lowered when its set leaves the region, which the output says). Printed:
proven rate, sampled (sharp) rate, true local rate, seconds, status, boxes.
Timings are wall-clock on this machine and depend on its load.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import pbctune as pb
from pbctune._certify._proof import prove_rate

PERA_Q_STAR = [-1.8, 1.57, 0.78]
PERA_GAINS = {
    "S1": ([5.0, 15.0, 20.0], [200.0, 250.0, 350.0]),
    "S2": ([5.0, 15.0, 20.0], [200.0, 250.0, 200.0]),
    "S3": ([5.0, 1.0, 20.0], [200.0, 250.0, 350.0]),
}


def cases():
    m = pb.models
    out = {
        "pendulum": lambda: (pb.pid_pbc(m.pendulum(), kp=[1], ki=[10], q_star=[0.5]), None),
        "pelican": lambda: (pb.pid_pbc(m.pelican(), kp=[5, 5], ki=[50, 50], q_star=[0.6, -0.4]), None),
        "iwp": lambda: (m.iwp_ida_pbc(m.inertia_wheel_pendulum()), None),
        "ball_and_beam": lambda: (m.ball_and_beam_ida_pbc(m.ball_and_beam()), None),
    }
    for s, (kp, ki) in PERA_GAINS.items():
        out[f"pera_{s}"] = lambda kp=kp, ki=ki: (pb.pid_pbc(m.pera(), kp=kp, ki=ki, q_star=PERA_Q_STAR), None)
    out["pera_S1_large"] = lambda: (
        pb.pid_pbc(m.pera(), kp=PERA_GAINS["S1"][0], ki=PERA_GAINS["S1"][1], q_star=PERA_Q_STAR),
        "large",
    )
    return out


def run(name, build, budget):
    cl, reg = build()
    region = None
    if reg == "large":  # |q - q*| <= 0.5 rad, joint speeds <= 5 rad/s
        region = pb.default_region(cl, q_radius=0.5, v_radius=5.0)
    t0 = time.perf_counter()
    cert = pb.certify(cl, region=region, optimize=False, empirical=False)
    t_cert = time.perf_counter() - t0
    t0 = time.perf_counter()
    pf = prove_rate(cert, "sharp", budget_s=budget)
    t_prove = time.perf_counter() - t0
    lowered = " (level lowered: claimed set leaves the region)" if pf.info.get("level_lowered") else ""
    print(
        f"{name:16s} proven {pf.proven_rate:10.6g}  sampled {cert.sharp.rate:10.6g}  true {cert.true_local_rate:10.6g}"
        f"  ratio {pf.proven_rate / cert.sharp.rate if np.isfinite(pf.proven_rate) else float('nan'):6.3f}"
        f"  {t_prove:7.1f} s (certify {t_cert:5.1f} s)  {pf.status}, {pf.boxes} boxes, depth {pf.max_depth}"
        f"{lowered}",
        flush=True,
    )
    return pf


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(cases()))
    ap.add_argument("--budget", type=float, default=120.0)
    args = ap.parse_args(argv)
    allc = cases()
    for name in args.cases.split(","):
        try:
            run(name, allc[name], args.budget)
        except Exception as exc:  # noqa: BLE001  report and go on: one unsupported model does not stop the table
            print(f"{name:16s} FAILED: {type(exc).__name__}: {str(exc)[:300]}", flush=True)


if __name__ == "__main__":
    main()
