"""Issue 12: every script of the gallery (examples/) runs and writes its figure.

Each script runs in a subprocess with a temporary output folder (and, as the whole suite, without a
persistent compilation cache). Scripts whose docstring says ``Gallery: slow`` run in the slow job.
"""

from __future__ import annotations

import os
import pathlib
import re
import subprocess
import sys

import pytest

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"


def _scripts():
    for path in sorted(EXAMPLES.glob("*.py")):
        m = re.search(r"^Gallery: (fast|slow)$", path.read_text(), re.M)
        assert m, f"{path.name}: its docstring must say 'Gallery: fast' or 'Gallery: slow'"
        marks = [pytest.mark.slow] if m.group(1) == "slow" else []
        yield pytest.param(path, marks=marks, id=path.stem)


def test_there_are_examples():
    assert len(list(EXAMPLES.glob("*.py"))) >= 4


@pytest.mark.parametrize("script", list(_scripts()))
def test_example_runs_and_writes_its_figure(script, tmp_path):
    env = dict(os.environ, PBCTUNE_CACHE_DIR="off", MPLBACKEND="Agg")
    r = subprocess.run(
        [sys.executable, str(script), str(tmp_path)], capture_output=True, text=True, env=env, timeout=1800
    )
    assert r.returncode == 0, r.stderr[-4000:]
    figure = tmp_path / f"{script.stem}.png"
    assert figure.is_file() and figure.stat().st_size > 1000, r.stdout
    assert "wrote" in r.stdout
