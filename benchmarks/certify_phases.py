"""Where a certificate's time goes: `certify`'s phases, first call (compiling) and warm calls, per model.

Run ``python benchmarks/certify_phases.py [--repeats 3] [--ur5]``.

For each model (pendulum, PERA S1 of Table 1; ``--ur5`` adds the UR5 under gravity-compensated PID-PBC,
K_P = 20 I, K_I = 400 I, which needs ``pbctune[robots]``) this runs ``certify(closed_loop,
empirical=False)`` once to compile, then ``--repeats`` more times, and prints the best warm call's
phases (``Certificate.timings``: evaluate, mu, sharp, optimize, falsify) and the ratio of the first call
to the best warm one, with the machine's load before and after. The certified rates of every call are
printed too: they must be identical (the certificate depends only on its inputs and seed).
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


def _loops(ur5: bool) -> dict:
    import pbctune as pb

    out = {
        "pendulum": pb.pid_pbc(pb.models.pendulum(), kp=[1.0], ki=[10.0], q_star=[0.5]),
        "PERA S1": pb.pid_pbc(
            pb.models.pera(), kp=[5.0, 15.0, 20.0], ki=[200.0, 250.0, 350.0], q_star=[-1.8, 1.57, 0.78]
        ),
    }
    if ur5:
        q = [0.0, -1.571, 1.571, -1.571, -1.571, 0.0]
        out["UR5"] = pb.pid_pbc(
            pb.models.robot("ur5"), np.diag([20.0] * 6), np.diag([400.0] * 6), q_star=q, gravity_compensation=True
        )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="warm calls per model (best one reported)")
    ap.add_argument("--ur5", action="store_true", help="also the UR5 (pbctune[robots])")
    opts = ap.parse_args(argv)
    import pbctune as pb

    print(f"pbctune {pb.__version__}, Python {platform.python_version()}, {os.cpu_count()} CPUs; {_load()}")
    for name, cl in _loops(opts.ur5).items():
        before = _load()
        t = time.perf_counter()
        first = pb.certify(cl, empirical=False)
        t_first = time.perf_counter() - t
        best, rates = None, {first.rate}
        for _ in range(max(1, opts.repeats)):
            c = pb.certify(cl, empirical=False)
            rates.add(c.rate)
            if best is None or c.timings["total"] < best.timings["total"]:
                best = c
        assert best is not None
        phases = ", ".join(f"{k} {v:.2f} s" for k, v in best.timings.items() if k != "total")
        print(
            f"{name}: first call {t_first:.1f} s, best warm call {best.timings['total']:.2f} s "
            f"(first / warm = {t_first / best.timings['total']:.1f}x); warm phases: {phases}; "
            f"certified rate {best.rate:.10g} 1/s ({'identical' if len(rates) == 1 else 'DIFFERENT'} in every call); "
            f"{before} -> {_load()}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
