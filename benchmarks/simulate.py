"""Throughput of `pbctune.simulate` (batched diffrax) versus a Python loop of scipy ``solve_ivp``.

Run ``python benchmarks/simulate.py [--n 1000] [--scipy-n 20] [--t-final 10]``.

Problem: the PERA arm (Section 5) under PID-PBC with the gains S1 of Table 1
(``K_P = diag(5, 15, 20)``, ``K_I = diag(200, 250, 350)``, ``K_D = 0``),
``q* = (-1.8, 1.57, 0.78)``, over ``--t-final`` seconds with 501 saved times,
from ``--n`` random initial errors ``q(0) - q*`` uniform in ``[-0.5, 0.5]^3``
rad, at rest (``p(0) = 0``). The loop is stiff (a mode near -3300 1/s).

* pbctune: ``simulate(closed_loop, x0, ...)`` with its defaults (Kvaerno4, a PI
  step-size controller, ``rtol=1e-6, atol=1e-9``), all trajectories in one
  call. A warm-up call with the same shapes compiles first; its time is
  printed separately (it includes tracing and XLA compilation).
* scipy: ``solve_ivp`` in a Python loop, one trajectory per call, with the same
  ``rtol``/``atol`` and ``t_eval``, on **the same vector field** (pbctune's
  PID-PBC plant field, compiled once with ``jax.jit`` for a single state and
  called from numpy). The RK45 loop is the baseline the ratio is computed
  against; it runs on the first ``--scipy-n`` initial states (RK45 needs about
  2 s per trajectory here) and its throughput is trajectories / second of that
  loop. LSODA and Radau (with the autodiff Jacobian, also jitted), the scipy
  methods meant for stiff problems, are timed the same way for reference.

Agreement: the maximum state difference between pbctune and each scipy run on
the common trajectories, and against a tight Radau reference
(``rtol=1e-11, atol=1e-13``) on a few of them, is printed too. Timings are
wall-clock on this machine and depend on its load (printed).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))

import jax  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

import pbctune  # noqa: E402  (enables float64)
from pbctune._simulate._field import closed_loop_field  # noqa: E402

S1 = {"kp": [5.0, 15.0, 20.0], "ki": [200.0, 250.0, 350.0]}
Q_STAR = [-1.8, 1.57, 0.78]


def _scipy_loop(rhs, x0, ts, method, rtol, atol, jac=None):
    out, nfev = [], 0
    t0 = time.perf_counter()
    for xi in x0:
        kw = {"jac": jac} if jac is not None else {}
        sol = solve_ivp(rhs, (ts[0], ts[-1]), xi, method=method, t_eval=ts, rtol=rtol, atol=atol, **kw)
        if not sol.success:
            raise RuntimeError(f"scipy {method} failed: {sol.message}")
        out.append(sol.y.T)
        nfev += sol.nfev
    return time.perf_counter() - t0, np.stack(out), nfev / len(x0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="trajectories for pbctune (default 1000)")
    ap.add_argument("--scipy-n", type=int, default=20, help="trajectories for each scipy loop (default 20)")
    ap.add_argument("--t-final", type=float, default=10.0)
    ap.add_argument("--n-points", type=int, default=501)
    ap.add_argument("--solver", default="kvaerno4")
    ap.add_argument("--rtol", type=float, default=1e-6)
    ap.add_argument("--atol", type=float, default=1e-9)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-stiff-scipy", action="store_true", help="skip the LSODA and Radau reference loops")
    args = ap.parse_args(argv)

    system = pbctune.models.pera()
    cl = pbctune.pid_pbc(system, S1["kp"], S1["ki"], q_star=Q_STAR)
    rng = np.random.default_rng(args.seed)
    x0 = np.hstack([np.asarray(Q_STAR) + rng.uniform(-0.5, 0.5, size=(args.n, 3)), np.zeros((args.n, 3))])
    ts = np.linspace(0.0, args.t_final, args.n_points)
    opts = dict(t_eval=ts, solver=args.solver, rtol=args.rtol, atol=args.atol)

    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"load average {os.getloadavg()[0]:.2f}; jax {jax.__version__} on {jax.devices()[0].platform}"
    )
    print(
        f"problem: PERA S1, q* = {Q_STAR}, {args.n} random initial errors in [-0.5, 0.5]^3 rad at rest, "
        f"{args.t_final:g} s, {args.n_points} saved times, rtol={args.rtol:g}, atol={args.atol:g}"
    )

    # ---------------------------------------------------------------- pbctune
    t0 = time.perf_counter()
    simulate_warm = pbctune.simulate(cl, x0, **opts)
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = pbctune.simulate(cl, x0, **opts)
    t_dx = time.perf_counter() - t0
    rate_dx = args.n / t_dx
    st = res.stats
    assert np.array_equal(res.x, simulate_warm.x)
    print(
        f"\npbctune.simulate ({st['solver']}, PI controller pcoeff={st['pcoeff']:g} icoeff={st['icoeff']:g}; "
        f"field: {st['field_impl']})"
    )
    print(f"  first call (trace + compile + run): {t_first:8.2f} s")
    print(
        f"  warm call:                          {t_dx:8.2f} s  -> {rate_dx:9.1f} trajectories/s "
        f"(steps per trajectory: mean {st['steps_mean']:.0f}, max {st['steps_max']}, "
        f"rejected mean {st['rejected_mean']:.0f})"
    )

    # ---------------------------------------------------------------- scipy
    fn = closed_loop_field(cl)
    f_jit = jax.jit(lambda x: fn(x))
    J_jit = jax.jit(jax.jacfwd(lambda x: fn(x)))
    # numpy in, numpy out: wrapping y in jnp.asarray first would cost ~0.2 ms per call and slow scipy ~8x
    rhs = lambda t, y: np.asarray(f_jit(y))  # noqa: E731
    jac = lambda t, y: np.asarray(J_jit(y))  # noqa: E731
    rhs(0.0, x0[0])
    jac(0.0, x0[0])  # compile before timing
    ns = min(args.scipy_n, args.n)
    xs = x0[:ns]
    print(f"\nscipy.integrate.solve_ivp, Python loop over {ns} trajectories, same field (jax.jit, one state per call)")
    t_rk, y_rk, nf_rk = _scipy_loop(rhs, xs, ts, "RK45", args.rtol, args.atol)
    rate_rk = ns / t_rk
    print(
        f"  RK45:   {t_rk:8.2f} s  -> {rate_rk:9.3f} trajectories/s  ({nf_rk:.0f} field calls per trajectory); "
        f"max |x_pbctune - x_scipy| = {np.abs(res.x[:ns] - y_rk).max():.2e}"
    )
    rates = {}
    if not args.no_stiff_scipy:
        for method, jj in (("LSODA", jac), ("Radau", jac)):
            t_m, y_m, nf_m = _scipy_loop(rhs, xs, ts, method, args.rtol, args.atol, jac=jj)
            rates[method] = ns / t_m
            print(
                f"  {method + ':':7s} {t_m:8.2f} s  -> {rates[method]:9.3f} trajectories/s  ({nf_m:.0f} field calls per "
                f"trajectory, autodiff Jacobian); max |x_pbctune - x_scipy| = {np.abs(res.x[:ns] - y_m).max():.2e}"
            )
    nref = min(5, ns)
    _, y_ref, _ = _scipy_loop(rhs, xs[:nref], ts, "Radau", 1e-11, 1e-13, jac=jac)
    print(
        f"  accuracy vs Radau rtol=1e-11 on {nref} trajectories: pbctune {np.abs(res.x[:nref] - y_ref).max():.2e}, "
        f"RK45 {np.abs(y_rk[:nref] - y_ref).max():.2e}"
    )

    print(f"\nratio pbctune / scipy RK45 loop: {rate_dx / rate_rk:8.1f}x   (target >= 40x)")
    for method, r in rates.items():
        print(f"ratio pbctune / scipy {method} loop: {rate_dx / r:7.1f}x")


if __name__ == "__main__":
    main()
