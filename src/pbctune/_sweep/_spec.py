"""The quantities a sweep varies: ``kp2=1:20:8``, ``q2=1.0,1.5``, ``I3=0.004:0.008:3``, and poses from a file.

A varied quantity is one of

* a gain entry of PID-PBC, named as in `pbctune.gain_space` (``kp1..kpm``,
  ``ki1..kim``, ``kd1..kdm``, off-diagonal ``kp12``; ``kp``, ``ki``, ``kd`` when ``m = 1``);
* an equilibrium coordinate ``q1..qn`` (``q`` when ``n = 1``);
* a keyword of the model builder (``I1``, ``I2``, ``I3``, ``m2``, ``dc2``, ``g`` for PERA).

Each `Vary` holds either the values of a grid axis (Cartesian product) or the
bounds of a quasi-random sample.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from .._errors import InputError

__all__ = ["Vary", "parse_vary", "read_poses", "EXAMPLES"]

#: What the error messages show as valid specifications.
EXAMPLES = "kp2=1:20:8 (8 points from 1 to 20), kp2=1,5,10 (a list), I3=0.004:0.008 (bounds, with --sample)"


@dataclass(frozen=True)
class Vary:
    """One varied quantity.

    Attributes
    ----------
    name : str
        As the user wrote it (``"kp2"``, ``"q2"``, ``"I3"``); the dimension's and the CSV column's name.
    kind : {"gain", "q", "param"}
    index : int or str
        Position in the gain vector (``"gain"``), 0-based coordinate (``"q"``) or builder keyword (``"param"``).
    values : ndarray or None
        Grid values (Cartesian product).
    bounds : tuple of float or None
        ``(lo, hi)`` of a quasi-random sample.
    """

    name: str
    kind: str
    index: Any
    values: Optional[np.ndarray] = None
    bounds: Optional[tuple] = None

    def describe(self) -> dict:
        """Plain-JSON description (for the dataset's attributes and the plan)."""
        d: dict[str, Any] = {"name": self.name, "kind": self.kind}
        if self.values is not None:
            d["values"] = [float(v) for v in self.values]
        if self.bounds is not None:
            d["bounds"] = [float(b) for b in self.bounds]
        return d


def _names(gain_names: Sequence[str], n: int, m: int, params: Sequence[str]) -> dict:
    """``{lower-case alias: (canonical name, kind, index)}`` of every quantity a sweep may vary."""
    out = {}
    for i, g in enumerate(gain_names):
        out[g.lower()] = (g, "gain", i)
    if m == 1:
        for k in ("kp", "ki", "kd"):
            out[k] = (k, "gain", list(gain_names).index(k + "1"))
    for i in range(n):
        out[f"q{i + 1}"] = (f"q{i + 1}", "q", i)
    if n == 1:
        out["q"] = ("q", "q", 0)
    for p in params:
        out.setdefault(p.lower(), (p, "param", p))
    return out


def describe_parameters(params) -> str:
    """The parameter names, a URDF's link parameters ``LINK.KIND`` summarized by link, ``JOINT.damping`` by joint."""
    plain = [p for p in params if "." not in p]
    links = list(dict.fromkeys(p.rpartition(".")[0] for p in params if "." in p and not p.endswith(".damping")))
    joints = [p.rpartition(".")[0] for p in params if p.endswith(".damping")]
    out = plain[:]
    if links:
        out.append(
            "LINK.KIND (KIND: mass, com_x, com_y, com_z, ixx, iyy, izz, ixy, ixz, iyz) for LINK one of "
            + ", ".join(links)
        )
    if joints:
        out.append("JOINT.damping for JOINT one of " + ", ".join(joints))
    return ", ".join(out)


def _valid_list(gain_names, n, params) -> str:
    g = ", ".join(gain_names[: min(len(gain_names), 6)]) + (", ..." if len(gain_names) > 6 else "")
    p = describe_parameters(params) if params else "none for this model"
    q = "q (or q1)" if n == 1 else f"q1..q{n}"
    return f"gain entries ({g}), equilibrium coordinates {q}, model parameters ({p})"


def _numbers(text: str, what: str) -> list:
    try:
        vals = [float(v) for v in text.split(",") if v.strip() != ""]
    except ValueError as exc:
        raise InputError(f"{what}: expected numbers, got {text!r}. Valid forms: {EXAMPLES}.") from exc
    if not vals:
        raise InputError(f"{what}: no values given. Valid forms: {EXAMPLES}.")
    if not np.all(np.isfinite(vals)):
        raise InputError(f"{what}: NaN or inf in {text!r}; give finite values.")
    return vals


def _parse_values(name: str, text: str, sample: bool, what: str):
    """``(values, bounds)`` of one specification's right-hand side."""
    text = text.strip()
    if ":" in text:
        parts = text.split(":")
        if len(parts) not in (2, 3):
            raise InputError(f"{what}: expected lo:hi:count or lo:hi, got {text!r}. Valid forms: {EXAMPLES}.")
        lo, hi = _numbers(parts[0], what)[0], _numbers(parts[1], what)[0]
        if not lo < hi:
            raise InputError(f"{what}: need lo < hi, got {text!r}; e.g. {name}=1:20:8.")
        if sample:
            if len(parts) == 3:
                raise InputError(
                    f"{what}: a quasi-random sample draws its own points: give bounds {name}={parts[0]}:{parts[1]} "
                    "without a count (the sample size is --sample N)."
                )
            return None, (lo, hi)
        if len(parts) == 2:
            raise InputError(
                f"{what}: a grid needs a count, e.g. {name}={parts[0]}:{parts[1]}:8; bounds alone ({text!r}) "
                "are for a quasi-random sample (--sample N)."
            )
        try:
            k = int(parts[2])
        except ValueError as exc:
            raise InputError(f"{what}: the count must be an integer >= 1, got {parts[2]!r}.") from exc
        if k < 1 or str(k) != parts[2].strip():
            raise InputError(f"{what}: the count must be an integer >= 1, got {parts[2]!r}.")
        return np.linspace(lo, hi, k), None
    vals = _numbers(text, what)
    if sample:
        raise InputError(
            f"{what}: a quasi-random sample needs bounds lo:hi (e.g. {name}=1:20), not a list of values; "
            "drop --sample for a grid over the list."
        )
    if len(set(vals)) != len(vals):
        raise InputError(f"{what}: repeated values in {text!r}; each grid value must appear once.")
    return np.asarray(vals, dtype=np.float64), None


def _split(spec) -> tuple:
    """``"kp2=1:20:8"`` -> ``("kp2", "1:20:8")``; ``("kp2", values)`` pairs pass through."""
    if isinstance(spec, str):
        if "=" not in spec:
            raise InputError(f"--vary {spec!r}: expected NAME=VALUES, e.g. kp2=1:20:8. Valid forms: {EXAMPLES}.")
        name, rhs = spec.split("=", 1)
        return name.strip(), rhs
    return spec


def parse_vary(
    specs: Mapping[str, Any] | Sequence,
    *,
    gain_names: Sequence[str],
    n: int,
    m: int,
    params: Sequence[str],
    sample: bool,
) -> list[Vary]:
    """The varied quantities of a sweep, checked against the model.

    Parameters
    ----------
    specs : mapping or sequence
        ``{"kp2": values or (lo, hi) or "1:20:8"}``, or strings ``"kp2=1:20:8"``.
    gain_names : sequence of str
        Names of the gain vector (`pbctune.GainSpace.names`).
    n, m : int
        Degrees of freedom and inputs of the model.
    params : sequence of str
        Keywords of the model builder that may vary.
    sample : bool
        Quasi-random sample (specifications give bounds) instead of a grid (values).

    Returns
    -------
    list of Vary

    Raises
    ------
    InputError
        A malformed specification, an unknown or repeated name, an empty,
        unordered or non-finite range; the message lists the valid names and forms.
    """
    items = list(specs.items()) if isinstance(specs, Mapping) else [_split(s) for s in specs]
    table = _names(gain_names, n, m, params)
    out, seen = [], {}
    for name, rhs in items:
        what = f"--vary {name}={rhs}" if isinstance(rhs, str) else f"vary[{name!r}]"
        key = str(name).strip().lower()
        if key not in table:
            raise InputError(
                f"{what}: unknown quantity {name!r}. A sweep varies {_valid_list(list(gain_names), n, params)}."
            )
        canon, kind, index = table[key]
        if (kind, index) in seen:
            raise InputError(f"{what}: {canon} is already varied (as {seen[(kind, index)]!r}); vary it once.")
        seen[(kind, index)] = str(name)
        if isinstance(rhs, str):
            values, bounds = _parse_values(canon, rhs, sample, what)
        else:
            values, bounds = _from_python(canon, rhs, sample, what)
        out.append(Vary(str(name).strip(), kind, index, values, bounds))
    return out


def _from_python(name, rhs, sample, what):
    arr = np.asarray(rhs, dtype=np.float64).ravel()
    if sample:
        if arr.shape != (2,) or not arr[0] < arr[1] or not np.all(np.isfinite(arr)):
            raise InputError(f"{what}: a quasi-random sample needs finite bounds (lo, hi) with lo < hi; got {rhs!r}.")
        return None, (float(arr[0]), float(arr[1]))
    if arr.size == 0 or not np.all(np.isfinite(arr)):
        raise InputError(f"{what}: give one or more finite values; got {rhs!r}.")
    if len(np.unique(arr)) != arr.size:
        raise InputError(f"{what}: repeated values in {rhs!r}; each grid value must appear once.")
    return arr, None


def read_poses(poses, n: int) -> np.ndarray:
    """Equilibria ``(k, n)`` from an array or a file (``.npy``, ``.json`` list of lists, or CSV/whitespace text).

    A text file may start with one header line (e.g. ``q1,q2,q3``); ``#`` starts a comment.

    Raises
    ------
    InputError
        Unreadable file, wrong number of columns, no rows, NaN or inf.
    """
    what = "poses"
    if isinstance(poses, (str, os.PathLike)):
        path = os.fspath(poses)
        what = f"poses file {path!r}"
        if not os.path.isfile(path):
            raise InputError(f"{what} does not exist; give a .csv, .txt, .json or .npy file of {n} joint values a row.")
        try:
            arr = _load_poses(path)
        except (OSError, ValueError) as exc:
            raise InputError(f"{what} could not be read ({exc}); expected rows of {n} numbers.") from exc
    else:
        arr = np.asarray(poses, dtype=np.float64)
    arr = np.atleast_2d(arr)
    if arr.ndim != 2 or arr.shape[1] != n or arr.shape[0] == 0:
        raise InputError(f"{what}: expected rows of {n} joint values (one pose a row), got shape {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{what}: NaN or inf among the poses (row {int(np.argmax(~np.isfinite(arr).all(1)))}).")
    return arr


def _load_poses(path: str) -> np.ndarray:
    import json

    if path.endswith(".npy"):
        return np.load(path, allow_pickle=False).astype(np.float64)
    if path.endswith(".json"):
        with open(path) as f:
            return np.asarray(json.load(f), dtype=np.float64)
    rows = []
    with open(path) as f:
        for line in f:
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            cells = [c for c in line.replace(",", " ").replace(";", " ").split()]
            try:
                rows.append([float(c) for c in cells])
            except ValueError:
                if rows:
                    raise ValueError(f"not a number in row {len(rows) + 1}: {line!r}") from None
                continue  # a header line
    return np.asarray(rows, dtype=np.float64)
