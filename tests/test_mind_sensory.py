"""The Sensory codelets (paper 4.1.1): robot-interface values -> Sensory Memory, pure procs and LeafSystems."""

from __future__ import annotations

import math

import numpy as np
import pytest

from troca_drake import robot_geometry as geo
from troca_drake.interfaces import (FAILED, RUNNING, SCAN_BEAMS, SUCCEEDED, ActionFeedback, LaserScan,
                                    TagDetection, TagDetections)
from troca_drake.messages import Message, claim_granted, requests, status
from troca_drake.mind import sensory
from troca_drake.mind.memories import (ArmIssued, BatterySensation, CameraSensation, FeedbackSensation,
                                       SlamSensation, SocketSensation)

ROBOT = "troca_1"


def run_once(system, inputs: dict, t: float = 0.0, ctx=None):
    """Fix `inputs` on `system`, run one forced cycle at time `t`; returns the context."""
    ctx = ctx or system.CreateDefaultContext()
    for name, value in inputs.items():
        system.GetInputPort(name).FixValue(ctx, value)
    ctx.SetTime(t)
    system.ExecuteForcedEvents(ctx, publish=False)
    return ctx


DETS = TagDetections(0.0, left=(TagDetection(1, (0.1, -0.2, 1.5, 0.0, 0.0, 0.0, 1.0)),),
                     right=(TagDetection(200, (-0.05, 0.1, 0.8, 0.0, 0.707107, 0.0, 0.707107)),
                            TagDetection(14, (0.3, 0.0, 2.25, 0.0, 0.0, 0.0, 1.0))))


# ---- Camera ---------------------------------------------------------------------------


def test_camera_proc_parses_the_aruco_json():
    out, malformed = sensory.camera_proc({"aruco_json": DETS.to_json(), "time": 1.7}, 0, None)
    assert malformed == 0
    cam = out["camera"].value
    assert isinstance(cam, CameraSensation)
    assert cam.stamp == 1.7 and cam.malformed == 0
    assert cam.left == DETS.left and cam.right == DETS.right
    # empty JSON lists: nothing seen, still a valid reading
    out, _ = sensory.camera_proc({"aruco_json": "[[],[]]", "time": 2.0}, 0, None)
    assert out["camera"].value.left == () and out["camera"].value.right == ()


@pytest.mark.parametrize("text", ["not json", "[[]]", '[[{"id": 1}],[]]', '[[{"id": "x", "pose": [0,0,0,0,0,0,1]}],[]]',
                                  '[[{"id": 1, "pose": [0, 0, 0]}], []]', '{"left": []}',
                                  # not JSON numbers / not an id: a pose with NaN or Infinity, a boolean id
                                  '[[{"id": 1, "pose": [NaN, 0, 1, 0, 0, 0, 1]}], []]',
                                  '[[], [{"id": 1, "pose": [0, 0, Infinity, 0, 0, 0, 1]}]]',
                                  '[[{"id": true, "pose": [0, 0, 1, 0, 0, 0, 1]}], []]'])
def test_camera_proc_counts_a_malformed_string_without_raising(text):
    out, malformed = sensory.camera_proc({"aruco_json": text, "time": 0.5}, 3, None)
    assert malformed == 4
    assert out["camera"].value.malformed == 4
    assert out["camera"].value.left == () and out["camera"].value.right == ()


def test_camera_proc_ignores_a_missing_string():
    assert sensory.camera_proc({"aruco_json": "", "time": 0.0}, 2, None) == ({}, 2)
    assert sensory.camera_proc({"aruco_json": None, "time": 0.0}, 2, None) == ({}, 2)


def test_camera_codelet_as_a_leaf_system():
    c = sensory.CameraCodelet(ROBOT)
    assert c.get_name() == f"{ROBOT}.CameraCodelet"
    ctx = run_once(c, {"aruco_json": DETS.to_json()}, t=0.4)
    mo = c.GetOutputPort("camera").Eval(ctx)
    assert mo.value.left == DETS.left and mo.value.right == DETS.right
    assert mo.value.stamp == pytest.approx(0.4) and mo.timestamp == pytest.approx(0.4)
    run_once(c, {"aruco_json": "{broken"}, t=0.5, ctx=ctx)
    mo = c.GetOutputPort("camera").Eval(ctx)
    assert mo.value.malformed == 1 and mo.value.left == ()
    assert c.memory_value(ctx) == 1


# ---- Laser range finder ---------------------------------------------------------------------


def _scan(hits: dict, stamp=0.0, frame=""):
    ranges = [math.inf] * SCAN_BEAMS
    for i, r in hits.items():
        ranges[i] = r
    return LaserScan(stamp, frame, tuple(ranges))


def _expected_point(mount, beam, r):
    a = mount[3] + LaserScan().angle_min + beam * LaserScan().angle_increment
    return (mount[0] + r * math.cos(a), mount[1] + r * math.sin(a))


def test_laser_proc_turns_scans_into_base_frame_points():
    front = _scan({270: 2.0, 100: 1.0, 5: 40.0}, stamp=1.0)      # 40 m: beyond range_max, dropped
    back = _scan({0: 1.5}, stamp=1.2)
    out, _ = sensory.laser_proc({"scan_front": front, "scan_back": back}, None, None)
    laser = out["laser"].value
    assert not laser.faulted and laser.stamp == pytest.approx(1.2)
    pts = laser.points
    assert pts.shape == (3, 2) and not pts.flags.writeable
    # beam 270 is the front scanner's axis (45 deg in the base frame), from its mount corner
    lf = geo.LASER_FRONT
    np.testing.assert_allclose(pts[1], (lf[0] + 2.0 * math.cos(math.pi / 4), lf[1] + 2.0 * math.sin(math.pi / 4)),
                               atol=1e-9)
    np.testing.assert_allclose(pts[0], _expected_point(lf, 100, 1.0), atol=1e-9)
    # the back scanner's first beam: -135 deg mount, -135 deg beam = +90 deg in the base frame
    lb = geo.LASER_BACK
    np.testing.assert_allclose(pts[2], (lb[0], lb[1] + 1.5), atol=1e-9)


def test_laser_proc_flags_a_faulted_scanner():
    out, _ = sensory.laser_proc({"scan_front": _scan({270: 2.0}), "scan_back": None}, None, None)
    assert out["laser"].value.faulted and out["laser"].value.points.shape == (1, 2)
    out, _ = sensory.laser_proc({"scan_front": _scan({270: 2.0}), "scan_back": LaserScan(ranges=())}, None, None)
    assert out["laser"].value.faulted


def test_laser_codelet_as_a_leaf_system():
    c = sensory.LaserRangeFinderCodelet(ROBOT)
    ctx = run_once(c, {"scan_front": _scan({270: 3.0}, stamp=0.2), "scan_back": _scan({}, stamp=0.2)}, t=0.2)
    laser = c.GetOutputPort("laser").Eval(ctx).value
    lf = geo.LASER_FRONT
    np.testing.assert_allclose(laser.points, [[lf[0] + 3 * math.cos(math.pi / 4), lf[1] + 3 * math.sin(math.pi / 4)]],
                               atol=1e-9)
    assert not laser.faulted


# ---- Socket ------------------------------------------------------------------------------------


def _granted(msg_id, rid, recipient=ROBOT):
    return claim_granted("gm", recipient, msg_id, 1.0, rid, 200, "a_in", "shelf_1.L1S1")


def test_socket_proc_keeps_valid_messages_for_the_robot_once_each():
    good = _granted(1, 5)
    broadcast = requests("gm", "*", 2, 1.0, [(5, 200, "a_in", "shelf_1.L1S1", 0.0)])
    other = _granted(3, 6, recipient="troca_2")
    invalid = Message(4, "gm", ROBOT, "claim_granted", (("request_id", "five"),), 1.0)   # bad type, missing keys
    junk = "not a message"
    inbox = ((1, good), (2, broadcast), (3, other), (4, invalid), (5, junk))
    out, memory = sensory.socket_proc({"inbox": inbox}, (0, 0, ()), ROBOT)
    sens = out["socket"].value
    assert isinstance(sens, SocketSensation)
    assert sens.messages == ((1, good), (2, broadcast))
    assert sens.malformed == 3             # the invalid message, the junk, and the one for troca_2
    # the same inbox again: nothing new, nothing recounted
    out2, memory2 = sensory.socket_proc({"inbox": inbox}, memory, ROBOT)
    assert out2 == {} and memory2 == memory
    # a later delivery is appended; the earlier seqs are not repeated
    later = _granted(6, 7)
    out3, memory3 = sensory.socket_proc({"inbox": inbox + ((6, later),)}, memory2, ROBOT)
    assert out3["socket"].value.messages == ((1, good), (2, broadcast), (6, later))
    assert out3["socket"].value.malformed == 3
    assert [seq for seq, _ in out3["socket"].value.messages].count(1) == 1


def test_socket_proc_window_is_bounded():
    inbox = tuple((k, _granted(k, k)) for k in range(1, sensory.SOCKET_WINDOW + 11))
    out, _ = sensory.socket_proc({"inbox": inbox}, (0, 0, ()), ROBOT)
    seqs = [s for s, _ in out["socket"].value.messages]
    assert len(seqs) == sensory.SOCKET_WINDOW and seqs[-1] == sensory.SOCKET_WINDOW + 10
    assert seqs == sorted(seqs)


def test_socket_codelet_as_a_leaf_system():
    c = sensory.SocketCodelet(ROBOT)
    good = status(ROBOT, "gm", 1, 0.0, 1.0, 2.0, 0.0, 0.5)    # addressed to the GM, not to this robot
    mine = _granted(2, 9)
    ctx = run_once(c, {"inbox": ((1, good), (2, mine))}, t=0.1)
    sens = c.GetOutputPort("socket").Eval(ctx).value
    assert sens.messages == ((2, mine),) and sens.malformed == 1


# ---- Battery and SLAM ---------------------------------------------------------------------------


def test_battery_proc_ignores_nan():
    assert sensory.battery_proc({"battery": np.array([math.nan])}, None, None) == ({}, None)
    assert sensory.battery_proc({"battery": None}, None, None) == ({}, None)
    out, _ = sensory.battery_proc({"battery": np.array([0.42])}, None, None)
    assert out["battery_level"].value == BatterySensation(pytest.approx(0.42))


def test_battery_codelet_as_a_leaf_system():
    c = sensory.BatteryCodelet(ROBOT)
    ctx = run_once(c, {"battery": [math.nan]}, t=0.1)
    assert c.GetOutputPort("battery_level").Eval(ctx).value.level == 1.0    # the initial value stays
    run_once(c, {"battery": [0.3]}, t=0.2, ctx=ctx)
    assert c.GetOutputPort("battery_level").Eval(ctx).value.level == pytest.approx(0.3)
    run_once(c, {"battery": [math.nan]}, t=0.3, ctx=ctx)
    assert c.GetOutputPort("battery_level").Eval(ctx).value.level == pytest.approx(0.3)


def test_slam_proc_ignores_nan_and_reads_the_degraded_flag():
    nan_pose = {"slam_pose": np.array([1.0, math.nan, 0.0]), "slam_degraded": np.array([0.0])}
    assert sensory.slam_proc(nan_pose, None, None) == ({}, None)
    out, _ = sensory.slam_proc({"slam_pose": np.array([1.0, 2.0, 0.5]), "slam_degraded": np.array([1.0])}, None, None)
    assert out["slam"].value == SlamSensation(1.0, 2.0, 0.5, True)
    out, _ = sensory.slam_proc({"slam_pose": np.array([1.0, 2.0, 0.5]), "slam_degraded": None}, None, None)
    assert out["slam"].value.degraded is False


def test_slam_codelet_as_a_leaf_system():
    c = sensory.SlamCodelet(ROBOT)
    assert c.get_name() == f"{ROBOT}.SLAM"
    ctx = run_once(c, {"slam_pose": [3.0, 4.0, -1.0], "slam_degraded": [0.0]}, t=0.1)
    assert c.GetOutputPort("slam").Eval(ctx).value == SlamSensation(3.0, 4.0, -1.0, False)
    run_once(c, {"slam_pose": [math.nan, 4.0, -1.0], "slam_degraded": [1.0]}, t=0.2, ctx=ctx)
    assert c.GetOutputPort("slam").Eval(ctx).value == SlamSensation(3.0, 4.0, -1.0, False)


# ---- Feedback ------------------------------------------------------------------------------------


def test_feedback_proc_bundles_feedback_slots_and_motor_records():
    move = ActionFeedback("move", 65, FAILED, "blocked", 3.0)
    arm = ActionFeedback("pick", 66, RUNNING)
    issued = (ArmIssued(66, "pick", 1, 200),)
    sent = (("claim.5.65", 3),)
    out, _ = sensory.feedback_proc({"move_feedback": move, "arm_feedback": arm,
                                    "slot_occupancy": np.array([0.0, 1.0, 0.2, 0.9]),
                                    "arm_issued": issued, "sent": sent}, None, None)
    assert out["feedback"].value == FeedbackSensation(move, arm, (False, True, False, True), issued, sent)
    # missing / wrong values give defaults, never an exception
    out, _ = sensory.feedback_proc({"move_feedback": "junk", "arm_feedback": None, "slot_occupancy": None,
                                    "arm_issued": None, "sent": None}, None, None)
    fb = out["feedback"].value
    assert fb.move == ActionFeedback("move") and fb.arm == ActionFeedback("pick")
    assert fb.slots == () and fb.arm_issued == () and fb.sent == ()


def test_feedback_codelet_as_a_leaf_system():
    c = sensory.FeedbackCodelet(ROBOT, slots=2)
    assert c.GetInputPort("slot_occupancy").size() == 2
    move = ActionFeedback("move", 3, SUCCEEDED)
    ctx = run_once(c, {"move_feedback": move, "slot_occupancy": [1.0, 0.0], "sent": (("k", 1),)}, t=0.1)
    fb = c.GetOutputPort("feedback").Eval(ctx).value
    assert fb.move == move and fb.slots == (True, False) and fb.sent == (("k", 1),)
    assert fb.arm == ActionFeedback("pick") and fb.arm_issued == ()
