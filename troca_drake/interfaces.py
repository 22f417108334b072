"""The robot interface: the paper's ROS topics and services as typed values.

The world side (drivers, sensors) produces and consumes these; the TROCA mind,
the baseline and the scripted controller use nothing else.  Commands are
edge-triggered by `request_id`: a new id starts a new action, and the feedback
carries the id back.  Every value is frozen, so it can sit in a Drake context
and be compared, hashed and logged.

Per-robot ports (exported from the factory diagram as ``<robot>.<port>``):

==================  ===========  =====================================================
port                kind         value
==================  ===========  =====================================================
move_to_position    input        ``MoveToPosition`` or None  (moveToPosition service)
arm_command         input        ``PickCommand`` / ``PlaceCommand`` or None
display_text        input        ``DisplayText``
move_feedback       output       ``ActionFeedback`` (action "move")
arm_feedback        output       ``ActionFeedback`` (action "pick" / "place")
slot_occupancy      output       vector, 1.0 where a deck slot holds a package
battery             output       vector [state of charge in 0..1]
odometry            output       vector [x, y, theta] wheel odometry, drifting
protective_stop     output       vector [1.0 while the S300 protective field holds the base]
==================  ===========  =====================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pydrake.common.value import AbstractValue, Value

# A pose as the paper gives it: (x, y, z, qx, qy, qz, qw).
Pose7 = tuple[float, float, float, float, float, float, float]

# Names of the per-robot interface ports, in the order above.
COMMAND_PORTS = ("move_to_position", "arm_command", "display_text")
SENSOR_PORTS = ("move_feedback", "arm_feedback", "slot_occupancy", "battery", "odometry",
                "protective_stop")


def abstract_value(model) -> AbstractValue:
    """An AbstractValue holding any Python value (None included)."""
    return Value[object](model)


def pose7_from_xyz_yaw(x: float, y: float, z: float, yaw: float) -> Pose7:
    """The Pose7 of a frame at (x, y, z) rotated by yaw about +z."""
    return (x, y, z, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def yaw_of_pose7(pose: Pose7) -> float:
    """The rotation about +z of a pose whose rotation is (close to) a pure yaw."""
    qx, qy, qz, qw = pose[3:]
    return math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))


@dataclass(frozen=True)
class MoveToPosition:
    """moveToPosition(x, y, theta): drive the base to a pose in the world (map) frame."""

    request_id: int
    x: float
    y: float
    theta: float  # rad


@dataclass(frozen=True)
class PickCommand:
    """pickCommand(pose, slot): pick the package at `pose7_in_robot` into deck slot `slot`.

    The pose is the package's grasp point (top-face centre) in the robot's base
    frame, as the robot perceives it from the package's AR tag.
    """

    request_id: int
    pose7_in_robot: Pose7
    slot: int


@dataclass(frozen=True)
class PlaceCommand:
    """placeCommand(pose, slot): place the package in deck slot `slot` at `pose7_in_robot`."""

    request_id: int
    slot: int
    pose7_in_robot: Pose7


ArmCommand = PickCommand | PlaceCommand


@dataclass(frozen=True)
class DisplayText:
    """The text on the robot's display (paper 4.1.3, Display Motor Codelet)."""

    lines: tuple[str, ...] = ()


# Feedback status values.
RUNNING = "running"
SUCCEEDED = "succeeded"
FAILED = "failed"


@dataclass(frozen=True)
class ActionFeedback:
    """`<action> concluded` feedback (paper 4.1.3), for the latest request id.

    `status` is "running" until the action ends, then "succeeded" or "failed";
    `reason` says why a failure happened.  `request_id` 0 means no request yet.
    """

    action: str = ""          # "move", "pick" or "place"
    request_id: int = 0
    status: str = SUCCEEDED
    reason: str = ""
    time: float = 0.0         # simulated time of the last status change, s

    @property
    def concluded(self) -> bool:
        return self.status != RUNNING
