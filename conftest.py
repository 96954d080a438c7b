"""One compilation cache for the whole test session, shared by the xdist workers and the CLI subprocesses.

Compilation dominates the default test run on a small CPU, and the worker processes compile many of the
same programs (the PERA certificate's, the pendulum's, ...). The controller process creates an empty
folder before the workers start; every process of the session (workers, ``pbctune`` subprocesses, the
doctests) uses it as ``PBCTUNE_CACHE_DIR``, and the controller removes it at the end. Each session starts
empty, so a test run never depends on what an earlier one compiled. ``PBCTUNE_TEST_CACHE=off`` runs
without a cache; ``PBCTUNE_TEST_CACHE=FOLDER`` uses (and keeps) that folder.
"""

from __future__ import annotations

import os
import shutil
import tempfile

_VAR = "PBCTUNE_TEST_CACHE"
_OWNED = _VAR not in os.environ  # True in the controller (or a run without xdist); the workers inherit the folder
if _OWNED:
    os.environ[_VAR] = tempfile.mkdtemp(prefix="pbctune-test-cache-")
os.environ["PBCTUNE_CACHE_DIR"] = os.environ[_VAR]  # read by pbctune when it is imported


def pytest_unconfigure(config):
    if _OWNED:
        shutil.rmtree(os.environ[_VAR], ignore_errors=True)
