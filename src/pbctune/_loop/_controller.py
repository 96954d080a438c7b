"""The controller interface that `ClosedLoop` relies on: the target form (16)-(17) and the law."""

from __future__ import annotations

import abc

import equinox as eqx
import jax

__all__ = ["Controller"]


class Controller(eqx.Module):
    r"""A passivity-based controller: the target quantities of (16)-(17) and the feedback law.

    Subclasses (`PIDPBC` (21)-(24)/(35), `IDAPBC` (19)-(20)) supply the
    desired inertia ``M_d(q)``, potential ``U_d(q)``, interconnection
    ``J(q, p)``, damping ``D_d(q, p)`` and the control ``u(q, p)``; the
    closed loop ``x' = F_d grad H_d`` with ``H_d = p^T M_d^-1 p / 2 + U_d``
    is built from them by `ClosedLoop`.
    """

    @abc.abstractmethod
    def Md(self, q: jax.Array) -> jax.Array:
        """Desired inertia ``M_d(q)`` (17), symmetric positive definite."""

    @abc.abstractmethod
    def Md_inv(self, q: jax.Array) -> jax.Array:
        """``M_d(q)^-1``."""

    @abc.abstractmethod
    def Ud(self, q: jax.Array) -> jax.Array:
        """Desired potential ``U_d(q)`` (17), minimal at ``q*``."""

    @abc.abstractmethod
    def J(self, q: jax.Array, p: jax.Array) -> jax.Array:
        """Interconnection ``J(q, p)`` of (16), skew-symmetric."""

    @abc.abstractmethod
    def Dd(self, q: jax.Array, p: jax.Array) -> jax.Array:
        """Damping ``D_d(q, p)`` of (16), positive semidefinite."""

    @abc.abstractmethod
    def control(self, q: jax.Array, p: jax.Array) -> jax.Array:
        """The feedback law ``u(q, p)`` applied to the plant (14)."""

    @abc.abstractmethod
    def describe(self) -> dict:
        """Plain-data description of the law and its gains, for reports and JSON."""
