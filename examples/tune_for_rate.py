"""Gains for a prescribed rate: `pbctune.synthesize` on the PERA arm, target 15 1/s, certified.

Prints the synthesized gains with their certified and true local rates, and plots the simulation
check of the synthesized loop.

Run: ``python examples/tune_for_rate.py [OUT_DIR]`` (writes tune_for_rate.png).
Gallery: slow
"""

from __future__ import annotations

import os
import sys

import pbctune


def main(out: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    arm = pbctune.models.pera()
    cl = pbctune.pid_pbc(arm, kp=[5, 15, 20], ki=[200, 250, 350], q_star=[-1.8, 1.57, 0.78])
    syn = pbctune.synthesize(cl, 15.0, progress=True)
    print(syn.summary())
    axes = syn.plot()
    fig = (axes[0] if hasattr(axes, "__len__") else axes).figure
    path = os.path.join(out, "tune_for_rate.png")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "."
    os.makedirs(out, exist_ok=True)
    main(out)
