"""Local searches in lockstep (`run_lockstep`): the same results as one after the other, in fewer batched calls."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy.optimize import minimize

import pbctune as pb
from pbctune._certify._falsify import _face_candidates, face_minimum
from pbctune._certify._local_search import _face_search, _Fn, _set_search
from pbctune._util._lockstep import run_lockstep


def _rosen_rows(Z):
    """Rosenbrock value and gradient of each row (rows independent, as a vmap)."""
    x, y = Z[:, 0], Z[:, 1]
    f = (1 - x) ** 2 + 100 * (y - x**2) ** 2
    g = np.stack([-2 * (1 - x) - 400 * x * (y - x**2), 200 * (y - x**2)], 1)
    return f, g


def _search(start, ask):
    def fg(z):
        f, g = ask(z[None])
        return float(f[0]), g[0]

    return minimize(fg, start, jac=True, method="L-BFGS-B").x


STARTS = [np.array(s) for s in ([-1.2, 1.0], [0.5, -0.5], [2.0, 2.0], [-0.3, 0.9], [1.5, 0.1])]


def test_lockstep_equals_sequential_runs_and_batches_the_requests():
    calls = []

    def evaluate(Z):
        calls.append(len(Z))
        return _rosen_rows(Z)

    got = run_lockstep([functools.partial(_search, s) for s in STARTS], evaluate)
    alone = [_search(s, _rosen_rows) for s in STARTS]
    for a, b in zip(got, alone):
        np.testing.assert_array_equal(a, b)  # bit for bit: each search sees only its own rows
    # every round serves every live search: as many calls as the longest search, not the sum
    counts = []
    for s in STARTS:
        n = [0]

        def count(Z, n=n):
            n[0] += 1
            return _rosen_rows(Z)

        _search(s, count)
        counts.append(n[0])
    assert len(calls) == max(counts) < sum(counts)
    assert max(calls) == len(STARTS)


def test_lockstep_reraises_the_first_failing_task_after_all_ended():
    ended = []

    def ok(ask):
        ask(np.zeros((1, 2)))
        ended.append("ok")
        return 1

    def bad(ask):
        ask(np.zeros((1, 2)))
        raise ValueError("task 1 failed")

    with pytest.raises(ValueError, match="task 1 failed"):
        run_lockstep([ok, bad, ok], _rosen_rows)
    assert ended == ["ok", "ok"]
    assert run_lockstep([], _rosen_rows) == []


def test_lockstep_gives_up_when_the_evaluation_fails():
    def broken(Z):
        raise FloatingPointError("evaluation failed")

    with pytest.raises(FloatingPointError, match="evaluation failed"):
        run_lockstep([functools.partial(_search, s) for s in STARTS[:3]], broken)


@pytest.fixture(scope="module")
def pend_fn():
    cl = pb.pid_pbc(pb.models.pendulum(), kp=[1], ki=[10], q_star=[0.5])
    cert = pb.certify(cl, optimize=False, empirical=False)
    return cert, _Fn(cert.families[0], np.atleast_1d(cert.sharp.epsilon), cert.region)


def test_face_searches_in_lockstep_equal_the_searches_one_by_one(pend_fn):
    """The falsifier's face minimum is the one its searches give when run one after the other."""
    cert, fn = pend_fn
    h = cert.region.half_widths(1)
    HS = np.diag([10.0, 1.0])
    best, z, runs = face_minimum(fn, cert.region, 1, None, np.random.default_rng(3), HS)
    assert runs == 4
    # the same candidates and starts (the best candidate of each face), searched without the lockstep
    cand = _face_candidates(cert.region, 1, None, np.random.default_rng(3), HS)
    S = fn.batch(cand)[0]
    seq = [float(S.min())]
    for j in range(2):
        for s in (-1.0, 1.0):
            on = np.nonzero(np.abs(cand[:, j] - s * h[j]) <= 1e-12 * h[j])[0]
            z0 = cand[on[np.argmin(S[on])]]
            v, _ = _face_search(fn, h, j, s, z0, float(S.min()))
            seq.append(v)
    assert best == min(seq)
    assert fn.batch(z[None])[0][0] == best


def test_set_searches_in_lockstep_equal_the_searches_one_by_one(pend_fn):
    cert, fn = pend_fn
    rc = cert.sharp
    h = cert.region.half_widths(1)
    starts = [np.array([0.3, -0.2]) * h, np.array([-0.1, 0.4]) * h, np.array([0.05, 0.05]) * h]
    alone = [_set_search(fn, cert.region, 1, rc.level, z0, 1, 1.0, 40) for z0 in starts]
    tasks = [functools.partial(_set_search, fn, cert.region, 1, rc.level, z0, 1, 1.0, 40) for z0 in starts]
    together = fn.lockstep(tasks)
    for a, b in zip(alone, together):
        np.testing.assert_array_equal(a, b)
    S, _, _ = fn.batch(np.array(together))
    assert np.all(S <= rc.level)  # repaired into the set
