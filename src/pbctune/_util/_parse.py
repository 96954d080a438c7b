"""Parsing of numbers, vectors, gains and ranges given as text (command line) or sequences (API).

Every function here either returns finite numbers of the documented shape or raises a
`PbcError` subclass whose message names the input (``what``), the value given and the remedy.
"""

from __future__ import annotations

import json
import math
from typing import Any, Sequence, Union, overload

import numpy as np

from .._errors import GainError, InputError

__all__ = [
    "parse_range",
    "parse_vector",
    "parse_gain",
    "parse_number",
    "parse_positive",
    "parse_count",
    "parse_seed",
]


def _short(text: Any) -> str:
    r = repr(text)
    return r if len(r) <= 120 else r[:117] + "..."


def _to_float(v: Any, what: str, text: Any) -> float:
    """One number of a list: bool and non-numbers are refused (``float(True)`` would pass silently)."""
    if isinstance(v, (bool, np.bool_)) or v is None:
        raise InputError(f"{what}: expected numbers, got {v!r} in {_short(text)}.")
    try:
        return float(v)
    except (TypeError, ValueError):
        raise InputError(f"{what}: expected numbers, got {v!r} in {_short(text)}.") from None


def parse_number(text: Any, what: str) -> float:
    """One finite number (text or number)."""
    if isinstance(text, (bool, np.bool_)) or text is None:
        raise InputError(f"{what}: expected a number, got {text!r}.")
    try:
        v = float(str(text).strip()) if isinstance(text, str) else float(text)
    except (TypeError, ValueError):
        raise InputError(f"{what}: expected a number, got {_short(text)}.") from None
    if not math.isfinite(v):
        raise InputError(f"{what}: expected a finite number, got {_short(text)}.")
    return v


def parse_positive(text: Any, what: str, *, unit: str = "") -> float:
    """One finite number > 0."""
    v = parse_number(text, what)
    if not v > 0:
        u = f" {unit}" if unit else ""
        raise InputError(f"{what}: expected a positive number{u}, got {_short(text)}; give a value > 0.")
    return v


def parse_count(text: Any, what: str, *, minimum: int = 1) -> int:
    """A whole number >= ``minimum`` (``"4096"``, ``4096``; not ``4096.5``, ``True`` or ``"1e3"``)."""
    if isinstance(text, (bool, np.bool_)) or text is None:
        raise InputError(f"{what}: expected a whole number >= {minimum}, got {text!r}.")
    if isinstance(text, (int, np.integer)):
        v = int(text)
    else:
        try:
            f = float(str(text).strip())
        except (TypeError, ValueError):
            raise InputError(f"{what}: expected a whole number >= {minimum}, got {_short(text)}.") from None
        if not (math.isfinite(f) and f == int(f)):
            raise InputError(f"{what}: expected a whole number >= {minimum}, got {_short(text)}.")
        v = int(f)
    if v < minimum:
        raise InputError(f"{what}: expected a whole number >= {minimum}, got {_short(text)}; give at least {minimum}.")
    return v


def parse_seed(text: Any, what: str = "--seed") -> int:
    """A random seed: a whole number >= 0."""
    return parse_count(text, what, minimum=0)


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
        raise InputError(f"{what}: expected lo:hi (e.g. 0.5:40), got {_short(text)}.")
    try:
        if any(isinstance(v, (bool, np.bool_)) for v in parts):
            raise ValueError
        lo, hi = float(parts[0]), float(parts[1])
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: expected two numbers lo:hi (e.g. 0.5:40), got {_short(text)}.") from exc
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise InputError(f"{what}: the range must be finite, got {_short(text)}.")
    if positive and not (0 < lo < hi):
        raise InputError(
            f"{what}: need 0 < lo < hi for this gain (gains must stay positive), got {_short(text)}; e.g. 0.5:40."
        )
    if not lo < hi:
        raise InputError(f"{what}: need lo < hi, got {_short(text)}.")
    return lo, hi


def _first_string(value: Any) -> Any:
    """The first string inside a parsed JSON value (lists nested to any depth), or None."""
    if isinstance(value, str):
        return value
    if isinstance(value, list):
        for v in value:
            found = _first_string(v)
            if found is not None:
                return found
    return None


def _load_list(t: str, what: str, expected: str, error: type) -> Any:
    """``t`` as JSON (when it starts with ``[``) or as a comma list of numbers."""
    if t.startswith("["):
        try:
            value = json.loads(t)
        except ValueError:
            raise error(f"{what}: {_short(t)} is not valid JSON; expected {expected}.") from None
        text = _first_string(value)
        if text is not None:  # JSON strings are text, not numbers ("[\"1\"]" is a typo or a quoting accident)
            raise error(f"{what}: expected numbers, got the string {text!r} in {_short(t)}; expected {expected}.")
        return value
    parts = [s.strip() for s in t.split(",")]
    if any(not s for s in parts):
        raise error(f"{what}: empty entry in {_short(t)}; expected {expected}.")
    return parts


@overload
def parse_vector(text: None, n: int, what: str) -> None: ...
@overload
def parse_vector(text: Union[str, float, Sequence[Any], np.ndarray], n: int, what: str) -> list[float]: ...
def parse_vector(text, n, what):
    """``"1,2,3"`` or a JSON list -> list of ``n`` finite floats (None passes through)."""
    if text is None:
        return None
    expected = f"{n} comma-separated numbers (one per joint)"
    if isinstance(text, (list, tuple, np.ndarray)):
        raw = list(np.ravel(np.asarray(text, dtype=object)))
    elif isinstance(text, (int, float, np.number)) and not isinstance(text, bool):
        raw = [text]
    else:
        raw = _load_list(str(text).strip(), what, expected, InputError)
        if not isinstance(raw, list) or any(isinstance(v, list) for v in raw):
            raise InputError(f"{what}: expected {expected}, got {_short(text)}.")
    vals = [_to_float(v, what, text) for v in raw]
    if len(vals) != n:
        raise InputError(f"{what}: expected {n} numbers (one per joint), got {len(vals)}: {_short(text)}.")
    if not np.all(np.isfinite(vals)):
        raise InputError(f"{what}: NaN or inf in {_short(text)}; give finite numbers.")
    return vals


def parse_gain(text, n, what):
    """A gain from the command line: ``"5,15,20"`` (diagonal) or JSON ``[[...], ...]`` (symmetric matrix).

    One number stands for the same value on every diagonal entry. The values must be finite;
    definiteness and symmetry are checked by the controller (`pbctune.pid_pbc`).
    """
    if text is None:
        return None
    expected = f"a comma list of {n} numbers (diagonal gain) or a JSON {n}x{n} matrix"
    if isinstance(text, (list, tuple, np.ndarray)):
        raw = text
    elif isinstance(text, (int, float, np.number)) and not isinstance(text, bool):
        raw = [text]
    else:
        raw = _load_list(str(text).strip(), what, expected, GainError)
    try:
        obj = np.asarray(raw, dtype=object)
    except ValueError:
        raise GainError(f"{what}: rows of different lengths in {_short(text)}; expected {expected}.") from None
    if any(isinstance(v, (list, tuple)) for v in obj.ravel()):
        raise GainError(
            f"{what}: rows of different lengths (or nested too deep) in {_short(text)}; expected {expected}."
        )
    if obj.ndim not in (1, 2) or obj.size == 0:
        raise GainError(f"{what}: expected {expected}, got {_short(text)}.")
    try:
        arr = np.array([_to_float(v, what, text) for v in obj.ravel()], dtype=float).reshape(obj.shape)
    except InputError as exc:
        raise GainError(f"{exc} Expected {expected}.") from None
    if not np.all(np.isfinite(arr)):
        raise GainError(f"{what}: NaN or inf in {_short(text)}; give finite gains.")
    if arr.ndim == 1:
        if len(arr) == 1 and n > 1:
            arr = np.full(n, arr[0])
        if len(arr) != n:
            raise GainError(f"{what}: expected {n} diagonal entries, got {len(arr)}: {_short(text)}.")
        return np.diag(arr)
    if arr.shape != (n, n):
        raise GainError(f"{what}: expected an {n}x{n} matrix, got shape {arr.shape}.")
    return arr
