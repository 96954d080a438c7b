"""Issue 13, item 5: the Section 5 claims over a box of inertias, checked against an independent grid."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import pbctune as pb
from pbctune._paper._inertia_box import claims_over_inertia_box
from pbctune._paper._section5 import PAPER_CLAIMS, PERA_GAIN_SETS, PERA_Q_STAR

REL_TOL, THRESHOLD = 0.02, 1e-3


def _rates(inertia):
    """Per gain set: (overall, per-joint) true rates of PERA with these inertias, from the public functions."""
    plant = pb.models.pera(I1=inertia[0], I2=inertia[1], I3=inertia[2])
    out = {}
    for name, g in PERA_GAIN_SETS.items():
        cl = pb.pid_pbc(plant, np.diag(g["kp"]), np.diag(g["ki"]), np.diag(g["kd"]), q_star=PERA_Q_STAR)
        out[name] = (pb.local_rate(cl), pb.joint_true_rates(cl, THRESHOLD)[0])
    return out


def _margin(r, a, b, joint):
    ra, rb = (r[a][0], r[b][0]) if joint is None else (r[a][1][joint], r[b][1][joint])
    return ra / rb - (1 + REL_TOL)


def _nominal_claims():
    r = _rates([0.03, 0.016, 0.006])
    return [
        {"id": cid, "statement": cid, "verdict": "holds" if _margin(r, a, b, j) > 0 else "fails"}
        for cid, a, b, j, _ in PAPER_CLAIMS
    ]


@pytest.fixture(scope="module")
def box():
    return claims_over_inertia_box(pb.models.pera(), PERA_Q_STAR, 2.0, REL_TOL, THRESHOLD, _nominal_claims(), n_grid=3)


def test_extremes_against_an_independent_grid(box):
    """A 4^3 grid (none of its interior points on the 3^3 grid): no margin below the reported smallest by
    more than 1 % of the margin's scale, none above the largest; the reported points reproduce their margins."""
    lo = np.array([0.015, 0.008, 0.003])
    hi = np.array([0.06, 0.032, 0.012])
    dense = [lo + np.array(u) * (hi - lo) for u in itertools.product(np.linspace(0, 1, 4), repeat=3)]
    rates = [_rates(t) for t in dense]
    for c, (cid, a, b, joint, _) in zip(box["claims"], PAPER_CLAIMS):
        m = np.array([_margin(r, a, b, joint) for r in rates])
        scale = 0.01 * max(1.0, float(np.abs(m).max()))
        assert c["min_margin"] <= m.min() + scale and c["max_margin"] >= m.max() - scale, cid
        at_min = _rates([c["min_margin_at"][k] for k in ("I1", "I2", "I3")])
        assert _margin(at_min, a, b, joint) == pytest.approx(c["min_margin"], rel=1e-9, abs=1e-12)
        if c["boundary"] is not None:
            at_b = _rates([c["boundary"][k] for k in ("I1", "I2", "I3")])
            assert abs(_margin(at_b, a, b, joint)) < 1e-6, cid  # the verdict changes there


def test_verdicts_follow_the_extremes(box):
    for c in box["claims"]:
        expected = (
            "holds for every inertia" if c["min_margin"] > 0
            else "fails for every inertia" if c["max_margin"] <= 0 else "holds for some"
        )  # fmt: skip
        assert c["box_verdict"] == expected


def test_bands_hold_the_nominal_rates_and_the_grid(box):
    nominal = _rates([0.03, 0.016, 0.006])
    for name, b in box["bands"].items():
        assert b["overall"][0] <= nominal[name][0] <= b["overall"][1]
        assert b["nominal_overall"] == pytest.approx(nominal[name][0], rel=1e-12)
        slow = _rates([b["slowest_at"][k] for k in ("I1", "I2", "I3")])
        assert slow[name][0] == pytest.approx(b["overall"][0], rel=1e-12)


def test_a_degenerate_box_gives_the_nominal_verdicts():
    nominal = _nominal_claims()
    box = claims_over_inertia_box(pb.models.pera(), PERA_Q_STAR, 1.0, REL_TOL, THRESHOLD, nominal, n_grid=2)
    for c, n in zip(box["claims"], nominal):
        assert c["min_margin"] == pytest.approx(c["max_margin"], rel=1e-12, abs=1e-15)
        assert c["box_verdict"] == ("holds for every inertia" if n["verdict"] == "holds" else "fails for every inertia")
