"""One BLAS thread while a certificate is computed: its numbers then do not depend on where it ran.

NumPy, SciPy (and JAX's CPU LAPACK kernels, which are SciPy's) call a multithreaded BLAS whose
summation order depends on the number of threads. Dask starts its workers with one BLAS thread
(``OMP_NUM_THREADS=1`` and friends), a laptop runs with one per core: the same certificate then
differs in the last digits (seen: 1e-14 relative, amplified to 4e-11 by the LP bisection). The
matrices here are small (states of a robot, LPs of a few hundred rows), so one thread costs nothing
measurable, and every process (in-process sweep, worker, command line) computes the same numbers.
"""

from __future__ import annotations

import functools
from typing import Callable, ParamSpec, TypeVar

__all__ = ["one_blas_thread"]

P = ParamSpec("P")
R = TypeVar("R")


def one_blas_thread(fn: Callable[P, R]) -> Callable[P, R]:
    """Run ``fn`` with every loaded BLAS library limited to one thread (restored afterwards)."""

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return wrapper
