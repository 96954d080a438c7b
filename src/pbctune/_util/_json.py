"""Plain-JSON conversion shared by every result object (numpy and JAX values, NaN -> null)."""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

__all__ = ["jsonable", "finite_or_none", "write_json"]


def finite_or_none(v):
    """``float(v)``, or None where ``v`` is None, NaN or infinite (JSON has no NaN)."""
    if v is None:
        return None
    v = float(v)
    return v if np.isfinite(v) else None


def jsonable(obj) -> Any:
    """Recursively turn dicts, sequences, arrays and numpy scalars into plain JSON values."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (np.ndarray, jax.Array)):
        return jsonable(np.asarray(obj).tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (np.floating, float)):
        return finite_or_none(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def write_json(path, obj) -> str:
    """Write ``jsonable(obj)`` to ``path`` as indented JSON, atomically (temporary file, then `os.replace`)."""
    from ._io import atomic_write_json

    return atomic_write_json(path, jsonable(obj))
