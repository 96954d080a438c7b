"""The configurations of a sweep (Cartesian product or quasi-random sample) and their batches.

Configurations are numbered in C order of the result's dimensions. Batches
never mix two model-parameter sets: a batch is evaluated by one compiled
program (the system's closures are static), so configurations that share a
compiled shape are grouped, then cut into batches of at most ``batch_size``.
The plan is deterministic: every execution mode evaluates the same batches.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc

from .._errors import InputError

__all__ = ["Plan", "Batch", "make_plan"]


@dataclass(frozen=True)
class Batch:
    """Configurations evaluated by one task.

    Attributes
    ----------
    id : int
    index : ndarray of int
        Flat configuration numbers.
    columns : dict
        ``{quantity name: values}`` of these configurations (poses as ``q1..qn``).
    """

    id: int
    index: np.ndarray
    columns: dict


@dataclass
class Plan:
    """All configurations of a sweep.

    Attributes
    ----------
    dims : tuple of str
        Dimensions of the result (a varied quantity, ``"pose"`` or ``"sample"``).
    shape : tuple of int
    columns : dict
        ``{name: (k,) values}`` per configuration: every varied quantity, and ``q1..qn`` of poses.
    varies : list of Vary
    poses : ndarray or None
    mode : {"grid", "sample"}
    batches : list of Batch
    """

    dims: tuple
    shape: tuple
    columns: dict
    varies: list
    poses: object
    mode: str
    batches: list

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def describe(self) -> dict:
        return {
            "mode": self.mode,
            "dims": list(self.dims),
            "shape": list(self.shape),
            "vary": [v.describe() for v in self.varies],
            "poses": None if self.poses is None else np.asarray(self.poses).tolist(),
            "batches": len(self.batches),
        }

    def digest(self, inputs: dict) -> str:
        """Hash of the plan and the inputs: a resumed sweep must match it."""
        text = json.dumps({"plan": self.describe(), "inputs": inputs}, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _pose_names(n: int) -> list:
    return [f"q{i + 1}" for i in range(n)] if n > 1 else ["q"]


def make_plan(varies: list, poses, n: int, *, sample: int | None, seed: int, batch_size: int) -> Plan:
    """Configurations and batches of a sweep.

    Parameters
    ----------
    varies : list of Vary
    poses : ndarray (k, n) or None
        Equilibria, a dimension ``"pose"`` (crossed with the grid axes).
    n : int
        Degrees of freedom (names of the pose coordinates).
    sample : int or None
        Size of a scrambled Sobol sample of the bounds of ``varies`` (None: the Cartesian product).
    seed : int
    batch_size : int

    Raises
    ------
    InputError
        Nothing varied, a sample combined with poses, or a sample size or batch size < 1.
    """
    if not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
        raise InputError(f"batch_size must be an integer >= 1; got {batch_size!r}.")
    if not varies and poses is None:
        raise InputError("a sweep needs at least one varied quantity (--vary NAME=VALUES) or a poses file (--poses).")
    if sample is not None:
        if not isinstance(sample, (int, np.integer)) or sample < 1:
            raise InputError(f"sample must be a positive integer (the number of configurations); got {sample!r}.")
        if poses is not None:
            raise InputError(
                "a quasi-random sample cannot be combined with a poses file: sample the equilibrium coordinates "
                "instead (--vary q2=lo:hi) or drop --sample for a grid over the poses."
            )
        d = len(varies)
        u = qmc.Sobol(d, scramble=True, seed=np.random.default_rng(seed)).random(int(sample))  # pyright: ignore[reportCallIssue]  # scipy's rng-transition decorator still accepts seed=
        lo = np.array([v.bounds[0] for v in varies])
        hi = np.array([v.bounds[1] for v in varies])
        pts = lo + u * (hi - lo)
        columns = {v.name: pts[:, i].copy() for i, v in enumerate(varies)}
        dims, shape = ("sample",), (int(sample),)
    else:
        axes = [v.values for v in varies]
        dims = tuple(v.name for v in varies)
        if poses is not None:
            if any(v.kind == "q" for v in varies):
                raise InputError(
                    "poses give the whole equilibrium: do not also vary an equilibrium coordinate "
                    f"({', '.join(v.name for v in varies if v.kind == 'q')}) with --vary."
                )
            poses = np.asarray(poses, dtype=np.float64)
            axes = [np.arange(len(poses), dtype=np.float64)] + axes
            dims = ("pose",) + dims
        grids = np.meshgrid(*axes, indexing="ij") if axes else []
        shape = tuple(len(a) for a in axes)
        columns = {}
        for name, g in zip(dims, grids):
            columns[name] = g.ravel().copy()
        if poses is not None:
            ip = columns.pop("pose").astype(int)
            columns["pose"] = ip
            for j, q in enumerate(_pose_names(n)):
                columns[q] = poses[ip, j]
    varies = list(varies)
    batches = _batches(columns, [v.name for v in varies if v.kind == "param"], batch_size)
    return Plan(dims, shape, columns, varies, poses, "sample" if sample is not None else "grid", batches)


def _batches(columns: dict, param_names: list, batch_size: int) -> list:
    """Batches grouped by model parameters (a stable sort), each at most ``batch_size``."""
    k = len(next(iter(columns.values())))
    order = np.arange(k)
    if param_names:
        keys = [columns[p] for p in reversed(param_names)]
        order = np.lexsort(keys)
        group = np.stack([columns[p][order] for p in param_names], axis=1)
        cuts = np.nonzero(np.any(group[1:] != group[:-1], axis=1))[0] + 1
        groups = np.split(order, cuts)
    else:
        groups = [order]
    out = []
    for g in groups:
        for s in range(0, len(g), batch_size):
            idx = np.sort(g[s : s + batch_size])
            out.append(Batch(len(out), idx, {c: v[idx] for c, v in columns.items()}))
    return out
