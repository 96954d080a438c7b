"""(8), (9)-(10) and the affine family of test_lyapunov.py at random states of PERA S1 with a full symmetric K_D.

A file of its own: the loop with K_D has its own compiled program (half a minute on 2 cores), so the test
workers build the two in parallel.
"""

from __future__ import annotations

import pytest

from conftest import KD_FULL, pera_loop, random_states
from test_lyapunov import (
    _batch_lyap,
    check_family_reproduces_Lyapunov,
    check_Sdot_8_equals_autodiff,
    check_Upsilon_10_is_the_symmetric_part_of_9,
)


@pytest.fixture(scope="module")
def lyap_kd():
    cl_kd = pera_loop("S1", kd=KD_FULL)
    return _batch_lyap(cl_kd, random_states(cl_kd, k=32, radius=0.4, seed=4))


@pytest.mark.parametrize("phi", ["AT", "Ainv", "const"])
def test_Sdot_8_equals_autodiff_with_KD(lyap_kd, phi):
    check_Sdot_8_equals_autodiff(lyap_kd, phi)


def test_Upsilon_10_is_the_symmetric_part_of_9_with_KD(lyap_kd):
    check_Upsilon_10_is_the_symmetric_part_of_9(lyap_kd)


def test_family_reproduces_Lyapunov_with_KD(lyap_kd):
    check_family_reproduces_Lyapunov(lyap_kd)
