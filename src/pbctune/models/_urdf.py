"""Fixed-base rigid-body models from URDF, with ``M(q)`` by CRBA in JAX.

The URDF is parsed with the standard library (`xml.etree.ElementTree`); no
robotics library is needed. The kinematic tree may contain revolute,
continuous and prismatic joints; fixed joints (and joints locked with
``locked_joints``) are merged into their parent body.

The dynamics are written out in ``jax.numpy`` in the world frame:

* forward kinematics is a static Python loop over the bodies (unrolled when
  traced), giving each body's rotation ``R_k(q)`` and origin ``p_k(q)``;
* the mass matrix is the composite rigid body algorithm (CRBA): the composite
  spatial inertia ``I^c_j`` of the subtree rooted at body ``j`` is the sum of
  the world-frame spatial inertias of its bodies, and
  ``M_ij = S_i^T I^c_j S_j`` for ``i`` an ancestor of (or equal to) ``j``,
  with ``S_k`` the joint's motion subspace (Plücker coordinates at the world
  origin);
* the potential is ``U(q) = -sum_k m_k g^T c_k(q)`` with ``c_k`` the body's
  centre of mass, so ``grad U`` is the gravity torque. ``U`` carries a
  `jax.custom_jvp` rule with the analytic gravity torque (the same quantity
  autodiff would give, cheaper to compile and run); the rule is written in
  ``jax.numpy``, so Hessians of ``U`` follow by autodiff.

Everything is vectorised over bodies after the kinematics loop, so
``jax.vmap`` over configurations is efficient. The jitted ``M`` and ``U`` are
cached by a digest of the dynamic parameters, so building the same robot
again reuses the compiled code.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import ModelError
from .._loop._system import MechanicalSystem
from ._rnea import make_rnea
from ._urdf_params import ParametricDamping, body_inertials_fn
from ._urdf_params import link_parameters as link_parameters_of
from ._urdf_parse import _build_tree, _read_xml, _skew, _Tree

__all__ = ["from_urdf", "urdf_dynamics"]


def _mm(A, B):
    """``A @ B`` over the last two axes, as a broadcast sum (fuses under XLA; fast for 3x3)."""
    return (A[..., :, :, None] * B[..., None, :, :]).sum(-2)


def _mv(A, b):
    """``A @ b`` over the last axes, as a broadcast sum."""
    return (A * b[..., None, :]).sum(-1)


def _forward_kinematics(tree: _Tree):
    """``fk(q) -> (R (n,3,3), p (n,3))``: world rotations and origins of the body frames (a static loop)."""
    n = len(tree.joint_names)
    parent = list(tree.parent)
    is_rev = np.array([t != "prismatic" for t in tree.joint_types])
    K = np.array([_skew(a) for a in tree.axis])
    # joint frame rotation in the parent body frame: R_fixed Rot(axis, q) = B0 + sin(q) B1 + (1 - cos(q)) B2
    B0 = tree.R_fixed
    B1 = B0 @ K
    B2 = B0 @ K @ K
    axis_p = np.einsum("kab,kb->ka", B0, tree.axis)  # joint axis in the parent body frame

    def fk(q):
        """World rotations ``(n,3,3)`` and origins ``(n,3)`` of the body frames."""
        q = jnp.asarray(q)
        Rs, ps = [], []
        for k in range(n):
            if is_rev[k]:
                s, c = jnp.sin(q[k]), jnp.cos(q[k])
                R_loc = B0[k] + s * B1[k] + (1.0 - c) * B2[k]
                p_loc = tree.p_fixed[k]
            else:
                R_loc = B0[k]
                p_loc = tree.p_fixed[k] + axis_p[k] * q[k]
            if parent[k] >= 0:
                Rp, pp = Rs[parent[k]], ps[parent[k]]
                R, p = _mm(Rp, R_loc), pp + _mv(Rp, p_loc)
            else:
                R, p = jnp.broadcast_to(R_loc, (3, 3)), jnp.broadcast_to(p_loc, (3,))
            Rs.append(R)
            ps.append(p)
        return jnp.stack(Rs), jnp.stack(ps)

    return fk


def _make_functions(tree: _Tree, gravity: np.ndarray, payload_at=None, link_names: tuple = ()):
    """Return ``(M, U, fk, rnea, kinetic_terms)`` JAX functions of ``(q, theta)`` for the static ``tree``.

    ``theta`` is the array of the model's varying parameters: ``[m_p]`` (the
    payload mass, kg) when ``payload_at = (body, r)`` places a point mass at
    ``r`` in the frame of ``body``, then the link parameters ``link_names``
    (``LINK.KIND``, `_urdf_params`); an empty array that is not used when there are none.

    Small products are written as broadcast sums rather than ``dot`` calls:
    for 3x3 blocks XLA fuses them, which is several times faster under
    `jax.vmap` and compiles faster.
    """
    n = len(tree.joint_names)
    parent = list(tree.parent)
    is_rev = np.array([t != "prismatic" for t in tree.joint_types])
    fk = _forward_kinematics(tree)
    # anc[i, j] = 1 if body i is an ancestor of (or equal to) body j
    anc = np.zeros((n, n))
    for j in range(n):
        i = j
        while i >= 0:
            anc[i, j] = 1.0
            i = parent[i]
    # per body: mass, first moment and inertia about its origin, in its frame (functions of theta)
    body_inertials = body_inertials_fn(tree, tuple(link_names), 1 if payload_at is not None else 0)
    g = np.asarray(gravity, dtype=np.float64)
    eye = np.eye(3)

    sel = np.zeros(n) if payload_at is None else np.eye(n)[payload_at[0]]  # the body that holds the payload

    def first_moments(R, p, theta, mb, hb):
        """Body masses ``(n,)``, first moments about the world origin ``(n, 3)`` (payload included), the payload's point."""
        h = mb[:, None] * p + _mv(R, hb)
        if payload_at is None:
            return mb, h, None
        k, r = payload_at
        cp = p[k] + R[k] @ r
        return mb + theta[0] * sel, h + theta[0] * sel[:, None] * cp, cp

    def bodies(R, p, theta):
        """Body masses, first moments and inertias about the world origin (world axes), payload included."""
        mb, hb, Ib = body_inertials(theta)
        hw = _mv(R, hb)  # first moments about the body origins, world axes
        pp = (p * p).sum(-1)
        ph = (p * hw).sum(-1)
        # parallel axes from the body origin to the world origin: sum m (|r|^2 E - r r^T) with r = p + y
        Io = (
            _mm(_mm(R, Ib), jnp.swapaxes(R, -1, -2))
            + mb[:, None, None] * (pp[:, None, None] * eye - p[:, :, None] * p[:, None, :])
            + 2.0 * ph[:, None, None] * eye
            - p[:, :, None] * hw[:, None, :]
            - hw[:, :, None] * p[:, None, :]
        )
        m, h, cp = first_moments(R, p, theta, mb, hb)
        if cp is not None:  # a point mass: inertia m_p (|c_p|^2 I - c_p c_p^T) about the origin
            Io = Io + theta[0] * sel[:, None, None] * ((cp @ cp) * eye - jnp.outer(cp, cp))
        return m, h, Io

    def M(q, theta):
        R, p = fk(q)
        a = _mv(R, tree.axis)  # joint axes in world
        w = a * is_rev[:, None]  # angular part of S_k
        v = jnp.where(is_rev[:, None], jnp.cross(p, a), a)  # linear part of S_k (Plücker, world origin)
        m, h, Io = bodies(R, p, theta)
        mass_c = anc @ m  # composite (subtree) masses
        # composite inertias of the subtrees (world frame, about the world origin)
        hC = (anc[:, :, None] * h[None]).sum(1)
        IC = (anc[:, :, None, None] * Io[None]).sum(1)
        # spatial force of composite j moving with S_j: f = I^c_j S_j
        f_ang = _mv(IC, w) + jnp.cross(hC, v)
        f_lin = mass_c[:, None] * v - jnp.cross(hC, w)
        Gm = (w[:, None, :] * f_ang[None, :, :]).sum(-1) + (v[:, None, :] * f_lin[None, :, :]).sum(-1)
        upper = anc * Gm  # Gm[i, j] = S_i^T I^c_j S_j = M_ij where i is an ancestor of (or equal to) j
        return upper + upper.T - jnp.diag(jnp.diag(Gm))

    def _energy(q, theta):
        R, p = fk(q)
        mb, hb, _ = body_inertials(theta)
        m, h, cp = first_moments(R, p, theta, mb, hb)
        return R, p, m, h, cp, -(g * h.sum(0)).sum()

    @jax.custom_jvp
    def U(q, theta):
        return _energy(q, theta)[-1]

    @U.defjvp
    def _U_jvp(primals, tangents):
        # analytic gradient (the gravity torque): for a revolute joint j with world axis a_j through p_j,
        # dU/dq_j = -g . (a_j x (h^c_j - m^c_j p_j)); for a prismatic joint dU/dq_j = -m^c_j g . a_j,
        # with h^c_j, m^c_j the first moment and mass of the subtree; dU/dm_p = -g . c_p (U is linear in
        # m_p); the link parameters enter through the bodies' m and h (U is linear in them). Written in
        # jnp, so it is itself differentiable (Hessians of U work by autodiff of this rule).
        (q, theta), (dq, dtheta) = primals, tangents
        R, p, m, h, cp, u = _energy(q, theta)
        a = _mv(R, tree.axis)
        mass_c = anc @ m
        hC = (anc[:, :, None] * h[None]).sum(1)
        lever = jnp.where(is_rev[:, None], jnp.cross(a, hC - mass_c[:, None] * p), mass_c[:, None] * a)
        du = (-(lever * g).sum(-1) * dq).sum()
        if cp is not None:
            du = du - (g * cp).sum() * dtheta[0]
        if link_names:
            _, (dmb, dhb, _) = jax.jvp(body_inertials, (theta,), (dtheta,))
            du = du - (g * (dmb[:, None] * p + _mv(R, dhb))).sum()
        return u, du

    _, rnea, kinetic_terms = make_rnea(fk, bodies, tree, g, anc, is_rev, _mv)
    return M, U, fk, rnea, kinetic_terms


_FUNCTION_CACHE: "OrderedDict[str, tuple]" = OrderedDict()


_FUNCTION_CACHE_SIZE = 32


def _tree_key(tree: _Tree, gravity: np.ndarray, payload_at=None, link_names: tuple = ()) -> str:
    """Digest of everything the dynamics depend on (not names or limits; not the parameters' values)."""
    hsh = hashlib.sha256()
    for arr in (tree.R_fixed, tree.p_fixed, tree.axis, tree.mass, tree.com, tree.inertia, gravity):
        hsh.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    hsh.update(repr((tree.parent, tree.joint_types)).encode())
    if payload_at is not None:
        hsh.update(repr(int(payload_at[0])).encode())
        hsh.update(np.ascontiguousarray(payload_at[1], dtype=np.float64).tobytes())
    for name in link_names:  # which link parameters vary, and where those links sit
        link = name.rpartition(".")[0]
        body, R, p = (tree.link_frames or {})[link]
        m, com, inertia = (tree.link_inertials or {})[link]
        hsh.update(repr((name, int(body))).encode())
        for arr in (R, p, [m], com, inertia):
            hsh.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    return hsh.hexdigest()


_NO_THETA = np.zeros(0)


def _jitted_functions(tree: _Tree, gravity: np.ndarray, payload_at=None, link_names: tuple = (), parametric=False):
    """Jitted ``(M, U, rnea, kinetic_terms)``, shared between systems with identical dynamics.

    Without a payload they are functions of ``q`` (``rnea(q, qd, qdd)``,
    ``kinetic_terms(q, qd)``); with one (or with link parameters, or ``parametric``) they take the
    parameter array ``theta = [m_p, link parameters...]`` last. Building the same robot twice (with any payload
    mass or parameter values) then reuses XLA's compilation cache (the jitted function objects are
    the same), which makes repeated `from_urdf` calls cheap.
    """
    link_names = tuple(link_names)
    parametric = bool(parametric or payload_at is not None or link_names)  # functions of (..., theta)
    key = _tree_key(tree, gravity, payload_at, link_names) + ("-theta" if parametric else "")
    if key in _FUNCTION_CACHE:
        _FUNCTION_CACHE.move_to_end(key)
        return _FUNCTION_CACHE[key]
    M, U, _, rnea, kt = _make_functions(tree, gravity, payload_at, link_names)
    if not parametric:
        fns = (
            jax.jit(lambda q: M(q, _NO_THETA)),
            jax.jit(lambda q: U(q, _NO_THETA)),
            jax.jit(lambda q, qd, qdd, with_gravity=True: rnea(q, qd, qdd, _NO_THETA, with_gravity),
                    static_argnames="with_gravity"),
            jax.jit(lambda q, qd: kt(q, qd, _NO_THETA)),
        )  # fmt: skip
    else:
        fns = (jax.jit(M), jax.jit(U), jax.jit(rnea, static_argnames="with_gravity"), jax.jit(kt))
    _FUNCTION_CACHE[key] = fns
    while len(_FUNCTION_CACHE) > _FUNCTION_CACHE_SIZE:
        _FUNCTION_CACHE.popitem(last=False)
    return fns


def _payload_frame(tree: _Tree, link, offset) -> tuple:
    """``(body, r, link)``: the body that carries the payload, its point in that body's frame, the link's name."""
    try:
        off = np.asarray([float(v) for v in offset], dtype=np.float64)
    except (TypeError, ValueError):
        off = np.full(0, np.nan)
    if off.shape != (3,) or not np.all(np.isfinite(off)):
        raise ModelError(f"payload_offset must be a finite 3-vector (m, in the link's frame); got {offset!r}.")
    frames = tree.link_frames or {}
    if link is None:
        link = tree.body_links[-1][0]  # the child link of the last joint (the tip of a serial chain)
    if link not in frames:
        raise ModelError(f"payload_link {link!r} is not a link of this URDF; links are {sorted(frames)}.")
    body, R, p = frames[link]
    if body < 0:
        raise ModelError(
            f"payload_link {link!r} is fixed to the base: a payload there moves with no joint. Name a link "
            f"carried by a joint, e.g. {tree.body_links[-1][0]!r} (the default, the last joint's link)."
        )
    return int(body), p + R @ off, str(link)


def from_urdf(
    path_or_string,
    *,
    locked_joints=None,
    gravity=(0.0, 0.0, -9.81),
    name=None,
    damping=False,
    payload=None,
    payload_link=None,
    payload_offset=(0.0, 0.0, 0.0),
    link_parameters=None,
) -> MechanicalSystem:
    """Build a fixed-base `MechanicalSystem` from a URDF robot description.

    The mass matrix is computed by the composite rigid body algorithm and the
    potential is the gravitational energy of the link masses, both written in
    ``jax.numpy`` (jit-, vmap- and grad-able). The velocity terms of the
    plant (``qdot^T (dM/dq) qdot / 2`` and ``Mdot qdot``) come from recursive
    Newton-Euler (`MechanicalSystem.kinetic_terms`), O(n^2) per state without
    a derivative of ``M``.

    Parameters
    ----------
    path_or_string : str, os.PathLike or bytes
        Path of a ``.urdf`` file, or the URDF XML text itself (a string whose
        first non-blank character is ``<``).
    locked_joints : dict of str to float, optional
        Joints held fixed at the given value (rad or m) and merged into their
        parent body, e.g. a gripper's finger joints. Locking a mimic joint is
        how mimic joints are handled.
    gravity : array_like, shape (3,)
        Gravitational acceleration in the world (root link) frame, m/s^2.
    name : str, optional
        System name; default the URDF ``<robot name>``.
    damping : bool
        ``True``: the joints' viscous damping ``<dynamics damping>`` becomes the
        plant's natural damping ``D = diag(damping)`` (N m s/rad or N s/m, in
        joint space, constant). ``False`` (default): ``D = 0``. Coulomb friction
        (``<dynamics friction>``) is never modelled (it is not a smooth
        damping); it is reported in ``params["joint_friction"]`` and in the
        assumptions.
    payload : float, optional
        A payload of this mass (kg, >= 0) held by the arm: a point mass at
        ``payload_offset`` in the frame of ``payload_link``. The system is then
        parametric in ``theta = {"payload": mass}`` (`MechanicalSystem`), so
        systems with other payload masses share every compiled program, and the
        payload can be an uncertain parameter (`robust_certify` with
        ``{"payload": (lo, hi)}``) or a swept one. Default: no payload (and no
        ``payload`` parameter).
    payload_link : str, optional
        The link that holds the payload; default the child link of the last
        joint (the flange of a serial arm; with a gripper's finger joints locked,
        the last arm link, whose frame the hand is fixed to).
    payload_offset : array_like, shape (3,)
        The payload's point in ``payload_link``'s frame, m.
    link_parameters : dict of str to float or None, optional
        Inertial parameters of links that become parameters of the system (its
        ``theta``, after ``payload``), by name ``LINK.KIND`` with ``KIND`` one of
        ``mass``, ``com_x``, ``com_y``, ``com_z`` (the centre of mass in the link's
        frame, m) and ``ixx``, ``iyy``, ``izz``, ``ixy``, ``ixz``, ``iyz`` (the inertia
        about the centre of mass in the link's axes, kg m^2); the value replaces the
        URDF's (None keeps it). ``JOINT.damping`` makes a movable joint's viscous damping a
        parameter (the plant's ``D = diag(d)``, the other joints' entries the URDF's damping with
        ``damping=True``, else 0). Like the payload, such a parameter can be uncertain
        (`robust_certify` with ``{"panda_link3.mass": (2.5, 3.5)}``) or swept, and
        systems that differ only in these values share their compiled programs.

    Returns
    -------
    MechanicalSystem
        ``n`` = number of unlocked revolute, continuous and prismatic joints,
        in depth-first (pre-)order of the tree, siblings in document order
        (for a serial chain: base to tip, as in Pinocchio). ``params`` holds ``joint_names``,
        ``joint_types``, ``q_lower``/``q_upper`` (lists; +-inf where the URDF
        gives no limit, always for continuous joints), ``effort_limits``,
        ``velocity_limits``, ``joint_damping`` (the URDF ``<dynamics
        damping>``; put into ``D`` only with ``damping=True``), ``joint_friction``,
        ``damping_in_model``, ``link_masses``,
        ``body_masses`` (lumped per movable joint), ``gravity``,
        ``locked_joints`` and ``urdf``. ``U`` includes only bodies moved by a
        joint (the base's constant energy is dropped); its gradient (the
        gravity torque) comes from an analytic `jax.custom_jvp` rule. With a
        payload, ``params`` also holds ``payload`` (first), ``payload_link`` and
        ``payload_offset``.

    Raises
    ------
    ModelError
        Malformed XML or numbers; floating or planar joints (floating base
        unsupported); mimic joints that are not locked; a link with two
        parents (closed loop) or several root links; ``<inertial>`` without a
        mass or inertia; a joint that moves no mass; no movable joint; an
        unknown name in ``locked_joints``; ``M(q)`` not positive definite; a
        negative or non-finite payload, an unknown ``payload_link`` or one
        fixed to the base; a link parameter with an unknown link or kind, or
        values that make a link unphysical (negative mass; an inertia that is
        not positive semidefinite or breaks the triangle inequality).

    Examples
    --------
    >>> sys = from_urdf("panda.urdf", locked_joints={"panda_finger_joint1": 0.0,
    ...                                              "panda_finger_joint2": 0.0})  # doctest: +SKIP
    >>> sys.n  # doctest: +SKIP
    7
    """
    return _system_from_urdf(
        path_or_string, locked_joints, gravity, name, damping=damping,
        payload=(payload, payload_link, payload_offset), link_parameters=link_parameters,
    )  # fmt: skip


def _parse(path_or_string, locked_joints, gravity):
    """``(tree, gravity, locked, source)`` of a URDF, with the arguments checked."""
    try:
        locked = {str(k): float(v) for k, v in dict(locked_joints or {}).items()}
    except (TypeError, ValueError):
        raise ModelError(
            f"locked_joints must map joint names to numbers, e.g. {{'finger_joint': 0.0}}; got {locked_joints!r}."
        ) from None
    g = np.asarray(gravity, dtype=np.float64)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ModelError(
            f"gravity must be a finite 3-vector in the root link frame, e.g. (0, 0, -9.81); got {gravity!r}."
        )
    root_el, source = _read_xml(path_or_string)
    return _build_tree(root_el, locked), g, locked, source


def _check_payload(mass) -> float:
    try:
        m = float(mass)
    except (TypeError, ValueError):
        m = float("nan")
    if not (np.isfinite(m) and m >= 0):
        raise ModelError(f"payload must be a mass >= 0 kg; got {mass!r}.")
    return m


def _system_from_urdf(
    path_or_string,
    locked_joints,
    gravity,
    name,
    extra_params=None,
    *,
    damping=False,
    payload=(None, None, (0, 0, 0)),
    link_parameters=None,
) -> MechanicalSystem:
    """`from_urdf`, with ``extra_params`` added to the system's ``params``; ``payload = (mass, link, offset)``."""
    if not isinstance(damping, (bool, np.bool_)):
        raise ModelError(f"damping must be True (D = diag of the URDF joint damping) or False; got {damping!r}.")
    tree, g, locked, source = _parse(path_or_string, locked_joints, gravity)
    payload_mass, payload_link, payload_offset = payload
    payload_at, theta = None, None
    if payload_mass is not None:
        body, r, payload_link = _payload_frame(tree, payload_link, payload_offset)
        payload_at, theta = (body, r), {"payload": _check_payload(payload_mass)}
    elif payload_link is not None:
        raise ModelError(f"payload_link={payload_link!r} was given without a payload mass; give payload=MASS (kg).")
    given = link_parameters_of(tree, link_parameters)
    links = {k: v for k, v in given.items() if not k.endswith(".damping")}
    damped = {k: v for k, v in given.items() if k.endswith(".damping")}  # theta: payload, inertials, dampings
    if given:
        theta = {**(theta or {}), **links, **damped}
    M, U, _, kinetic_terms = _jitted_functions(tree, g, payload_at, tuple(links), parametric=bool(theta))
    n = len(tree.joint_names)
    lower, upper = np.array(tree.lower, dtype=float), np.array(tree.upper, dtype=float)
    lo = np.where(np.isfinite(lower), lower, np.where(np.isfinite(upper), upper - 2 * np.pi, -np.pi))
    hi = np.where(np.isfinite(upper), upper, lo + 2 * np.pi)
    rng = np.random.default_rng(0)
    q_check = np.vstack([0.5 * (lo + hi), lo + (hi - lo) * rng.uniform(size=(8, n))])
    assert tree.friction is not None  # _build_tree always fills it
    params = dict(
        joint_names=list(tree.joint_names),
        joint_types=list(tree.joint_types),
        q_lower=[float(v) for v in tree.lower],
        q_upper=[float(v) for v in tree.upper],
        effort_limits=[float(v) for v in tree.effort],
        velocity_limits=[float(v) for v in tree.velocity],
        joint_damping=[float(v) for v in tree.damping],
        joint_friction=[float(v) for v in tree.friction],
        damping_in_model=bool(damping or damped),
        link_masses=dict(tree.link_masses),
        body_masses=[float(v) for v in tree.mass],
        total_moving_mass=float(tree.mass.sum()),
        gravity=[float(v) for v in g],
        locked_joints=dict(locked),
        urdf=source,
    )
    params.update(extra_params or {})
    assumptions = [
        f"rigid-body model from URDF {tree.robot_name!r}: fixed base, ideal joints, inertial parameters as given "
        "in the URDF (no motor rotor inertia/armature, no Coulomb joint friction)",
        (
            "joint viscous damping from the URDF <dynamics damping> as D = diag(damping)"
            if damping
            else "no joint damping (D = 0; the URDF <dynamics damping> is not used)"
        ),
    ]
    if locked:
        assumptions.append("joints locked (treated as rigid): " + ", ".join(f"{k} = {v:g}" for k, v in locked.items()))
    if theta is not None:  # the assumptions are format templates of the parameters
        assumptions = [a.replace("{", "{{").replace("}", "}}") for a in assumptions]
    if given:
        assumptions.append(
            "link inertial and joint damping parameters that are model parameters (the URDF's values "
            "replaced): " + ", ".join(f"{k} = {{{k}:g}}" for k in given)
        )
    if payload_at is not None:
        off = [float(v) for v in payload_offset]
        assumptions.append(
            "payload: a point mass of {payload:g} kg at " + f"{off} m in the frame of link {payload_link!r} "
            "(no rotational inertia of its own)"
        )
        params.update(payload_link=payload_link, payload_offset=off)
    D = None
    if damped:  # D = diag(d): the named joints' parameters, the others the URDF's damping (with damping=True) or 0
        d = np.asarray(tree.damping, dtype=np.float64) if damping else np.zeros(n)
        first = len(theta or {}) - len(damped)
        D = ParametricDamping(
            d, [(list(tree.joint_names).index(k[: -len(".damping")]), first + i) for i, k in enumerate(damped)]
        )
    elif damping:
        d = np.asarray(tree.damping, dtype=np.float64)
        D = _ConstantDamping(d)
    return MechanicalSystem(
        M,
        U,
        n,
        D=D,
        name=name or tree.robot_name,
        params=params,
        assumptions=tuple(assumptions),
        q_check=q_check,
        kinetic_terms=kinetic_terms,
        theta=theta,
    )


class _ConstantDamping:
    """``D(q, p) = diag(d)``, hashable by value (one compilation per damping vector)."""

    def __init__(self, d):
        self.d = tuple(float(v) for v in d)

    def __call__(self, q, p, theta=None):
        return jnp.diag(jnp.asarray(self.d, dtype=jnp.result_type(q, p, float)))

    def __eq__(self, other):
        return isinstance(other, _ConstantDamping) and other.d == self.d

    def __hash__(self):
        return hash(("_ConstantDamping", self.d))


def urdf_dynamics(path_or_string, *, locked_joints=None, gravity=(0.0, 0.0, -9.81)):
    """The rigid-body algorithms of a URDF tree as jitted JAX functions (for checks and custom fields).

    Parameters
    ----------
    path_or_string, locked_joints, gravity
        As in `from_urdf`.

    Returns
    -------
    dict
        ``M(q)`` (CRBA), ``U(q)``, ``rnea(q, qd, qdd)`` (inverse dynamics
        ``M qdd + C(q, qd) qd + grad U``), ``aba(q, qd, tau)`` (forward dynamics
        ``M^-1 (tau - C qd - grad U)`` by CRBA and Cholesky), ``coriolis(q, qd)``
        (the Christoffel Coriolis matrix ``C`` with ``C qd`` the Coriolis vector and
        ``Mdot - 2 C`` skew, as Pinocchio's ``computeCoriolisMatrix``),
        ``kinetic_terms(q, qd)`` (see `MechanicalSystem.kinetic_terms`).
    """
    tree, g, _, _ = _parse(path_or_string, locked_joints, gravity)
    M, U, rnea, kt = _jitted_functions(tree, g)

    @jax.jit
    def aba(q, qd, tau):
        L = jnp.linalg.cholesky(M(q))
        return jax.scipy.linalg.cho_solve((L, True), tau - rnea(q, qd, jnp.zeros_like(qd)))

    @jax.jit
    def coriolis(q, qd):
        # c(q, qd) = C qd is quadratic in qd with Christoffel symbols symmetric in the velocity indices,
        # so d c / d qd = 2 C
        return 0.5 * jax.jacfwd(lambda v: rnea(q, v, jnp.zeros_like(v), with_gravity=False))(qd)

    return dict(M=M, U=U, rnea=rnea, aba=aba, coriolis=coriolis, kinetic_terms=kt)
