"""The pipeline at full size on URDF arms: PID-PBC with gravity compensation (35), simulate, certify.

Both arms (UR5, 6 DoF, with reduced sample counts; Panda, 7 DoF) and the command line on both run in
the slow job: a full-size arm certificate costs minutes on 2 cores. The default suite covers URDF
models with the small arms of test_urdf.py and test_own_robot.py.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("pinocchio", reason="the robots extra is not installed: pip install 'pbctune[robots]'")

import pbctune as pb  # noqa: E402
from pbctune.cli._registry import MODELS  # noqa: E402


def _closed_loop(name):
    spec = MODELS[name]
    sysm = pb.models.robot(name)
    return pb.pid_pbc(sysm, spec.kp, spec.ki, spec.kd, q_star=spec.q_star, gravity_compensation=True)


def _pipeline(name, n_samples, n_verify):
    cl = _closed_loop(name)
    n = cl.n
    # Proposition 2 at full size: the plant under (35) equals F_d grad H_d
    rng = np.random.default_rng(0)
    X = np.concatenate([np.asarray(cl.q_star) + rng.uniform(-0.5, 0.5, (16, n)), rng.uniform(-1, 1, (16, n))], 1)
    f1 = np.asarray(jax.jit(jax.vmap(cl.plant_field))(jnp.asarray(X)))
    f2 = np.asarray(jax.jit(jax.vmap(cl.field))(jnp.asarray(X)))
    np.testing.assert_allclose(f1, f2, rtol=1e-10, atol=1e-10 * np.abs(f2).max())
    # simulate: H_d does not increase
    sim = pb.simulate(cl, X[:2], 1.0, n_points=101)
    assert np.all(np.diff(sim.Hd, axis=1) <= 1e-9 * sim.Hd[:, :1])
    cert = pb.certify(cl, n_samples=n_samples, n_boundary=n_samples // 2, n_verify=n_verify, empirical=False)
    tr = cert.true_local_rate
    for rc in (cert.corrected, cert.sharp, cert.optimized):
        assert rc.rate <= tr * (1 + 1e-9)
    assert cert.optimized.rate >= 0.9 * tr
    assert cert.samples_checked > n_samples + n_verify
    assert cert.timings["total"] > 0
    return cert


@pytest.mark.slow
def test_ur5_pipeline():
    cert = _pipeline("ur5", 1024, 2048)
    assert cert.canonical.n == 6
    # beta_max is exactly max K_I for the gravity-compensated law (ERRATA E9)
    assert cert.beta_max == pytest.approx(max(MODELS["ur5"].ki), rel=1e-9)


@pytest.mark.slow
def test_panda_pipeline():
    cert = _pipeline("panda", 2048, 4096)
    assert cert.canonical.n == 7


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_cli_certify_robot(capsys, name):
    from pbctune.cli._main import _main as cli

    n = 6 if name == "ur5" else 7
    rc = cli.main(
        [
            "certify",
            "--model",
            name,
            "--kp",
            ",".join(["20"] * n),
            "--ki",
            ",".join(["400"] * n),
            "--samples",
            "1024",
            "--verify-samples",
            "2048",
            "--json",
        ]
    )
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["optimized_rate"] <= d["true_local_rate"] * (1 + 1e-9)
    assert d["closed_loop"]["controller"] == "PID-PBC (35)"
