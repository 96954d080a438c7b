"""Built-in fully actuated models: the PERA 3-DoF arm (Section 5), a pendulum, the Pelican arm."""

from __future__ import annotations

import functools
from typing import Any

import jax.numpy as jnp
import numpy as np

from .._errors import InputError
from .._loop._system import MechanicalSystem
from ._parameters import model_parameters

__all__ = ["pera", "pendulum", "pelican", "PERA_DEFAULTS", "PELICAN_DEFAULTS", "PENDULUM_DEFAULTS"]

#: PERA parameters. m2, dc2, g are from Section 5 of the paper; the paper omits
#: I1, I2, I3 (footnote 3), so these are an estimate from the arm's link masses
#: and the reflected inertia of its geared motors.
PERA_DEFAULTS = {"I1": 0.03, "I2": 0.016, "I3": 0.006, "m2": 1.0, "dc2": 0.16, "g": 9.81}

PERA_INERTIA_ASSUMPTION = (
    "The paper omits the PERA inertias I1, I2, I3 (its footnote 3). pbctune assumes I1 = {I1}, I2 = {I2}, "
    "I3 = {I3} kg m^2 (default estimate from the link masses and the reflected inertia of the geared motors; "
    "override with --inertia). Rates depend on them."
)

PELICAN_DEFAULTS = {
    "l1": 0.26,
    "l2": 0.26,
    "lc1": 0.0983,
    "lc2": 0.0229,
    "m1": 6.5225,
    "m2": 2.0458,
    "I1": 0.1213,
    "I2": 0.01616,
    "g": 9.81,
}

PENDULUM_DEFAULTS = {"m": 1.0, "l": 0.5, "g": 9.81, "b": 0.0}


def _memoized(builder):
    """Return the same (immutable) system for the same parameters.

    JAX compiles per function object: two calls ``pera()`` that built new
    closures would compile every certificate program twice. Sharing the
    system lets every closed loop of one model (any gains) reuse them.
    """
    cache = {}

    @functools.wraps(builder)
    def wrapper(*args, **kw):
        try:
            key = (tuple(_freeze(a) for a in args), tuple(sorted((k, _freeze(v)) for k, v in kw.items())))
            hash(key)
        except TypeError:
            return builder(*args, **kw)
        if key not in cache:
            cache[key] = builder(*args, **kw)
        return cache[key]

    return wrapper


def _freeze(v):
    if v is None or isinstance(v, (int, float, str)):
        return float(v) if isinstance(v, int) and not isinstance(v, bool) else v
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError):  # not numbers: no cache key needed, the constructor refuses it by name
        return ("unhashable", id(v))
    return ("array", arr.shape, tuple(arr.ravel().tolist()))


_PERA_RULES = {
    "I1": (">0", "kg m^2"),
    "I2": (">0", "kg m^2"),
    "I3": (">0", "kg m^2"),
    "m2": (">0", "kg"),
    "dc2": (">=0", "m"),
    "g": ("finite", "m/s^2"),
}
_PENDULUM_RULES = {"m": (">0", "kg"), "l": (">0", "m"), "g": ("finite", "m/s^2"), "b": (">=0", "N m s/rad")}
_PELICAN_RULES = {
    **{k: (">0", "m") for k in ("l1", "l2")},
    **{k: (">=0", "m") for k in ("lc1", "lc2")},
    **{k: (">0", "kg") for k in ("m1", "m2")},
    **{k: (">=0", "kg m^2") for k in ("I1", "I2")},
    "g": ("finite", "m/s^2"),
}


def _three(damping) -> list[float]:
    """PERA's damping: 3 checked numbers >= 0 (one per joint)."""
    if isinstance(damping, (str, bytes)) or np.ndim(damping) != 1 or len(damping) != 3:
        raise InputError(
            f"pera: damping must be 3 numbers >= 0 (viscous friction per joint, N m s/rad); got {damping!r}."
        )
    names = [f"damping[{i}]" for i in range(3)]
    checked = model_parameters("pera", {}, dict(zip(names, damping)), {k: (">=0", "N m s/rad") for k in names})
    return [checked[k] for k in names]


@_memoized
def pera(I1=None, I2=None, I3=None, m2=None, dc2=None, g=None, *, damping=None) -> MechanicalSystem:
    r"""The Philips Experimental Robotic Arm reduced to 3 DoF (Section 5).

    Joints: shoulder yaw ``q1``, elbow pitch ``q2``, elbow yaw ``q3``; ``G = I_3``.

    .. math::
        U = m_2 d_{c2} g (1 - \cos q_2),\quad
        M = \begin{bmatrix} I_1+I_2+I_3+m_2 d_{c2}^2\sin^2 q_2 & 0 & I_3\cos q_2\\
        0 & I_2+I_3+m_2 d_{c2}^2 & 0\\ I_3\cos q_2 & 0 & I_3\end{bmatrix}.

    Parameters
    ----------
    I1, I2, I3 : float, optional
        Joint inertias in kg m^2. **Assumption**: the paper omits them; the
        defaults 0.03, 0.016, 0.006 are an estimate from the link masses and
        the reflected inertia of the geared motors. Every report states this.
    m2 : float, optional
        Mass of the elbow-wrist link, default 1 kg (paper).
    dc2 : float, optional
        Distance to its centre of mass, default 0.16 m (paper).
    g : float, optional
        Gravity, default 9.81 m/s^2.
    damping : array_like, optional
        Constant diagonal viscous friction (length 3); default none.

    Returns
    -------
    MechanicalSystem
    """
    P: dict[str, Any] = model_parameters(
        "pera", PERA_DEFAULTS, dict(I1=I1, I2=I2, I3=I3, m2=m2, dc2=dc2, g=g), _PERA_RULES
    )
    theta = {k: P[k] for k in _PERA_THETA}
    D = None
    if damping is not None:
        d = _three(damping)
        Dm = jnp.diag(jnp.asarray(d, dtype=jnp.float64))
        D = lambda q, p, theta: Dm  # noqa: E731
        P["damping"] = d
    return MechanicalSystem(
        _pera_M,
        _pera_U,
        3,
        D=D,
        name="pera",
        params=P,
        theta=theta,
        assumptions=(PERA_INERTIA_ASSUMPTION,),
    )


#: The PERA parameters the functions take as ``theta`` (one compiled program serves every value).
_PERA_THETA = ("I1", "I2", "I3", "m2", "dc2", "g")


def _pera_M(q, theta):
    I1, I2, I3, m2, dc2 = theta[0], theta[1], theta[2], theta[3], theta[4]
    s, c = jnp.sin(q[1]), jnp.cos(q[1])
    m11 = I1 + I2 + I3 + m2 * dc2**2 * s**2
    m13 = I3 * c
    m22 = I2 + I3 + m2 * dc2**2
    z = jnp.zeros_like(s)
    return jnp.array([[m11, z, m13], [z, m22 + z, z], [m13, z, I3 + z]])


def _pera_U(q, theta):
    m2, dc2, g = theta[3], theta[4], theta[5]
    return m2 * dc2 * g * (1.0 - jnp.cos(q[1]))


@_memoized
def pendulum(m=None, l=None, g=None, b=None) -> MechanicalSystem:
    r"""Simple pendulum, ``M = m l^2``, ``U = m g l (1 - cos q)``, optional viscous friction ``b``.

    Parameters
    ----------
    m, l, g : float, optional
        Mass (1 kg), length (0.5 m), gravity (9.81).
    b : float, optional
        Viscous friction coefficient ``D = b`` (default 0).

    Returns
    -------
    MechanicalSystem
    """
    P = model_parameters("pendulum", PENDULUM_DEFAULTS, dict(m=m, l=l, g=g, b=b), _PENDULUM_RULES)
    D = (lambda q, p, theta, _b=P["b"]: jnp.array([[_b]])) if P["b"] else None
    return MechanicalSystem(
        _pendulum_M, _pendulum_U, 1, D=D, name="pendulum", params=P, theta={k: P[k] for k in ("m", "l", "g")}
    )


def _pendulum_M(q, theta):
    return jnp.array([[theta[0] * theta[1] ** 2]]) + 0.0 * q[0]


def _pendulum_U(q, theta):
    return theta[0] * theta[2] * theta[1] * (1.0 - jnp.cos(q[0]))


@_memoized
def pelican(**overrides) -> MechanicalSystem:
    r"""The 2-link planar "Pelican" arm (Kelly, Santibanez, Loria, *Control of Robot Manipulators*).

    Angles measured from the downward vertical; defaults
    ``l1 = l2 = 0.26, lc1 = 0.0983, lc2 = 0.0229, m1 = 6.5225, m2 = 2.0458,
    I1 = 0.1213, I2 = 0.01616, g = 9.81`` (SI units), each overridable by keyword.

    .. math::
        M_{11} = m_1 l_{c1}^2 + m_2(l_1^2 + l_{c2}^2 + 2 l_1 l_{c2}\cos q_2) + I_1 + I_2,\;
        M_{12} = m_2(l_{c2}^2 + l_1 l_{c2}\cos q_2) + I_2,\; M_{22} = m_2 l_{c2}^2 + I_2,

        U = -(m_1 l_{c1} + m_2 l_1) g\cos q_1 - m_2 l_{c2} g \cos(q_1+q_2) + \text{const} \;(U(0)=0).

    Parameters
    ----------
    **overrides : float
        Any of ``l1, l2, lc1, lc2, m1, m2, I1, I2, g``.

    Returns
    -------
    MechanicalSystem

    Raises
    ------
    TypeError
        An unknown parameter name.
    """
    P = dict(PELICAN_DEFAULTS)
    unknown = set(overrides) - set(P)
    if unknown:
        raise InputError(f"unknown Pelican parameters {sorted(unknown)}; known: {sorted(P)}. Pass only those names.")
    P = model_parameters("pelican", P, overrides, _PELICAN_RULES)
    return MechanicalSystem(_pelican_M, _pelican_U, 2, name="pelican", params=P, theta=P)


def _pelican_M(q, theta):
    l1, _, lc1, lc2, m1, m2, I1, I2, _ = (theta[i] for i in range(9))
    c2 = jnp.cos(q[1])
    m11 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + I1 + I2
    m12 = m2 * (lc2**2 + l1 * lc2 * c2) + I2
    m22 = m2 * lc2**2 + I2 + 0.0 * c2
    return jnp.array([[m11, m12], [m12, m22]])


def _pelican_U(q, theta):
    l1, _, lc1, lc2, m1, m2, _, _, g = (theta[i] for i in range(9))
    return (m1 * lc1 + m2 * l1) * g * (1 - jnp.cos(q[0])) + m2 * lc2 * g * (1 - jnp.cos(q[0] + q[1]))
