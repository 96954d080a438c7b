"""Proven rates (issue 10): the rate proved on the whole certified set, against the sampled and the true rate.

Run ``python benchmarks/prove.py [--cases pendulum,pelican,...] [--budget 120] [--which sharp|best]``.

For each case: `pbctune.certify` (sampled, with the falsifier; ``optimize=False``
unless ``--which best``: the sharp certificate ``S = H + eps p^T A^T grad U``),
then `prove_rate` of that ``S`` on its level set (bisection on alpha, every leaf
re-proven in arb; the level is lowered when its set leaves the region, which the
output says). Printed: proven rate, sampled rate (after the falsifier) and what
sampling alone claimed, true local rate, seconds, status, boxes, and the load
average. Timings are wall-clock on this machine and depend on its load.

Targets of issue 10: pendulum, Pelican, IWP, ball-and-beam proven >= 0.95 x sampled
in <= 10 s; PERA S1-S3 (default region) >= 0.95 x true in <= 60 s; PERA on
|q - q*| <= 0.5 rad, speeds <= 5 rad/s and UR5/Panda (gravity compensation):
proven rate and seconds (or the bottleneck).

Under each case: the seconds of each stage (the sampled falsifiers, the float screens and the arb re-proofs of
(a) the faces and (c) the decrease) and, for an inconclusive proof, the bottleneck: the slowest stage and the
share of the last unfinished stage's partition that was settled.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import pbctune as pb
from pbctune._certify._proof_rate import prove_rate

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
        # natural damping on every coordinate (pivot and wheel friction; ball and beam friction): without it the
        # closed loop's D_d has rank m < n and no certificate exists (condition C3)
        "iwp": lambda: (m.iwp_ida_pbc(m.inertia_wheel_pendulum(damping=[1e-3, 1e-3])), None),
        "ball_and_beam": lambda: (m.ball_and_beam_ida_pbc(m.ball_and_beam(damping=[[0.2, 0.1], [0.1, 0.3]])), None),
    }
    for s, (kp, ki) in PERA_GAINS.items():
        out[f"pera_{s}"] = lambda kp=kp, ki=ki: (pb.pid_pbc(m.pera(), kp=kp, ki=ki, q_star=PERA_Q_STAR), None)
    out["pera_S1_large"] = lambda: (
        pb.pid_pbc(m.pera(), kp=PERA_GAINS["S1"][0], ki=PERA_GAINS["S1"][1], q_star=PERA_Q_STAR),
        "large",
    )
    for robot in ("ur5", "panda"):
        out[robot] = lambda robot=robot: (_robot_loop(robot), None)
    return out


def _robot_loop(name):
    from pbctune.cli._registry import MODELS

    spec = MODELS[name]
    sysm = pb.models.robot(name)
    return pb.pid_pbc(sysm, spec.kp, spec.ki, spec.kd, q_star=spec.q_star, gravity_compensation=True)


def run(name, build, budget, which="sharp", method="split"):
    cl, reg = build()
    region = None
    if reg == "large":  # |q - q*| <= 0.5 rad, joint speeds <= 5 rad/s
        region = pb.default_region(cl, q_radius=0.5, v_radius=5.0)
    t0 = time.perf_counter()
    cert = pb.certify(cl, region=region, optimize=which != "sharp", empirical=False)
    t_cert = time.perf_counter() - t0
    rc = cert.best if which == "best" else getattr(cert, which)
    claimed = cert.falsifier.get(rc.name, {}).get("claimed_rate", rc.rate)
    t0 = time.perf_counter()
    pf = prove_rate(
        cert, rc.name, level=rc.level * (1 - 1e-6), budget_s=budget, method=method
    )  # as certify(..., prove=True)
    t_prove = time.perf_counter() - t0
    lowered = ""
    if pf.info.get("level_lowered"):
        why = "the claimed set leaves the region" if "face_witness" in pf.info else "faces inconclusive at the claim"
        lowered = f" (level lowered {1 - pf.level / pf.info['claimed_level']:.1e} relative: {why})"
    tr = cert.true_local_rate
    ratio = pf.proven_rate / rc.rate if np.isfinite(pf.proven_rate) else float("nan")
    print(
        f"{name:16s} proven {pf.proven_rate:10.6g}  sampled {rc.rate:10.6g} ({rc.name}; sampling alone {claimed:.6g})"
        f"  true {tr:10.6g}  proven/sampled {ratio:6.3f}  proven/true {pf.proven_rate / tr:6.3f}"
        f"  {t_prove:7.1f} s (certify {t_cert:5.1f} s)  {pf.status}, {pf.boxes} boxes, depth {pf.max_depth}"
        f"{lowered}  [load {os.getloadavg()[0]:.1f}]",
        flush=True,
    )
    stages = ", ".join(f"{k} {v:.1f} s" for k, v in pf.info.get("seconds_by_stage", {}).items())
    print(f"{'':16s} stages: {stages}", flush=True)
    if "bottleneck" in pf.info:
        print(f"{'':16s} bottleneck: {pf.info['bottleneck']}", flush=True)
    return pf


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(cases()))
    ap.add_argument("--budget", type=float, default=120.0)
    ap.add_argument("--which", default="sharp", choices=["sharp", "best", "optimized"])
    ap.add_argument(
        "--method", default="split", choices=["split", "full"], help="branch over q only, or the whole state"
    )
    args = ap.parse_args(argv)
    allc = cases()
    for name in args.cases.split(","):
        try:
            run(name, allc[name], args.budget, args.which, args.method)
        except Exception as exc:  # noqa: BLE001  report and go on: one unsupported model does not stop the table
            print(f"{name:16s} FAILED: {type(exc).__name__}: {str(exc)[:300]}", flush=True)


if __name__ == "__main__":
    main()
