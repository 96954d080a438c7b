"""IDA-PBC of an underactuated system: the inertia-wheel pendulum (Ortega et al. 2002), upright.

The pendulum is unactuated; the IDA-PBC design shapes the energy through the matching PDEs (18).
Its certificate needs natural damping on the unactuated pendulum (condition C3 of Proposition 3,
Section 3.4 of the paper), here b = (0.01, 0.01) N m s/rad.

Run: ``python examples/ida_pbc_iwp.py [OUT_DIR]`` (writes ida_pbc_iwp.png).
Gallery: slow
"""

from __future__ import annotations

import os
import sys

import pbctune


def main(out: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    iwp = pbctune.models.inertia_wheel_pendulum(damping=[0.01, 0.01])
    cl = pbctune.models.iwp_ida_pbc(iwp)
    cert = pbctune.certify(cl, n_samples=1024, n_verify=4096, progress=True)
    print(cert.summary())
    ax = cert.plot()
    path = os.path.join(out, "ida_pbc_iwp.png")
    ax.figure.savefig(path, dpi=110, bbox_inches="tight")
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "."
    os.makedirs(out, exist_ok=True)
    main(out)
