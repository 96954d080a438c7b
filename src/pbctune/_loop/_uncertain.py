r"""Uncertain physical parameters: a box of parameter values and the closed loop of a mismatched plant.

The plant has the true (unknown, constant) parameter ``theta``; the controller
was designed on the nominal model. For PID-PBC, the model enters the law only
through ``kappa`` of (22), computed at ``q*`` with the nominal ``grad U``, and,
for (35), through the compensation ``G^-1 grad U_nom(q)``. The measured passive
output ``y = G^T qdot`` is the true one. So the true closed loop is again a
PID-PBC loop in the form (16)-(17) on the true plant, with the nominal
``kappa`` and (for (35)) the nominal compensator:

.. math::
    U_d(q) = \tfrac12 (G^\top q + \kappa)^\top K_I (G^\top q + \kappa) + U_\theta(q)
    \;[- U_{nom}(q) \text{ for (35)}],

and its equilibrium is the minimum ``q_eq(theta)`` of this ``U_d``, the solution of
``G K_I (G^T q + kappa) + grad U_theta(q) [- grad U_nom(q)] = 0``, not ``q*``.
The integral action acts on ``y = G^T qdot``, so its state ``G^T q + kappa`` is
a position error: the "I" of PID-PBC is a proportional action on position and
does **not** remove the steady-state error ``q_eq(theta) - q*`` (it is zero only
where the true and nominal ``grad U`` agree at ``q*``, for (21), or everywhere, for (35)).
"""

from __future__ import annotations

import inspect
from typing import Callable, Mapping, Tuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import EquilibriumError, InputError
from .._util._program_cache import cached_jit
from ._closed_loop import ClosedLoop
from ._pid import PIDPBC

__all__ = ["ParameterBox", "mismatched_loop", "closed_loop_equilibrium"]


class ParameterBox:
    """A box of physical parameter values ``lo_i <= theta_i <= hi_i`` with the nominal values.

    Parameters
    ----------
    bounds : mapping of str to (float, float)
        Per parameter name (a keyword of the model builder, e.g. ``"I1"`` of
        `pbctune.models.pera`) its lower and upper bound; ``lo == hi`` fixes it.
    nominal : mapping of str to float
        The values the controller was designed with (one per name in ``bounds``).

    Raises
    ------
    InputError
        An empty box, a bound that is not a finite number, or ``lo > hi``.
    """

    def __init__(self, bounds: Mapping[str, Tuple[float, float]], nominal: Mapping[str, float]):
        if not bounds:
            raise InputError("the parameter box is empty: give at least one parameter range, e.g. I1=0.015:0.06.")
        names, lo, hi = [], [], []
        for name, pair in bounds.items():
            try:
                a, b = (float(v) for v in pair)
            except (TypeError, ValueError) as exc:
                raise InputError(f"parameter {name}: expected a range (lo, hi); got {pair!r}.") from exc
            if not (np.isfinite(a) and np.isfinite(b)):
                raise InputError(f"parameter {name}: the range {a:g}:{b:g} must be finite numbers.")
            if a > b:
                raise InputError(f"parameter {name}: the range {a:g}:{b:g} has lo > hi; write it as lo:hi.")
            names.append(str(name))
            lo.append(a)
            hi.append(b)
        missing = [k for k in names if k not in nominal]
        if missing:
            raise InputError(f"parameter box: no nominal value for {missing}.")
        self.names = tuple(names)
        self.lo = np.array(lo)
        self.hi = np.array(hi)
        self.nominal = np.array([float(nominal[k]) for k in names])

    @property
    def degenerate(self) -> bool:
        """Every range is a single value."""
        return bool(np.all(self.lo == self.hi))

    def point(self, u) -> dict:
        """The parameters at unit-cube coordinates ``u`` (0: ``lo``, 1: ``hi``)."""
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        return dict(zip(self.names, (self.lo + u * (self.hi - self.lo)).tolist()))

    def vertices(self, limit: int = 64) -> list:
        """The box's corners (distinct ones; at most ``limit``, the first in binary order)."""
        free = [i for i in range(len(self.names)) if self.hi[i] > self.lo[i]]
        out = []
        for k in range(min(2 ** len(free), limit)):
            u = np.zeros(len(self.names))
            for j, i in enumerate(free):
                u[i] = (k >> j) & 1
            out.append(u)
        return out

    def contains(self, values: Mapping[str, float]) -> bool:
        v = np.array([values[k] for k in self.names])
        return bool(np.all(v >= self.lo) and np.all(v <= self.hi))

    def to_dict(self) -> dict:
        return {
            k: {"lo": float(a), "hi": float(b), "nominal": float(c)}
            for k, a, b, c in zip(self.names, self.lo, self.hi, self.nominal)
        }


def builder_keywords(builder: Callable) -> tuple:
    """The keyword parameters a model builder takes (``pera``: ``I1, I2, I3, m2, dc2, g, damping``).

    A builder whose parameter names are not Python identifiers (a URDF link's ``panda_link3.mass``,
    `pbctune.models.urdf_builder`) lists them in its attribute ``keywords``.
    """
    listed = getattr(builder, "keywords", None)
    if listed is not None:
        return tuple(str(k) for k in listed)
    sig = inspect.signature(builder)
    return tuple(p.name for p in sig.parameters.values() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY))


@cached_jit
def _newton_step(ctrl, q):
    g = jax.grad(ctrl.Ud)(q)
    H = jax.hessian(ctrl.Ud)(q)
    return q - jnp.linalg.solve(0.5 * (H + H.T), g), g, H


def closed_loop_equilibrium(ctrl: PIDPBC, q0, *, tol: float = 1e-12, max_iter: int = 50) -> np.ndarray:
    """The strict minimum of ``U_d`` nearest ``q0`` by Newton's method: the closed loop's equilibrium.

    Parameters
    ----------
    ctrl : PIDPBC
        The controller (its ``U_d``, (24)).
    q0 : array_like
        Starting configuration (``q*``).
    tol : float
        Stop when ``|grad U_d|_inf <= tol max(1, |G K_I kappa|_inf)``.

    Raises
    ------
    EquilibriumError
        Newton does not converge, or ``grad^2 U_d`` is not positive definite at the point found
        (the true plant has no stable equilibrium near ``q*`` under these gains).
    """
    q = jnp.asarray(q0, dtype=jnp.float64)
    scale = max(1.0, float(np.abs(np.asarray(ctrl.KI @ ctrl.kappa)).max()))
    for _ in range(max_iter):
        q_new, g, H = _newton_step(ctrl, q)
        if float(np.abs(np.asarray(g)).max()) <= tol * scale:
            lam = float(np.linalg.eigvalsh(0.5 * (np.asarray(H) + np.asarray(H).T)).min())
            if lam <= 0:
                raise EquilibriumError(
                    f"the closed loop's equilibrium near q* (at {np.asarray(q).tolist()}) is not a strict minimum "
                    f"of U_d (smallest Hessian eigenvalue {lam:.3g}): the true plant is not stabilized there. "
                    "Increase K_I or narrow the parameter range."
                )
            return np.asarray(q)
        q = q_new
        if not np.all(np.isfinite(np.asarray(q))):
            break
    raise EquilibriumError(
        f"Newton's method found no equilibrium of the closed loop near q* = {np.asarray(q0).tolist()} in "
        f"{max_iter} steps: the true plant may not be stabilized. Increase K_I or narrow the parameter range."
    )


def mismatched_loop(nominal: ClosedLoop, true_system) -> Tuple[ClosedLoop, np.ndarray]:
    """The closed loop of the true plant under the PID-PBC law designed on the nominal model.

    Parameters
    ----------
    nominal : ClosedLoop
        A PID-PBC loop (`pid_pbc`) of the nominal model.
    true_system : MechanicalSystem
        The plant with the true parameters (same ``n``, ``G``).

    Returns
    -------
    (ClosedLoop, numpy.ndarray)
        The true closed loop in the form (16)-(17), whose ``q_star`` is its real
        equilibrium ``q_eq(theta)``, and ``q_eq(theta)``. With
        ``true_system = nominal.system`` it is the nominal loop.

    Raises
    ------
    InputError
        Not a PID-PBC loop, or a plant of another shape.
    EquilibriumError
        The true plant has no stable equilibrium near ``q*`` (see `closed_loop_equilibrium`).
    """
    ctrl = nominal.controller
    if not isinstance(ctrl, PIDPBC):
        raise InputError(
            f"uncertain parameters are supported for PID-PBC loops; this loop's controller is "
            f"{type(ctrl).__name__}. Use pid_pbc."
        )
    if true_system.n != nominal.system.n or true_system.m != nominal.system.m:
        raise InputError(
            f"the true plant has n = {true_system.n}, m = {true_system.m}; the nominal one n = "
            f"{nominal.system.n}, m = {nominal.system.m}."
        )
    comp = None
    if ctrl.gravity_compensation:
        comp = ctrl.compensator if ctrl.compensator is not None else nominal.system
    true_ctrl = PIDPBC(
        system=true_system,
        KP=ctrl.KP,
        KI=ctrl.KI,
        KD=ctrl.KD,
        kappa=ctrl.kappa,
        q_star=ctrl.q_star,
        gravity_compensation=ctrl.gravity_compensation,
        kd_zero=ctrl.kd_zero,
        compensator=comp,
    )
    q_eq = closed_loop_equilibrium(true_ctrl, nominal.q_star)
    q_eq_j = jnp.asarray(q_eq)
    true_ctrl = eqx.tree_at(lambda c: c.q_star, true_ctrl, q_eq_j)
    return ClosedLoop(system=true_system, controller=true_ctrl, q_star=q_eq_j), q_eq
