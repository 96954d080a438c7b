"""Fixed-shape batching: pad, chunk and bucket, so that many batch sizes share one compiled program.

A jitted, vmapped function compiles once per input shape. Padding a batch to a
bucket size (by repeating its last row, which keeps every padded row a valid
input) and cutting long batches into chunks of that size lets calls of
different lengths reuse one compilation.
"""

from __future__ import annotations

from typing import Iterator, Sequence

import numpy as np

__all__ = ["pad_rows", "pow2_bucket", "bucket_of", "chunks"]


def pad_rows(X: np.ndarray, size: int) -> tuple[np.ndarray, int]:
    """``X`` padded to ``size`` rows by repeating its last row; returns ``(padded, number of real rows)``."""
    k = len(X)
    if k >= size:
        return X, k
    return np.concatenate([X, np.repeat(X[-1:], size - k, axis=0)]), k


def pow2_bucket(k: int, cap: int | None = None) -> int:
    """Smallest power of two >= ``k`` (at most ``cap``)."""
    b = 1 << max(0, int(k - 1).bit_length())
    return b if cap is None else min(b, int(cap))


def bucket_of(k: int, buckets: Sequence[int]) -> int:
    """The first of the increasing ``buckets`` that holds ``k`` items (the largest if none does)."""
    for b in buckets:
        if k <= b:
            return b
    return buckets[-1]


def chunks(X: np.ndarray, size: int) -> Iterator[tuple[int, np.ndarray, int]]:
    """``(start, block, n_real)`` over ``X`` in blocks of exactly ``size`` rows (the last one padded)."""
    for start in range(0, len(X), size):
        block, n_real = pad_rows(X[start : start + size], size)
        yield start, block, n_real
