"""Closed loops (16)-(17) under PID-PBC: Proposition 2 and the structure of (24), (26)-(31).

* Proposition 2: the plant (14) driven by the law (21) (or (35)) equals the target
  form ``F_d grad H_d`` at random states, with ``K_D = 0``, diagonal and
  non-diagonal ``K_D``, on PERA, Pelican and an underactuated flexible-joint arm.
* (24): ``M_d`` symmetric positive definite, ``J`` skew, ``D_d`` symmetric PSD,
  ``E = M M_d^-1 = I + G K_D G^T M^-1``; (27) ``grad H_d = Gamma^T grad Hbar`` with
  ``B = G K_D (grad_q y)^T`` (ERRATA E2: ``(grad_q y)^T`` is the usual m x n Jacobian).
* (32): ``sym(F_d) <= 0``, hence ``dH_d/dt = -grad_p H_d^T D_d grad_p H_d <= 0`` pointwise.

All quantities of a model and law come from one compiled, vmapped program
(`conftest.loop_quantities`); the gains
(three K_D per case) are traced, so they share it.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import (
    KD_DIAG,
    KD_FULL,
    PELICAN_KD_DIAG,
    PELICAN_KD_FULL,
    batch_loop_quantities,
    flex_loop,
    pelican_loop,
    pera_loop,
    random_states,
    rel_rows,
)

# case -> closed-loop factory; each factory builds the loop with K_D = 0, diagonal, non-diagonal
LOOPS = {
    "pera-21": lambda kd: pera_loop("S1", kd=kd),
    "pera-35": lambda kd: pera_loop("S1", kd=kd, gravity_compensation=True),
    "pelican-21": lambda kd: pelican_loop(kd=kd),
    "pelican-35": lambda kd: pelican_loop(kd=kd, gravity_compensation=True),
    "flex-21": lambda kd: flex_loop(kd=kd),
    "flex-gear2-21": lambda kd: flex_loop(kd=kd, gear=2.0),
}
KDS = {
    "pera": {"kd0": None, "kd-diag": KD_DIAG, "kd-full": KD_FULL},
    "pelican": {"kd0": None, "kd-diag": PELICAN_KD_DIAG, "kd-full": PELICAN_KD_FULL},
    "flex": {"kd0": None, "kd-diag": 0.7, "kd-full": [[0.4]]},
}
SLOW_CASES = {"flex-gear2-21"}


def _kd(case, kdname):
    return KDS[case.split("-")[0]][kdname]


CASES = [pytest.param(c, marks=pytest.mark.slow) if c in SLOW_CASES else c for c in LOOPS]


_batch_all = batch_loop_quantities


def _evaluate(case):
    """``{kd name: results}`` for the three K_D of a case (one compilation serves all three)."""
    out = {}
    for kdname in ("kd0", "kd-diag", "kd-full"):
        cl = LOOPS[case](_kd(case, kdname))
        out[kdname] = _batch_all(cl, random_states(cl, k=24, seed=len(case)))
    return out


_RESULTS: dict = {}


#: Proposition 2 in the default suite: one case per model and law family; the others run in the slow job.
_PROP2_DEFAULT = ("pera-21", "pelican-35", "flex-21")


def _results(case):
    if case not in _RESULTS:
        _RESULTS[case] = _evaluate(case)
    return _RESULTS[case]


@pytest.mark.parametrize("case", [c if c in _PROP2_DEFAULT else pytest.param(c, marks=pytest.mark.slow) for c in LOOPS])
def test_proposition2_plant_equals_target_form(case):
    for kdname, r in _results(case).items():
        assert np.all(np.isfinite(r["plant"]))
        err = rel_rows(r["plant"], r["field"]).max()
        assert err <= 1e-10, (case, kdname, err)
        # the feedback is the law (21)/(35) itself: u = -K_P y - K_I (G^T q + kappa) - K_D ydot (+ grad U)
        assert rel_rows(r["u"], r["law"]).max() <= 1e-10, (case, kdname)
        # not vacuous: the fields are O(1) at these states
        assert np.abs(r["field"]).max() > 1e-2


@pytest.mark.parametrize("case", CASES)
def test_target_form_structure_24_27_32(case):
    for kdname, r in _results(case).items():
        Md, J, Dd, Fd = r["Md"], r["J"], r["Dd"], r["Fd"]
        T = lambda A: np.swapaxes(A, 1, 2)  # noqa: E731
        assert np.abs(Md - T(Md)).max() <= 1e-12 * np.abs(Md).max()
        assert np.linalg.eigvalsh(Md).min() > 0
        assert np.abs(J + T(J)).max() <= 1e-12 * max(1.0, np.abs(J).max())
        assert np.abs(Dd - T(Dd)).max() <= 1e-12 * np.abs(Dd).max()
        assert np.linalg.eigvalsh(Dd).min() >= -1e-12 * np.abs(Dd).max()
        assert np.abs(r["E"] - r["E_formula"]).max() <= 1e-12 * np.abs(r["E_formula"]).max()
        assert rel_rows(r["grad_Hd"], r["gamma_T_grad"]).max() <= 1e-12, (case, kdname)
        # (32): sym(F_d) <= 0, and dH_d/dt = -grad_p H_d^T D_d grad_p H_d <= 0
        assert np.linalg.eigvalsh(0.5 * (Fd + T(Fd))).max() <= 1e-12 * np.abs(Fd).max()
        Hdot = r["Hdot"]
        assert np.all(Hdot <= 1e-12 * np.abs(Hdot).max()) and np.abs(Hdot).max() > 1e-4
        np.testing.assert_allclose(Hdot, r["minus_pDp"], rtol=1e-9, atol=1e-12 * np.abs(Hdot).max())
        if kdname == "kd0":
            assert np.abs(J).max() == 0.0  # J = 0 when K_D = 0 (ERRATA E3)
        else:
            assert np.abs(J).max() > 1e-6
            if not case.startswith("flex"):
                # ERRATA E2: with the transposed Jacobian convention, (27) fails at random states
                assert rel_rows(r["grad_Hd"], r["gamma_T_grad_wrong"]).max() > 1e-3


def test_equilibrium_of_the_closed_loop():
    cl = pera_loop("S1")
    xs = np.asarray(cl.x_star)
    np.testing.assert_array_equal(xs, [-1.8, 1.57, 0.78, 0.0, 0.0, 0.0])
    r = _batch_all(cl, np.vstack([xs, xs + 1e-3]))
    np.testing.assert_allclose(r["field"][0], 0.0, atol=1e-12)
    np.testing.assert_allclose(r["plant"][0], 0.0, atol=1e-12)
    assert np.abs(r["field"][1]).max() > 1e-4
    d = cl.describe()
    assert d["controller"] == "PID-PBC (21)" and d["model"] == "pera" and d["q_star"] == [-1.8, 1.57, 0.78]
