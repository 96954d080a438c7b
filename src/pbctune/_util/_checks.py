"""Input checks shared by the modules (only on concrete values, never under tracing)."""

from __future__ import annotations

from typing import Any

import jax
import jax.core
import numpy as np

from .._errors import GainError, InputError


def is_concrete(*xs) -> bool:
    """True when none of ``xs`` is a JAX tracer (checks are skipped under jit/vmap/grad)."""
    leaves = jax.tree_util.tree_leaves(xs)
    return not any(isinstance(x, jax.core.Tracer) for x in leaves)


def rest_state(q_star, n: int):
    """The state ``(q*, 0)`` as a length-2n vector (built in numpy when ``q*`` is concrete: no op-by-op dispatch)."""
    if is_concrete(q_star):
        return jax.numpy.asarray(np.concatenate([np.asarray(q_star, dtype=np.float64), np.zeros(n)]))
    return jax.numpy.concatenate([jax.numpy.asarray(q_star), jax.numpy.zeros(n)])


def as_gain(K, m: int, name: str, *, definite: str) -> np.ndarray | jax.Array:
    """Turn a gain given as scalar, vector (diagonal) or matrix into an ``m x m`` array.

    ``definite`` is "pd" (positive definite) or "psd" (positive semidefinite).
    """
    import jax.numpy as jnp

    if not is_concrete(K):
        K = jnp.asarray(K, dtype=jnp.float64)
        if K.ndim == 0:
            return K * jnp.eye(m)
        if K.ndim == 1:
            return jnp.diag(K)
        return K
    K = _numeric_gain(K, m, name)
    if K.ndim == 0:
        K = K * np.eye(m)
    elif K.ndim == 1:
        if K.shape[0] != m:
            raise GainError(
                f"{name} has {K.shape[0]} diagonal entries but the system has m = {m} inputs; "
                f"give {m} values or an {m}x{m} matrix."
            )
        K = np.diag(K)
    if K.ndim > 2 or K.shape != (m, m):
        raise GainError(f"{name} must be {m}x{m} (or a length-{m} diagonal); got shape {K.shape}.")
    if not np.all(np.isfinite(K)):
        raise GainError(f"{name} contains NaN or inf; give finite gains.")
    if not np.allclose(K, K.T, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(K).max())):
        raise GainError(f"{name} must be symmetric; got {K.tolist()}. Use (K + K^T)/2 if that was intended.")
    K = 0.5 * (K + K.T)
    lam = np.linalg.eigvalsh(K) if m else np.zeros(0)
    tol = 1e-12 * max(1.0, np.abs(K).max())
    if definite == "pd" and m and lam.min() <= tol:
        raise GainError(
            f"{name} must be positive definite; its smallest eigenvalue is {lam.min():.3g}. "
            f"Increase the gains so that every eigenvalue is > 0."
        )
    if definite == "psd" and m and lam.min() < -tol:
        raise GainError(f"{name} must be positive semidefinite; its smallest eigenvalue is {lam.min():.3g}.")
    return K


def _numeric_gain(K, m: int, name: str) -> np.ndarray:
    """``K`` as a float array; `GainError` (naming the gain) for strings, None, booleans or ragged rows."""
    expected = f"a number, a length-{m} diagonal or an {m}x{m} matrix of numbers"
    if K is None:
        raise GainError(f"{name} is None; give {expected}.")
    try:
        obj = np.asarray(K, dtype=object)
    except ValueError:
        raise GainError(f"{name} has rows of different lengths ({K!r}); give {expected}.") from None
    bad = [v for v in obj.ravel() if isinstance(v, (str, bytes, bool, np.bool_)) or v is None]
    if bad:
        raise GainError(f"{name} must hold numbers; got {bad[0]!r} in {K!r}. Give {expected}.")
    try:
        return np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError):
        raise GainError(f"{name} must hold numbers; got {K!r}. Give {expected}.") from None


def check_flag(value, name: str) -> bool:
    """``value`` if it is a boolean (Python's or numpy's); an `InputError` otherwise.

    A string such as ``"no"`` is truthy, so taking ``bool(value)`` would switch the option on.
    """
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise InputError(f"{name} must be True or False; got {value!r}.")


def real_array(value: Any, what: str, remedy: str) -> np.ndarray:
    """``value`` as a float array; an `InputError` naming ``what`` for strings, booleans, None, complex or ragged rows.

    ``remedy`` (lower case, no final stop) ends the message. Arrays of real numbers (numpy or JAX) take a
    fast path: only lists and other objects are inspected entry by entry.
    """
    dtype = getattr(value, "dtype", None)
    if dtype is not None and np.dtype(dtype).kind in "fiu":  # floats and integers: no per-entry check needed
        return np.asarray(value, dtype=np.float64)
    try:
        obj = np.asarray(value, dtype=object)
    except ValueError:
        raise InputError(f"{what} has rows of different lengths; {remedy}.") from None
    if obj.ndim == 0 and value is None:
        raise InputError(f"{what} is None; {remedy}.")
    for v in obj.ravel():
        if isinstance(v, (list, tuple, np.ndarray)):  # numpy keeps ragged rows as objects
            raise InputError(f"{what} has rows of different lengths; {remedy}.")
        if isinstance(v, (str, bytes, bool, np.bool_, complex, np.complexfloating)) or v is None:
            raise InputError(f"{what} must hold real numbers; got {v!r}. {remedy[0].upper() + remedy[1:]}.")
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{what} must hold real numbers; {remedy}.") from None
