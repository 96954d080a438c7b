"""A certificate of the PERA arm of Section 5 (gain set S1 of Table 1) and its envelope against simulation.

Prints the rate table (true local, empirical, paper (13), corrected, sharp, optimized) and plots
||x(t) - x*|| of simulated trajectories against the certified exponential envelopes.

Run: ``python examples/certify_pera.py [OUT_DIR]`` (writes certify_pera.png and certificate.json).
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
    cert = pbctune.certify(cl, n_samples=1024, n_verify=4096, progress=True)
    print(cert.summary())
    cert.to_json(os.path.join(out, "certificate.json"))
    ax = cert.plot()
    path = os.path.join(out, "certify_pera.png")
    ax.figure.savefig(path, dpi=110, bbox_inches="tight")
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "."
    os.makedirs(out, exist_ok=True)
    main(out)
