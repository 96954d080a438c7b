"""The default equilibrium and gains of a model that brings none: the rules the command line documents.

`default_pose`: the model's ``params["q_star"]``, else the joint-limit midpoints. `default_gains`:
per joint critically damped at `RULE_OMEGA` with the joint's own inertia (and the Hessian of ``U``
under (21), so that the corrected (23) holds).
"""

from __future__ import annotations

import numpy as np

from .._errors import InputError
from .._util._checks import check_flag, real_array
from .._util._parse import parse_positive, parse_vector

__all__ = ["RULE_OMEGA", "default_pose", "default_gains"]

#: Natural frequency (rad/s) of the default gain rule `default_gains`.
RULE_OMEGA = 5.0


def default_pose(system) -> list:
    """The default q* of a model that is not built in.

    ``params["q_star"]`` if the model gives one; else, per joint, the midpoint
    of ``params["q_lower"]``, ``params["q_upper"]`` where both are finite, and
    0 where they are not (continuous joints, models without limits).

    Parameters
    ----------
    system : MechanicalSystem

    Returns
    -------
    list of float
        ``q*``, length ``n``.
    """
    n = system.n
    given = system.params.get("q_star")
    if given is not None:
        return parse_vector(given, n, f"params['q_star'] of model {system.name!r}")
    lo = np.asarray(system.params.get("q_lower", [-np.inf] * n), dtype=float)
    hi = np.asarray(system.params.get("q_upper", [np.inf] * n), dtype=float)
    if lo.shape != (n,) or hi.shape != (n,):
        return [0.0] * n
    return [float(v) for v in _midpoints(lo, hi)]


def _midpoints(lo, hi) -> np.ndarray:
    """Per joint ``(lo + hi) / 2`` where both limits are finite, else 0 (no inf arithmetic)."""
    fin = np.isfinite(lo) & np.isfinite(hi)
    return 0.5 * (np.where(fin, lo, 0.0) + np.where(fin, hi, 0.0))


def default_gains(system, q_star, gravity_compensation: bool, omega: float = RULE_OMEGA) -> tuple:
    """The default gains of a model that is not built in: ``(kp, ki, kd)`` diagonals (lists of m floats).

    Per joint critically damped at ``omega`` with the joint's own inertia
    ``M_ii(q*)``: ``K_P = 2 omega M_ii``, ``K_I = omega^2 M_ii`` and, under the
    law (21), plus ``max(0, -lambda_min(hess U(q*)))`` so that the corrected
    (23), ``hess U(q*) + G K_I G^T > 0``, holds; ``K_D = 0``. For an
    underactuated ``G`` the inertia seen by input ``j`` is ``(G^T M G)_jj``.
    ``params["kp"]``, ``["ki"]``, ``["kd"]`` of the model, where given, are used instead.

    Parameters
    ----------
    system : MechanicalSystem
    q_star : array_like, shape (n,)
        The equilibrium the gains are designed for.
    gravity_compensation : bool
        The law (35) (no Hessian term) instead of (21).
    omega : float
        Natural frequency of the rule, rad/s (default `RULE_OMEGA`).

    Returns
    -------
    (list, list, list)
        The diagonals of ``K_P``, ``K_I``, ``K_D`` (m floats each).
    """
    import jax.numpy as jnp

    omega = parse_positive(omega, "omega (the closed loop's natural frequency)", unit="rad/s")
    check_flag(gravity_compensation, "gravity_compensation")
    qv = real_array(q_star, "q_star", f"give the {system.n} joint coordinates of the equilibrium")
    if qv.shape != (system.n,) or not np.all(np.isfinite(qv)):
        raise InputError(f"q_star must be {system.n} finite numbers (one per joint); got {q_star!r}.")
    q = jnp.asarray(qv)
    G = np.asarray(system.G)
    m = G.shape[1]
    Mg = np.diag(G.T @ np.asarray(system.M(q)) @ G)
    kp = 2.0 * omega * Mg
    ki = omega**2 * Mg
    if not gravity_compensation:
        lam = float(np.linalg.eigvalsh(np.asarray(system.hess_U(q))).min())
        ki = ki + max(0.0, -lam)
    out = []
    for key, rule in (("kp", kp), ("ki", ki), ("kd", np.zeros(m))):
        given = system.params.get(key)
        out.append(parse_vector(given, m, f"params[{key!r}]") if given is not None else [float(v) for v in rule])
    return tuple(out)
