"""Issue 12: the persistent compilation cache (on by default, PBCTUNE_CACHE_DIR, `pbctune cache info|clear`).

The suite itself runs with the cache off (conftest.py); the cache is exercised here in temporary
folders only: in subprocesses (a fresh JAX configuration each) and through the commands' functions.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from pbctune import _config, cli
from pbctune.cli import _cache

#: Compiles one program (no minimum compile time) and reports the cache folder in use.
SNIPPET = textwrap.dedent(
    """
    import jax, jax.numpy as jnp
    import pbctune
    from pbctune._config import cache_dir
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    f = jax.jit(lambda x: jnp.sin(x) @ jnp.cos(x).T + 1.0)
    print(float(f(jnp.eye(3)).sum()))
    print("CACHE", cache_dir())
    """
)


def _run(env_value, tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("PBCTUNE_CACHE_DIR", "TF_CPP_MIN_LOG_LEVEL")}
    if env_value is not None:
        env["PBCTUNE_CACHE_DIR"] = env_value
    env["XDG_CACHE_HOME"] = str(tmp_path / "xdg")  # the platformdirs default, kept inside the temp dir
    r = subprocess.run([sys.executable, "-c", SNIPPET], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return r.stdout, r.stderr


@pytest.mark.slow  # compiles a new model (or a subprocess): over a minute on 2 cores
def test_warm_start_from_the_default_folder_without_alarming_messages(tmp_path):
    """Unset PBCTUNE_CACHE_DIR: the platform's user cache dir; the second process reloads without XLA's false alarm."""
    out1, err1 = _run(None, tmp_path)
    folder = tmp_path / "xdg" / "pbctune" / "jax" if sys.platform.startswith("linux") else None
    if folder is not None:
        assert f"CACHE {folder}" in out1
        assert [f for f in os.listdir(folder) if f.endswith("-cache")], "the first run wrote no compiled program"
    out2, err2 = _run(None, tmp_path)  # reloads from the cache
    assert out2 == out1
    for err in (err1, err2):
        assert "cpu_aot_loader" not in err and "SIGILL" not in err and "Assume version compatibility" not in err, err


def test_off_disables_and_a_folder_moves_the_cache(monkeypatch, tmp_path):
    import jax

    before = jax.config.values.get("jax_compilation_cache_dir")  # the test session's cache (conftest.py)
    try:
        jax.config.update("jax_compilation_cache_dir", None)
        monkeypatch.setenv("PBCTUNE_CACHE_DIR", "off")
        assert _config.enable_cache() is None and _config.cache_dir() is None
        monkeypatch.setenv("PBCTUNE_CACHE_DIR", str(tmp_path / "moved"))
        assert _config.enable_cache() == str(tmp_path / "moved") == _config.cache_dir()
        assert os.path.isdir(tmp_path / "moved")
    finally:
        jax.config.update("jax_compilation_cache_dir", before)


def test_cache_setting_reads_the_environment(monkeypatch, tmp_path):
    for off in ("off", "OFF", "0", "false", "none"):
        monkeypatch.setenv("PBCTUNE_CACHE_DIR", off)
        assert _config.cache_setting()[0] is None
    monkeypatch.setenv("PBCTUNE_CACHE_DIR", str(tmp_path / "c"))
    assert _config.cache_setting() == (str(tmp_path / "c"), "PBCTUNE_CACHE_DIR")
    monkeypatch.delenv("PBCTUNE_CACHE_DIR")
    folder, source = _config.cache_setting()
    assert folder == _config.default_cache_dir() and "platformdirs" in source
    assert folder.endswith(os.path.join("pbctune", "jax"))


def test_cache_info_and_clear(monkeypatch, tmp_path, capsys):
    folder = tmp_path / "cache"
    folder.mkdir()
    for i in range(3):
        (folder / f"jit_f-{i}-cache").write_bytes(b"x" * 100)
    (folder / "sub").mkdir()
    (folder / "exports").mkdir()
    for i in range(2):  # saved traced programs (pbctune._util._program_cache)
        (folder / "exports" / f"{i:064x}.jaxexport").write_bytes(b"y" * 10)
    monkeypatch.setattr(_cache, "cache_dir", lambda: str(folder))
    monkeypatch.setenv("PBCTUNE_CACHE_DIR", str(folder))
    assert cli.main(["cache", "info", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["enabled"] and d["folder"] == str(folder) and d["entries"] == 3 and d["bytes"] == 320
    assert d["saved_programs"] == 2
    assert cli.main(["cache", "info"]) == 0
    assert "3 compiled programs, 2 saved traced programs" in capsys.readouterr().out
    assert cli.main(["cache", "clear"]) == 0
    assert "removed 3 compiled programs" in capsys.readouterr().out
    assert os.listdir(folder) == []


def test_cache_off_info_and_clear(monkeypatch, capsys):
    monkeypatch.setattr(_cache, "cache_dir", lambda: None)
    monkeypatch.setenv("PBCTUNE_CACHE_DIR", "off")
    assert cli.main(["cache", "info"]) == 0
    assert "compilation cache: off" in capsys.readouterr().out
    assert cli.main(["cache", "clear"]) == 2
    assert "the compilation cache is off" in capsys.readouterr().err


def test_the_test_session_shares_one_fresh_cache():
    """conftest.py: every process of a test run uses the session's own folder, never the user's cache."""
    folder = os.environ["PBCTUNE_TEST_CACHE"]
    assert os.environ["PBCTUNE_CACHE_DIR"] == folder
    if folder.lower() != "off":
        assert _config.cache_dir() == folder != _config.default_cache_dir()


@pytest.mark.parametrize("argv", [["cache"], ["cache", "purge"]])
def test_cache_needs_an_action(argv, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 2


@pytest.mark.parametrize("setting, quiet", [("folder", True), ("off", False)])
def test_xla_log_is_quieted_whenever_the_cache_is_on(setting, quiet, tmp_path):
    """XLA logs "Assume version compatibility" for every cached program on any host: quiet while the cache is on."""
    env = {k: v for k, v in os.environ.items() if k not in ("PBCTUNE_CACHE_DIR", "TF_CPP_MIN_LOG_LEVEL")}
    env["PBCTUNE_CACHE_DIR"] = str(tmp_path / "c") if setting == "folder" else "off"
    code = "import os, pbctune; print(os.environ.get('TF_CPP_MIN_LOG_LEVEL'))"
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (r.stdout.strip() == "3") is quiet
