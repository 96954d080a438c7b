"""Sweeps (issue 14): grids and samples of gains, equilibria and parameters; Dask execution; resume; files.

The default tests use the pendulum (cheap programs) and true local rates where
the figure compared does not need a certificate; one in-process sweep
certifies two configurations with reduced samples and is compared with the
command ``pbctune certify``. Worker processes import pbctune and compile
their own programs, so the tests that certify on workers, and the one that
kills a worker, are marked slow.
"""

from __future__ import annotations

import json
import os
import signal

import numpy as np
import pytest
import xarray as xr

import pbctune as pb
from pbctune._errors import InputError
from pbctune._sweep._evaluate import prove_available
from pbctune.cli import main

PEND = dict(kp=[1.0], ki=[10.0], q_star=[0.5])
GRID = ["kp=0.5,1,2", "q=0.2:0.8:3", "ki=-1,10"]  # ki = -1: inadmissible (K_I not positive definite)
FIGS = ("true_local_rate", "certified_rate", "proven_rate")
#: reduced certificate settings (n_boundary as `pbctune certify` uses, so that its figures compare)
CERT = dict(n_samples=128, n_boundary=2048, n_verify=256)
#: Certified rates must agree between execution modes: `certify` (its falsifier included) depends only on its
#: inputs and seed, and every mode passes the same ones.
CERT_RTOL = 1e-12


def _equal(a: xr.Dataset, b: xr.Dataset, tol=1e-12, cert_rtol=0.0):
    assert a.sizes == b.sizes
    for f in FIGS:
        x, y = a[f].values, b[f].values
        assert np.array_equal(np.isnan(x), np.isnan(y)), f
        rtol = cert_rtol if f != "true_local_rate" else 0.0
        np.testing.assert_allclose(x[~np.isnan(x)], y[~np.isnan(y)], rtol=rtol, atol=tol, err_msg=f)
    for s in ("status", "reason", "proof_status"):
        assert (a[s].values == b[s].values).all(), s
    for c in a.coords:
        np.testing.assert_array_equal(a[c].values, b[c].values)


@pytest.fixture(scope="module")
def grid():
    return pb.sweep("pendulum", GRID, certified=False, batch_size=4, **PEND)


# ---------------------------------------------------------------- specifications


@pytest.mark.parametrize(
    "spec, words",
    [
        ("kp", ["NAME=VALUES", "kp2=1:20:8"]),
        ("kx3=1:2:3", ["unknown quantity 'kx3'", "coordinates q", "m, l, g, b"]),
        ("kp=2:1:3", ["lo < hi"]),
        ("kp=1:2:0", ["integer >= 1"]),
        ("kp=1:2:2.5", ["integer >= 1"]),
        ("kp=1:2", ["needs a count", "--sample"]),
        ("kp=1,1,2", ["repeated values"]),
        ("kp=1,nan", ["NaN or inf"]),
        ("kp=a,b", ["expected numbers"]),
        ("kp=", ["no values"]),
        ("kp=1:2:3:4", ["lo:hi:count"]),
    ],
)
def test_bad_vary_specs_are_refused(spec, words, capsys):
    with pytest.raises(InputError) as e:
        pb.sweep("pendulum", [spec], certified=False, **PEND)
    for w in words:
        assert w in str(e.value)
    rc = main(["sweep", "--model", "pendulum", "--vary", spec, "--no-certify", "--out", "/nonexistent/never"])
    err = capsys.readouterr().err
    assert rc == 2 and "pbctune sweep: error:" in err and words[0] in err


def test_bad_combinations_are_refused(tmp_path, capsys):
    with pytest.raises(InputError, match="already varied"):
        pb.sweep("pendulum", ["kp=1,2", "kp1=1,2"], **PEND)
    with pytest.raises(InputError, match="bounds lo:hi"):
        pb.sweep("pendulum", ["kp=1,2"], sample=8, **PEND)
    with pytest.raises(InputError, match="without a count"):
        pb.sweep("pendulum", ["kp=1:2:3"], sample=8, **PEND)
    with pytest.raises(InputError, match="at least one varied quantity"):
        pb.sweep("pendulum", [], **PEND)
    with pytest.raises(InputError, match="not both"):
        pb.sweep("pendulum", ["kp=1,2"], workers=2, scheduler="tcp://127.0.0.1:1", certified=False, **PEND)
    with pytest.raises(InputError, match="model parameter 'I3'"):
        pb.sweep("pendulum", ["kp=1,2"], params={"I3": 1.0}, **PEND)
    with pytest.raises(InputError, match="not one a sweep can build"):
        pb.sweep("iwp", ["kv=1,2"], **PEND)
    with pytest.raises(InputError, match="resume needs the folder"):
        pb.sweep("pendulum", ["kp=1,2"], resume=True, **PEND)
    assert main(["sweep", "--model", "iwp", "--vary", "kv=1,2", "--out", str(tmp_path)]) == 2
    assert "IDA-PBC design" in capsys.readouterr().err
    assert main(["sweep", "--model", "pendulum", "--out", str(tmp_path)]) == 2
    assert "at least one --vary" in capsys.readouterr().err


# ---------------------------------------------------------------- figures


def test_true_rates_equal_local_rate_and_failures_are_recorded(grid):
    assert grid.sizes == {"kp": 3, "q": 3, "ki": 2}
    sysm = pb.models.pendulum()
    for kp in grid.kp.values:
        for q in grid.q.values:
            cl = pb.pid_pbc(sysm, [kp], [10.0], q_star=[q])
            assert grid.true_local_rate.sel(kp=kp, q=q, ki=10.0).item() == pytest.approx(pb.local_rate(cl), abs=1e-12)
    bad = grid.sel(ki=-1.0)
    assert (bad.status.values == "inadmissible").all()
    assert all("K_I must be positive definite" in r for r in bad.reason.values.ravel())
    assert np.isnan(bad.true_local_rate.values).all()
    assert (grid.sel(ki=10.0).status.values == "ok").all()
    assert (grid.proof_status.values == "not computed").all() and np.isnan(grid.proven_rate.values).all()
    attrs = grid.attrs
    assert attrs["model"] == "pendulum" and json.loads(attrs["kp"]) == [[1.0]] and attrs["pbctune_version"]
    assert json.loads(attrs["inputs"])["vary"][0] == {"name": "kp", "kind": "gain", "values": [0.5, 1.0, 2.0]}


def test_model_parameters_are_grouped_by_compiled_shape():
    from pbctune._sweep._models import recipe
    from pbctune._sweep._plan import make_plan
    from pbctune._sweep._spec import parse_vary

    rec = recipe("pendulum")
    varies = parse_vary(
        ["m=0.5,1", "kp=1,2,3"], gain_names=("kp1", "ki1", "kd1"), n=1, m=1, params=rec.varying, sample=False
    )
    plan = make_plan(varies, None, 1, sample=None, seed=0, batch_size=2)
    for b in plan.batches:
        assert len(set(b.columns["m"])) == 1  # a batch never mixes two systems
    ds = pb.sweep("pendulum", {"m": [0.5, 1.0], "kp": [1.0, 2.0, 3.0]}, certified=False, batch_size=2, **PEND)
    for m_ in (0.5, 1.0):
        cl = pb.pid_pbc(pb.models.pendulum(m=m_), [3.0], [10.0], q_star=[0.5])
        assert ds.true_local_rate.sel(m=m_, kp=3.0).item() == pytest.approx(pb.local_rate(cl), abs=1e-12)


@pytest.mark.slow  # ~60-150 s on 2 cores (compiles a certificate / starts two worker processes)
def test_certified_and_true_rates_equal_pbctune_certify(capsys, monkeypatch):
    # prove=True where certify cannot prove: recorded as NaN, "not computed" (the real proof: a slow test)
    monkeypatch.setattr("pbctune._sweep._evaluate.prove_available", lambda: False)
    ds = pb.sweep("pendulum", ["kp=1,2"], certified=True, prove=True, **CERT, **PEND)
    for kp in (1.0, 2.0):
        rc = main(
            ["certify", "--model", "pendulum", "--kp", str(kp), "--ki", "10", "--q-star", "0.5", "--json"]
            + ["--samples", "128", "--verify-samples", "256", "--no-simulate"]
        )
        d = json.loads(capsys.readouterr().out)
        assert rc == 0
        row = ds.sel(kp=kp)
        assert row.true_local_rate.item() == pytest.approx(d["true_local_rate"], abs=1e-12)
        assert row.certified_rate.item() == pytest.approx(d["certified_rate"], rel=CERT_RTOL)
        assert 0 < row.certified_rate.item() <= row.true_local_rate.item()
    assert (ds.proof_status.values == "not computed").all() and np.isnan(ds.proven_rate.values).all()


def test_quasi_random_sample_within_bounds_and_reproducible():
    a = pb.sweep("pendulum", {"kp": (0.5, 3.0), "q": (0.1, 0.9)}, sample=16, seed=3, certified=False, **PEND)
    b = pb.sweep("pendulum", ["kp=0.5:3", "q=0.1:0.9"], sample=16, seed=3, certified=False, **PEND)
    assert a.sizes == {"sample": 16}
    assert (a.kp.values >= 0.5).all() and (a.kp.values <= 3.0).all() and len(np.unique(a.kp.values)) == 16
    _equal(a, b, tol=0)
    np.testing.assert_allclose(
        a.true_local_rate.values, 2 * a.kp.values, rtol=1e-12
    )  # pendulum: rate = 2 kp (m l^2 = 1/4)


# ---------------------------------------------------------------- files, CLI


def test_cli_writes_dataset_csv_and_figures(tmp_path, grid, capsys):
    out = tmp_path / "run"
    argv = ["sweep", "--model", "pendulum", "--kp", "1", "--ki", "10", "--q-star", "0.5", "--no-certify"]
    argv += ["--batch-size", "4", "--json", "--out", str(out)] + [a for s in GRID for a in ("--vary", s)]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["configurations"] == 18 and summary["status"] == {"inadmissible": 9, "ok": 9}
    ds = xr.open_dataset(out / "sweep.nc", engine="scipy").load()
    _equal(ds, grid, tol=0)
    with open(out / "sweep.csv") as f:
        header = f.readline().strip().split(",")
        rows = f.readlines()
    assert header == ["kp", "q", "ki", "true_local_rate", "certified_rate", "proven_rate", "status", "reason"]
    assert len(rows) == 18
    assert (out / "sweep_true_local_rate.png").stat().st_size > 1000
    assert main(argv) == 2 and "already holds a sweep" in capsys.readouterr().err  # no silent overwrite


def test_poses_file_gives_a_workspace_map(tmp_path):
    poses = tmp_path / "poses.csv"
    poses.write_text("q\n0.1\n0.4\n# a comment\n0.7\n")
    out = tmp_path / "ws"
    ds = pb.sweep("pendulum", ["kp=1,2"], poses=str(poses), certified=False, out=out, **PEND)
    assert ds.sizes == {"pose": 3, "kp": 2}
    np.testing.assert_array_equal(ds.q.values, [0.1, 0.4, 0.7])
    assert (out / "workspace_true_local_rate.png").exists()
    assert open(out / "sweep.csv").readline().strip().startswith("pose,q,kp,true_local_rate")
    with pytest.raises(InputError, match="do not also vary an equilibrium"):
        pb.sweep("pendulum", ["q=0.1,0.2"], poses=str(poses), **PEND)
    (tmp_path / "bad.csv").write_text("1,2\n")
    with pytest.raises(InputError, match="rows of 1 joint values"):
        pb.sweep("pendulum", ["kp=1,2"], poses=str(tmp_path / "bad.csv"), **PEND)


# ---------------------------------------------------------------- faults


def test_interrupt_and_resume_compute_each_configuration_once(tmp_path, grid):
    out = tmp_path / "sweep"
    finished = []

    def stop_after_two(msg):
        if msg.startswith("batch "):
            finished.append(msg)
            if len(finished) == 2:
                raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        pb.sweep("pendulum", GRID, certified=False, batch_size=4, out=out, progress=stop_after_two, **PEND)
    parts = sorted((out / "parts").iterdir())
    assert len(parts) == 2 and not list(out.glob("sweep.*"))
    before = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in parts}
    with pytest.raises(InputError, match="different sweep"):
        pb.sweep("pendulum", GRID, certified=False, batch_size=3, out=out, resume=True, **PEND)

    resumed = []
    ds = pb.sweep(
        "pendulum", GRID, certified=False, batch_size=4, out=out, resume=True, progress=resumed.append, **PEND
    )
    computed = [m for m in resumed if m.startswith("batch ")]
    assert len(computed) == 5 - 2  # 18 configurations in batches of 4
    after = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (out / "parts").iterdir()}
    assert all(after[k] == v for k, v in before.items())  # the first run's parts were not rewritten
    index = [i for p in (out / "parts").iterdir() for i in json.loads(p.read_text())["index"]]
    assert sorted(index) == list(range(18))  # every configuration computed exactly once over both runs
    _equal(ds, grid, tol=0)


@pytest.mark.slow  # ~60-150 s on 2 cores (compiles a certificate / starts two worker processes)
def test_cluster_of_two_workers_with_two_devices_each_equals_in_process(grid):
    """Two worker processes (one thread each), each with two XLA CPU devices: batches go to both workers
    and each batch's vmapped program is sharded over the worker's two devices."""
    import jax
    from distributed import Client, LocalCluster

    env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu"}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0", env=env) as cluster:
        with Client(cluster) as client:
            ds = pb.sweep("pendulum", GRID, certified=False, batch_size=4, scheduler=client, **PEND)
            devices = client.run(lambda: len(jax.local_devices()))
            who = client.run(lambda dask_worker: len(dask_worker.data) + len(dask_worker.state.tasks))
    assert sorted(devices.values()) == [2, 2] and len(who) == 2
    _equal(ds, grid)


# ---------------------------------------------------------------- slow: certificates on workers, a worker killed

SLOW_GRID = ["kp=1,2,3", "ki=5,10"]


@pytest.fixture(scope="module")
def certified_in_process():
    return pb.sweep("pendulum", SLOW_GRID, certified=True, batch_size=1, **CERT, **PEND)


@pytest.mark.slow
def test_two_workers_equal_in_process_on_every_figure(certified_in_process):
    ds = pb.sweep("pendulum", SLOW_GRID, certified=True, batch_size=1, workers=2, **CERT, **PEND)
    _equal(ds, certified_in_process, cert_rtol=CERT_RTOL)
    assert np.isfinite(ds.certified_rate.values).all()


@pytest.mark.slow
def test_killing_a_worker_mid_sweep_loses_nothing(certified_in_process, tmp_path):
    from distributed import default_client

    killed = []

    def kill_one(msg):
        if msg.startswith("batch ") and not killed:
            pids = default_client().run(os.getpid)
            pid = sorted(pids.values())[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    ds = pb.sweep(
        "pendulum", SLOW_GRID, certified=True, batch_size=1, workers=2, out=tmp_path, progress=kill_one, **CERT, **PEND
    )
    assert killed
    _equal(ds, certified_in_process, cert_rtol=CERT_RTOL)
    assert len(list((tmp_path / "parts").iterdir())) == 6


@pytest.mark.slow
def test_proven_rate_through_certify_prove():
    if not prove_available():
        pytest.skip("this pbctune's certify has no prove=True yet")
    ds = pb.sweep("pendulum", ["kp=2"], certified=True, prove=True, prove_budget_s=60.0, **CERT, **PEND)
    status = ds.proof_status.item()
    assert status in ("proven", "refuted", "inconclusive")
    if status == "proven":
        assert 0 < ds.proven_rate.item() <= ds.certified_rate.item() + 1e-12
