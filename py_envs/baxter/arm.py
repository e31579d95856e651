"""Baxter's right arm as the URDF gives it (Rethink's `baxter_description`, URDF; docs/BAXTER.md).

Everything else (the MuJoCo twin, the forward kinematics, the spec's `ee_box` chain, the real
driver's joint names) is built from these tables, so the twin and the constraint a planner sees
cannot drift apart.

Frames follow the URDF: each joint's origin is its child link's frame in the parent's, the joint
turns about that frame's z axis. The base is the torso frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Joint:
    name: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    lower: float
    upper: float
    effort: float  # Nm
    velocity: float  # rad/s


HALF_PI = math.pi / 2

# torso -> arm mount, a fixed joint.
MOUNT = Joint("right_torso_arm_mount", (0.024645, -0.219645, 0.118588), (0.0, 0.0, -0.7854), 0, 0, 0, 0)

# The six joints the task moves, in the order of the `joints` observation and of the action.
JOINTS = (
    Joint("right_s0", (0.055695, 0.0, 0.011038), (0.0, 0.0, 0.0), -1.70167993878, 1.70167993878, 50.0, 1.5),
    Joint("right_s1", (0.069, 0.0, 0.27035), (-HALF_PI, 0.0, 0.0), -2.147, 1.047, 100.0, 1.5),
    Joint("right_e0", (0.102, 0.0, 0.0), (HALF_PI, 0.0, HALF_PI), -3.05417993878, 3.05417993878, 50.0, 1.5),
    Joint("right_e1", (0.069, 0.0, 0.26242), (-HALF_PI, -HALF_PI, 0.0), -0.05, 2.618, 50.0, 1.5),
    Joint("right_w0", (0.10359, 0.0, 0.0), (HALF_PI, 0.0, HALF_PI), -3.059, 3.059, 15.0, 4.0),
    Joint("right_w1", (0.01, 0.0, 0.2707), (-HALF_PI, -HALF_PI, 0.0), -1.5708, 2.094, 15.0, 4.0),
)

# The seventh joint: the task holds it at W2_ANGLE, so for kinematics it is a fixed link.
W2 = Joint("right_w2", (0.115975, 0.0, 0.0), (HALF_PI, 0.0, HALF_PI), -3.059, 3.059, 15.0, 4.0)
W2_ANGLE = 0.0

# right_w2 -> right_hand, fixed. The hand frame's origin is the point the workspace box bounds.
HAND_XYZ = (0.0, 0.0, 0.11355)

# right_hand -> right_hand_camera, fixed; the lens looks along the hand's +z.
CAMERA_XYZ = (0.03825, 0.012, 0.015355)
CAMERA_RPY = (0.0, 0.0, -HALF_PI)

NAMES = tuple(j.name for j in JOINTS)
ALL_NAMES = (*NAMES, W2.name)  # what the robot's JointCommand names
LOWER = np.array([j.lower for j in JOINTS])
UPPER = np.array([j.upper for j in JOINTS])
VELOCITY = np.array([j.velocity for j in JOINTS])

# Link masses (kg) of the URDF's inertials, rounded; the twin puts each on a capsule.
MASSES = {
    "right_upper_shoulder": 5.70,
    "right_lower_shoulder": 3.23,
    "right_upper_elbow": 4.31,
    "right_lower_elbow": 2.07,
    "right_upper_forearm": 2.25,
    "right_lower_forearm": 1.61,
    "right_wrist": 0.35,
    "right_hand": 0.19,
}

# The paper's start distribution (Sec. V-B): the tube is in the hand camera's view around it.
MEAN_POSE = np.array([0.48, -1.23, -0.15, 1.42, 0.025, 1.35])
POSE_STD = np.array([0.05, 0.05, 0.05, 0.05, 0.05, 0.1])

# baxter_interface's move_to_joint_positions default threshold (rad).
SETTLE_THRESHOLD = 0.008726646
