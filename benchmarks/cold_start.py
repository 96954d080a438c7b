"""Cold and warm starts: ``pbctune certify --model pera`` and ``pbctune reproduce``, first and second run.

Run ``python benchmarks/cold_start.py [--only certify|reproduce] [--keep]``.

Each command runs as a fresh subprocess (a new Python and a new JAX), twice, with the persistent
compilation cache in a new, empty temporary folder (``PBCTUNE_CACHE_DIR``): the first run is a cold
start (a fresh install: nothing compiled), the second a warm start from the cache the first one
filled. A third run is the baseline: warm, but with the saved traced programs off
(``PBCTUNE_PROGRAM_CACHE=off``), which is how a warm start ran before they existed: every program is
traced again and only XLA's compilation comes from the cache. All happen in this run, on this machine. The targets of issue 12 (on 2 cores):

* second ``pbctune reproduce`` < 20 s;
* second ``pbctune certify --model pera`` < 8 s;
* first ``pbctune reproduce`` (fresh install) < 60 s.

Warm runs are repeated (``--repeats``, default 3) and the best counts; the cold run happens once per
empty cache. Wall-clock seconds of the whole subprocess (interpreter start, imports, compilation or cache loads,
computation, output) are printed with the cache's size after each run; the targets are reported as
met or missed, never asserted (tests do not depend on timings).
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time

COMMANDS = {
    "certify": ["certify", "--model", "pera", "--quiet"],
    "reproduce": ["reproduce", "--quiet", "--force"],
}
#: (command, run) -> target seconds.
TARGETS = {("reproduce", 2): 20.0, ("certify", 2): 8.0, ("reproduce", 1): 60.0}


def _pbctune() -> list:
    exe = shutil.which("pbctune")
    return [exe] if exe else [sys.executable, "-m", "pbctune.cli"]


def _cache_size(folder: str) -> tuple:
    k = b = 0
    for root, _, files in os.walk(folder):
        for f in files:
            k += f.endswith("-cache")
            b += os.path.getsize(os.path.join(root, f))
    return k, b


def run(name: str, cache: str, out: str, programs: bool = True) -> float:
    argv = _pbctune() + COMMANDS[name]
    if name == "reproduce":
        argv += ["--out", out]
    env = dict(os.environ, PBCTUNE_CACHE_DIR=cache)
    env["PBCTUNE_PROGRAM_CACHE"] = "on" if programs else "off"
    env.pop("TF_CPP_MIN_LOG_LEVEL", None)
    t0 = time.perf_counter()
    r = subprocess.run(argv, env=env, capture_output=True, text=True, cwd=out)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        sys.exit(f"{' '.join(argv)} failed with exit code {r.returncode}:\n{r.stderr[-3000:]}")
    alarms = [line for line in r.stderr.splitlines() if "cpu_aot_loader" in line or "SIGILL" in line]
    if alarms:
        print(f"    ! {len(alarms)} XLA cache-reload warnings printed to the user")
    return wall


def _load() -> str:
    try:
        return f"{os.getloadavg()[0]:.2f}"
    except OSError:  # pragma: no cover - not on every platform
        return "n/a"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=sorted(COMMANDS), help="one command only")
    ap.add_argument("--keep", action="store_true", help="keep the temporary cache folders (printed)")
    ap.add_argument(
        "--repeats", type=int, default=3, help="runs of each warm start (second, baseline); the best counts (default 3)"
    )
    args = ap.parse_args()
    print(f"python {platform.python_version()}, {os.cpu_count()} CPUs, {platform.machine()}, {platform.system()}")
    results = {}
    for name in [args.only] if args.only else ["certify", "reproduce"]:
        root = tempfile.mkdtemp(prefix=f"pbctune-cold-{name}-")
        cache = os.path.join(root, "cache")
        out = os.path.join(root, "out")
        os.makedirs(out)
        print(f"pbctune {' '.join(COMMANDS[name])}  (cache {cache}, empty)")
        for i in (1, 2, 3):
            label = {
                1: "first (cold, empty cache)",
                2: "second (warm, cache filled)",
                3: "baseline: warm, compiled only",
            }[i]
            walls = []
            for _ in range(1 if i == 1 else max(1, args.repeats)):  # a cold start happens once per cache
                walls.append(run(name, cache, out, programs=i != 3))
                k, b = _cache_size(cache)
                print(
                    f"  {label:30s} {walls[-1]:7.1f} s   cache: {k} compiled programs, {b / 2**20:.1f} MiB   "
                    f"load {_load()}"
                )
            results[(name, i)] = min(walls)
            if len(walls) > 1:
                print(f"  {'  best of ' + str(len(walls)):30s} {min(walls):7.1f} s")
        print(f"  speed-up of the warm start: {results[(name, 1)] / results[(name, 2)]:.1f}x")
        print(
            f"  speed-up of the saved traced programs (second run against the baseline, which traces every "
            f"program again with PBCTUNE_PROGRAM_CACHE=off): {results[(name, 3)] / results[(name, 2)]:.1f}x"
        )
        if args.keep:
            print(f"  kept {root}")
        else:
            shutil.rmtree(root, ignore_errors=True)
    print("targets (issue 12, 2 cores):")
    for (name, i), target in TARGETS.items():
        if (name, i) in results:
            v = results[(name, i)]
            run_name = "first" if i == 1 else "second"
            verdict = "met" if v < target else "MISSED"
            print(f"  {run_name:6s} pbctune {name:9s} {v:7.1f} s  < {target:4.0f} s  {verdict}")


if __name__ == "__main__":
    main()
