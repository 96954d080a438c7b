"""Closed loops in the target port-Hamiltonian form (16)-(17).

A `ClosedLoop` pairs a `MechanicalSystem` with a controller (PID-PBC or
IDA-PBC). It exposes both descriptions of the same dynamics:

* `plant_field`: the plant (14) driven by the controller's feedback law;
* `field`: the target form ``F_d(q, p) grad H_d(q, p)`` of (16)-(17).

Proposition 2 (PID-PBC) and Proposition 1 (IDA-PBC) state that the two agree;
the tests check it numerically.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from .._util._checks import rest_state
from .._util._linalg import spd_inverse
from ._controller import Controller

__all__ = ["ClosedLoop"]


class ClosedLoop(eqx.Module):
    r"""Closed loop ``x' = F_d(x) grad H_d(x)`` of (16)-(17), state ``x = (q, p)``.

    The state is the plant's own ``(q, p)``: for both PID-PBC and IDA-PBC the
    target momenta coincide with the physical momenta.

    .. math::
        F_d = \begin{bmatrix} 0 & M^{-1}M_d \\ -M_d M^{-1} & \mathbb J - \mathbb D_d\end{bmatrix},\quad
        H_d = \tfrac12 p^\top M_d^{-1} p + U_d(q).

    Attributes
    ----------
    system : MechanicalSystem
    controller : Controller
        Supplies ``Md(q)``, ``Ud(q)``, ``J(q, p)``, ``Dd(q, p)`` and ``control(q, p)``.
    q_star : jax.Array
        Desired configuration.
    """

    system: Any
    controller: Controller
    q_star: jax.Array

    @property
    def n(self) -> int:
        return self.system.n

    @property
    def x_star(self):
        """Equilibrium ``(q*, 0)`` as a length-2n vector."""
        return rest_state(self.q_star, self.n)

    # ---------------------------------------------------------------- (17)
    def Md(self, q):
        """Desired inertia ``M_d(q)``."""
        return self.controller.Md(q)

    def Md_inv(self, q):
        """``M_d(q)^-1``."""
        return self.controller.Md_inv(q)

    def Ud(self, q):
        """Desired potential ``U_d(q)``."""
        return self.controller.Ud(q)

    def J(self, q, p):
        """Interconnection ``J(q, p)`` (skew-symmetric)."""
        return self.controller.J(q, p)

    def Dd(self, q, p):
        """Damping ``D_d(q, p)`` (positive semidefinite)."""
        return self.controller.Dd(q, p)

    def Hd(self, q, p):
        """Closed-loop energy ``H_d = p^T M_d^-1 p / 2 + U_d(q)`` (17)."""
        return 0.5 * p @ self.Md_inv(q) @ p + self.Ud(q)

    def grad_Hd(self, q, p):
        """``(grad_q H_d, grad_p H_d)`` by autodiff."""
        return jax.grad(self.Hd, argnums=(0, 1))(q, p)

    def Fd(self, q, p):
        """Structure matrix ``F_d(q, p)`` of (17), shape (2n, 2n)."""
        M = self.system.M(q)
        Minv = spd_inverse(M)
        Md = self.Md(q)
        top = jnp.hstack([jnp.zeros((self.n, self.n)), Minv @ Md])
        bot = jnp.hstack([-Md @ Minv, self.J(q, p) - self.Dd(q, p)])
        return jnp.vstack([top, bot])

    # -------------------------------------------------------------- fields
    def field(self, x):
        """Target-form vector field ``F_d grad H_d`` of (16) at ``x = (q, p)``."""
        q, p = x[: self.n], x[self.n :]
        gq, gp = self.grad_Hd(q, p)
        Md = self.Md(q)
        Minv = self.system.Minv(q)
        qdot = Minv @ (Md @ gp)
        pdot = -Md @ (Minv @ gq) + (self.J(q, p) - self.Dd(q, p)) @ gp
        return jnp.concatenate([qdot, pdot])

    def plant_field(self, x):
        """The plant (14) under the controller's feedback law, at ``x = (q, p)``."""
        q, p = x[: self.n], x[self.n :]
        u = self.controller.control(q, p)
        qdot, pdot = self.system.dynamics(q, p, u)
        return jnp.concatenate([qdot, pdot])

    def control(self, x):
        """The control input ``u(x)`` the controller applies at state ``x``."""
        return self.controller.control(x[: self.n], x[self.n :])

    def Hd_x(self, x):
        """``H_d`` as a function of the stacked state."""
        return self.Hd(x[: self.n], x[self.n :])

    def jacobian(self, x=None):
        """Jacobian of the closed-loop field (autodiff), at ``x`` (default the equilibrium)."""
        x = self.x_star if x is None else x
        return jax.jacfwd(self.field)(x)

    def local_rate(self):
        """True local exponential rate ``-max Re(lambda)`` of the linearization at ``(q*, 0)``.

        See Also
        --------
        pbctune.local_rate
        """
        from ._spectra import local_rate

        return local_rate(self)

    def describe(self) -> dict:
        """Plain-data description (model, controller, gains) for reports."""
        d = {
            "model": self.system.name,
            "model_parameters": dict(self.system.params),
            "q_star": [float(v) for v in self.q_star],
        }
        d.update(self.controller.describe())
        return d
