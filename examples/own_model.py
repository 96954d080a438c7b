"""Your own model: a double pendulum written as a `pbctune.MechanicalSystem` factory.

The function `double_pendulum` is the factory that ``pbctune --model examples/own_model.py:double_pendulum``
calls (no arguments, returns a MechanicalSystem); run as a script, this file closes the loop with
PID-PBC and plots the true local rate (-max Re of the linearization's eigenvalues) against a scale
of the damping gain K_P, the knob that Section 4 of the paper tunes.

Run: ``python examples/own_model.py [OUT_DIR]`` (writes own_model.png).
Gallery: fast
"""

from __future__ import annotations

import os
import sys

import jax.numpy as jnp
import numpy as np

import pbctune

#: Point masses (kg) on massless rods (m), gravity (m/s^2): SI units throughout.
M1, M2, L1, L2, G = 1.0, 0.5, 0.7, 0.5, 9.81


def double_pendulum() -> pbctune.MechanicalSystem:
    """A fully actuated double pendulum, angles from the downward vertical (q = 0 hangs down)."""

    def M(q):
        c = jnp.cos(q[1])
        m11 = (M1 + M2) * L1**2 + M2 * L2**2 + 2 * M2 * L1 * L2 * c
        m12 = M2 * L2**2 + M2 * L1 * L2 * c
        return jnp.array([[m11, m12], [m12, M2 * L2**2]])

    def U(q):
        return -G * ((M1 + M2) * L1 * jnp.cos(q[0]) + M2 * L2 * jnp.cos(q[0] + q[1]))

    return pbctune.MechanicalSystem(
        M,
        U,
        2,
        name="double pendulum",
        params={"joint_names": ["shoulder", "elbow"], "q_star": [0.3, -0.2], "m1": M1, "m2": M2},
        assumptions=("point masses on massless rods, no friction",),
    )


def main(out: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    system = double_pendulum()
    scales = np.geomspace(0.05, 20.0, 25)
    rates = []
    for s in scales:
        cl = pbctune.pid_pbc(system, kp=[1.0 * s, 0.5 * s], ki=[20.0, 10.0], q_star=[0.3, -0.2])
        rates.append(pbctune.local_rate(cl))
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.semilogx(scales, rates, "o-", ms=3)
    ax.set_xlabel("K_P scale (K_P = scale * diag(1, 0.5))")
    ax.set_ylabel("true local rate [1/s]")
    ax.set_title("double pendulum under PID-PBC (21), K_I = diag(20, 10)")
    ax.grid(True, which="both", alpha=0.3)
    path = os.path.join(out, "own_model.png")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    print(f"best rate {max(rates):.4g} 1/s at K_P scale {scales[int(np.argmax(rates))]:.3g}; wrote {path}")
    return path


if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "."
    os.makedirs(out, exist_ok=True)
    main(out)
