"""Independent tasks in threads, for work whose compiled programs release the GIL while they run."""

from __future__ import annotations

import threading
from typing import Any, Callable, Sequence

__all__ = ["run_concurrently"]


def run_concurrently(tasks: Sequence[Callable[[], Any]]) -> list[Any]:
    """Run every task in its own thread; their results in task order.

    The tasks must be independent (no shared mutable state), so that each result is the one the
    task gives alone. The threads are daemons and the caller waits in interruptible joins: a
    KeyboardInterrupt reaches the caller at once (the tasks then finish in the background, or end
    with the process). The first exception raised by a task, in task order, is re-raised after
    every task has ended.

    Parameters
    ----------
    tasks : sequence of callables without arguments

    Returns
    -------
    list
        ``[task() for task in tasks]``, computed concurrently.
    """
    results: list = [None] * len(tasks)
    errors: dict[int, BaseException] = {}

    def work(i: int) -> None:
        try:
            results[i] = tasks[i]()
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread, in task order
            errors[i] = exc

    threads = [threading.Thread(target=work, args=(i,), daemon=True) for i in range(len(tasks))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i in range(len(tasks)):
        if i in errors:
            raise errors[i]
    return results
