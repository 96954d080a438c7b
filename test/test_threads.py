"""A certificate is computed with one BLAS thread, so that its numbers do not depend on the process."""

from __future__ import annotations

from threadpoolctl import threadpool_info

import pbctune as pb
from pbctune._certify import _certify
from pbctune._util._threads import one_blas_thread


def _blas_threads():
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


def test_one_blas_thread_inside_and_restored_after():
    before = _blas_threads()
    inside = []

    @one_blas_thread
    def f(x, *, y):
        inside.extend(_blas_threads())
        return x + y

    assert f(1, y=2) == 3
    assert inside and all(n == 1 for n in inside)
    assert _blas_threads() == before


def test_certify_is_the_single_threaded_one():
    assert pb.certify is _certify.certify and pb.certify.__wrapped__.__name__ == "certify"
    assert "closed_loop" in pb.certify.__wrapped__.__code__.co_varnames
