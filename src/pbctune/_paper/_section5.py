"""The data of the paper's Section 5: PERA gain sets (Table 1), q*, rest pose, joint names, claims."""

from __future__ import annotations

__all__ = ["PERA_REST_POSE", "JOINT_NAMES"]


#: Default initial configuration (rad), at rest: the arm's rest pose.
PERA_REST_POSE = (-2.9, -0.45, 0.01)


#: Names of the PERA joints of Section 5.
JOINT_NAMES = ("shoulder yaw Y_S", "elbow pitch P_E", "elbow yaw Y_E")


#: The claims of Section 5: (id, faster set, slower set, joint index or None, paper's wording).
PAPER_CLAIMS = (
    (
        "S1>S2",
        "S1",
        "S2",
        None,
        'Fig. 2, effect of K_I (K_I3 = 350 in S1, 200 in S2): "the rate of convergence of S1 is faster than the '
        'rate of convergence of S2"',
    ),
    ("S1>S2 in q3", "S1", "S2", 2, 'Fig. 2: "which is verified, particularly in Y_E"'),
    (
        "S1>S3",
        "S1",
        "S3",
        None,
        'Fig. 3, effect of K_P (K_P2 = 15 in S1, 1 in S3): "the rate of convergence of S1 is faster than the rate '
        'of convergence of S3"',
    ),
    ("S1>S3 in q2", "S1", "S3", 1, 'Fig. 3: "which is verified, particularly for P_E and Y_E" (P_E)'),
    ("S1>S3 in q3", "S1", "S3", 2, 'Fig. 3: "which is verified, particularly for P_E and Y_E" (Y_E)'),
)


#: The certificates whose envelopes are drawn and checked (the valid ones).
ENVELOPES = ("corrected", "sharp", "optimized")


#: Table 1 of the paper (PERA): K_P, K_I, K_D = 0.
PERA_GAIN_SETS = {
    "S1": {"kp": [5.0, 15.0, 20.0], "ki": [200.0, 250.0, 350.0], "kd": [0.0, 0.0, 0.0]},
    "S2": {"kp": [5.0, 15.0, 20.0], "ki": [200.0, 250.0, 200.0], "kd": [0.0, 0.0, 0.0]},
    "S3": {"kp": [5.0, 1.0, 20.0], "ki": [200.0, 250.0, 350.0], "kd": [0.0, 0.0, 0.0]},
}


#: q* of Section 5.
PERA_Q_STAR = [-1.8, 1.57, 0.78]
