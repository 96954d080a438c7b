"""Robust certificates over a parameter box (issue 13): quality against the worst true rate, and seconds.

Run ``python benchmarks/robust.py [--repeats 1] [--max-certified 10] [--skip-gc] [--skip-pera] [--panda]``.

1. PERA, gain set S1 of Table 1, law (21), every inertia ``I1, I2, I3`` in
   ``[0.5, 2] x`` its assumed value: the robust certified rate as a fraction of the worst
   true local rate over the box (target >= 0.9) and the wall time of `robust_certify`
   (target < 60 s on 2 cores). A cold first run compiles the certificate programs; the
   baseline printed beside it is one nominal `certify` measured in the same run.
2. PERA, S1 with the gravity-compensated law (35) and the link mass ``m2`` in
   ``[0.5, 2] x`` 1 kg (a payload on the elbow-wrist link): the worst steady-state error
   (the compensation uses the nominal mass), the robust rate, seconds.
3. Panda (``--panda``; needs ``pbctune[robots]``), K_P = 20 I, K_I = 400 I, gravity
   compensation (35) designed without a payload, a payload of 0 to 3 kg at the flange
   (``panda_link7``): the worst steady-state error, the robust rate and seconds.

Every figure is printed with the machine's load before and after (other processes distort
wall times; read them with it). Best of ``--repeats``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.2f} (1 min), {five:.2f} (5 min)"


def _best(fn, repeats):
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--max-certified", type=int, default=10)
    ap.add_argument("--skip-gc", action="store_true", help="skip the gravity-compensated m2 case")
    ap.add_argument("--skip-pera", action="store_true", help="skip the PERA cases")
    ap.add_argument("--panda", action="store_true", help="the Panda with a 0-3 kg payload (pbctune[robots])")
    opts = ap.parse_args(argv)
    import pbctune as pb

    print(f"pbctune {pb.__version__}, Python {platform.python_version()}, {os.cpu_count()} CPUs; {_load()}")
    if not opts.skip_pera:
        _pera(opts)
    if opts.panda:
        _panda(opts)
    return 0


def _panda(opts) -> None:
    import functools

    import numpy as np

    import pbctune as pb

    q_star = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
    nominal = pb.models.robot("panda", payload=0.0)
    cl = pb.pid_pbc(nominal, np.diag([20.0] * 7), np.diag([400.0] * 7), q_star=q_star, gravity_compensation=True)
    builder = functools.partial(pb.models.from_urdf, pb.models.robot_urdf_path("panda"))
    before = _load()
    secs, rob = _best(
        lambda: pb.robust_certify(
            cl, {"payload": (0.0, 3.0)}, builder=builder, max_certified=opts.max_certified, empirical=False
        ),
        opts.repeats,
    )
    print(
        f"Panda (35), payload in [0, 3] kg at {nominal.params['payload_link']}: worst steady-state error "
        f"{rob.worst_steady_state_error:.4g} rad at {rob.worst_error_point.theta}, robust rate "
        f"{rob.certified_rate:.6g} 1/s (worst true {rob.worst_true_local_rate:.6g} at {rob.worst_parameters}); "
        f"{secs:.1f} s for {len(rob.certified)} certificates; {before} -> {_load()}"
    )


def _pera(opts) -> None:

    import pbctune as pb
    from pbctune._paper._section5 import PERA_GAIN_SETS, PERA_Q_STAR

    s1 = PERA_GAIN_SETS["S1"]
    q_star = list(PERA_Q_STAR)
    nominal = pb.models.pera()
    cl = pb.pid_pbc(nominal, s1["kp"], s1["ki"], q_star=q_star)
    P = nominal.params
    box = {k: (0.5 * P[k], 2.0 * P[k]) for k in ("I1", "I2", "I3")}

    t0 = time.perf_counter()
    cert = pb.certify(cl, empirical=False)
    t_nominal = time.perf_counter() - t0
    print(f"baseline: one nominal certify (cold) {t_nominal:.1f} s, rate {cert.rate:.6g} 1/s; {_load()}")

    def run():
        return pb.robust_certify(cl, box, builder=pb.models.pera, max_certified=opts.max_certified, empirical=False)

    before = _load()
    secs, rob = _best(run, opts.repeats)
    frac = rob.certified_rate / rob.worst_true_local_rate
    print(
        f"PERA S1, I in [0.5, 2] x assumed: robust certified {rob.certified_rate:.6g} 1/s, worst true local rate "
        f"{rob.worst_true_local_rate:.6g} 1/s at {rob.worst_parameters} -> fraction {frac:.4f} (target >= 0.9); "
        f"{secs:.1f} s for {len(rob.certified)} certificates and {len(rob.points)} screened points "
        f"(target < 60 s; {secs / t_nominal:.2f} x one cold nominal certify); {before} -> {_load()}"
    )
    if not opts.skip_gc:
        clg = pb.pid_pbc(nominal, s1["kp"], s1["ki"], q_star=q_star, gravity_compensation=True)
        before = _load()
        secs, rob = _best(
            lambda: pb.robust_certify(
                clg, {"m2": (0.5, 2.0)}, builder=pb.models.pera, max_certified=opts.max_certified, empirical=False
            ),
            opts.repeats,
        )
        print(
            f"PERA S1 (35), m2 in [0.5, 2] kg: worst steady-state error {rob.worst_steady_state_error:.4g} rad at "
            f"{rob.worst_error_point.theta}, robust rate {rob.certified_rate:.6g} 1/s (worst true "
            f"{rob.worst_true_local_rate:.6g}); {secs:.1f} s; {before} -> {_load()}"
        )


if __name__ == "__main__":
    raise SystemExit(main())
