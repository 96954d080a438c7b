"""Incremental results of a sweep on disk: ``plan.json`` and one small file per finished batch in ``parts/``.

Each part is written to a temporary file and moved into place with
`os.replace` (atomic on POSIX and Windows), so an interrupted sweep leaves
only whole parts; ``resume`` reads them and recomputes the missing batches.
"""

from __future__ import annotations

import json
import os
import tempfile

from .._errors import InputError
from .._util._json import jsonable

__all__ = ["Store"]

PLAN = "plan.json"
PARTS = "parts"


def _atomic_write(path: str, text: str) -> None:
    d = os.path.dirname(path)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".json", dir=d)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


class Store:
    """The folder of a sweep.

    Parameters
    ----------
    out : str or path-like or None
        Folder; None keeps results in memory only (no resume).
    digest : str
        Hash of the plan and inputs (`Plan.digest`).
    plan : dict
        Written to ``plan.json`` (the inputs, for a later resume and for humans).
    resume : bool
        Continue the sweep in ``out``: its ``plan.json`` must match ``digest``.

    Raises
    ------
    InputError
        ``out`` holds a sweep and ``resume`` is not set; ``resume`` with a
        different sweep in ``out``; ``resume`` without ``out``.
    """

    def __init__(self, out, digest: str, plan: dict, resume: bool):
        self.out = None if out is None else os.fspath(out)
        self.digest = digest
        self._memory = {}
        if self.out is None:
            if resume:
                raise InputError("resume needs the folder of the interrupted sweep: give out=DIR (--out DIR).")
            return
        self.parts = os.path.join(self.out, PARTS)
        plan_path = os.path.join(self.out, PLAN)
        if os.path.exists(plan_path):
            try:
                with open(plan_path) as f:
                    old = json.load(f).get("digest")
            except (OSError, ValueError) as exc:
                raise InputError(f"{plan_path} is unreadable ({exc}); choose another --out.") from exc
            if not resume:
                raise InputError(
                    f"{self.out} already holds a sweep ({PLAN}); pass --resume (resume=True) to continue it, "
                    "or choose another --out."
                )
            if old != digest:
                raise InputError(
                    f"{self.out} holds a different sweep (plan {old}, this one {digest}): --resume continues only "
                    "the same inputs (model, gains, --vary, sampling, batch size); choose another --out."
                )
        os.makedirs(self.parts, exist_ok=True)
        if not os.path.exists(plan_path):
            _atomic_write(plan_path, json.dumps({"digest": digest, **jsonable(plan)}, indent=1))

    def _path(self, batch_id: int) -> str:
        return os.path.join(self.parts, f"batch-{batch_id:06d}.json")

    def done(self) -> dict:
        """``{batch id: result}`` of the parts already written for this plan."""
        if self.out is None:
            return dict(self._memory)
        out = {}
        for name in sorted(os.listdir(self.parts)):
            if not (name.startswith("batch-") and name.endswith(".json")):
                continue
            with open(os.path.join(self.parts, name)) as f:
                part = json.load(f)
            if part.get("digest") == self.digest:
                out[int(part["id"])] = _decode(part)
        return out

    def write(self, result: dict) -> None:
        """Record one finished batch (atomically)."""
        if self.out is None:
            self._memory[int(result["id"])] = result
            return
        part = {"digest": self.digest, **_encode(result)}
        _atomic_write(self._path(int(result["id"])), json.dumps(part))


def _encode(result: dict) -> dict:
    """NaN -> null (JSON has no NaN); floats keep all their digits (``repr``)."""
    return jsonable(result)


def _decode(part: dict) -> dict:
    from ._evaluate import FIGURES

    out = dict(part)
    for f in FIGURES:
        out[f] = [float("nan") if v is None else float(v) for v in part[f]]
    return out
