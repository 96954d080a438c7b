r"""Linearly implicit (Rosenbrock) integration of a batch of stiff autonomous ODEs ``x' = f(x)``.

Why a solver of our own beside diffrax's ESDIRKs: PID-PBC loops are stiff because of
``K_P M^{-1}`` and ``K_I`` with light links (PERA S1 has a mode near -3300 1/s), and an
ESDIRK such as Kvaerno4 pays a Jacobian and a factorization per implicit *stage*, plus
Newton iterations. A Rosenbrock method pays one Jacobian and one factorization per *step*
and no iterations: each stage is one linear solve with the same matrix

.. math::
    W = \frac{1}{h\gamma} I - J(x_0),\qquad
    W k_i = f\Big(x_0 + \sum_{j<i} a_{ij} k_j\Big) + \sum_{j<i} \frac{c_{ij}}{h} k_j

(the transformed form of Hairer and Wanner, *Solving ODEs II*, (IV.7.25), for autonomous
fields). On the UR5 the Jacobian costs about 12 field evaluations (measured), so this is
the saving that matters, and why the higher order pays: Rodas5 (8 stages, order 5) takes
half the steps of Rodas4 (6 stages, order 4) at rtol 1e-6 and 0.4x at 1e-8 on the UR5, for
1.5-2.4x less time on PERA, the UR5 and the Panda.

Measured and not kept: a W-method (ROS34PW2, Rang and Angermann 2005, order 3), whose order
survives a Jacobian reused over several steps. Reusing it every 4 steps halved its cost per
step on the UR5, but it needed 3x the steps of Rodas4 for a larger error, so it ended up
slower at rtol 1e-6 and 1e-8. Nor did a Jacobian in two column blocks, ``q`` and ``p`` (so that
the momentum tangents skip the kinematics): it was 10-20 % slower inside the integrator than one
``jax.jacfwd`` on the UR5.

The whole batch is integrated by one ``lax.while_loop`` (not a ``vmap`` of a
per-trajectory loop): every trajectory keeps its own time, step and saved-time pointer,
and the loop ends when every trajectory has finished or failed. Saved states come from
the method's continuous extension.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import jax
import jax.numpy as jnp

__all__ = ["RODAS4", "RODAS5", "RosenbrockTableau", "rosenbrock_solve"]

#: Integration outcomes, as in `pbctune._simulate._simulate`.
RUNNING, SUCCESS, MAX_STEPS, FAILURE = -1, 0, 1, 2


@dataclass(frozen=True)
class RosenbrockTableau:
    r"""A Rosenbrock method in the transformed form (Hairer and Wanner, *Solving ODEs II*, (IV.7.25)).

    Attributes
    ----------
    name : str
    order : int
        Order of the solution; the error estimate is of order ``order - 1``.
    gamma : float
        Diagonal coefficient.
    a, c : tuple of tuples
        ``a[i][j]``, ``c[i][j]`` for ``j < i``: stage ``i`` solves
        ``W k_i = f(x_0 + sum_j a_ij k_j) + sum_j (c_ij / h) k_j``.
    m, e : tuple
        Solution ``x_1 = x_0 + sum_j m_j k_j``; error estimate ``sum_j e_j k_j``.
    dense : tuple of tuples
        Rows ``h_1, h_2, ...`` of the method's continuous extension
        ``x(t_0 + \theta h) = (1-\theta) x_0 + \theta (x_1 + (1-\theta)(K_1 + \theta (K_2 + \theta K_3 ...)))``,
        ``K_r = sum_j h_rj k_j``.
    """

    name: str
    order: int
    gamma: float
    a: tuple[tuple[float, ...], ...]
    c: tuple[tuple[float, ...], ...]
    m: tuple[float, ...]
    e: tuple[float, ...]
    dense: tuple[tuple[float, ...], ...]

    @property
    def stages(self) -> int:
        return len(self.a)


_R4_A = (
    (),
    (1.544,),
    (0.9466785280815826, 0.2557011698983284),
    (3.314825187068521, 2.896124015972201, 0.9986419139977817),
    (1.221224509226641, 6.019134481288629, 12.53708332932087, -0.687886036105895),
    (1.221224509226641, 6.019134481288629, 12.53708332932087, -0.687886036105895, 1.0),
)

#: Rodas4: Hairer and Wanner's 6-stage, L-stable, stiffly accurate method of order 4 (embedded 3), with
#: its continuous extension of order 3 (the coefficients of their RODAS code, METH = 1).
RODAS4 = RosenbrockTableau(
    name="Rodas4",
    order=4,
    gamma=0.25,
    a=_R4_A,
    c=(
        (),
        (-5.6688,),
        (-2.430093356833875, -0.2063599157091915),
        (-0.1073529058151375, -9.594562251023355, -20.47028614809616),
        (7.496443313967647, -10.24680431464352, -33.99990352819905, 11.7089089320616),
        (8.083246795921522, -7.981132988064893, -31.52159432874371, 16.31930543123136, -6.058818238834054),
    ),
    m=(*_R4_A[5], 1.0),  # stiffly accurate: the last stage's argument plus its increment
    e=(0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
    dense=(
        (10.12623508344586, -7.487995877610167, -34.80091861555747, -7.992771707568823, 1.025137723295662, 0.0),
        (-0.6762803392801253, 6.087714651680015, 16.43084320892478, 24.76722511418386, -6.594389125716872, 0.0),
    ),
)

_R5_A6 = (-14.09640773051259, 6.925207756232704, -41.47510893210728, 2.343771018586405, 24.13215229196062)

#: Rodas5: Di Marzo's 8-stage, L-stable, stiffly accurate method of order 5 (embedded 4), with a
#: continuous extension of order 4 (Di Marzo, "Rodas5(4)", Geneva 1993; the coefficients as in
#: OrdinaryDiffEq.jl's tableau).
RODAS5 = RosenbrockTableau(
    name="Rodas5",
    order=5,
    gamma=0.19,
    a=(
        (),
        (2.0,),
        (3.040894194418781, 1.041747909077569),
        (2.576417536461461, 1.62208306077664, -0.9089668560264532),
        (2.760842080225597, 1.446624659844071, -0.3036980084553738, 0.2877498600325443),
        _R5_A6,
        (*_R5_A6, 1.0),
        (*_R5_A6, 1.0, 1.0),
    ),
    c=(
        (),
        (-10.31323885133993,),
        (-21.04823117650003, -7.234992135176716),
        (32.22751541853323, -4.943732386540191, 19.44922031041879),
        (-20.69865579590063, -8.816374604402768, 1.260436877740897, -0.7495647613787146),
        (-46.22004352711257, -17.49534862857472, -289.6389582892057, 93.60855400400906, 318.3822534212147),
        (
            34.20013733472935,
            -14.1553540271769,
            57.823356409884,
            25.83362985412365,
            1.408950972071624,
            -6.551835421242162,
        ),
        (
            42.57076742291101,
            -13.80770672017997,
            93.98938432427124,
            18.77919633714503,
            -31.5835918722337,
            -6.685968952921985,
            -5.810979938412932,
        ),
    ),
    m=(*_R5_A6, 1.0, 1.0, 1.0),
    e=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
    dense=(
        (
            27.354592673333357,
            -6.925207756232857,
            26.40037733258859,
            0.5635230501052979,
            -4.699151156849391,
            -1.6008677469422725,
            -1.5306074446748028,
            -1.3929872940716344,
        ),
        (
            44.19024239501722,
            1.3677947663381929e-13,
            202.93261852171622,
            -35.5669339789154,
            -181.91095152160645,
            3.4116351403665033,
            2.5793540257308067,
            2.2435122582734066,
        ),
        (
            -44.0988150021747,
            -5.755396159656812e-13,
            -181.26175034586677,
            56.99302194811676,
            183.21182741427398,
            -7.480257918273637,
            -5.792426076169686,
            -5.32503859794143,
        ),
    ),
)

#: Step-size controller constants (as diffrax's PIDController: safety 0.9, factors in [0.2, 10]).
_SAFETY, _FACMIN, _FACMAX = 0.9, 0.2, 10.0


def _combine(coeffs, ks):
    """``sum_j coeffs[j] * ks[j]`` over the nonzero coefficients (static)."""
    out = jnp.zeros_like(ks[0])
    for cj, kj in zip(coeffs, ks):
        if cj != 0.0:
            out = out + cj * kj
    return out


def _step(tab, f_b, J, y, f0, h):
    """One step of every row: ``(y1, err, Ks)`` for ``y`` (B, N), ``f0 = f(y)``, ``J = f'(y)``, steps ``h`` (B,)."""
    N = y.shape[1]
    W = jnp.eye(N, dtype=y.dtype)[None] / (tab.gamma * h)[:, None, None] - J
    Winv = jnp.linalg.inv(W)  # one factorization per step; the stage solves become products
    inv_h = (1.0 / h)[:, None]
    ks = []
    for i in range(tab.stages):
        rhs = f0 if i == 0 else f_b(y + _combine(tab.a[i], ks)) + inv_h * _combine(tab.c[i], ks)
        ks.append(jnp.einsum("bij,bj->bi", Winv, rhs))
    Ks = tuple(_combine(row, ks) for row in tab.dense)
    return y + _combine(tab.m, ks), _combine(tab.e, ks), Ks


def _dense(y0, y1, Ks, theta):
    """The continuous extension at ``t_0 + theta h`` (rows), in Horner form.

    ``(1-theta) y0 + theta (y1 + (1-theta)(K_1 + theta (K_2 + theta K_3 ...)))``.
    """
    th = theta[:, None]
    inner = Ks[-1]
    for K in reversed(Ks[:-1]):
        inner = K + th * inner
    return (1.0 - th) * y0 + th * (y1 + (1.0 - th) * inner)


def _rms(x):
    return jnp.sqrt(jnp.mean(x * x, axis=-1))


def _initial_step(f_b, y0, f0, rtol, atol, order, t_span):
    """Hairer, Norsett and Wanner's starting step (*Solving ODEs I*, II.4), per row."""
    scale = atol + rtol * jnp.abs(y0)
    d0, d1 = _rms(y0 / scale), _rms(f0 / scale)
    h0 = jnp.where((d0 < 1e-5) | (d1 < 1e-5), 1e-6, 0.01 * d0 / jnp.maximum(d1, 1e-300))
    h0 = jnp.minimum(h0, t_span)
    f1 = f_b(y0 + h0[:, None] * f0)
    d2 = _rms((f1 - f0) / scale) / h0
    dmax = jnp.maximum(d1, d2)
    h1 = jnp.where(
        dmax <= 1e-15, jnp.maximum(1e-6, h0 * 1e-3), jnp.power(0.01 / jnp.maximum(dmax, 1e-300), 1.0 / (order + 1))
    )
    return jnp.minimum(jnp.minimum(100.0 * h0, h1), t_span)


def rosenbrock_solve(
    f,
    x0,
    ts,
    rtol,
    atol,
    *,
    tableau=None,
    pcoeff=0.3,
    icoeff=0.3,
    dtmax=None,
    max_steps=100_000,
    dt0=None,
    jac=None,
):
    """Integrate ``x' = f(x)`` from every row of ``x0`` over the saved times ``ts`` (traceable).

    Parameters
    ----------
    f : callable
        ``x (N,) -> x' (N,)``, autonomous.
    x0 : array (B, N)
        Initial states at ``ts[0]``.
    ts : array (T,)
        Non-decreasing saved times; integration runs from ``ts[0]`` to ``ts[-1]``.
    rtol, atol : float
        Tolerances of the error estimate (RMS norm, scale ``atol + rtol max(|x_0|, |x_1|)``).
    tableau : RosenbrockTableau, optional
        Default `RODAS5`.
    pcoeff, icoeff : float
        PI step-size control with diffrax's conventions (``pcoeff=0, icoeff=1``: I control).
    dtmax, dt0 : float, optional
        Largest step; first step (default: Hairer's starting-step heuristic).
    max_steps : int
        Step budget (accepted and rejected) per trajectory.
    jac : callable, optional
        ``x -> df/dx (N, N)``; default ``jax.jacfwd(f)``.

    Returns
    -------
    ys : array (B, T, N)
        Saved states; ``inf`` after a failure.
    num_steps, num_rejected : int arrays (B,)
    code : int array (B,)
        ``SUCCESS``, ``MAX_STEPS`` or ``FAILURE`` (the step size collapsed, or the field is
        not finite).
    """
    tableau = RODAS5 if tableau is None else tableau
    f_b = cast(Callable[[jax.Array], jax.Array], jax.vmap(f))
    jac_b = cast(Callable[[jax.Array], jax.Array], jax.vmap(jax.jacfwd(f) if jac is None else jac))
    x0 = jnp.asarray(x0)
    ts = jnp.asarray(ts, dtype=x0.dtype)
    B, N = x0.shape
    T = ts.shape[0]
    t_end = ts[-1]
    k_err = float(tableau.order)
    beta1, beta2 = (pcoeff + icoeff) / k_err, -pcoeff / k_err
    rows = jnp.arange(B)

    f0 = f_b(x0)
    span = jnp.full((B,), t_end - ts[0])
    h = _initial_step(f_b, x0, f0, rtol, atol, tableau.order, span) if dt0 is None else jnp.full((B,), dt0, x0.dtype)
    if dtmax is not None:
        h = jnp.minimum(h, dtmax)
    ys = jnp.full((B, T, N), jnp.inf, x0.dtype)
    at_start = ts <= ts[0]  # the saved times equal to the start (a duplicate-padded grid may repeat it)
    ys = jnp.where(at_start[None, :, None], x0[:, None, :], ys)
    nxt = jnp.full((B,), jnp.sum(at_start), jnp.int32)
    code = jnp.where(nxt >= T, SUCCESS, RUNNING).astype(jnp.int32)
    zero_i = jnp.zeros((B,), jnp.int32)
    state = (jnp.full((B,), ts[0]), h, x0, f0, ys, nxt, zero_i, zero_i, code, jnp.ones((B,), x0.dtype))

    def save(ys, nxt, need, t, t_new, hu, y0, y1, Ks):
        """Write the continuous extension at every saved time in ``(t, t_new]`` of the accepted steps.

        ``t_new`` is ``t_end`` itself on a last step (``t + hu`` may round below it), so saved times
        repeated at the end are all written.
        """

        def body(c: tuple[jax.Array, ...]) -> tuple[jax.Array, ...]:
            ys, nxt, need = c
            idx = jnp.minimum(nxt, T - 1)
            theta = jnp.clip((ts[idx] - t) / hu, 0.0, 1.0)
            val = _dense(y0, y1, Ks, theta)
            ys = ys.at[rows, idx].set(jnp.where(need[:, None], val, ys[rows, idx]))
            nxt = nxt + need
            need = need & (nxt < T) & (ts[jnp.minimum(nxt, T - 1)] <= t_new)
            return ys, nxt, need

        ys, nxt, _ = jax.lax.while_loop(lambda c: jnp.any(c[2]), body, (ys, nxt, need))
        return ys, nxt

    def body(state: tuple[jax.Array, ...]) -> tuple[jax.Array, ...]:
        t, h, y, fy, ys, nxt, nsteps, nrej, code, prev = state
        active = code == RUNNING
        remaining = t_end - t
        last = h >= remaining
        hu = jnp.where(last, remaining, h)
        hu = jnp.where(active & (hu > 0), hu, 1.0)  # finished rows compute with a harmless step
        y1, est, Ks = _step(tableau, f_b, jac_b(y), y, fy, hu)
        err = _rms(est / (atol + rtol * jnp.maximum(jnp.abs(y), jnp.abs(y1))))
        finite = jnp.isfinite(err) & jnp.all(jnp.isfinite(y1), axis=-1)
        ok = active & finite & (err <= 1.0)
        inv = 1.0 / jnp.maximum(jnp.where(finite, err, jnp.inf), 1e-10)
        fac_ok = jnp.clip(_SAFETY * jnp.power(inv, beta1) * jnp.power(prev, beta2), _FACMIN, _FACMAX)
        fac_bad = jnp.where(finite, jnp.clip(_SAFETY * jnp.power(inv, 1.0 / k_err), _FACMIN, 1.0), _FACMIN)
        h_new = hu * jnp.where(ok, fac_ok, fac_bad)
        if dtmax is not None:
            h_new = jnp.minimum(h_new, dtmax)
        t_new = jnp.where(ok & last, t_end, t + hu)
        need = ok & (nxt < T) & (ts[jnp.minimum(nxt, T - 1)] <= t_new)
        ys, nxt = save(ys, nxt, need, t, t_new, hu, y, y1, Ks)
        t = jnp.where(ok, t_new, t)
        y = jnp.where(ok[:, None], y1, y)
        fy = jnp.where(ok[:, None], f_b(y), fy)  # the next step's first stage
        prev = jnp.where(ok, inv, prev)
        nsteps = nsteps + active
        nrej = nrej + (active & ~ok)
        h = jnp.where(active, h_new, h)
        tiny = h < 1e-14 * jnp.maximum(1.0, jnp.abs(t))
        code = jnp.where(active & ok & last, SUCCESS, code)
        code = jnp.where((code == RUNNING) & tiny, FAILURE, code)
        code = jnp.where((code == RUNNING) & (nsteps >= max_steps), MAX_STEPS, code)
        return t, h, y, fy, ys, nxt, nsteps, nrej, code, prev

    _, _, _, _, ys, _, nsteps, nrej, code, _ = jax.lax.while_loop(lambda s: jnp.any(s[8] == RUNNING), body, state)
    return ys, nsteps, nrej, code
