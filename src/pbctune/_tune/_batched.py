"""Batched, compiled Jacobians and control laws over many gain vectors (fixed-size buckets)."""

from __future__ import annotations

import jax

from .._util._program_cache import cached_jit


@cached_jit
def _jac_batch(build, args, thetas):
    # one compiled program per (builder, structure, batch size): the gains are traced
    return jax.vmap(lambda th: build(args, th).jacobian())(thetas)


@cached_jit
def _djac(build, args, theta):
    # dA/dtheta, shape (2n, 2n, p), by forward-mode autodiff through the closed loop
    return jax.jacfwd(lambda th: build(args, th).jacobian())(theta)


@cached_jit
def _control_batch(build, args, theta, X):
    cl = build(args, theta)
    return jax.vmap(cl.control)(X)


@cached_jit
def _dcontrol(build, args, theta, X):
    return jax.jacfwd(lambda th: jax.vmap(build(args, th).control)(X))(theta)


_BUCKETS = (64,)  # one compiled program per structure (a compile costs 10-20 s on PERA; 64 Jacobians ~1 ms)
