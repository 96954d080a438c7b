"""A robot from a URDF: a planar two-link arm, its mass matrix against the closed form, locked joints.

`pbctune.models.from_urdf` reads the URDF (standard-library XML, no robotics library) and builds
M(q) by the composite rigid body algorithm in JAX. This script checks M(q) against the textbook
closed form, then plots the true local rate of the default command-line controller (law (35),
gains of the documented rule) against the rule's natural frequency, and locks the elbow
(``--lock elbow=0.5`` on the command line) to get a one-joint arm.

Run: ``python examples/urdf_arm.py [OUT_DIR]`` (writes planar2.urdf and urdf_arm.png).
Gallery: slow
"""

from __future__ import annotations

import os
import sys

import numpy as np

import pbctune
from pbctune import default_gains, default_pose

P = dict(m1=1.3, m2=0.8, l1=0.6, c1=0.25, c2=0.2, I1=0.021, I2=0.012)

URDF = f"""<?xml version="1.0"?>
<robot name="planar2">
  <link name="base"/>
  <link name="link1"><inertial><origin xyz="{P["c1"]} 0 0"/><mass value="{P["m1"]}"/>
    <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="{P["I1"]}"/></inertial></link>
  <link name="link2"><inertial><origin xyz="{P["c2"]} 0 0"/><mass value="{P["m2"]}"/>
    <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.011" iyz="0" izz="{P["I2"]}"/></inertial></link>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="link1"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="2" effort="50" velocity="5"/></joint>
  <joint name="elbow" type="revolute"><parent link="link1"/><child link="link2"/>
    <origin xyz="{P["l1"]} 0 0"/><axis xyz="0 0 1"/><limit lower="-1" upper="2" effort="50" velocity="5"/></joint>
</robot>
"""


def M_closed(q):
    c = np.cos(q[1])
    m11 = P["m1"] * P["c1"] ** 2 + P["I1"] + P["m2"] * (P["l1"] ** 2 + P["c2"] ** 2 + 2 * P["l1"] * P["c2"] * c)
    m12 = P["m2"] * (P["c2"] ** 2 + P["l1"] * P["c2"] * c) + P["I2"]
    return np.array([[m11 + P["I2"], m12], [m12, P["m2"] * P["c2"] ** 2 + P["I2"]]])


def main(out: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = os.path.join(out, "planar2.urdf")
    with open(path, "w") as fh:
        fh.write(URDF)
    arm = pbctune.models.from_urdf(path, gravity=(0.0, -9.81, 0.0))
    q = np.array([0.4, 0.7])
    err = np.abs(np.asarray(arm.M(q)) - M_closed(q)).max()
    print(f"{arm.name}: n = {arm.n}, joints {arm.params['joint_names']}, max |M - M_closed| = {err:.2e}")
    # the rule's natural frequency omega: one system, so one compilation serves every gain set
    omegas = np.linspace(1.0, 12.0, 12)
    qs = default_pose(arm)
    rates = []
    for w in omegas:
        kp, ki, kd = default_gains(arm, qs, True, omega=w)
        rates.append(pbctune.local_rate(pbctune.pid_pbc(arm, kp, ki, kd, q_star=qs, gravity_compensation=True)))
    # --lock elbow=0.5: a one-joint arm (the elbow merged into link 1)
    one = pbctune.models.from_urdf(path, gravity=(0.0, -9.81, 0.0), locked_joints={"elbow": 0.5})
    q1 = default_pose(one)
    r1 = pbctune.local_rate(pbctune.pid_pbc(one, *default_gains(one, q1, True), q_star=q1, gravity_compensation=True))
    print(f"locked elbow: n = {one.n}, joints {one.params['joint_names']}, true local rate {r1:.6g} 1/s (omega = 5)")
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot(omegas, rates, "o-", ms=3, label="both joints free (n = 2)")
    ax.plot(omegas, omegas, "k--", lw=0.8, label="omega (a decoupled joint's rate)")
    ax.plot([5.0], [r1], "s", label="elbow locked at 0.5 rad (n = 1)")
    ax.set_xlabel("omega of the default gain rule [rad/s]")
    ax.set_ylabel("true local rate [1/s]")
    ax.set_title("planar arm from URDF: K_P = 2 omega M_ii(q*), K_I = omega^2 M_ii(q*), law (35)")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    fig_path = os.path.join(out, "urdf_arm.png")
    fig.savefig(fig_path, dpi=110, bbox_inches="tight")
    print(f"wrote {fig_path}")
    return fig_path


if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "."
    os.makedirs(out, exist_ok=True)
    main(out)
