"""Fixed dimensions of the TROCA robot (MiR100 base, UR5 arm, deck slots, gripper).

One place for the numbers that the model files, the scenario validation, the
drivers and the controllers must agree on.  Lengths in metres, masses in kg,
angles in radians.  Frames: the base frame B sits on the floor at the centre of
the footprint, +x forward, +z up.
"""

import math

import numpy as np

# MiR100 base (published footprint 890 x 580 mm, deck at 352 mm, ~67 kg).
BASE_LENGTH = 0.89
BASE_WIDTH = 0.58
DECK_HEIGHT = 0.352
BASE_MASS = 67.0
# Radius of the circle that encloses the footprint, used for clearance checks.
FOOTPRINT_RADIUS = math.hypot(BASE_LENGTH / 2, BASE_WIDTH / 2)

# MiR100 drive limits used by moveToPosition (datasheet 1.5 m/s; MiR ROS 1.5 rad/s).
MAX_SPEED = 1.5            # m/s
MAX_ACCEL = 0.7            # m/s^2
MAX_JERK = 2.0             # m/s^3
MAX_YAW_RATE = 1.0         # rad/s
MAX_YAW_ACCEL = 1.5        # rad/s^2
MAX_YAW_JERK = 4.0         # rad/s^3

# S300 scanners on the front-left and rear-right corners, looking out at 45 degrees.
LASER_HEIGHT = 0.20
LASER_FRONT = (BASE_LENGTH / 2, BASE_WIDTH / 2, LASER_HEIGHT, math.radians(45))
LASER_BACK = (-BASE_LENGTH / 2, -BASE_WIDTH / 2, LASER_HEIGHT, math.radians(-135))

# Left and right RGB cameras (paper Fig. 5): on the deck front corners, looking
# forward-left and forward-right and slightly down at the spot/shelf heights.
CAMERA_HEIGHT = 0.75
CAMERA_LEFT = (0.30, 0.22, CAMERA_HEIGHT, math.radians(60))
CAMERA_RIGHT = (0.30, -0.22, CAMERA_HEIGHT, math.radians(-60))
# Both look down by this much below the horizontal (URDF frames camera_left / camera_right).
CAMERA_TILT = math.radians(15)

# UR5 base_link mounted on the deck, forward of centre, z up.
ARM_MOUNT = (0.25, 0.0, DECK_HEIGHT)
# Simple parallel gripper: the tool centre point is this far along tool0's z.
GRIPPER_LENGTH = 0.12
# A pick or place descends vertically onto the grasp point from this far above it.
APPROACH_HEIGHT = 0.12

# Internal package slots on the deck, behind the arm: (x, y) of each slot centre.
SLOT_POSITIONS = ((-0.05, 0.14), (-0.05, -0.14), (-0.27, 0.14), (-0.27, -0.14))
DEFAULT_SLOTS = len(SLOT_POSITIONS)

# Packages are boxes; a package's pose is the centre of its top face (the grasp
# point), z up.  The AR tag is printed on the top face and on the front face.
PACKAGE_SIZE = (0.16, 0.16, 0.12)

# A robot serving a spot or shelf slot stands facing it, with the grasp point
# this far ahead of the base centre (0.55 m in front of the arm base).
APPROACH_STANDOFF = ARM_MOUNT[0] + 0.55

# A robot counts as docked at a charger within these tolerances of its dock pose.
DOCK_TOLERANCE = 0.10
DOCK_YAW_TOLERANCE = math.radians(10)

# moveToPosition reports success within these tolerances (issue: 2 cm, 1 degree).
MOVE_TOLERANCE = 0.02
MOVE_YAW_TOLERANCE = math.radians(1.0)
# A pick succeeds only if a package lies within this distance of the commanded pose.
PICK_TOLERANCE = 0.03


def outline_distance(points_xy, pose) -> np.ndarray:
    """Distance of each world point (N x 2) from the footprint of a base at pose (x, y, theta); 0 inside."""
    p = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = p[:, 0] - pose[0], p[:, 1] - pose[1]
    ex = np.maximum(np.abs(c * dx + s * dy) - BASE_LENGTH / 2, 0.0)
    ey = np.maximum(np.abs(-s * dx + c * dy) - BASE_WIDTH / 2, 0.0)
    return np.hypot(ex, ey)


def slot_pose_in_base(slot: int) -> tuple[float, float, float]:
    """Grasp point (top-face centre) of a package standing in deck slot `slot`."""
    x, y = SLOT_POSITIONS[slot]
    return (x, y, DECK_HEIGHT + PACKAGE_SIZE[2])
