"""The q-split prover's partition (`pbctune._rigorous._split`): its leaves with their cached enclosures, and the
two ends of a round that is not finished (no width left to bisect, or the deadline)."""

from __future__ import annotations

from typing import Optional

import numpy as np

from ._bnb import _join, _take

__all__ = ["_OutOfTime", "_STree", "_Unsplittable"]


class _Unsplittable(Exception):
    """A failing box has no width left to bisect."""


class _OutOfTime(Exception):
    """The deadline passed while the children of a round were being enclosed."""


class _STree:
    """Leaves of a partition of ``E0`` (or of its faces) with their cached enclosures."""

    def __init__(self, lo, hi, depth, E, faces: bool):
        self.lo, self.hi, self.depth, self.E, self.faces = lo, hi, depth, E, faces

    def take(self, idx):
        return _STree(self.lo[idx], self.hi[idx], self.depth[idx], _take(self.E, idx), self.faces)

    @staticmethod
    def join(trees, faces) -> Optional["_STree"]:
        trees = [t for t in trees if len(t.lo)]
        if not trees:
            return None
        return _STree(
            np.vstack([t.lo for t in trees]),
            np.vstack([t.hi for t in trees]),
            np.concatenate([t.depth for t in trees]),
            _join([t.E for t in trees]),
            faces,
        )
