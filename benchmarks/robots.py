"""Throughput of M(q) + gravity torque: pbctune (JAX, batched) versus Pinocchio (Python loop).

Run ``python benchmarks/robots.py [--batch 10000] [--repeats 5]``. Needs the
optional extra: ``pip install "pbctune[robots]"``.

pbctune evaluates ``jax.jit(jax.vmap(q -> (M(q), grad U(q))))`` over a batch of
configurations (after a warm-up call, timed to ``block_until_ready``);
Pinocchio calls ``crba`` and ``computeGeneralizedGravity`` once per
configuration in a Python loop, which is how a per-sample C++ library is used
from Python. Both run in the same process on the same configurations; the
best of ``--repeats`` timings is reported.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from pbctune.models._robots import pinocchio_model, robot  # pbctune enables float64


def _best(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench(name, batch, repeats, pin_samples):
    """Evaluations per second for one robot: (n, pbctune, pinocchio, max relative difference)."""
    import pinocchio as pin

    system = robot(name)
    lo, hi = np.array(system.params["q_lower"]), np.array(system.params["q_upper"])
    Q = lo + (hi - lo) * np.random.default_rng(0).uniform(size=(batch, system.n))
    Qj = jnp.asarray(Q)

    f = jax.jit(jax.vmap(lambda q: (system.M(q), system.grad_U(q))))
    jax.block_until_ready(f(Qj))  # compile + warm-up
    t_jax = _best(lambda: jax.block_until_ready(f(Qj)), repeats)

    model = pinocchio_model(name)
    data = model.createData()
    Qp = [np.ascontiguousarray(q) for q in Q[:pin_samples]]

    def pin_loop():
        for q in Qp:
            pin.crba(model, data, q)
            pin.computeGeneralizedGravity(model, data, q)

    pin_loop()  # warm-up
    t_pin = _best(pin_loop, repeats)

    # agreement on the first configurations (sanity)
    Ms, gs = (np.asarray(x) for x in f(Qj[:pin_samples]))
    err = 0.0
    for q, Mq, gq in zip(Qp[:200], Ms, gs):
        Mp = pin.crba(model, data, q)
        Mp = np.triu(Mp) + np.triu(Mp, 1).T
        gp = pin.computeGeneralizedGravity(model, data, q)
        err = max(err, np.linalg.norm(Mq - Mp) / np.linalg.norm(Mp), np.linalg.norm(gq - gp) / np.linalg.norm(gp))
    return system.n, batch / t_jax, len(Qp) / t_pin, err


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=10000, help="configurations per pbctune batch")
    parser.add_argument("--repeats", type=int, default=5, help="timings per method (best is reported)")
    parser.add_argument(
        "--pin-samples", type=int, default=None, help="configurations in the Pinocchio loop (default: the batch size)"
    )
    parser.add_argument("--robots", nargs="+", default=["panda", "ur5"])
    args = parser.parse_args(argv)
    pin_samples = args.pin_samples or args.batch
    try:
        import pinocchio as pin
    except ImportError:
        sys.exit('this benchmark needs Pinocchio: pip install "pbctune[robots]"')

    print(f"M(q) + gravity torque, evaluations per second (best of {args.repeats})")
    print(
        f"jax {jax.__version__} on {jax.devices()[0].platform} ({os.cpu_count()} CPUs, {platform.machine()}), "
        f"pinocchio {pin.__version__}; pbctune batch {args.batch}, Pinocchio loop {pin_samples}"
    )
    header = f"{'robot':<7} {'n':>2} {'pbctune jit(vmap)':>18} {'pinocchio loop':>15} {'ratio':>7} {'max rel diff':>13}"
    print(header)
    print("-" * len(header))
    for name in args.robots:
        n, r_jax, r_pin, err = bench(name, args.batch, args.repeats, pin_samples)
        print(f"{name:<7} {n:>2} {r_jax:>18,.0f} {r_pin:>15,.0f} {r_jax / r_pin:>6.1f}x {err:>13.1e}")


if __name__ == "__main__":
    main()
