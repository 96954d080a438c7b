"""Inertial parameters of URDF links as model parameters (issue 13): masses, centres of mass, inertias.

A parameter is named ``LINK.KIND`` with ``KIND`` one of

* ``mass`` (kg);
* ``com_x``, ``com_y``, ``com_z``: the centre of mass in the link's frame (m);
* ``ixx``, ``iyy``, ``izz``, ``ixy``, ``ixz``, ``iyz``: the rotational inertia about the centre of
  mass, in the link's axes (kg m^2; the URDF's ``<inertia>`` when its ``<inertial>`` origin has
  no rotation).

A joint's viscous damping (``<dynamics damping>``) is a parameter too, named ``JOINT.damping``
(N m s/rad or N s/m), with `ParametricDamping` as the plant's ``D``.

Each named parameter becomes an entry of the system's ``theta`` (`MechanicalSystem`), whose
nominal value is the URDF's. The dynamics are then functions of ``theta``: the body that carries
the link (the link lumped into its movable joint's body, `_urdf_parse`) has the mass, first moment
and inertia about its origin

    m_k = m_k^0 + sum_l m_l,   h_k = h_k^0 + sum_l m_l c_l,
    I_k = I_k^0 + sum_l (R_l I_l R_l^T + m_l (|c_l|^2 E - c_l c_l^T)),   c_l = p_l + R_l com_l,

with ``(R_l, p_l)`` the link's frame in the body's frame and ``^0`` the body without those links.
"""

from __future__ import annotations

from typing import Any, Mapping, Optional

import jax.numpy as jnp
import numpy as np

from .._errors import ModelError

__all__ = ["LINK_KINDS", "ParametricDamping", "body_inertials_fn", "check_link_values", "link_parameters"]

#: The inertial parameters of a link, in the order of a parameter name's ``KIND``.
LINK_KINDS = ("mass", "com_x", "com_y", "com_z", "ixx", "iyy", "izz", "ixy", "ixz", "iyz")
_INERTIA_INDEX = {"ixx": (0, 0), "iyy": (1, 1), "izz": (2, 2), "ixy": (0, 1), "ixz": (0, 2), "iyz": (1, 2)}


def _split(name: str, tree) -> tuple[str, str]:
    link, dot, kind = str(name).rpartition(".")
    links = tree.link_inertials or {}
    if dot and kind == "damping":
        if link not in tree.joint_names:
            raise ModelError(
                f"joint parameter {name!r}: {link!r} is not a movable (unlocked) joint of this URDF; its joints "
                f"are {list(tree.joint_names)}."
            )
        return link, kind
    if not dot or kind not in LINK_KINDS:
        raise ModelError(
            f"link parameter {name!r}: expected LINK.KIND with KIND one of {', '.join(LINK_KINDS)} "
            f"(e.g. {tree.body_links[-1][0]}.mass), or JOINT.damping (e.g. {tree.joint_names[-1]}.damping)."
        )
    if link not in links:
        raise ModelError(f"link parameter {name!r}: {link!r} is not a link of this URDF; links are {sorted(links)}.")
    frames = tree.link_frames or {}
    if frames[link][0] < 0:
        raise ModelError(
            f"link parameter {name!r}: link {link!r} is fixed to the base, so its inertia never enters the "
            f"dynamics. Name a link carried by a joint, e.g. {tree.body_links[-1][0]!r}."
        )
    return link, kind


def nominal_value(tree, link: str, kind: str) -> float:
    """The URDF's value of one inertial parameter of ``link`` (or a joint's ``<dynamics damping>``)."""
    if kind == "damping":
        return float(tree.damping[list(tree.joint_names).index(link)])
    m, com, inertia = (tree.link_inertials or {})[link]
    if kind == "mass":
        return float(m)
    if kind.startswith("com_"):
        return float(com["xyz".index(kind[-1])])
    i, j = _INERTIA_INDEX[kind]
    return float(inertia[i, j])


def link_parameters(tree, parameters: Optional[Mapping[str, Any]]) -> dict:
    """``{name: value}`` of the link parameters asked for (value None: the URDF's), checked, in order."""
    if parameters is None:
        return {}
    if isinstance(parameters, (str, bytes)) or not isinstance(parameters, Mapping):
        raise ModelError(
            "link_parameters must map names LINK.KIND to values (None: the URDF's value), e.g. "
            f"{{'{tree.body_links[-1][0]}.mass': None}}; got {parameters!r}."
        )
    out = {}
    for name, value in parameters.items():
        link, kind = _split(name, tree)
        if value is None:
            v = nominal_value(tree, link, kind)
        else:
            try:
                v = float(value)
            except (TypeError, ValueError):
                v = float("nan")
            if not np.isfinite(v):
                raise ModelError(f"link parameter {name!r}: value {value!r} is not a finite number.")
        out[f"{link}.{kind}"] = v
    check_link_values(tree, out)
    return out


def _link_inertial(tree, link: str, values: Mapping[str, float]):
    """``(m, com, I)`` of ``link`` with the given parameter values replacing the URDF's (numpy)."""
    m, com, inertia = (tree.link_inertials or {})[link]
    com, inertia = np.array(com, float), np.array(inertia, float)
    for kind in LINK_KINDS:
        key = f"{link}.{kind}"
        if key not in values:
            continue
        v = float(values[key])
        if kind == "mass":
            m = v
        elif kind.startswith("com_"):
            com["xyz".index(kind[-1])] = v
        else:
            i, j = _INERTIA_INDEX[kind]
            inertia[i, j] = inertia[j, i] = v
    return float(m), com, inertia


def check_link_values(tree, values: Mapping[str, float]) -> None:
    """Refuse values that make a link physically impossible: a negative mass, an inertia that is not
    positive semidefinite or breaks the triangle inequality of its principal moments."""
    for name, v in values.items():
        if name.endswith(".damping") and v < 0:
            raise ModelError(
                f"joint parameter {name!r}: damping {v:g} must be >= 0 (a negative damping injects energy; "
                "the plant would not be passive)."
            )
    for link in sorted({k.rpartition(".")[0] for k in values if not k.endswith(".damping")}):
        m, _, inertia = _link_inertial(tree, link, values)
        given = {k: v for k, v in values.items() if k.rpartition(".")[0] == link}
        if m < 0:
            raise ModelError(f"link {link!r}: mass {m:g} kg ({given}) must be >= 0.")
        lam = np.linalg.eigvalsh(inertia)
        tol = 1e-12 * max(1.0, float(np.abs(lam).max()))
        if lam[0] < -tol or lam[0] + lam[1] < lam[2] - tol:
            raise ModelError(
                f"link {link!r}: the inertia about the centre of mass with {given} has principal moments "
                f"{np.round(lam, 12).tolist()} kg m^2; a rigid body needs them >= 0 with each at most the sum of "
                "the other two (the triangle inequality). Give values (or ranges) that keep the inertia physical."
            )


def _contribution(m, com, inertia, R, p, xp=np):
    """A link's mass, first moment and inertia about its body's origin (body axes); ``xp``: numpy or jax.numpy."""
    c = p + R @ com
    return m, m * c, R @ inertia @ R.T + m * ((c @ c) * np.eye(3) - xp.outer(c, c))


def body_inertials_fn(tree, names: tuple, offset: int):
    """``theta -> (m (n,), h (n, 3), I_O (n, 3, 3))`` per body, in its own frame about its origin.

    ``names`` are the link parameters (``LINK.KIND``) at ``theta[offset:]``; without names the
    function returns the URDF's constants.
    """
    n = len(tree.joint_names)
    mass, com, inertia = tree.mass, tree.com, tree.inertia
    m0 = np.array(mass, float)
    h0 = m0[:, None] * com
    I0 = inertia + m0[:, None, None] * (
        np.einsum("ka,ka->k", com, com)[:, None, None] * np.eye(3) - com[:, :, None] * com[:, None, :]
    )
    links = sorted({nm.rpartition(".")[0] for nm in names}, key=lambda lk: list(tree.link_frames).index(lk))
    for link in links:  # the bodies without the links whose parameters vary
        body, R, p = tree.link_frames[link]
        dm, dh, dI = _contribution(*_link_inertial(tree, link, {}), R, p)
        m0[body] -= dm
        h0[body] -= dh
        I0[body] -= dI
    index = {nm: offset + i for i, nm in enumerate(names)}
    placed = [(link, *tree.link_frames[link], _link_inertial(tree, link, {})) for link in links]

    def link_values(theta, link, nominal):
        """``(m, com, I)`` of ``link``: its parameters from ``theta``, the rest the URDF's."""

        def get(kind, default):
            i = index.get(f"{link}.{kind}")
            return default if i is None else theta[i]

        m, com, inertia = nominal
        cl = jnp.stack([get(f"com_{a}", com[k]) for k, a in enumerate("xyz")])
        Il = jnp.asarray(inertia)
        for kind, (i, j) in _INERTIA_INDEX.items():
            k = index.get(f"{link}.{kind}")
            if k is not None:
                Il = Il.at[i, j].set(theta[k]).at[j, i].set(theta[k])
        return get("mass", m), cl, Il

    def body_inertials(theta):
        m, h, Io = jnp.asarray(m0), jnp.asarray(h0), jnp.asarray(I0)
        for link, body, R, p, nominal in placed:
            dm, dh, dI = _contribution(*link_values(theta, link, nominal), np.asarray(R), np.asarray(p), xp=jnp)
            sel = np.eye(n)[body]
            m = m + dm * sel
            h = h + sel[:, None] * dh
            Io = Io + sel[:, None, None] * dI
        return m, h, Io

    return body_inertials


class ParametricDamping:
    """``D(q, p, theta) = diag(d)`` with ``d_j = theta[i]`` for the joints whose damping is a parameter.

    Hashable by value (its nominal vector and index pairs): systems that differ only in the parameters'
    values share one compiled program.
    """

    def __init__(self, d, pairs):
        self.d = tuple(float(v) for v in d)
        self.pairs = tuple((int(j), int(i)) for j, i in pairs)

    def __call__(self, q, p, theta=None):
        d = jnp.asarray(self.d, dtype=jnp.result_type(q, p, float))
        if theta is not None:
            for j, i in self.pairs:
                d = d.at[j].set(theta[i])
        return jnp.diag(d)

    def __eq__(self, other):
        return isinstance(other, ParametricDamping) and (other.d, other.pairs) == (self.d, self.pairs)

    def __hash__(self):
        return hash(("ParametricDamping", self.d, self.pairs))
