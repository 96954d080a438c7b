"""Several blocking local searches in lockstep, their function evaluations served in one batch.

SciPy's minimizers (L-BFGS-B, SLSQP) call back into Python once per evaluation. A falsifier
that runs a dozen of them one after the other pays one compiled call per evaluation and per
start; the compiled program evaluates hundreds of points for the price of one. `run_lockstep`
runs each search in its own thread. A search that needs values calls ``ask(Z)``, which blocks;
once every live search is blocked in ``ask`` or finished, the caller's thread evaluates all the
requests with one call of ``evaluate`` and wakes each search with its own rows.

The searches are deterministic: what a search receives depends only on the points it asked for
(``evaluate`` must compute each row independently of the others, as a ``vmap`` does), not on how
the requests were grouped or on the threads' timing. SciPy's minimizers keep their state per call
(C implementations since SciPy 1.15), so they may run in threads concurrently.
"""

from __future__ import annotations

import threading
from typing import Any, Callable, Sequence

import numpy as np

__all__ = ["run_lockstep"]

Ask = Callable[[np.ndarray], tuple[np.ndarray, ...]]


def run_lockstep(
    tasks: Sequence[Callable[[Ask], Any]],
    evaluate: Callable[[np.ndarray], tuple[np.ndarray, ...]],
) -> list[Any]:
    """Run ``task(ask)`` for every task concurrently, serving their ``ask(Z)`` calls in batches.

    Parameters
    ----------
    tasks : sequence of callables
        Each takes ``ask`` and returns its result. ``ask(Z)`` with ``Z`` of shape (k, d) returns
        the tuple of arrays ``evaluate`` gives for those k rows.
    evaluate : callable
        ``evaluate(Z) -> tuple of arrays`` with one entry per row of ``Z`` (rows independent).

    Returns
    -------
    list
        The tasks' results, in the order of ``tasks``. The first exception raised by a task (in
        task order) is re-raised here after every task has ended.
    """
    n = len(tasks)
    if n == 0:
        return []
    cond = threading.Condition()
    pending: dict[int, np.ndarray] = {}
    answers: dict[int, tuple[np.ndarray, ...]] = {}
    finished: set[int] = set()
    results: list[Any] = [None] * n
    errors: dict[int, BaseException] = {}
    failed = threading.Event()  # the coordinator failed: searches waiting in ask() give up

    def worker(i: int) -> None:
        def ask(Z: np.ndarray) -> tuple[np.ndarray, ...]:
            with cond:
                pending[i] = np.atleast_2d(np.asarray(Z, dtype=np.float64))
                cond.notify_all()
                while i not in answers:
                    if failed.is_set():
                        raise RuntimeError("the batched evaluation of the lockstep searches failed")
                    cond.wait()
                return answers.pop(i)

        try:
            results[i] = tasks[i](ask)
        except BaseException as exc:  # noqa: BLE001 (re-raised in the caller's thread, after all have ended)
            errors[i] = exc
        finally:
            with cond:
                finished.add(i)
                cond.notify_all()

    threads = [threading.Thread(target=worker, args=(i,), daemon=True) for i in range(n)]
    for t in threads:
        t.start()
    try:
        while True:
            with cond:
                while len(pending) + len(finished) < n:
                    cond.wait()
                if len(finished) == n:
                    break
                order = sorted(pending)
                batch = [pending.pop(i) for i in order]
            sizes = [len(z) for z in batch]
            out = evaluate(np.vstack(batch))
            cuts = np.cumsum(sizes)[:-1]
            parts = [np.split(np.asarray(a), cuts) for a in out]
            with cond:
                for j, i in enumerate(order):
                    answers[i] = tuple(p[j] for p in parts)
                cond.notify_all()
    except BaseException:
        with cond:
            failed.set()
            cond.notify_all()
        for t in threads:
            t.join()
        raise
    for t in threads:
        t.join()
    for i in range(n):
        if i in errors:
            raise errors[i]
    return results
