"""Speed of the rigorous jaxpr interpreter: enclosures of a prover's programs on batches of boxes.

Run ``python benchmarks/interpreter.py [--cases pendulum,iwp,pera_S1] [--boxes 8,256] [--repeats 5]``.

For each case (the closed loops of ``benchmarks/prove.py``) this builds the prover's programs (values,
gradients and Hessians of ``S`` and ``Sdot``: ``J0``, ``J1``, ``J2``) and times, best of ``--repeats``,
their enclosures on ``K`` random boxes by the numpy interval backend (the screen's arithmetic) and, for the
smallest ``K``, by the arithmetics that decide: numpy intervals with arb's elementary functions (the split
prover's re-proof) and arb (the full prover's). The baseline, measured in the same run, is the
compiled float evaluation of the same program at ``K`` points (``jax.jit`` of ``vmap``): the ratio
``interval / float`` is the interpreter's cost over plain evaluation. The machine's load is printed before
and after.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _best(fn, repeats: int) -> float:
    out = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out = min(out, time.perf_counter() - t)
    return out


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.2f} (1 min), {five:.2f} (5 min)"


def main() -> None:
    import jax
    from jax.extend.core import jaxpr_as_fun

    import pbctune as pb
    from pbctune._certify._proof import _prover, _resolve
    from pbctune._certify._proof_result import claim_of
    from pbctune._rigorous._arb import ArbBackend
    from pbctune._rigorous._interval import IntervalBackend
    from pbctune._rigorous._interval_sound import SoundIntervalBackend
    from pbctune._rigorous._jaxpr import evaluate
    from prove import cases

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="pendulum,iwp,pera_S1")
    ap.add_argument("--boxes", default="8,256", help="batch sizes K (comma-separated)")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    sizes = [int(k) for k in args.boxes.split(",")]
    print(_load())
    for name in args.cases.split(","):
        cl, _ = cases()[name]()
        cert = pb.certify(cl, optimize=False, empirical=False)
        claim = claim_of(cert, "sharp")
        fam, theta = _resolve(cl, claim["lyapunov"])
        pr = _prover(cl, fam, theta, claim["region"])
        rng = np.random.default_rng(0)
        for part, J in (("J0", pr.J0), ("J1", pr.J1), ("J2", pr.J2)):
            neq = len(J.jaxpr.eqns)
            f = jax.jit(jax.vmap(jaxpr_as_fun(J), in_axes=(0, None)))
            for K in sizes:
                c = rng.uniform(-0.5, 0.5, (K, pr.d)) * pr.h
                lo, hi = c - 0.01 * pr.h, c + 0.01 * pr.h

                def interval(lo=lo, hi=hi, J=J, K=K, B=IntervalBackend):
                    bk = B(K)
                    evaluate(J, bk, [bk.from_bounds(lo, hi), bk.exact(pr.theta)])

                def point(c=c, f=f):
                    jax.block_until_ready(f(c, pr.theta))

                point()  # compile
                t_iv, t_pt = _best(interval, args.repeats), _best(point, args.repeats)
                line = f"{name:10s} {part} ({neq:5d} eqns) K={K:4d}: interval {t_iv * 1e3:8.1f} ms"
                line += f"  float {t_pt * 1e3:7.2f} ms  interval/float {t_iv / t_pt:8.0f}x"
                if K == sizes[0]:
                    for label, B in (("sound", SoundIntervalBackend), ("arb", ArbBackend)):
                        t_b = _best(lambda B=B, i=interval: i(B=B), max(1, args.repeats // 2))
                        line += f"  {label} {t_b * 1e3:8.1f} ms ({t_b / t_iv:5.1f}x interval)"
                print(line, flush=True)
    print(_load())


if __name__ == "__main__":
    main()
