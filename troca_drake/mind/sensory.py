"""The Sensory codelets (paper 4.1.1, Fig. 4): robot-interface outputs -> Sensory Memory.

Each codelet reads robot-interface ports (never ground truth) and writes one
``MemoryObject`` named after itself whose value is a Sensory Memory item
(``mind.memories``).  Malformed input is rejected, counted and skipped: a
sensory codelet never raises on what the world sends.

=====================  ===================================  ====================
codelet                inputs (robot interface)             output
=====================  ===================================  ====================
Camera                 aruco_json (the paper's JSON string)  camera
LaserRangeFinder       scan_front, scan_back                 laser
Socket                 inbox                                 socket
Battery                battery                               battery_level
SLAM                   slam_pose, slam_degraded              slam
Feedback               move_feedback, arm_feedback,          feedback
                       slot_occupancy, arm_issued, sent
=====================  ===================================  ====================

``arm_issued`` and ``sent`` come from the UR5 and Socket motor codelets: the
paper's Feedback codelet is "understood together with some of the Motor
Codelets", and tying feedback to the command that caused it needs both.
"""

from __future__ import annotations

import numpy as np

from troca_drake import robot_geometry as geo
from troca_drake.interfaces import ActionFeedback, LaserScan, TagDetections
from troca_drake.messages import Message, validate
from troca_drake.mind.codelet import Codelet
from troca_drake.mind.geometry import scan_points
from troca_drake.mind.memories import (BatterySensation, CameraSensation, FeedbackSensation,
                                       LaserSensation, SlamSensation, SocketSensation)
from troca_drake.mind.memory import MemoryObject
from troca_drake.mind.plans import SYSTEM1_PERIOD

SOCKET_WINDOW = 64        # messages kept in Sensory Memory; Perception consumes them by seq


class SensoryCodelet(Codelet):
    period = SYSTEM1_PERIOD


# ---- Camera ----------------------------------------------------------------------


def camera_proc(inputs: dict, malformed: int, params):
    text = inputs.get("aruco_json")
    if not isinstance(text, str) or not text:
        return {}, malformed
    try:
        dets = TagDetections.from_json(text)
    except (ValueError, TypeError):
        malformed += 1
        return {"camera": MemoryObject("Camera", CameraSensation(malformed=malformed))}, malformed
    return {"camera": MemoryObject("Camera", CameraSensation(inputs.get("time", 0.0), dets.left, dets.right,
                                                             malformed))}, malformed


class CameraCodelet(SensoryCodelet):
    """Paper 4.1.1: parses the ARUCO JSON into the tags seen by the left and right cameras."""

    inputs = {"aruco_json": ""}
    outputs = {"camera": MemoryObject("Camera", CameraSensation())}
    memory = 0
    clock = True
    proc = staticmethod(camera_proc)


# ---- Laser range finder ----------------------------------------------------------------


def laser_proc(inputs: dict, memory, params):
    front, back = inputs.get("scan_front"), inputs.get("scan_back")
    scans = [(s if isinstance(s, LaserScan) else None, mount)
             for s, mount in ((front, geo.LASER_FRONT), (back, geo.LASER_BACK))]
    parts = [scan_points(s, mount) for s, mount in scans]
    points = np.concatenate(parts) if parts else np.zeros((0, 2))
    points.flags.writeable = False
    faulted = any(s is None or not s.ranges for s, _ in scans)
    stamp = max((s.stamp for s, _ in scans if s is not None), default=0.0)
    return {"laser": MemoryObject("LaserRangeFinder", LaserSensation(stamp, points, faulted))}, memory


class LaserRangeFinderCodelet(SensoryCodelet):
    """Paper 4.1.1, Fig. 7: both S300 scans (541 beams each) as base-frame points."""

    inputs = {"scan_front": LaserScan, "scan_back": LaserScan}
    outputs = {"laser": MemoryObject("LaserRangeFinder", LaserSensation(points=np.zeros((0, 2))))}
    proc = staticmethod(laser_proc)


# ---- Socket ------------------------------------------------------------------------------


def socket_proc(inputs: dict, memory: tuple, params: str):
    """Keep the valid messages addressed to this robot (params: its name); count the rest once."""
    last_seq, malformed, window = memory
    inbox = inputs.get("inbox")
    entries = inbox if isinstance(inbox, tuple) else ()
    fresh = []
    for entry in entries:
        if not (isinstance(entry, tuple) and len(entry) == 2 and isinstance(entry[0], int)):
            continue    # not a delivery: the network never makes these, so nothing to count by seq
        seq, m = entry
        if seq <= last_seq:
            continue
        last_seq = max(last_seq, seq)
        if not isinstance(m, Message) or validate(m) is not None \
                or m.recipient not in (params, "*"):
            malformed += 1
            continue
        fresh.append((seq, m))
    if not fresh and (last_seq, malformed, window) == memory:
        return {}, memory
    window = (window + tuple(fresh))[-SOCKET_WINDOW:]
    memory = (last_seq, malformed, window)
    return {"socket": MemoryObject("Socket", SocketSensation(window, malformed))}, memory


class SocketCodelet(SensoryCodelet):
    """Paper 4.1.1: messages from the General Manager and the other robots."""

    inputs = {"inbox": tuple}
    outputs = {"socket": MemoryObject("Socket", SocketSensation())}
    memory = (0, 0, ())

    def __init__(self, robot: str, **kwargs):
        super().__init__(robot, params=robot, **kwargs)

    proc = staticmethod(socket_proc)


# ---- Battery -------------------------------------------------------------------------------


def battery_proc(inputs: dict, memory, params):
    v = inputs.get("battery")
    if v is None or not np.isfinite(v[0]):
        return {}, memory
    return {"battery_level": MemoryObject("Battery", BatterySensation(float(v[0])))}, memory


class BatteryCodelet(SensoryCodelet):
    """Paper 4.1.1: the state of charge."""

    inputs = {"battery": 1}
    outputs = {"battery_level": MemoryObject("Battery", BatterySensation())}
    proc = staticmethod(battery_proc)


# ---- SLAM ----------------------------------------------------------------------------------


def slam_proc(inputs: dict, memory, params):
    pose, degraded = inputs.get("slam_pose"), inputs.get("slam_degraded")
    if pose is None or not np.all(np.isfinite(pose)):
        return {}, memory
    flag = bool(degraded is not None and degraded[0] > 0.5)
    return {"slam": MemoryObject("SLAM", SlamSensation(float(pose[0]), float(pose[1]), float(pose[2]),
                                                       flag))}, memory


class SlamCodelet(SensoryCodelet):
    """Paper 4.1.1: the robot's (x, y, theta) from the SLAM node (not the simulator's truth)."""

    codelet_name = "SLAM"
    inputs = {"slam_pose": 3, "slam_degraded": 1}
    outputs = {"slam": MemoryObject("SLAM", SlamSensation())}
    proc = staticmethod(slam_proc)


# ---- Feedback -------------------------------------------------------------------------------


def feedback_proc(inputs: dict, memory, params):
    move, arm = inputs.get("move_feedback"), inputs.get("arm_feedback")
    occupancy = inputs.get("slot_occupancy")
    slots = tuple(bool(v > 0.5) for v in occupancy) if occupancy is not None else ()
    value = FeedbackSensation(
        move if isinstance(move, ActionFeedback) else ActionFeedback("move"),
        arm if isinstance(arm, ActionFeedback) else ActionFeedback("pick"),
        slots, tuple(inputs.get("arm_issued") or ()), tuple(inputs.get("sent") or ()))
    return {"feedback": MemoryObject("Feedback", value)}, memory


class FeedbackCodelet(SensoryCodelet):
    """Paper 4.1.1: moveToPosition / pickCommand / placeCommand concluded, and the internal slots."""

    inputs = {"move_feedback": ActionFeedback, "arm_feedback": ActionFeedback,
              "slot_occupancy": geo.DEFAULT_SLOTS, "arm_issued": tuple, "sent": tuple}
    outputs = {"feedback": MemoryObject("Feedback", FeedbackSensation())}
    proc = staticmethod(feedback_proc)

    def __init__(self, robot: str, slots: int = geo.DEFAULT_SLOTS, **kwargs):
        inputs = dict(type(self).inputs, slot_occupancy=slots)
        super().__init__(robot, inputs=inputs, **kwargs)


SENSORY_CODELETS = (CameraCodelet, LaserRangeFinderCodelet, SocketCodelet, BatteryCodelet, SlamCodelet,
                    FeedbackCodelet)
