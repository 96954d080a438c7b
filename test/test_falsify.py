"""The falsifier of the default `certify` (issue 10, item 4) and the level fix: no over-claim on dense grids."""

from __future__ import annotations

import numpy as np
import pytest

import pbctune as pb
from pbctune._certify._falsify import SamplePlanError, _Fn

#: issue 10's witness: a state on the face p = p_radius where S is below the level certify used to report
FACE_WITNESS = np.array([0.482476, 0.125])


@pytest.fixture(scope="module")
def pend():
    cl = pb.pid_pbc(pb.models.pendulum(), kp=[1], ki=[10], q_star=[0.5])
    return cl, pb.certify(cl, optimize=False, empirical=False)


def _S_rate(cert, rc, Z):
    """S, -Sdot/(2S) of ``rc`` at region offsets ``Z`` (the package's formulas (2), (8))."""
    fam = cert.families[0]
    S, Sd, _ = _Fn(fam, np.atleast_1d(rc.epsilon), cert.region).batch(Z)
    return S, -Sd / (2 * S)


def _grid(h, k):
    g = np.linspace(-1, 1, k)
    return np.stack(np.meshgrid(g * h[0], g * h[1]), -1).reshape(-1, 2)


def test_level_is_below_S_on_every_face(pend):
    """The set {S <= c} stays in the region: c <= S at the issue's face state and on dense face grids."""
    cl, cert = pend
    rc = cert.sharp
    x_star = np.asarray(cl.x_star)
    assert cert.S(FACE_WITNESS[None], "sharp")[0] >= rc.level
    h = cert.region.half_widths(1)
    t = np.linspace(-1, 1, 4001)
    faces = np.vstack(
        [np.stack([t * h[0], np.full_like(t, s * h[1])], 1) for s in (-1, 1)]
        + [np.stack([np.full_like(t, s * h[0]), t * h[1]], 1) for s in (-1, 1)]
    )
    S, _ = _S_rate(cert, rc, faces)
    assert S.min() >= rc.level
    assert not cert.contains(x_star + faces[S > rc.level], "sharp").any()
    info = cert.falsifier["sharp"]
    assert info["face_min_S"] >= rc.level and info["face_searches"] > 0


def test_sharp_rate_survives_the_issue_grid(pend):
    """Issue 10: a 400 x 400 grid of the certified set had -Sdot/(2S) down to 1.988380 < 1.988559 claimed."""
    _, cert = pend
    rc = cert.sharp
    Z = _grid(cert.region.half_widths(1), 400)
    S, r = _S_rate(cert, rc, Z)
    inside = (S <= rc.level) & (np.abs(Z).sum(1) > 0)
    assert inside.sum() > 10_000
    assert r[inside].min() >= rc.rate * (1 - 1e-12), (r[inside].min(), rc.rate)
    assert rc.rate <= 1.988381 < 1.988559
    info = cert.falsifier["sharp"]
    assert info["rate_lowered"] and info["claimed_rate"] > rc.rate and info["rate_searches"] > 0
    d = cert.to_dict()
    assert d["falsifier"]["sharp"]["min_rate_found"] == pytest.approx(rc.rate)
    assert d["proven_rate"] is None and d["proof"] is None
    assert "not computed" in next(line for line in cert.summary().splitlines() if line.startswith("proven"))


def test_huge_box_no_longer_overclaims():
    """Issue 10: Box(1e6, 1e6) claimed 1.478 while (q, p) = (4.08, -0.75) in its set decays at 1.068."""
    cl = pb.pid_pbc(pb.models.pendulum(), kp=[1], ki=[10], q_star=[0.5])
    region = pb.Box(q_radius=1e6, p_radius=1e6)
    cert = pb.certify(cl, region, n_samples=1024, n_boundary=512, optimize=False, empirical=False)
    rc = cert.sharp
    x = np.array([[4.08, -0.75]])
    assert cert.contains(x, "sharp")[0]
    _, r = _S_rate(cert, rc, x - np.asarray(cl.x_star))
    assert r[0] < 1.07
    assert rc.rate <= r[0] * (1 + 1e-9)
    # a grid around the issue's state: nothing in the set below the reported rate
    X = np.stack(np.meshgrid(np.linspace(2, 6, 81), np.linspace(-2, 2, 81)), -1).reshape(-1, 2)
    Z = X - np.asarray(cl.x_star)
    S, r = _S_rate(cert, rc, Z)
    ok = S <= rc.level
    assert r[ok].min() >= rc.rate * (1 - 1e-9)


@pytest.mark.parametrize(
    "kw, key",
    [
        ({"n_samples": 16}, "n_samples"),  # a 2-state region needs >= 16 x 2 = 32 interior samples
        ({"n_boundary": 4}, "n_boundary"),
        ({"n_verify": 8}, "n_verify"),
    ],
)
def test_thin_sample_plans_are_refused(kw, key):
    cl = pb.pid_pbc(pb.models.pendulum(), kp=[1], ki=[10], q_star=[0.5])
    with pytest.raises(SamplePlanError, match=key) as e:
        pb.certify(cl, empirical=False, **kw)
    assert "dimension 2n = 2" in str(e.value) and isinstance(e.value, pb.PbcError)


@pytest.mark.slow
def test_pera_s1_large_box_no_overclaim():
    """Issue 10: PERA S1 on |q - q*| <= 0.5 rad, joint speeds <= 5 rad/s over-claimed; random points of the set agree."""
    cl = pb.pid_pbc(pb.models.pera(), kp=[5.0, 15.0, 20.0], ki=[200.0, 250.0, 350.0], q_star=[-1.8, 1.57, 0.78])
    region = pb.default_region(cl, q_radius=0.5, v_radius=5.0)
    cert = pb.certify(cl, region, empirical=False)
    h = region.half_widths(3)
    rng = np.random.default_rng(1)
    for rc in (cert.sharp, cert.optimized):
        if rc.structure in ("constant", "ATK"):
            fn = _Fn(cert.families[1], np.asarray(rc.theta).reshape(-1), region)
        else:
            fn = _Fn(cert.families[0], np.atleast_1d(rc.epsilon), region)
        Z = rng.uniform(-1, 1, (200_000, 6)) * h * rng.choice([1.0, 0.5, 0.3, 0.2, 0.1], size=(200_000, 1))
        S, Sd, _ = fn.batch(Z)
        ok = (S <= rc.level) & (np.max(np.abs(Z) / h, axis=1) > 1e-5)
        assert ok.sum() > 1000
        r = -Sd[ok] / (2 * S[ok])
        print(rc.name, cert.falsifier[rc.name]["claimed_rate"], rc.rate, r.min(), ok.sum())
        assert r.min() >= rc.rate * (1 - 1e-9), rc.name


def test_concurrent_steps_give_what_each_gives_alone(monkeypatch):
    """mu runs beside the sharp and optimized rates, and the certificates are attacked in threads: every
    number equals the one-after-the-other run's."""
    from pbctune._certify import _certify, _falsify

    cl = pb.pid_pbc(pb.models.pendulum(), kp=[1], ki=[10], q_star=[0.5])
    together = pb.certify(cl, empirical=False)
    for module in (_falsify, _certify):
        monkeypatch.setattr(module, "run_concurrently", lambda tasks: [t() for t in tasks])
    alone = pb.certify(cl, empirical=False)
    assert (together.mu, together.epsilon_range, together.paper.rate) == (
        alone.mu,
        alone.epsilon_range,
        alone.paper.rate,
    )
    for w in ("corrected", "sharp", "optimized"):
        a, b = getattr(together, w), getattr(alone, w)
        assert (a.rate, a.level, a.k1, a.k2, a.note) == (b.rate, b.level, b.k1, b.k2, b.note), w
    strip = {name: {k: v for k, v in info.items() if k != "seconds"} for name, info in together.falsifier.items()}
    assert strip == {name: {k: v for k, v in info.items() if k != "seconds"} for name, info in alone.falsifier.items()}
    assert set(strip) == {"corrected", "sharp", "optimized"}
