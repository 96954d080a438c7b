"""Traceable builders: closed loops of each controller family as functions of a flat gain vector theta."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


def _pid_layout(m):
    """Entries ``(matrix, i, j)`` of the PID gain vector and their names: diagonal first, then ``i < j``."""
    sep = "_" if m >= 10 else ""
    entries, names = [], []
    for mat in ("kp", "ki", "kd"):
        for i in range(m):
            entries.append((mat, i, i))
            names.append(f"{mat}{i + 1}")
        for i in range(m):
            for j in range(i + 1, m):
                entries.append((mat, i, j))
                names.append(f"{mat}{i + 1}{sep}{j + 1}" if sep else f"{mat}{i + 1}{j + 1}")
    return tuple(entries), tuple(names)


def _pid_mats(layout, m, theta):
    """``(K_P, K_I, K_D)`` from the gain vector (jnp, traceable)."""
    mats = {k: jnp.zeros((m, m), dtype=jnp.float64) for k in ("kp", "ki", "kd")}
    for t, (mat, i, j) in enumerate(layout):
        mats[mat] = mats[mat].at[i, j].set(theta[t])
        if i != j:
            mats[mat] = mats[mat].at[j, i].set(theta[t])
    return mats["kp"], mats["ki"], mats["kd"]


def _build_pid(args, theta):
    from .._loop._pid import pid_pbc

    system, q_star, gc, layout = args
    KP, KI, KD = _pid_mats(layout, system.m, theta)
    return pid_pbc(system, KP, KI, KD, q_star=q_star, gravity_compensation=gc)


def _build_iwp(args, theta):
    """The IDA-PBC of `pbctune.models.iwp_ida_pbc` with traceable parameters ``(kv, kp, a1, a2, a3)``."""
    from .._loop._ida import ida_pbc
    from ..models._underactuated import _damping_match, _iwp_design

    (system,) = args
    kv, kp, a1, a2, a3 = (theta[i] for i in range(5))
    _, Md, Ud = _iwp_design(system, a1, a2, a3, kp)
    J = Dbar = None
    if system.D_fn is not None:
        J, Dbar, _ = _damping_match(system, Md)
    return ida_pbc(system, Md, Ud, jnp.zeros(2), kv, J=J, Dbar=Dbar, check=False)


def _build_bb(args, theta):
    """The IDA-PBC of `pbctune.models.ball_and_beam_ida_pbc` with traceable parameters ``(kv, kp, K)``."""
    from .._loop._ida import ida_pbc
    from ..models._underactuated import _bb_design, _damping_match

    (system,) = args
    kv, kp, K = (theta[i] for i in range(3))
    Md, Ud, J2 = _bb_design(system, K, kp)
    J, Dbar = J2, None
    if system.D_fn is not None:
        J0, Dbar, _ = _damping_match(system, Md)
        J = lambda q, p: J2(q, p) + J0(q, p)  # noqa: E731
    return ida_pbc(system, Md, Ud, jnp.zeros(2), kv, J=J, Dbar=Dbar, check=False)


def _build_kv(args, theta):
    """A given IDA-PBC closed loop with its ``K_v`` replaced (symmetric entries in ``theta``)."""
    cl, layout = args
    m = cl.system.m
    K = jnp.zeros((m, m), dtype=jnp.float64)
    for t, (i, j) in enumerate(layout):
        K = K.at[i, j].set(theta[t])
        if i != j:
            K = K.at[j, i].set(theta[t])
    return eqx.tree_at(lambda c: c.controller.Kv, cl, K)


def _pid_valid(space, th):
    m = space.system.m
    KP, KI, KD = (np.asarray(a) for a in _pid_mats(space.layout, m, jnp.asarray(th)))
    if not np.all(np.isfinite(th)):
        return "NaN or inf in the gains"
    tol = 1e-12
    if np.linalg.eigvalsh(KI).min() <= tol * max(1.0, np.abs(KI).max()):
        return "K_I must be positive definite"
    if np.linalg.eigvalsh(KP).min() < -tol * max(1.0, np.abs(KP).max()):
        return "K_P must be positive semidefinite"
    if np.linalg.eigvalsh(KD).min() < -tol * max(1.0, np.abs(KD).max()):
        return "K_D must be positive semidefinite"
    G = space._G
    cond = space._H + G @ KI @ G.T
    if np.linalg.eigvalsh(0.5 * (cond + cond.T)).min() <= 0:
        return "condition (23) fails (grad^2 U(q*) + G K_I G^T not positive definite)"
    return None


def _pid_concrete(space, th):
    from .._loop._pid import pid_pbc

    M = space.matrices(th)
    return pid_pbc(
        space.system, M["kp"], M["ki"], M["kd"], q_star=space.q_star, gravity_compensation=space.gravity_compensation
    )


def _iwp_valid(space, th):
    kv, kp, a1, a2, a3 = th
    if not np.all(np.isfinite(th)):
        return "NaN or inf in the parameters"
    if not kv > 0:
        return "K_v must be positive"
    if not kp > 0:
        return "kp must be positive (U_d needs a strict minimum at q = 0)"
    if not (a1 > 0 and a1 * a3 > a2**2):
        return "M_d = [[a1, a2], [a2, a3]] must be positive definite (a1 > 0, a1 a3 > a2^2)"
    if not a1 + a2 < 0:
        return "a1 + a2 must be negative (else U_d has a saddle at the upright)"
    if space.system.D_fn is not None:
        sysm = space.system
        D0 = np.asarray(sysm.D(jnp.zeros(2), jnp.zeros(2)))
        g = np.asarray(sysm.G_perp[0])
        Minv = np.diag([1 / float(sysm.params["I1"]), 1 / float(sysm.params["I2"])])
        c0 = float(g @ D0 @ Minv @ np.array([[a1, a2], [a2, a3]]) @ g / (g @ g))
        if c0 < -1e-12:
            return (
                f"the natural damping is not admissible for these M_d entries (G_perp Dbar G_perp^T = {c0:.3g} < 0; "
                "see iwp_ida_pbc)"
            )
    return None


def _same_shaping(space, th):
    """The design point's closed loop with only K_v changed (K_v does not enter the matching PDEs (18)):
    the same closures, so the compiled certificate programs are reused. None if more than K_v changed."""
    base_cl = getattr(space, "_base_cl", None)
    if base_cl is None or not np.array_equal(np.asarray(th[1:]), space._base_shaping):
        return None
    m = space.system.m
    return eqx.tree_at(lambda c: c.controller.Kv, base_cl, jnp.eye(m) * float(th[0]))


def _iwp_concrete(space, th):
    from ..models import iwp_ida_pbc

    cl = _same_shaping(space, th)
    if cl is not None:
        return cl
    kv, kp, a1, a2, a3 = (float(v) for v in th)
    return iwp_ida_pbc(space.system, a1=a1, a2=a2, a3=a3, kp=kp, kv=kv)


def _bb_valid(space, th):
    kv, kp, K = th
    if not np.all(np.isfinite(th)):
        return "NaN or inf in the parameters"
    if not kv > 0:
        return "K_v must be positive"
    if not kp > 0:
        return "kp must be positive"
    if not K > 0:
        return "K must be positive"
    return None


def _bb_concrete(space, th):
    from ..models import ball_and_beam_ida_pbc

    cl = _same_shaping(space, th)
    if cl is not None:
        return cl
    kv, kp, K = (float(v) for v in th)
    return ball_and_beam_ida_pbc(space.system, K=K, kp=kp, kv=kv)


def _kv_valid(space, th):
    m = space.system.m
    K = np.zeros((m, m))
    for t, (i, j) in enumerate(space.layout):
        K[i, j] = K[j, i] = th[t]
    if not np.all(np.isfinite(K)):
        return "NaN or inf in K_v"
    if np.linalg.eigvalsh(K).min() <= 1e-12 * max(1.0, np.abs(K).max()):
        return "K_v must be positive definite"
    return None


def _kv_concrete(space, th):
    # same static closures as the given closed loop: jitted certificates are reused across K_v values
    return _build_kv(space._args, jnp.asarray(th, dtype=jnp.float64))


def _recover_iwp(cl):
    """``(kv, kp, a1, a2, a3)`` of an `iwp_ida_pbc` closed loop, or None if it is not one."""
    try:
        Md = np.asarray(cl.Md(jnp.zeros(2)))
        Hh = np.asarray(jax.hessian(cl.Ud)(jnp.zeros(2)))
        th = np.array([float(np.asarray(cl.controller.Kv)[0, 0]), Hh[1, 1], Md[0, 0], Md[0, 1], Md[1, 1]])
        return th if _same_ida(cl, _build_iwp((cl.system,), jnp.asarray(th))) else None
    except (KeyError, IndexError, TypeError, ValueError):  # not that design (shapes, parameters, checks)
        return None


def _recover_bb(cl):
    try:
        L, g = float(cl.system.params["L"]), float(cl.system.params["g"])
        Md = np.asarray(cl.Md(jnp.zeros(2)))
        K = Md[0, 1] / L**2
        Hh = np.asarray(jax.hessian(cl.Ud)(jnp.zeros(2)))
        th = np.array([float(np.asarray(cl.controller.Kv)[0, 0]), Hh[1, 1] - g / K, K])
        return th if _same_ida(cl, _build_bb((cl.system,), jnp.asarray(th))) else None
    except (KeyError, IndexError, TypeError, ValueError):  # not that design
        return None


def _same_ida(cl, cl2):
    rng = np.random.default_rng(7)
    for _ in range(3):
        q, p = (jnp.asarray(v) for v in rng.uniform(-0.3, 0.3, size=(2, 2)))
        a = np.asarray(cl.field(jnp.concatenate([q, p])))
        b = np.asarray(cl2.field(jnp.concatenate([q, p])))
        if not np.allclose(a, b, rtol=1e-9, atol=1e-12):
            return False
    return True
