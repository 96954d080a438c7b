"""`pbctune._util._concurrent.run_concurrently`: independent tasks in threads (reproduce's gain sets)."""

from __future__ import annotations

import threading

import pytest

from pbctune._util._concurrent import run_concurrently


def test_results_come_in_task_order_and_the_tasks_overlap():
    # each task waits for all the others: run one after the other, the barrier would break
    barrier = threading.Barrier(3, timeout=20)

    def task(i):
        def run():
            barrier.wait()
            return i * i

        return run

    assert run_concurrently([task(i) for i in range(3)]) == [0, 1, 4]
    assert run_concurrently([]) == []


def test_the_first_failure_in_task_order_is_raised_after_all_ended():
    ended = []

    def ok():
        ended.append("ok")
        return 1

    def bad(msg):
        def run():
            ended.append(msg)
            raise ValueError(msg)

        return run

    with pytest.raises(ValueError, match="first"):
        run_concurrently([ok, bad("first"), bad("second"), ok])
    assert sorted(ended) == ["first", "ok", "ok", "second"]
