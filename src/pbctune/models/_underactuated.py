r"""Underactuated benchmark models with their classical IDA-PBC designs.

Both models and both designs are from

    R. Ortega, M. W. Spong, F. Gomez-Estern, G. Blankenstein, "Stabilization of a
    class of underactuated mechanical systems via interconnection and damping
    assignment", IEEE Trans. Automatic Control 47(8), 1218-1233, 2002
    (reference [16] of the paper),

extended here with optional constant natural damping ``D`` (viscous friction).

Natural damping
---------------
With a constant (or state-dependent) natural damping ``D``, the exact matching
condition ``G_perp X = 0`` (``X`` the bracket of the law (19), see
`pbctune.IDAPBC.matching`) gains the term ``2 G_perp D M^-1 p`` in the kinetic
PDE. Its part linear in ``p`` vanishes iff

.. math::
    G^\perp (J_0 - \bar D)\, M_d^{-1} = -G^\perp D M^{-1}
    \iff G^\perp (J_0 - \bar D) = -G^\perp D M^{-1} M_d,

with ``J_0`` skew and ``Dbar`` symmetric positive semidefinite. For ``n = 2``,
``m = 1`` (both models) write ``g = G_perp`` (a row), ``S = [[0, 1], [-1, 0]]``
and ``W = g D M^-1 M_d``. Since ``g J_0 g^T = 0`` for every skew ``J_0``, every
solution has ``g Dbar g^T = g D M^-1 M_d g^T``: the closed-loop damping in the
unactuated direction is *fixed* by the natural damping and the chosen ``M_d``.
pbctune uses the solution

.. math::
    \bar D = c\,\frac{g^\top g}{|g|^2},\quad c = \frac{W g^\top}{|g|^2},\qquad
    J_0 = j_0 S,\quad j_0 = -\frac{W (gS)^\top}{|g|^2},

(``gS`` is orthogonal to ``g``, so ``J_0`` absorbs the rest). ``Dbar`` is
positive semidefinite iff ``c >= 0``; condition (38),
``G_perp Dbar G_perp^T > 0``, holds iff ``c > 0``. When ``c < 0`` the design
does not admit that damping and a `~pbctune.MatchingError` explains why. (The
freedom left, ``Dbar + e G G^T`` with ``e >= 0``, only duplicates ``K_v``.)
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._errors import MatchingError, ModelError
from .._loop._ida import ida_pbc
from .._loop._system import MechanicalSystem
from ._parameters import model_parameters

__all__ = [
    "inertia_wheel_pendulum",
    "iwp_ida_pbc",
    "ball_and_beam",
    "ball_and_beam_ida_pbc",
    "IWP_DEFAULTS",
    "IWP_DESIGN_DEFAULTS",
    "BALL_AND_BEAM_DEFAULTS",
    "BALL_AND_BEAM_DESIGN_DEFAULTS",
]

#: Inertia-wheel pendulum parameters of Ortega et al. (2002): I1 (pendulum with
#: wheel) and I2 (wheel) in kg m^2, m3 = m g l in N m.
IWP_DEFAULTS = {"I1": 0.0455, "I2": 0.00425, "m3": 0.183 * 9.81}

#: Default IDA-PBC design of `iwp_ida_pbc` (a1 > 0, a1 a3 > a2^2, a1 + a2 < 0).
IWP_DESIGN_DEFAULTS = {"a1": 0.1, "a2": -0.12, "a3": 0.16, "kp": 0.01, "kv": 1.4}

#: Normalized ball-and-beam parameters (see `ball_and_beam`).
BALL_AND_BEAM_DEFAULTS = {"L": 1.0, "g": 9.81}

#: Default IDA-PBC design of `ball_and_beam_ida_pbc`.
BALL_AND_BEAM_DESIGN_DEFAULTS = {"K": 1.0, "kp": 1.0, "kv": 1.0}

_S = np.array([[0.0, 1.0], [-1.0, 0.0]])


# --------------------------------------------------------------------- helpers
def _damping_matrix(damping, n=2):
    """``damping`` (None, length-n diagonal or n x n PSD matrix) -> numpy matrix or None."""
    if damping is None:
        return None
    D = np.asarray(damping, dtype=np.float64)
    if D.ndim == 1 and D.shape == (n,):
        D = np.diag(D)
    if D.shape != (n, n):
        raise ModelError(
            f"damping must be a length-{n} diagonal (viscous friction per joint) or an {n}x{n} "
            f"matrix; got shape {D.shape}."
        )
    if not np.all(np.isfinite(D)):
        raise ModelError("damping contains NaN or inf.")
    if not np.allclose(D, D.T, rtol=0, atol=1e-12 * max(1.0, np.abs(D).max())):
        raise ModelError(f"the natural damping must be symmetric; got {D.tolist()}.")
    D = 0.5 * (D + D.T)
    lam = np.linalg.eigvalsh(D).min()
    if lam < -1e-12 * max(1.0, np.abs(D).max()):
        raise ModelError(
            f"the natural damping must be positive semidefinite (friction dissipates energy); "
            f"its smallest eigenvalue is {lam:.3g}."
        )
    return D


def _require(system, name, keys):
    if not isinstance(system, MechanicalSystem) or system.name != name or not all(k in system.params for k in keys):
        raise ModelError(
            f"this design needs the model built by pbctune.models.{name}(...) (it reads its parameters "
            f"{list(keys)}); got {getattr(system, 'name', type(system).__name__)!r}."
        )


def _constant_damping(system):
    """The system's natural damping as a constant numpy matrix (zero if none); error if not constant."""
    n = system.n
    D0 = np.asarray(system.D(jnp.zeros(n), jnp.zeros(n)))
    rng = np.random.default_rng(1)
    for _ in range(4):
        q, p = rng.uniform(-1, 1, size=(2, n))
        if not np.allclose(np.asarray(system.D(jnp.asarray(q), jnp.asarray(p))), D0, rtol=1e-12, atol=1e-14):
            raise ModelError("this design supports constant natural damping only; the system's D(q, p) varies.")
    return D0


def _damping_match(system, Md):
    """``(J0, Dbar, c)`` solving ``G_perp (J0 - Dbar) = -G_perp D M^-1 M_d`` (module docstring), n = 2, m = 1."""
    g = system.G_perp[0]
    gS = g @ jnp.asarray(_S)
    nrm2 = g @ g
    P = jnp.outer(g, g) / nrm2

    def W(q, p):
        return g @ system.D(q, p) @ system.Minv(q) @ Md(q)

    def c(q, p):
        return (W(q, p) @ g) / nrm2

    def J0(q, p):
        return -(W(q, p) @ gS) / nrm2 * jnp.asarray(_S)

    def Dbar(q, p):
        return c(q, p) * P

    return J0, Dbar, c


# --------------------------------------------------------- inertia-wheel pendulum
def inertia_wheel_pendulum(I1=None, I2=None, m3=None, damping=None) -> MechanicalSystem:
    r"""Inertia-wheel pendulum of Ortega et al. (2002), upright at ``q = 0``.

    ``q1`` is the pendulum angle from the upright, ``q2`` the wheel angle; the
    motor between pendulum and wheel applies ``+u`` to the wheel and ``-u`` to
    the pendulum.

    .. math::
        M = \operatorname{diag}(I_1, I_2),\quad U(q) = m_3(\cos q_1 - 1),\quad
        G = \begin{bmatrix} -1 \\ 1 \end{bmatrix}.

    ``U`` has its maximum at the upright ``q1 = 0``, an assignable equilibrium
    (``G_perp grad U(0) = 0``; here ``G_perp`` is ``(1, 1)/sqrt 2`` up to sign).

    Parameters
    ----------
    I1 : float, optional
        Inertia of the pendulum (with the wheel) about the pivot, default 0.0455 kg m^2.
    I2 : float, optional
        Inertia of the wheel, default 0.00425 kg m^2.
    m3 : float, optional
        ``m g l`` of the pendulum, default 0.183 * 9.81 N m.
    damping : array_like, optional
        Constant natural damping ``D``: length 2 (viscous friction ``b1`` at the
        pendulum pivot, ``b2`` at the wheel bearing) or a 2x2 positive
        semidefinite matrix. Default none. Note that `iwp_ida_pbc` admits pivot
        friction only together with enough wheel friction (see there).

    Returns
    -------
    MechanicalSystem

    Raises
    ------
    ModelError
        Non-positive inertias, or an invalid damping.
    """
    rules = {"I1": (">0", "kg m^2"), "I2": (">0", "kg m^2"), "m3": ("finite", "N m")}
    P = model_parameters("inertia_wheel_pendulum", IWP_DEFAULTS, dict(I1=I1, I2=I2, m3=m3), rules)
    I1_, I2_, m3_ = P["I1"], P["I2"], P["m3"]
    if not (I1_ > 0 and I2_ > 0 and np.isfinite(I1_ + I2_)):
        raise ModelError(f"the inertias must be positive and finite; got I1 = {I1_}, I2 = {I2_}.")
    if not np.isfinite(m3_):
        raise ModelError(f"m3 must be finite; got {m3_}.")
    Mc = jnp.diag(jnp.array([I1_, I2_]))

    def M(q):
        return Mc + 0.0 * q[0]

    def U(q):
        return m3_ * (jnp.cos(q[0]) - 1.0)

    Dm = _damping_matrix(damping)
    D = None
    if Dm is not None:
        Dj = jnp.asarray(Dm)
        D = lambda q, p: Dj  # noqa: E731
        P["damping"] = Dm.tolist()
    return MechanicalSystem(M, U, 2, D=D, G=np.array([[-1.0], [1.0]]), name="inertia_wheel_pendulum", params=P)


def _iwp_design(system, a1, a2, a3, kp):
    """``(M_d constant, M_d(q), U_d(q))`` of the inertia-wheel design; the parameters may be JAX tracers.

    Shared by `iwp_ida_pbc` (which validates concrete parameters first) and
    the tuning module (which differentiates and batches over them).
    """
    I1, I2, m3 = (float(system.params[k]) for k in ("I1", "I2", "m3"))
    gamma = -I1 * (a2 + a3) / (I2 * (a1 + a2))
    kc = I1 * m3 / (a1 + a2)
    Mdc = jnp.stack([jnp.stack([a1, a2]), jnp.stack([a2, a3])]).astype(jnp.float64)

    def Md(q):
        return Mdc + 0.0 * q[0]

    def Ud(q):
        # cos q1 - 1 = -2 sin^2(q1/2): no cancellation near the equilibrium (ERRATA E5)
        return kc * (-2.0 * jnp.sin(0.5 * q[0]) ** 2) + 0.5 * kp * (q[1] + gamma * q[0]) ** 2

    return Mdc, Md, Ud


def _bb_design(system, K, kp):
    """``(M_d(q), U_d(q), J_2(q, p))`` of the ball-and-beam design; ``K``, ``kp`` may be JAX tracers."""
    L, g = float(system.params["L"]), float(system.params["g"])
    r2 = np.sqrt(2.0)

    def Md(q):
        m = L**2 + q[0] ** 2
        s = jnp.sqrt(m)
        return K * jnp.array([[r2 * s, m], [m, r2 * m * s]])

    def Ud(q):
        z = q[1] - jnp.arcsinh(q[0] / L) / r2
        return (g / K) * 2.0 * jnp.sin(0.5 * q[1]) ** 2 + 0.5 * kp * z**2

    def J2(q, p):
        s = jnp.sqrt(L**2 + q[0] ** 2)
        return K * q[0] * (p[0] - r2 * p[1] / s) * jnp.asarray(_S)

    return Md, Ud, J2


def iwp_ida_pbc(system, a1=None, a2=None, a3=None, kp=None, kv=None, *, check=True, **check_kw):
    r"""IDA-PBC of Ortega et al. (2002) for the inertia-wheel pendulum, at ``q* = 0``.

    Constant desired inertia and the solution of the potential PDE (18):

    .. math::
        M_d = \begin{bmatrix} a_1 & a_2\\ a_2 & a_3\end{bmatrix},\quad
        U_d(q) = \frac{I_1 m_3}{a_1 + a_2}(\cos q_1 - 1) + \frac{k_p}{2}(q_2 + \gamma q_1)^2,\quad
        \gamma = -\frac{I_1 (a_2 + a_3)}{I_2 (a_1 + a_2)}.

    ``G_perp (grad U - M_d M^-1 grad U_d) = 0`` holds identically: with
    ``G_perp ∝ (1, 1)``, the ``cos`` term cancels ``-m3 sin q1`` and ``gamma``
    makes ``(q2 + gamma q1)`` a function the PDE does not see. ``U_d(0) = 0``,
    and ``grad^2 U_d(0) = [[I1 m3/|a1+a2| + kp gamma^2, kp gamma], [kp gamma, kp]]``
    has determinant ``kp I1 m3 / |a1 + a2| > 0``: a strict minimum iff
    ``a1 + a2 < 0`` and ``kp > 0``. ``M_d > 0`` iff ``a1 > 0`` and
    ``a1 a3 > a2^2`` (then ``a2 + a3 > 0`` and ``gamma > 0``).

    The kinetic PDE: ``M``, ``M_d`` constant, so without natural damping it
    holds with ``J = Dbar = 0``. With a constant natural damping ``D`` it reads
    ``G_perp (J - Dbar) = -G_perp D M^-1 M_d`` and is solved by the constant
    ``J = j0 [[0, 1], [-1, 0]]``, ``Dbar = c g^T g / |g|^2`` of the module
    docstring, with, for ``D = diag(b1, b2)``,

    .. math::
        c = \tfrac12\Big(\frac{b_1 (a_1 + a_2)}{I_1} + \frac{b_2 (a_2 + a_3)}{I_2}\Big).

    **Pivot friction alone is not admissible**: ``a1 + a2 < 0`` is forced by the
    potential shaping, so ``b1 > 0`` lowers ``c``; the design needs
    ``b2 (a2 + a3)/I2 >= b1 |a1 + a2|/I1`` (enough wheel friction), else
    ``Dbar`` would be indefinite and `~pbctune.MatchingError` is raised.
    Wheel friction alone (``b2 > 0``) gives ``c > 0``, i.e. (38), and
    ``D_d = Dbar + G K_v G^T > 0``.

    Parameters
    ----------
    system : MechanicalSystem
        Made by `inertia_wheel_pendulum` (``I1, I2, m3`` and the damping are read from it).
    a1, a2, a3 : float, optional
        Entries of ``M_d``; defaults 0.1, -0.12, 0.16 (see `IWP_DESIGN_DEFAULTS`;
        with the default model, ``kp`` and ``kv`` they give a locally exponentially
        stable closed loop even without natural damping, true local rate about
        1.47 1/s, fastest mode about 14 rad/s).
    kp : float, optional
        Potential gain, default 0.01.
    kv : float, optional
        Damping injection ``K_v``, default 1.4.
    check : bool
        Passed to `pbctune.ida_pbc` (verifies the matching PDEs at random states).
    **check_kw
        Further keywords for `pbctune.ida_pbc` (``tol``, ``n_check``, ``check_radius``, ``seed``).

    Returns
    -------
    ClosedLoop

    Raises
    ------
    GainError
        ``a1 <= 0``, ``a1 a3 <= a2^2``, ``a1 + a2 >= 0`` or ``kp <= 0`` (``K_v`` is checked by `ida_pbc`).
    MatchingError
        The natural damping would need an indefinite ``Dbar`` (``c < 0``).
    """
    from .._errors import GainError

    _require(system, "inertia_wheel_pendulum", ("I1", "I2", "m3"))
    d = dict(IWP_DESIGN_DEFAULTS)
    for k, v in dict(a1=a1, a2=a2, a3=a3, kp=kp, kv=kv).items():
        if v is not None:
            d[k] = v
    a1_, a2_, a3_, kp_ = (float(d[k]) for k in ("a1", "a2", "a3", "kp"))
    if not (a1_ > 0 and a1_ * a3_ > a2_**2):
        raise GainError(
            f"M_d = [[a1, a2], [a2, a3]] must be positive definite (a1 > 0, a1 a3 > a2^2); got "
            f"a1 = {a1_}, a2 = {a2_}, a3 = {a3_}."
        )
    if not a1_ + a2_ < 0:
        raise GainError(
            f"a1 + a2 must be negative (else U_d has a saddle at the upright q = 0); got "
            f"a1 + a2 = {a1_ + a2_}. Choose a2 < -a1."
        )
    if not kp_ > 0:
        raise GainError(f"kp must be positive (U_d needs a strict minimum at q = 0); got {kp_}.")
    I1_, I2_ = (float(system.params[k]) for k in ("I1", "I2"))
    Mdc, Md, Ud = _iwp_design(system, a1_, a2_, a3_, kp_)
    J = Dbar = None
    if system.D_fn is not None:
        D0 = _constant_damping(system)
        g = np.asarray(system.G_perp[0])
        c0 = float(g @ D0 @ np.diag([1 / I1_, 1 / I2_]) @ np.asarray(Mdc) @ g / (g @ g))
        if c0 < -1e-12 * max(1.0, np.abs(D0).max() / min(I1_, I2_) * np.abs(np.asarray(Mdc)).max()):
            raise MatchingError(
                f"the natural damping D = {D0.tolist()} is not admissible for this design: the kinetic matching PDE "
                f"forces G_perp Dbar G_perp^T = G_perp D M^-1 M_d G_perp^T = {c0:.3g} < 0, so Dbar cannot be "
                "positive semidefinite. For D = diag(b1, b2) this value is (b1 (a1+a2)/I1 + b2 (a2+a3)/I2)/2, and "
                "a1 + a2 < 0 is forced by the potential shaping: friction at the pendulum pivot (b1) must be "
                "outweighed by wheel friction, b2 (a2+a3)/I2 >= b1 |a1+a2|/I1. Change a1, a2, a3 or the model."
            )
        J, Dbar, _ = _damping_match(system, Md)
    return ida_pbc(system, Md, Ud, jnp.zeros(2), d["kv"], J=J, Dbar=Dbar, check=check, **check_kw)


# ------------------------------------------------------------------ ball and beam
def ball_and_beam(L=None, g=None, damping=None) -> MechanicalSystem:
    r"""Ball and beam in the normalized form of Ortega et al. (2002).

    ``q1 = r`` is the ball position along the beam (from the pivot), ``q2`` the
    beam angle; the torque acts on the beam.

    .. math::
        M(q) = \operatorname{diag}(1, L^2 + q_1^2),\quad U(q) = g\, q_1 \sin q_2,\quad
        G = \begin{bmatrix} 0 \\ 1 \end{bmatrix}.

    Normalization: the physical Lagrangian
    ``(m_b/2) rdot^2 + ((J_b + m_b r^2)/2) qdot_2^2 - m_b g r sin q_2`` divided by
    the ball mass ``m_b``, with the ball's own rotational inertia neglected (a
    point mass) and ``L^2 := J_b / m_b`` (the beam's moment of inertia about the
    pivot per unit ball mass; Ortega et al. call ``L`` the length of the beam). The
    input is the beam torque divided by ``m_b``. The upright ``q = 0`` is an
    assignable equilibrium, unstable in open loop.

    Parameters
    ----------
    L : float, optional
        Length parameter in m, default 1.
    g : float, optional
        Gravity, default 9.81.
    damping : array_like, optional
        Constant natural damping ``D`` (already divided by ``m_b``): length 2
        (viscous friction ``b1`` of the ball along the beam, ``b2`` at the beam
        pivot) or a 2x2 positive semidefinite matrix. Default none.

    Returns
    -------
    MechanicalSystem
    """
    rules = {"L": (">0", "m"), "g": ("finite", "m/s^2")}
    P = model_parameters("ball_and_beam", BALL_AND_BEAM_DEFAULTS, dict(L=L, g=g), rules)
    L_, g_ = P["L"], P["g"]
    if not (L_ > 0 and np.isfinite(L_)):
        raise ModelError(f"L must be positive and finite; got {L_}.")
    if not np.isfinite(g_):
        raise ModelError(f"g must be finite; got {g_}.")

    def M(q):
        z = 0.0 * q[0]
        return jnp.array([[1.0 + z, z], [z, L_**2 + q[0] ** 2]])

    def U(q):
        return g_ * q[0] * jnp.sin(q[1])

    Dm = _damping_matrix(damping)
    D = None
    if Dm is not None:
        Dj = jnp.asarray(Dm)
        D = lambda q, p: Dj  # noqa: E731
        P["damping"] = Dm.tolist()
    return MechanicalSystem(M, U, 2, D=D, G=np.array([[0.0], [1.0]]), name="ball_and_beam", params=P)


def ball_and_beam_ida_pbc(system, K=None, kp=None, kv=None, *, check=True, **check_kw):
    r"""IDA-PBC of Ortega et al. (2002) for the ball and beam, at ``q* = 0``.

    With ``m(q1) := L^2 + q1^2``:

    .. math::
        M_d(q_1) = K\begin{bmatrix} \sqrt2\, m^{1/2} & m \\ m & \sqrt2\, m^{3/2}\end{bmatrix},\quad
        U_d(q) = \frac{g}{K}(1 - \cos q_2) + \frac{k_p}{2}\Big(q_2 - \frac{1}{\sqrt2}
                 \operatorname{arcsinh}\frac{q_1}{L}\Big)^2,

        J = \big(j_2(q, p) + j_0(q)\big)\begin{bmatrix} 0 & 1\\ -1 & 0\end{bmatrix},\quad
        j_2 = K q_1\Big(p_1 - \frac{\sqrt2\, p_2}{m^{1/2}}\Big).

    ``det M_d = K^2 m^2 > 0`` for ``K > 0``. Potential PDE:
    ``g sin q2 = a1 dU_d/dq1 + (a2/m) dU_d/dq2`` holds identically, the
    ``arcsinh`` term being a function the PDE does not see. Kinetic PDE (no
    damping), coefficients of ``p1^2, p1 p2, p2^2`` with ``N = M_d^-1``:
    ``a1 n1' = 2 alpha1 n2``, ``a1 n2' = alpha1 n3 + alpha2 n2``,
    ``a1 n3' = 2 alpha2 n3 - 2 q1/m^2`` for ``j2 = alpha1 p1 + alpha2 p2``; with
    this ``M_d`` the first and last give ``alpha1 = K q1``,
    ``alpha2 = -sqrt2 K q1 / m^{1/2}`` and the middle one then holds. (This
    ``M_d``, ``U_d`` and ``J`` are re-derived here from the structure of the
    published design; given ``M_d``, ``j2`` is unique.)
    ``grad^2 U_d(0) = [[kp/(2L^2), -kp/(sqrt2 L)], [-kp/(sqrt2 L), g/K + kp]]``
    has determinant ``kp g /(2 L^2 K) > 0``.

    With a constant natural damping ``D = [[d11, d12], [d12, d22]]``,
    ``G_perp = (1, 0)`` and the module docstring's solution gives
    ``Dbar = c(q1) e1 e1^T``, ``c = d11 a1 + d12 a2/m = K (sqrt2 d11 m^{1/2} + d12)``
    and ``j0 = -(d11 a2 + d12 a3/m) = -K (d11 m + sqrt2 d12 m^{1/2})``. ``Dbar >= 0``
    for all ``q1`` iff ``sqrt2 L d11 + d12 >= 0`` (always true for diagonal
    ``D``); ball friction ``d11 > 0`` gives (38). Beam-pivot friction ``d22``
    acts on the actuated coordinate only and is cancelled by the law (19).

    Parameters
    ----------
    system : MechanicalSystem
        Made by `ball_and_beam` (``L``, ``g`` and the damping are read from it).
    K : float, optional
        Scale of ``M_d`` (> 0), default 1.
    kp : float, optional
        Potential gain (> 0), default 1.
    kv : float, optional
        Damping injection ``K_v``, default 1.
    check : bool
        Passed to `pbctune.ida_pbc`.
    **check_kw
        Further keywords for `pbctune.ida_pbc`.

    Returns
    -------
    ClosedLoop

    Raises
    ------
    GainError
        ``K <= 0`` or ``kp <= 0``.
    MatchingError
        The natural damping would need an indefinite ``Dbar`` (``sqrt2 L d11 + d12 < 0``).
    """
    from .._errors import GainError

    _require(system, "ball_and_beam", ("L", "g"))
    d = dict(BALL_AND_BEAM_DESIGN_DEFAULTS)
    for k, v in dict(K=K, kp=kp, kv=kv).items():
        if v is not None:
            d[k] = v
    K_, kp_ = float(d["K"]), float(d["kp"])
    if not K_ > 0:
        raise GainError(f"K must be positive (M_d > 0 and a minimum of U_d at q = 0); got {K_}.")
    if not kp_ > 0:
        raise GainError(f"kp must be positive (U_d needs a strict minimum at q = 0); got {kp_}.")
    L_ = float(system.params["L"])
    r2 = np.sqrt(2.0)
    Md, Ud, J2 = _bb_design(system, K_, kp_)
    J, Dbar = J2, None
    if system.D_fn is not None:
        D0 = _constant_damping(system)
        cmin = K_ * (r2 * D0[0, 0] * L_ + D0[0, 1])
        if cmin < -1e-12 * K_ * max(1.0, np.abs(D0).max()) * max(1.0, L_):
            raise MatchingError(
                f"the natural damping D = {D0.tolist()} is not admissible for this design: the kinetic matching PDE "
                f"forces G_perp Dbar G_perp^T = K (sqrt2 d11 sqrt(L^2+q1^2) + d12), which is {cmin:.3g} < 0 at q1 = 0, "
                "so Dbar cannot be positive semidefinite. It needs sqrt2 L d11 + d12 >= 0 (e.g. any diagonal D)."
            )
        J0, Dbar, _ = _damping_match(system, Md)
        J = lambda q, p: J2(q, p) + J0(q, p)  # noqa: E731
    return ida_pbc(system, Md, Ud, jnp.zeros(2), d["kv"], J=J, Dbar=Dbar, check=check, **check_kw)
