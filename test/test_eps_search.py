"""The vectorized searches over eps (`_grid_max`, `_last_positive`): the golden section's answers in fewer calls."""

from __future__ import annotations

import numpy as np

from pbctune._certify._rates import _golden_max, _grid_max, _last_positive


def test_grid_max_finds_the_maximum_of_unimodal_functions_like_the_golden_section():
    rng = np.random.default_rng(0)
    for _ in range(20):
        c, w = rng.uniform(-3, 3), rng.uniform(0.1, 5)

        def f(x, c=c, w=w):
            return -(np.abs(x - c) ** 1.5) / w + np.log1p(w)

        calls = []

        def f_many(xs, f=f):
            calls.append(len(xs))
            return f(np.asarray(xs))

        x, fx = _grid_max(f_many, -4.0, 4.0)
        xg, _ = _golden_max(f, -4.0, 4.0)
        assert abs(x - c) < 1e-7 and abs(x - xg) < 1e-7
        assert fx == f(x)
        assert len(calls) <= 11 and set(calls) == {16}


def test_grid_max_at_an_end_of_the_interval():
    x, _ = _grid_max(lambda xs: -np.asarray(xs), 1.0, 2.0)  # decreasing: the maximum is the left end
    assert x == 1.0
    x, _ = _grid_max(lambda xs: np.asarray(xs), 1.0, 2.0)
    assert x == 2.0


def test_last_positive_brackets_the_end_of_the_positive_interval():
    for root in (1.3e-3, 0.5, 7.0):

        def f(xs, root=root):
            xs = np.asarray(xs)
            return -((np.log(xs) - np.log(root) + 3) ** 2) + 9  # concave in log x, positive on (root e^-6, root)

        lo = _last_positive(f, root * 0.1, root * 10)
        assert f([lo])[0] > 0
        assert 0 < np.log(root / lo) < 1e-11
