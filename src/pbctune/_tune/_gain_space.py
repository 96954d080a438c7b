"""Gain spaces (Section 4): named scalar gains of a family of closed loops and the map from gains to closed loops."""

from __future__ import annotations

from typing import TYPE_CHECKING, Optional

import jax.numpy as jnp
import numpy as np

from .._errors import GainError, InputError
from .._util._batch import bucket_of, chunks
from ._batched import _BUCKETS, _control_batch, _dcontrol, _djac, _jac_batch
from ._builders import (
    _bb_concrete,
    _bb_valid,
    _build_bb,
    _build_iwp,
    _build_kv,
    _build_pid,
    _iwp_concrete,
    _iwp_valid,
    _kv_concrete,
    _kv_valid,
    _pid_concrete,
    _pid_layout,
    _pid_mats,
    _pid_valid,
    _recover_bb,
    _recover_iwp,
)

if TYPE_CHECKING:
    from .._loop._closed_loop import ClosedLoop

__all__ = ["GUIDELINE", "DEFAULT_BOUNDS", "GainSpace", "gain_space"]


#: The direction in which Section 4 (and its use in Section 5) says each kind of gain moves the rate:
#: ``+1`` raising the gain raises the rate, ``-1`` lowers it, ``0`` no direction stated.
GUIDELINE = {
    "ki": (
        +1,
        "K_I sets beta_max = max{1, lambda_max(G K_I G^T)} and Section 4 states that 'the rate of "
        "convergence increases as beta_max increases' (Section 5: S1 faster than S2)",
    ),
    "kp": (
        +1,
        "K_P adds damping (D_d of (24)) and so raises mu; Section 5: the rate is 'directly proportional to "
        "mu(q, p), in this case K_P' (S1 faster than S3)",
    ),
    "kd": (
        0,
        "Section 4 relates K_D to ||T_d^-T|| of (39) but states no sign (M_d of (24) shrinks as K_D grows, "
        "while ||A|| sits in the denominator of (13))",
    ),
    "kv": (+1, "K_v is the damping injection of (19)-(20): it raises D_d and so mu"),
    "potential": (
        +1,
        "the potential gain raises grad^2 U_d and so beta_max := max{1, lambda_max(grad^2 U)} (Section 4, IDA-PBC)",
    ),
    "shape": (0, "this parameter shapes M_d and U_d together; Section 4 states no direction"),
    "offdiag": (0, "Section 4 states nothing about off-diagonal gain entries"),
}


#: Default bounds of the gain entries (diagonal entries, or eigenvalues of full matrices) in synthesis.
DEFAULT_BOUNDS = {
    "kp": (0.0, 1e3),
    "ki": (1e-6, 1e4),
    "kd": (0.0, 1e2),
    "kv": (1e-6, 1e3),
    "potential": (1e-6, 1e3),
    "shape": (-1e3, 1e3),
}


class GainSpace:
    """Named scalar gains of a family of closed loops, and the map from gains to closed loops.

    Build one with `gain_space`. The gain vector holds every parameter
    (`names`); rate maps, sensitivities and synthesis vary a subset of it.

    Attributes
    ----------
    kind : {"pid", "ida"}
    system : MechanicalSystem
    names : tuple of str
        All parameters, e.g. ``("kp1", "kp2", "kp3", "kp12", ...)`` for PID-PBC.
    base : ndarray
        The values of the design point the space was built from.
    kinds : tuple of str
        For each parameter: ``"kp"``, ``"ki"``, ``"kd"``, ``"kv"``, ``"potential"``,
        ``"shape"`` (the keys of `GUIDELINE`); off-diagonal entries are ``"offdiag"``.
    diagonal : tuple of str
        The parameters varied by default (diagonal gain entries, IDA gains).
    description : str
    """

    # set by `gain_space` after construction (PID-PBC: G and the Hessian term; IDA-PBC: the design loop)
    _G: np.ndarray
    _H: np.ndarray
    _base_cl: ClosedLoop
    _base_shaping: np.ndarray

    def __init__(
        self,
        kind,
        system,
        names,
        base,
        kinds,
        diagonal,
        build,
        args,
        concrete,
        valid,
        description,
        *,
        q_star=None,
        gravity_compensation=False,
        layout=None,
        signed=None,
        matrix_of=None,
    ):
        self.kind = kind
        self.system = system
        self.names = tuple(names)
        self.base = np.asarray(base, dtype=np.float64)
        self.kinds = tuple(kinds)
        self.diagonal = tuple(diagonal)
        self._build = build
        self._args = args
        self._concrete = concrete
        self._valid = valid
        self.description = description
        self.q_star = None if q_star is None else np.asarray(q_star, dtype=np.float64)
        self.gravity_compensation = bool(gravity_compensation)
        self.layout = layout
        self.signed = tuple(signed) if signed is not None else tuple(k in ("offdiag", "shape") for k in self.kinds)
        self.matrix_of = tuple(matrix_of) if matrix_of is not None else self.kinds

    # ---------------------------------------------------------------- names
    def __repr__(self):
        return f"GainSpace({self.description}; {len(self.names)} parameters)"

    def index(self, name) -> int:
        """Position of a named gain in the gain vector.

        Raises
        ------
        GainError
            Unknown name (the message lists the valid ones).
        """
        key = str(name).strip().lower()
        low = [n.lower() for n in self.names]
        if key in low:
            return low.index(key)
        if self.kind == "pid" and self.system.m == 1 and key in ("kp", "ki", "kd"):
            return low.index(key + "1")
        if self.kind == "pid":
            m = self.system.m
            hint = f"diagonal entries kp1..kp{m}, ki1..ki{m}, kd1..kd{m} (1-based joint index)" + (
                f", off-diagonal entries such as {self.names[m]}" if m > 1 else ""
            )
            raise GainError(
                f"unknown gain {name!r} for the {self.system.name} model (m = {m} inputs): valid names are {hint}."
            )
        raise GainError(f"unknown gain {name!r} for this {self.description}: valid names are {list(self.names)}.")

    def kind_of(self, name) -> str:
        """The kind of a gain (a key of `GUIDELINE`)."""
        return self.kinds[self.index(name)]

    def guideline(self, name):
        """``(sign, reason)`` of the paper's guideline for a gain (see `GUIDELINE`)."""
        return GUIDELINE[self.kind_of(name)]

    def is_signed(self, name) -> bool:
        """Whether the parameter may be negative (off-diagonal entries, shape parameters)."""
        return self.signed[self.index(name)]

    def at(self, theta=None, **named) -> "GainSpace":
        """A copy of this space whose design point (`base`) is ``theta`` (with named overrides)."""
        new = GainSpace.__new__(GainSpace)
        new.__dict__.update(self.__dict__)
        th = self.base if theta is None else np.asarray(theta, dtype=np.float64)
        new.base = np.array(th, dtype=np.float64)
        if named:
            new.base = new.theta(**named)
        return new

    def theta(self, values=None, **named) -> np.ndarray:
        """The gain vector: `base` with entries replaced by ``values`` (dict) and keyword arguments."""
        th = self.base.copy()
        for k, v in {**(values or {}), **named}.items():
            th[self.index(k)] = float(v)
        return th

    def values(self, theta=None) -> dict:
        """``{name: value}`` of a gain vector (default `base`)."""
        th = self.base if theta is None else np.asarray(theta)
        return {n: float(v) for n, v in zip(self.names, th)}

    def matrices(self, theta=None) -> dict:
        """The gain matrices of a gain vector: ``{"kp", "ki", "kd"}`` (PID) or ``{"kv", ...}`` (IDA)."""
        th = self.base if theta is None else np.asarray(theta, dtype=float)
        if self.kind == "pid":
            KP, KI, KD = (np.asarray(a) for a in _pid_mats(self.layout, self.system.m, jnp.asarray(th)))
            return {"kp": KP, "ki": KI, "kd": KD}
        out = {}
        for n, k, v in zip(self.names, self.kinds, th):
            out[n] = float(v)
        if self.layout is not None and self._build is _build_kv:
            m = self.system.m
            K = np.zeros((m, m))
            for t, (i, j) in enumerate(self.layout):
                K[i, j] = K[j, i] = th[t]
            out = {"kv": K}
        return out

    # ---------------------------------------------------------------- closed loops
    def check(self, theta) -> Optional[str]:
        """Why a gain vector is not admissible (None if it is): definiteness, (23), design constraints."""
        return self._valid(self, np.asarray(theta, dtype=float))

    def closed_loop(self, theta=None, **named):
        """The closed loop of a gain vector, built by the public constructor with all its checks.

        Raises
        ------
        GainError, MatchingError
            The gains are not admissible.
        """
        th = self.theta(**named) if theta is None else np.asarray(theta, dtype=float)
        why = self.check(th)
        if why is not None:
            raise GainError(f"inadmissible gains {self._fmt(th)}: {why}")
        return self._concrete(self, th)

    def _fmt(self, th):
        return "{" + ", ".join(f"{n}={v:.6g}" for n, v in zip(self.names, th) if v != 0 or n in self.diagonal) + "}"

    # ---------------------------------------------------------------- linearization
    def jacobians(self, thetas) -> np.ndarray:
        """Closed-loop Jacobians at the equilibrium for a batch of gain vectors, shape (k, 2n, 2n).

        One jitted, vmapped program per structure: batches are padded to chunks of 64.
        """
        T = np.atleast_2d(np.asarray(thetas, dtype=np.float64))
        k = len(T)
        out = []
        for _, tb, keep in chunks(T, bucket_of(k, _BUCKETS)):
            out.append(np.asarray(_jac_batch(self._build, self._args, jnp.asarray(tb)))[:keep])
        return np.concatenate(out, axis=0)

    def jacobian_derivative(self, theta) -> np.ndarray:
        """``dA/dtheta`` at a gain vector, shape (2n, 2n, p) (forward-mode autodiff)."""
        return np.asarray(_djac(self._build, self._args, jnp.asarray(theta, dtype=jnp.float64)))

    def rates(self, thetas) -> np.ndarray:
        """True local rates ``-max Re lambda`` for a batch of gain vectors (NaN where inadmissible)."""
        T = np.atleast_2d(np.asarray(thetas, dtype=np.float64))
        ok = np.array([self.check(t) is None for t in T])
        r = np.full(len(T), np.nan)
        if ok.any():
            lam = np.linalg.eigvals(self.jacobians(T[ok]))
            r[ok] = -lam.real.max(axis=1)
        return r

    def rate(self, theta=None) -> float:
        """True local rate of one gain vector (default `base`)."""
        return float(self.rates(self.base if theta is None else theta)[0])

    def controls(self, theta, X):
        """``u(x)`` of the control law at states ``X`` (k, 2n) for one gain vector."""
        return np.asarray(
            _control_batch(
                self._build,
                self._args,
                jnp.asarray(theta, dtype=jnp.float64),
                jnp.asarray(np.atleast_2d(X), dtype=jnp.float64),
            )
        )

    def control_derivative(self, theta, X):
        """``du/dtheta`` at states ``X``: shape (k, m, p)."""
        return np.asarray(
            _dcontrol(
                self._build,
                self._args,
                jnp.asarray(theta, dtype=jnp.float64),
                jnp.asarray(np.atleast_2d(X), dtype=jnp.float64),
            )
        )


def gain_space(model, **kw) -> GainSpace:
    """The named gains of a closed loop (PID-PBC or IDA-PBC) as a `GainSpace`.

    Parameters
    ----------
    model : ClosedLoop or GainSpace
        A PID-PBC closed loop (`pbctune.pid_pbc`): all entries of ``K_P, K_I,
        K_D``. An IDA-PBC closed loop of `pbctune.models.iwp_ida_pbc` or
        `pbctune.models.ball_and_beam_ida_pbc`: ``kv``, ``kp`` and the shaping
        parameters (recovered from the closed loop and verified by rebuilding
        it). Any other IDA-PBC closed loop: the entries of ``K_v`` only.
    **kw
        Values that replace those of the design point, e.g. ``kp2=3.0``.

    Returns
    -------
    GainSpace
    """
    from .._loop._closed_loop import ClosedLoop
    from .._loop._ida import IDAPBC
    from .._loop._pid import PIDPBC

    if isinstance(model, GainSpace):
        space = model
    elif isinstance(model, ClosedLoop):
        ctrl = model.controller
        sysm = model.system
        if isinstance(ctrl, PIDPBC):
            m = sysm.m
            layout, names = _pid_layout(m)
            mats = {"kp": np.asarray(ctrl.KP), "ki": np.asarray(ctrl.KI), "kd": np.asarray(ctrl.KD)}
            base = [mats[mat][i, j] for (mat, i, j) in layout]
            kinds = [mat if i == j else "offdiag" for (mat, i, j) in layout]
            matrix_of = [mat for (mat, _, _) in layout]
            diag = [n for n, (mat, i, j) in zip(names, layout) if i == j]
            q_star = np.asarray(model.q_star)
            gc = bool(ctrl.gravity_compensation)
            space = GainSpace(
                "pid",
                sysm,
                names,
                base,
                kinds,
                diag,
                _build_pid,
                (sysm, jnp.asarray(q_star), gc, layout),
                _pid_concrete,
                _pid_valid,
                f"PID-PBC {'(35)' if gc else '(21)'} on {sysm.name}",
                q_star=q_star,
                gravity_compensation=gc,
                layout=layout,
                matrix_of=matrix_of,
            )
            space._G = np.asarray(sysm.G)
            space._H = np.zeros((sysm.n, sysm.n)) if gc else np.asarray(sysm.hess_U(jnp.asarray(q_star)))
        elif isinstance(ctrl, IDAPBC):
            th = None
            if sysm.name == "inertia_wheel_pendulum":
                th = _recover_iwp(model)
                if th is not None:
                    space = GainSpace(
                        "ida",
                        sysm,
                        ("kv", "kp", "a1", "a2", "a3"),
                        th,
                        ("kv", "potential", "shape", "shape", "shape"),
                        ("kv", "kp"),
                        _build_iwp,
                        (sysm,),
                        _iwp_concrete,
                        _iwp_valid,
                        "IDA-PBC of the inertia-wheel pendulum (Ortega et al. 2002)",
                        q_star=np.zeros(2),
                    )
            elif sysm.name == "ball_and_beam":
                th = _recover_bb(model)
                if th is not None:
                    space = GainSpace(
                        "ida",
                        sysm,
                        ("kv", "kp", "K"),
                        th,
                        ("kv", "potential", "shape"),
                        ("kv", "kp"),
                        _build_bb,
                        (sysm,),
                        _bb_concrete,
                        _bb_valid,
                        "IDA-PBC of the ball and beam (Ortega et al. 2002)",
                        q_star=np.zeros(2),
                    )
            if th is not None:
                space._base_cl = model
                space._base_shaping = np.asarray(th[1:], dtype=float)
            if th is None:
                m = sysm.m
                lay = tuple((i, i) for i in range(m)) + tuple((i, j) for i in range(m) for j in range(i + 1, m))
                names = ("kv",) if m == 1 else tuple(f"kv{i + 1}" if i == j else f"kv{i + 1}{j + 1}" for i, j in lay)
                Kv = np.asarray(ctrl.Kv)
                space = GainSpace(
                    "ida",
                    sysm,
                    names,
                    [Kv[i, j] for i, j in lay],
                    ["kv" if i == j else "offdiag" for i, j in lay],
                    [n for n, (i, j) in zip(names, lay) if i == j],
                    _build_kv,
                    (model, lay),
                    _kv_concrete,
                    _kv_valid,
                    f"IDA-PBC on {sysm.name} (K_v only)",
                    q_star=np.asarray(model.q_star),
                    layout=lay,
                )
        else:
            raise InputError(f"gain_space needs a PID-PBC or IDA-PBC closed loop; got a {type(ctrl).__name__}.")
    else:
        raise InputError(f"expected a ClosedLoop or a GainSpace; got {type(model).__name__}.")
    return space.at(**kw) if kw else space
