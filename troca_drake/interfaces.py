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
scan_front          output       ``LaserScan`` of the front-left S300      
scan_back           output       ``LaserScan`` of the rear-right S300      
tag_detections      output       ``TagDetections`` of both cameras         
aruco_json          output       the same, as the paper's ARUCO JSON string 
slam_pose           output       vector [x, y, theta] in the map frame
slam_degraded       output       vector [1.0 while SLAM runs on odometry alone]
outbox              input        messages.Window of Message, the robot's socket (network)
inbox               output       tuple of (delivery_seq, Message) delivered to the robot
==================  ===========  =====================================================
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from pydrake.common.value import AbstractValue, Value

# A pose as the paper gives it: (x, y, z, qx, qy, qz, qw).
Pose7 = tuple[float, float, float, float, float, float, float]

# Names of the per-robot interface ports, in the order above.
COMMAND_PORTS = ("move_to_position", "arm_command", "display_text", "outbox")
SENSOR_PORTS = ("move_feedback", "arm_feedback", "slot_occupancy", "battery", "odometry",
                "protective_stop", "scan_front", "scan_back", "tag_detections", "aruco_json",
                "slam_pose", "slam_degraded", "inbox")


def value_type(cls=None, *, eq: bool = True):
    """`@dataclass(frozen=True)` for values that live in Drake contexts.

    Drake clones a Python abstract value with copy.deepcopy before every
    unrestricted update.  These values are immutable all the way down (numbers,
    strings, tuples, other value types, read-only arrays), so a copy is the value
    itself.  ``@value_type(eq=False)`` is for values holding arrays: compared by
    identity.
    """
    def wrap(cls):
        cls = dataclass(frozen=True, eq=eq)(cls)
        cls.__copy__ = lambda self: self
        cls.__deepcopy__ = lambda self, memo: self
        return cls
    return wrap if cls is None else wrap(cls)


# Per dataclass: its field names, or None where dataclasses.replace must do the work.
_REPLACEABLE: dict[type, frozenset | None] = {}


def replace(obj, /, **changes):
    """``dataclasses.replace`` at a seventh of its cost (2 us against 14 for a Percept-sized value).

    The mind makes a new frozen value each time anything in it changes, some 800 a
    simulated second.  A dataclass without ``__post_init__``, whose instance dict holds
    just its fields, is copied dict to dict, which is what its generated ``__init__``
    does.  Anything else (a ``__post_init__``, an attribute cached beside the fields, a
    name that is not a field) goes to ``dataclasses.replace``, which also raises its errors.
    """
    cls = type(obj)
    try:
        names = _REPLACEABLE[cls]
    except KeyError:
        names = _REPLACEABLE[cls] = (None if hasattr(cls, "__post_init__") else
                                     frozenset(f.name for f in dataclasses.fields(cls)))
    state = getattr(obj, "__dict__", None)
    if names is None or state is None or len(state) != len(names) or not names.issuperset(changes):
        return dataclasses.replace(obj, **changes)
    new = object.__new__(cls)
    d = new.__dict__
    d.update(state)
    d.update(changes)
    return new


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


@value_type
class MoveToPosition:
    """moveToPosition(x, y, theta): drive the base to a pose in the world (map) frame."""

    request_id: int
    x: float
    y: float
    theta: float  # rad
    hold: bool = False  # stop where the motion now is and stay (x, y, theta unused); succeeds at once


@value_type
class PickCommand:
    """pickCommand(pose, slot): pick the package at `pose7_in_robot` into deck slot `slot`.

    The pose is the package's grasp point (top-face centre) in the robot's base
    frame, as the robot perceives it from the package's AR tag.
    """

    request_id: int
    pose7_in_robot: Pose7
    slot: int


@value_type
class PlaceCommand:
    """placeCommand(pose, slot): place the package in deck slot `slot` at `pose7_in_robot`."""

    request_id: int
    slot: int
    pose7_in_robot: Pose7


ArmCommand = PickCommand | PlaceCommand


@value_type
class DisplayText:
    """The text on the robot's display (paper 4.1.3, Display Motor Codelet)."""

    lines: tuple[str, ...] = ()


# Feedback status values.
RUNNING = "running"
SUCCEEDED = "succeeded"
FAILED = "failed"


@value_type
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


# ---- senses (paper 4.1.1, Figs. 4-7) ---------------------------------------------

# SICK S300 scan geometry (the paper's 541-beam, 270-degree scans).
SCAN_BEAMS = 541
SCAN_FOV = math.radians(270.0)
SCAN_ANGLE_MIN = -SCAN_FOV / 2
SCAN_ANGLE_INCREMENT = SCAN_FOV / (SCAN_BEAMS - 1)   # 0.5 degree
SCAN_RANGE_MAX = 30.0                               # m; a beam that hits nothing reads beyond it


@value_type
class LaserScan:
    """One S300 scan, as a ROS sensor_msgs/LaserScan: ranges from angle_min, counter-clockwise.

    Angles are in the scanner's frame (x along its axis).  `ranges[i]` is the
    distance along the beam at angle_min + i * angle_increment; a beam that
    hits nothing reads +inf (beyond range_max).
    """

    stamp: float = 0.0
    frame_id: str = ""
    ranges: tuple[float, ...] = ()
    angle_min: float = SCAN_ANGLE_MIN
    angle_increment: float = SCAN_ANGLE_INCREMENT
    range_max: float = SCAN_RANGE_MAX


@value_type
class TagDetection:
    """One AR tag seen by a camera: its id and Pose7 relative to the camera (paper 4.1.1)."""

    id: int
    pose: Pose7


@value_type
class TagDetections:
    """What the ARUCO node publishes: the tags seen by the left and the right camera."""

    stamp: float = 0.0
    left: tuple[TagDetection, ...] = ()
    right: tuple[TagDetection, ...] = ()

    def to_json(self) -> str:
        """The paper's ARUCO JSON string: [[left...],[right...]], each {"id", "pose"}."""
        import json
        side = lambda ds: [{"id": d.id, "pose": [round(float(v), 6) for v in d.pose]} for d in ds]
        return json.dumps([side(self.left), side(self.right)], separators=(",", ":"))

    @staticmethod
    def from_json(text: str, stamp: float = 0.0) -> "TagDetections":
        """Parse the ARUCO JSON string; raises ValueError naming what is malformed."""
        import json
        try:
            data = json.loads(text)
        except json.JSONDecodeError as error:
            raise ValueError(f"ARUCO JSON is not JSON: {error}") from None
        if not isinstance(data, list) or len(data) != 2:
            raise ValueError("ARUCO JSON must be a list of two lists [[left...],[right...]]")
        sides = []
        for k, side in enumerate(data):
            if not isinstance(side, list):
                raise ValueError(f"ARUCO JSON [{k}] must be a list of detections")
            out = []
            for j, entry in enumerate(side):
                if not isinstance(entry, dict) or "id" not in entry or "pose" not in entry:
                    raise ValueError(f"ARUCO JSON [{k}][{j}] must be an object with 'id' and 'pose'")
                pose, tag = entry["pose"], entry["id"]
                if isinstance(tag, bool) or not isinstance(tag, int) or tag < 0:
                    raise ValueError(f"ARUCO JSON [{k}][{j}]: 'id' must be a non-negative int, got {tag!r}")
                if not isinstance(pose, list) or len(pose) != 7 or not all(
                        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in pose):
                    raise ValueError(f"ARUCO JSON [{k}][{j}]: 'pose' must be 7 finite numbers")
                out.append(TagDetection(entry["id"], tuple(float(v) for v in pose)))
            sides.append(tuple(out))
        return TagDetections(stamp, sides[0], sides[1])
