"""The q-split prover's partition (`pbctune._rigorous._split`): its leaves with their cached enclosures, and the
two ends of a round that is not finished (no width left to bisect, or the deadline)."""

from __future__ import annotations

from typing import Optional

from ._bnb import _take, _Tree

__all__ = ["_OutOfTime", "_STree", "_Unsplittable"]


class _Unsplittable(Exception):
    """A failing box has no width left to bisect."""


class _OutOfTime(Exception):
    """The deadline passed while the children of a round were being enclosed."""


class _STree(_Tree):
    """Leaves of a partition of ``E0`` (or of its faces) with their cached enclosures."""

    def __init__(self, lo, hi, depth, E, faces: bool):
        super().__init__(lo, hi, depth, E)
        self.faces = faces

    def take(self, idx):
        return _STree(self.lo[idx], self.hi[idx], self.depth[idx], _take(self.E, idx), self.faces)

    @staticmethod
    def join(trees, faces) -> Optional["_STree"]:  # type: ignore[override]
        t = _Tree.join(trees)
        return None if t is None else _STree(t.lo, t.hi, t.depth, t.E, faces)
