"""Export to python-control (`control.nlsys`), for users of that library.

Two exports, both with named signals and jitted JAX functions behind numpy
callbacks:

* a `MechanicalSystem` (14) as an open-loop input/output system: states
  ``(q, p)``, inputs ``u`` (m), outputs the passive output ``y = G^T M^-1 p``
  (python-control's own controllers and interconnections can then close the
  loop);
* a `ClosedLoop` as an autonomous system whose state follows the plant (14)
  under its control law (the algebraic loop of ``K_D`` solved exactly, as in
  `pbctune.simulate`) or the target form (16); outputs the state and the
  control ``u``.

python-control is an optional extra: ``pip install pbctune[control]``.
"""

from __future__ import annotations

import jax
import numpy as np

from .._errors import PbcError
from .._loop._closed_loop import ClosedLoop
from .._loop._system import MechanicalSystem

__all__ = ["to_control"]


def _control_module():
    try:
        import control
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            "to_control needs python-control: pip install 'pbctune[control]' (or pip install control)."
        ) from exc
    return control


def to_control(obj, *, field="plant", name=None):
    """Export a mechanical system or a closed loop to python-control as a `control.NonlinearIOSystem`.

    Parameters
    ----------
    obj : MechanicalSystem or ClosedLoop
        A `MechanicalSystem` (14) becomes an open-loop system with inputs
        ``u[0..m-1]``, states ``q[i]``, ``p[i]`` and outputs ``y[0..m-1]``, the
        passive output ``G^T M^-1(q) p``. A `ClosedLoop` becomes an autonomous
        system (no inputs) with the same states and outputs ``q[i]``, ``p[i]``
        followed by the control ``u[j]``.
    field : {"plant", "target"}
        For a `ClosedLoop`: integrate the plant (14) under the control law
        (default) or the target form ``F_d grad H_d`` (16); by Proposition 2
        they agree.
    name : str, optional
        System name (default: the model's name, with ``"-closed-loop"`` for a
        `ClosedLoop`).

    Returns
    -------
    control.NonlinearIOSystem
        Its ``params`` dict holds ``x_star``, the equilibrium ``(q*, 0)`` for a
        `ClosedLoop`.

    Raises
    ------
    PbcError
        ``obj`` is neither a `MechanicalSystem` nor a `ClosedLoop`.
    ImportError
        python-control is not installed.

    See Also
    --------
    simulate : pbctune's own batched simulation (diffrax).

    Examples
    --------
    >>> import control, numpy as np
    >>> from pbctune import pid_pbc, to_control
    >>> from pbctune.models import pera
    >>> cl = pid_pbc(pera(), kp=[5, 15, 20], ki=[200, 250, 350], q_star=[-1.8, 1.57, 0.78])
    >>> sys = to_control(cl)
    >>> resp = control.input_output_response(sys, np.linspace(0, 1, 11), 0, X0=np.zeros(6))  # doctest: +SKIP
    """
    control = _control_module()
    if isinstance(obj, ClosedLoop):
        return _closed_loop(control, obj, field, name)
    if isinstance(obj, MechanicalSystem):
        return _plant(control, obj, name)
    raise PbcError(
        f"to_control exports a MechanicalSystem or a ClosedLoop; got {type(obj).__name__}. "
        "Build one with pbctune.MechanicalSystem(...) or pbctune.pid_pbc / ida_pbc."
    )


def _state_names(n):
    return [f"q[{i}]" for i in range(n)] + [f"p[{i}]" for i in range(n)]


def _plant(control, system, name):
    n, m = system.n, system.m

    @jax.jit
    def f(x, u):
        q, p = x[:n], x[n:]
        qd, pd = system.dynamics(q, p, u)
        return jax.numpy.concatenate([qd, pd])

    @jax.jit
    def h(x):
        return system.y(x[:n], x[n:])

    def updfcn(t, x, u, params):
        return np.asarray(f(np.asarray(x, dtype=np.float64), np.atleast_1d(np.asarray(u, dtype=np.float64))))

    def outfcn(t, x, u, params):
        return np.asarray(h(np.asarray(x, dtype=np.float64)))

    return control.nlsys(
        updfcn,
        outfcn,
        inputs=[f"u[{j}]" for j in range(m)],
        outputs=[f"y[{j}]" for j in range(m)],
        states=_state_names(n),
        name=name or getattr(system, "name", "system"),
    )


def _closed_loop(control, cl, field, name):
    from .._simulate._field import closed_loop_field

    fn = closed_loop_field(cl, field)
    n, m = cl.n, cl.system.m
    f = jax.jit(lambda x: fn(x))
    out = jax.jit(lambda x: jax.numpy.concatenate([x, fn.parts(x)[1]]))

    def updfcn(t, x, u, params):
        return np.asarray(f(np.asarray(x, dtype=np.float64)))

    def outfcn(t, x, u, params):
        return np.asarray(out(np.asarray(x, dtype=np.float64)))

    base = getattr(cl.system, "name", "system")
    return control.nlsys(
        updfcn,
        outfcn,
        inputs=0,
        outputs=_state_names(n) + [f"u[{j}]" for j in range(m)],
        states=_state_names(n),
        name=name or f"{base}-closed-loop",
        params={"x_star": np.asarray(cl.x_star)},
    )
