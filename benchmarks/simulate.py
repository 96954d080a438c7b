"""Throughput and accuracy of `pbctune.simulate` against scipy loops and MuJoCo, on PERA, UR5 and Panda.

Run ``python benchmarks/simulate.py [--problems pera ur5 panda] [--rtols 1e-6 1e-8] [--repeats 3]``
(``--quick`` for a small smoke run). Needs scipy; MuJoCo and example-robot-data
for the robots (``pip install "pbctune[robots]" mujoco``).

Problems (PID-PBC, every trajectory from rest at a random configuration error):

* ``pera``: the PERA arm of Section 5 with the gains S1 of Table 1
  (``K_P = diag(5, 15, 20)``, ``K_I = diag(200, 250, 350)``), ``q* = (-1.8,
  1.57, 0.78)``, errors uniform in ``[-0.5, 0.5]^3`` rad, 10 s, ``--n-pera``
  trajectories (default 1000). Stiff: a mode near -3300 1/s.
* ``ur5``, ``panda``: the arms of example-robot-data (Panda's fingers locked),
  gravity-compensated PID-PBC (35) with ``K_P = 20 I, K_I = 400 I``, errors
  uniform in ``[-0.3, 0.3]`` rad, 3 s, ``--n-robot`` trajectories (default 64).

Peers, all measured in this run on the same initial states, for each ``rtol``
(``atol = rtol / 100``):

* pbctune: one ``simulate`` call for all trajectories (``--solver``, default
  the package default), best of ``--repeats`` warm calls; the first call
  (trace + compile) is printed separately.
* scipy ``solve_ivp`` LSODA and Radau in a Python loop, one trajectory per
  call, on the same vector field (pbctune's plant field jitted for one state)
  with its autodiff Jacobian (jitted), on ``--scipy-n`` trajectories.
* MuJoCo (robots): the same URDF (visual and collision geometry dropped,
  Panda's fingers fixed at 0), the same law written with MuJoCo's own
  elements: ``K_P`` as joint damping, ``K_I`` as joint stiffness with the
  spring reference at ``q*``, gravity compensation by ``gravcomp = 1`` on
  every body; joint limits off. Fixed-step RK4 and ``implicitfast``; for each,
  the largest step in ``--mujoco-dts`` whose error reaches pbctune's at that
  ``rtol`` is timed (``mj_step`` in a Python loop, ``nstep`` between saved
  times) on ``--mujoco-n`` trajectories. If no step reaches it, the smallest
  step is timed and its error printed.

* pbctune with each of ``--compare-solvers`` (default ``kvaerno4``, the default
  solver before pbctune's Rosenbrock methods), same tolerances.

Ratios are given twice: at the same ``rtol`` and, as a work-precision
comparison, at equal error: the fastest pbctune run over ``rtol`` x 0.1, 0.3, 1,
3, 10, 30, 100 whose error is at most the peer's (pbctune's error estimate is
conservative: at the same ``rtol`` its error was 50-700x smaller than
LSODA's on these problems).

Error: max over saved times and state entries of ``|x - x_ref|`` in ``(q, p)``
(MuJoCo's ``qvel`` mapped to ``p = M(q) qdot`` with pbctune's ``M``), against
scipy Radau at ``rtol = 1e-11, atol = 1e-13`` on the first ``--ref-n``
trajectories. Ratios are trajectories per second of pbctune over each peer.
Timings are wall clock and depend on the machine's load (printed before and
after each problem).
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

import pbctune
from pbctune._simulate._field import closed_loop_field

S1 = {"kp": [5.0, 15.0, 20.0], "ki": [200.0, 250.0, 350.0]}
Q_PERA = [-1.8, 1.57, 0.78]
Q_ROBOT = {"ur5": [0.0, -1.2, 1.5, -1.9, -1.57, 0.0], "panda": [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8]}


#: pbctune's tolerances tried, as multiples of the peer's rtol, for the equal-error comparison.
LADDER = (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)


def _load():
    return f"load average {os.getloadavg()[0]:.2f}"


def _problem(name, k, seed):
    """``(closed_loop, x0 (k, 2n), t_final, description)``."""
    rng = np.random.default_rng(seed)
    if name == "pera":
        cl = pbctune.pid_pbc(pbctune.models.pera(), S1["kp"], S1["ki"], q_star=Q_PERA)
        q0 = np.asarray(Q_PERA) + rng.uniform(-0.5, 0.5, size=(k, 3))
        return cl, np.hstack([q0, np.zeros_like(q0)]), 10.0, "PERA S1, 10 s"
    system = pbctune.models.robot(name)
    qs = np.asarray(Q_ROBOT[name])
    cl = pbctune.pid_pbc(system, 20.0, 400.0, q_star=qs, gravity_compensation=True)
    q0 = qs + rng.uniform(-0.3, 0.3, size=(k, system.n))
    return cl, np.hstack([q0, np.zeros_like(q0)]), 3.0, f"{name} gravity-compensated PID-PBC K_P=20 I, K_I=400 I, 3 s"


def _scipy_loop(rhs, x0, ts, method, rtol, atol, jac):
    out = []
    t0 = time.perf_counter()
    for xi in x0:
        sol = solve_ivp(rhs, (ts[0], ts[-1]), xi, method=method, t_eval=ts, rtol=rtol, atol=atol, jac=jac)
        if not sol.success:
            raise RuntimeError(f"scipy {method} failed: {sol.message}")
        out.append(sol.y.T)
    return time.perf_counter() - t0, np.stack(out)


def _best(fn, repeats):
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


# --------------------------------------------------------------------------- MuJoCo
def _set(elem, attr, value):
    """Set a scalar joint parameter (MuJoCo 3: a float; MuJoCo >= 4: a coefficient vector, the first entry linear)."""
    cur = np.atleast_1d(np.asarray(getattr(elem, attr), dtype=float))
    if cur.size == 1:
        setattr(elem, attr, float(value))
    else:
        setattr(elem, attr, np.r_[float(value), np.zeros(cur.size - 1)])


def _mujoco_model(name, cl):
    import mujoco

    from pbctune.models._robots import _ROBOTS, robot_urdf_path

    text = open(robot_urdf_path(name)).read()
    text = re.sub(r"<visual>.*?</visual>|<collision>.*?</collision>", "", text, flags=re.S)
    for joint, value in _ROBOTS[name].locked:
        if value != 0.0:
            raise NotImplementedError("only joints locked at 0 are fixed in the MuJoCo model")
        text = re.sub(rf'(<joint[^>]*name="{joint}"[^>]*type=")\w+(")', r"\1fixed\2", text)
        text = re.sub(rf'(<joint[^>]*type=")\w+("[^>]*name="{joint}")', r"\1fixed\2", text)
    spec = mujoco.MjSpec.from_string(text)
    ctrl = cl.controller
    kp, ki = np.diag(np.asarray(ctrl.KP)), np.diag(np.asarray(ctrl.KI))
    ref = -np.asarray(ctrl.kappa)  # law (35): u = grad U - K_P qdot - K_I (q + kappa)
    names = cl.system.params["joint_names"]
    for j in spec.joints:
        i = names.index(j.name)
        _set(j, "damping", kp[i])
        _set(j, "stiffness", ki[i])
        j.springref = ref[i]
        j.armature = 0.0
        j.frictionloss = 0.0
        j.limited = mujoco.mjtLimited.mjLIMITED_FALSE
    for b in spec.bodies:
        b.gravcomp = 1.0
    model = spec.compile()
    assert [model.joint(i).name for i in range(model.njnt)] == names
    return model


def _mujoco_run(model, x0, ts, dt, integrator, n):
    import mujoco

    model.opt.timestep = dt
    model.opt.integrator = integrator
    data = mujoco.MjData(model)
    save = int(round((ts[1] - ts[0]) / dt))
    assert abs(save * dt - (ts[1] - ts[0])) < 1e-12
    out = np.empty((len(x0), len(ts), 2 * n))
    t0 = time.perf_counter()
    for k, xi in enumerate(x0):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = xi[:n]
        data.qvel[:] = 0.0
        out[k, 0, :n], out[k, 0, n:] = data.qpos, data.qvel
        for i in range(1, len(ts)):
            mujoco.mj_step(model, data, nstep=save)
            out[k, i, :n], out[k, i, n:] = data.qpos, data.qvel
    return time.perf_counter() - t0, out


def _to_momentum(cl, X):
    n = cl.n
    Ms = np.asarray(jax.jit(jax.vmap(cl.system.M))(jnp.asarray(X[..., :n].reshape(-1, n))))
    p = np.einsum("kab,kb->ka", Ms, X[..., n:].reshape(-1, n)).reshape(X[..., n:].shape)
    return np.concatenate([X[..., :n], p], axis=-1)


def run_problem(name, args):
    k = args.n_pera if name == "pera" else args.n_robot
    cl, x0, t_final, desc = _problem(name, k, args.seed)
    n = cl.n
    ts = np.linspace(0.0, t_final, args.n_points)
    print(f"\n=== {desc}: {k} trajectories, {args.n_points} saved times ({_load()})")
    fn = closed_loop_field(cl)
    f_jit = jax.jit(lambda x: fn(x))
    J_jit = jax.jit(jax.jacfwd(lambda x: fn(x)))
    rhs = lambda t, y: np.asarray(f_jit(y))  # noqa: E731  (numpy in and out)
    jac = lambda t, y: np.asarray(J_jit(y))  # noqa: E731
    rhs(0.0, x0[0])
    jac(0.0, x0[0])
    nref = min(args.ref_n, k)
    t_ref, x_ref = _scipy_loop(rhs, x0[:nref], ts, "Radau", 1e-11, 1e-13, jac)
    print(f"reference: scipy Radau rtol=1e-11 atol=1e-13 on {nref} trajectories ({t_ref:.1f} s)")
    mj_model = None
    if name != "pera" and not args.no_mujoco:
        try:
            mj_model = _mujoco_model(name, cl)
        except ImportError as exc:
            print(f"MuJoCo skipped: {exc}")
    rows = []
    runs = {}

    def run_pb(rtol, solver=None):
        """pbctune at ``rtol`` (atol = rtol / 100): (traj/s warm, error, first call s, stats), memoized."""
        key = (rtol, solver)
        if key not in runs:
            opts = dict(t_eval=ts, rtol=rtol, atol=rtol / 100.0)
            if solver:
                opts["solver"] = solver
            t0 = time.perf_counter()
            pbctune.simulate(cl, x0, **opts)
            t_first = time.perf_counter() - t0
            t_pb, res = _best(lambda: pbctune.simulate(cl, x0, **opts), args.repeats)
            runs[key] = (k / t_pb, np.abs(res.x[:nref] - x_ref).max(), t_first, res.stats)
        return runs[key]

    def matched(rtol, err_peer):
        """The fastest pbctune run, over rtol x LADDER, whose error is at most the peer's: (ratio base, rtol)."""
        best = None
        for f in LADDER:
            r_pb, e_pb, _, _ = run_pb(rtol * f, args.solver)
            if e_pb <= err_peer and (best is None or r_pb > best[0]):
                best = (r_pb, rtol * f)
        return best

    for rtol in args.rtols:
        atol = rtol / 100.0
        r_pb, err_pb, t_first, st = run_pb(rtol, args.solver)
        print(
            f"rtol={rtol:g} atol={atol:g}\n  pbctune {st['solver']} ({st['field_impl']}): {r_pb:.2f} traj/s "
            f"(first call {t_first:.1f} s; steps mean {st['steps_mean']:.0f}); error {err_pb:.2e}"
        )
        for other in args.compare_solvers:
            r_o, e_o, tf_o, st_o = run_pb(rtol, other)
            print(
                f"  pbctune {st_o['solver']:8s}: {r_o:8.2f} traj/s (first call {tf_o:.1f} s; steps mean "
                f"{st_o['steps_mean']:.0f}); error {e_o:.2e}  ->  {st['solver']} {r_pb / r_o:5.2f}x"
            )
            rows.append((name, rtol, f"pbctune {st_o['solver']}", r_pb / r_o, err_pb, e_o, None))
        ns = min(args.scipy_n, k)
        for method in ("LSODA", "Radau"):
            t_m, y_m = _scipy_loop(rhs, x0[:ns], ts, method, rtol, atol, jac)
            err = np.abs(y_m[: min(nref, ns)] - x_ref[: min(nref, ns)]).max()
            r_m = ns / t_m
            m = matched(rtol, err)
            rows.append((name, rtol, method, r_pb / r_m, err_pb, err, m and (m[0] / r_m, m[1])))
            at = f"; at equal error (pbctune rtol {m[1]:g}) {m[0] / r_m:6.1f}x" if m else ""
            print(
                f"  scipy {method:5s} loop ({ns}): {r_m:8.3f} traj/s, error {err:.2e}  ->  pbctune "
                f"{r_pb / r_m:6.1f}x{at}"
            )
        if mj_model is not None:
            import mujoco

            for integ_name in ("RK4", "IMPLICITFAST"):
                integ = getattr(mujoco.mjtIntegrator, f"mjINT_{integ_name}")
                chosen = None
                for dt in args.mujoco_dts:
                    _, y = _mujoco_run(mj_model, x0[:nref], ts, dt, integ, n)
                    err = np.abs(_to_momentum(cl, y) - x_ref).max() if np.all(np.isfinite(y)) else np.inf
                    chosen = (dt, err)
                    if err <= err_pb:
                        break
                dt, err = chosen
                nm = min(args.mujoco_n, k)
                t_m, _ = _mujoco_run(mj_model, x0[:nm], ts, dt, integ, n)
                r_m = nm / t_m
                m = matched(rtol, err)
                rows.append(
                    (name, rtol, f"MuJoCo {integ_name} dt={dt:g}", r_pb / r_m, err_pb, err, m and (m[0] / r_m, m[1]))
                )
                reached = "reaches" if err <= err_pb else "does NOT reach"
                print(
                    f"  MuJoCo {integ_name} dt={dt:g} ({nm}): {r_m:8.3f} traj/s, error {err:.2e} ({reached} "
                    f"pbctune's)  ->  pbctune {r_pb / r_m:6.2f}x"
                )
    print(f"({_load()})")
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", nargs="+", default=["pera", "ur5", "panda"])
    ap.add_argument("--rtols", nargs="+", type=float, default=[1e-6, 1e-8])
    ap.add_argument("--n-pera", type=int, default=1000)
    ap.add_argument("--n-robot", type=int, default=64)
    ap.add_argument("--scipy-n", type=int, default=8, help="trajectories in each scipy loop")
    ap.add_argument("--mujoco-n", type=int, default=16, help="trajectories in each MuJoCo loop")
    ap.add_argument("--ref-n", type=int, default=4, help="trajectories with a tight Radau reference")
    ap.add_argument("--mujoco-dts", nargs="+", type=float, default=[1e-3, 5e-4, 2e-4, 1e-4, 5e-5, 2e-5, 1e-5])
    ap.add_argument("--n-points", type=int, default=301)
    ap.add_argument("--solver", default=None, help="pbctune solver (default: simulate's default)")
    ap.add_argument(
        "--compare-solvers",
        nargs="*",
        default=["kvaerno4"],
        help="other pbctune solvers timed in the same run (default: kvaerno4, the default before Rodas5)",
    )
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-mujoco", action="store_true")
    ap.add_argument("--quick", action="store_true", help="small sizes (a smoke run, not a benchmark)")
    args = ap.parse_args(argv)
    if args.quick:
        args.n_pera, args.n_robot, args.scipy_n, args.mujoco_n, args.ref_n, args.repeats = 32, 16, 2, 2, 2, 1
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, {_load()}; "
        f"jax {jax.__version__} on {jax.devices()[0].platform}, pbctune {pbctune.__version__}"
    )
    rows = []
    for name in args.problems:
        rows += run_problem(name, args)
    print("\nsummary: trajectories/s of pbctune over each peer (error: pbctune, peer)")
    print("  (equal error: the fastest pbctune run over rtol x 0.1 ... 100 whose error is at most the peer's)")
    for name, rtol, peer, ratio, e_pb, e_peer, m in rows:
        eq = f"   equal error: {m[0]:8.2f}x (pbctune rtol {m[1]:g})" if m else ""
        print(f"  {name:6s} rtol={rtol:<6g} {peer:28s} {ratio:8.2f}x   ({e_pb:.1e}, {e_peer:.1e}){eq}")


if __name__ == "__main__":
    main()
