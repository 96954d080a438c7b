"""Parsing of numbers, vectors, gains and ranges given as text (command line) or sequences (API)."""

from __future__ import annotations

import json

import numpy as np

from .._errors import GainError, PbcError

__all__ = ["parse_range", "parse_vector", "parse_gain"]


def parse_range(text, *, positive=True, what="--range"):
    """``"lo:hi"`` -> ``(lo, hi)`` floats, with ``0 < lo < hi`` (or only ``lo < hi`` if not ``positive``).

    Raises
    ------
    PbcError
        Not two numbers separated by ``:``, not finite, or not ordered.
    """
    if isinstance(text, (tuple, list)) and len(text) == 2:
        parts = list(text)
    else:
        parts = str(text).split(":")
    if len(parts) != 2:
        raise PbcError(f"{what}: expected lo:hi (e.g. 0.5:40), got {text!r}.")
    try:
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError as exc:
        raise PbcError(f"{what}: expected two numbers lo:hi (e.g. 0.5:40), got {text!r}.") from exc
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise PbcError(f"{what}: the range must be finite, got {text!r}.")
    if positive and not (0 < lo < hi):
        raise PbcError(f"{what}: need 0 < lo < hi for this gain (gains must stay positive), got {text!r}; e.g. 0.5:40.")
    if not lo < hi:
        raise PbcError(f"{what}: need lo < hi, got {text!r}.")
    return lo, hi


def parse_vector(text, n, what):
    """``"1,2,3"`` or a JSON list -> list of ``n`` floats (None passes through)."""
    if text is None:
        return None
    if isinstance(text, (list, tuple, np.ndarray)):
        vals = [float(v) for v in np.ravel(text)]
    else:
        t = str(text).strip()
        try:
            vals = [float(v) for v in (json.loads(t) if t.startswith("[") else t.split(","))]
        except (ValueError, TypeError) as exc:
            raise PbcError(f"{what}: expected {n} comma-separated numbers, got {text!r}.") from exc
    if len(vals) != n:
        raise PbcError(f"{what}: expected {n} numbers (one per joint), got {len(vals)}: {text!r}.")
    if not np.all(np.isfinite(vals)):
        raise PbcError(f"{what}: NaN or inf in {text!r}.")
    return vals


def parse_gain(text, n, what):
    """A gain from the command line: ``"5,15,20"`` (diagonal) or JSON ``[[...], ...]`` (symmetric matrix)."""
    if text is None:
        return None
    if isinstance(text, (list, tuple, np.ndarray)):
        arr = np.asarray(text, dtype=float)
    else:
        t = str(text).strip()
        try:
            arr = np.asarray(json.loads(t) if t.startswith("[") else [float(v) for v in t.split(",")], dtype=float)
        except (ValueError, TypeError) as exc:
            raise GainError(f"{what}: expected a comma list (diagonal gain) or a JSON matrix, got {text!r}.") from exc
    if arr.ndim == 1:
        if len(arr) == 1 and n > 1:
            arr = np.full(n, arr[0])
        if len(arr) != n:
            raise GainError(f"{what}: expected {n} diagonal entries, got {len(arr)}: {text!r}.")
        return np.diag(arr)
    if arr.shape != (n, n):
        raise GainError(f"{what}: expected an {n}x{n} matrix, got shape {arr.shape}.")
    return arr
