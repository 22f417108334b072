"""The Perception codelet (paper 4.1.2): Sensory Memory -> the Percept."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.math import RotationMatrix

from troca_drake import factory
from troca_drake import messages as msgs
from troca_drake import robot_geometry as geo
from troca_drake.interfaces import RUNNING, SUCCEEDED, ActionFeedback, TagDetection
from troca_drake.mind import perception as pc
from troca_drake.mind.memories import (ArmIssued, BatterySensation, CameraSensation, FeedbackSensation, Grant,
                                       LaserSensation, OpenRequest, SlamSensation, SocketSensation)
from troca_drake.mind.memory import MemoryObject
from troca_drake.mind.motivation import EnergyInput, HumanCareInput

ROBOT = "troca_1"


@pytest.fixture(scope="module")
def fmap(one_cell):
    return pc.FactoryMap.from_scenario(one_cell, ROBOT, factory.static_map(one_cell))


def slam(x, y, th):
    return MemoryObject("SLAM", SlamSensation(x, y, th))


def laser(points_base):
    pts = np.asarray(points_base, float).reshape(-1, 2)
    pts.flags.writeable = False
    return MemoryObject("LaserRangeFinder", LaserSensation(0.0, pts, False))


def camera(left=(), right=(), stamp=0.0):
    return MemoryObject("Camera", CameraSensation(stamp, tuple(left), tuple(right)))


def feedback(move=ActionFeedback("move"), arm=ActionFeedback("pick"), slots=(False,) * 4, issued=(), sent=()):
    return MemoryObject("Feedback", FeedbackSensation(move, arm, tuple(slots), tuple(issued), tuple(sent)))


def socket(*messages):
    return MemoryObject("Socket", SocketSensation(tuple((k + 1, m) for k, m in enumerate(messages))))


def perceive(fmap, memory=None, t=0.0, pose=(6.0, 5.0, 0.0), **inputs):
    inputs = dict(inputs, time=t, slam=slam(*pose))
    out, memory = pc.perception_proc(inputs, memory or pc.initial_memory(fmap), fmap)
    return out, memory


# ---- tags -------------------------------------------------------------------------------


def expected_camera_rotation(mount) -> np.ndarray:
    """R_BC built independently: a forward-looking camera (optical axis = base +x, image right = -y,
    image down = -z), tilted down by CAMERA_TILT about its horizontal axis, then yawed by the mount yaw."""
    R_forward = RotationMatrix(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))
    return (RotationMatrix.MakeZRotation(mount[3]) @ RotationMatrix.MakeYRotation(geo.CAMERA_TILT)
            @ R_forward).matrix()


@pytest.mark.parametrize("side", [0, 1])
def test_tag_in_base_uses_the_drake_camera_convention(side):
    mount = (geo.CAMERA_LEFT, geo.CAMERA_RIGHT)[side]
    R = expected_camera_rotation(mount)
    # optical axis forward-ish and down by the tilt; image down has a negative z
    assert R[2, 2] == pytest.approx(-math.sin(geo.CAMERA_TILT))
    assert R[2, 1] < 0
    p_C = np.array([0.1, -0.05, 1.5])
    p, R_BT = pc.tag_in_base(side, (*p_C, 0.0, 0.0, 0.0, 1.0))
    np.testing.assert_allclose(p, R @ p_C + np.array(mount[:3]), atol=1e-9)
    np.testing.assert_allclose(R_BT, R, atol=1e-9)


def test_a_detected_tag_lands_at_its_world_position(fmap):
    pose = (6.0, 5.0, 0.3)
    p_C = np.array([0.2, 0.1, 1.8])
    det = TagDetection(14, (*p_C, 0.0, 0.0, 0.0, 1.0))       # tag 14 marks shelf_1.L1S1
    out, _ = perceive(fmap, t=1.0, pose=pose, camera=camera(right=[det]))
    p_B = expected_camera_rotation(geo.CAMERA_RIGHT) @ p_C + np.array(geo.CAMERA_RIGHT[:3])
    c, s = math.cos(pose[2]), math.sin(pose[2])
    expected = (pose[0] + c * p_B[0] - s * p_B[1], pose[1] + s * p_B[0] + c * p_B[1], p_B[2])
    percept = out["percept"].value
    (tag,) = percept.visible_tags
    assert (tag.id, tag.kind, tag.name) == (14, "shelf_slot", "shelf_1.L1S1")
    assert (tag.x, tag.y, tag.z) == pytest.approx(expected, abs=1e-9)
    assert tag.distance == pytest.approx(float(np.linalg.norm(p_C)))
    assert tag.seen_at == 1.0
    assert percept.known_tag(14) == tag


def location_tag_seen(fmap, name, pose, side=0, stamp=0.0, package=0):
    """The detection of location `name`'s tag by camera `side` of a robot at `pose`, from the map's
    geometry, and of the front tag of `package` standing there (0: none)."""
    from pydrake.math import RotationMatrix as R_
    from troca_drake.systems.packages import front_tag_point
    from troca_drake.systems.world import facing_tag_pose, location_tag_point
    loc = fmap.locations[name]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    R_WB = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    mount = (geo.CAMERA_LEFT, geo.CAMERA_RIGHT)[side]
    R_WC = R_WB @ expected_camera_rotation(mount)
    p_WC = np.array([pose[0], pose[1], 0.0]) + R_WB @ np.array(mount[:3])
    dets = []
    for tag, point in ((loc.tag, location_tag_point(loc)), (package, front_tag_point(loc.grasp))):
        if tag:
            X_WT = facing_tag_pose(*point)
            p_C = R_WC.T @ (X_WT.translation() - p_WC)
            q = R_(R_WC.T @ X_WT.rotation().matrix()).ToQuaternion()
            dets.append(TagDetection(tag, (*p_C, q.x(), q.y(), q.z(), q.w())))
    return camera(left=dets if side == 0 else [], right=dets if side == 1 else [], stamp=stamp)


def test_a_slot_counts_as_viewed_only_with_the_whole_marker_in_the_image():
    """`_in_frame` against the cameras' own model: wherever it says a package marker would be
    in the image, turned up to CHECK_INCIDENCE, the geometric detector has every corner inside
    (seed 11, 1452.6 s: the centre 43-48 px from the edge at 0.64 m, a corner off it)."""
    from troca_drake.systems import camera as C
    params = C.GeometricParams()
    K_inv = np.linalg.inv(pc._K)
    facing = np.diag([1.0, -1.0, -1.0])     # upright, its normal (the tag's z) at the camera
    inside = 0
    for z in (0.5, 0.64, 1.0, 2.0, 3.5):
        for u in np.linspace(0.0, pc._IMAGE[0], 65):
            for v in (20.0, 240.0, 460.0):
                p_C = z * (K_inv @ np.array([u, v, 1.0]))
                if not pc._in_frame(p_C):
                    continue
                inside += 1
                for turn in np.radians([-50.0, -25.0, 0.0, 25.0, 50.0]):
                    c, s = math.cos(turn), math.sin(turn)
                    R_CT = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]) @ facing
                    obs = C.tag_observables(np.eye(3), np.zeros(3), pc._K, *pc._IMAGE, R_CT[None], p_C[None],
                                            np.array([pc._MARKER]), None, occlusion=False)
                    assert obs.margin_px[0] >= params.image_margin_px, (z, u, v, math.degrees(turn))
    assert inside > 150
    # The seed-11 frame is out; beyond 1.5 m the rule is the centre's 40 px, as before.
    assert not pc._in_frame(0.642 * (K_inv @ np.array([594.8, 338.5, 1.0])))
    assert pc._in_frame(2.0 * (K_inv @ np.array([pc._IMAGE[0] - 41.0, 240.0, 1.0])))


def test_a_location_in_close_view_for_three_frames_is_checked(fmap):
    name = "shelf_1.L1S1"
    gx, gy = fmap.locations[name].grasp[:2]
    # The left camera looks 60 degrees left of the heading: a robot heading 30 degrees looks north at the shelf.
    near, far = (gx - 0.5, gy - 2.4, math.radians(30)), (gx - 0.5, gy - 4.5, math.radians(30))
    assert pc.locations_viewed(location_tag_seen(fmap, name, near).value, near, fmap) == ((name, 0),)
    assert pc.locations_viewed(location_tag_seen(fmap, name, far).value, far, fmap) == ()
    # A person or a robot standing in the line of sight: no check (seed 19, 778 s: a package
    # behind a passing robot was reported missing); one standing aside does not matter.
    from troca_drake.systems.packages import front_tag_point
    c, s = math.cos(near[2]), math.sin(near[2])
    cam = (near[0] + c * geo.CAMERA_LEFT[0] - s * geo.CAMERA_LEFT[1], near[1] + s * geo.CAMERA_LEFT[0] + c * geo.CAMERA_LEFT[1])
    tx, ty = front_tag_point(fmap.locations[name].grasp)[:2]
    between = ((cam[0] + tx) / 2, (cam[1] + ty) / 2)
    seen_near = location_tag_seen(fmap, name, near).value
    assert pc.locations_viewed(seen_near, near, fmap, bodies=((*between, 0.25),)) == ()
    assert pc.locations_viewed(seen_near, near, fmap, bodies=((between[0] + 1.0, between[1], 0.25),)) == ((name, 0),)
    # From 1.3 m the lip of the level above hides the white border above a package's marker,
    # not the marker (the geometric camera reads it there too): checked.  From 0.8 m it hides
    # the marker's top: no check.
    close = (gx - 0.5, gy - 1.3, math.radians(30))
    assert pc.locations_viewed(location_tag_seen(fmap, name, close).value, close, fmap) == ((name, 0),)
    closer = (gx - 0.3, gy - 0.8, math.radians(30))
    assert pc.locations_viewed(location_tag_seen(fmap, name, closer).value, closer, fmap) == ()
    # A package standing there is matched to the location from the two tags of one frame, even
    # when SLAM's position is off by 30 cm (the association from world positions would fail).
    seen = location_tag_seen(fmap, name, near, package=300).value
    off = (near[0] + 0.3, near[1], near[2])
    assert pc.locations_viewed(seen, off, fmap) == ((name, 300),)
    assert pc.locations_viewed(location_tag_seen(fmap, name, far, package=300).value, far, fmap) == ((name, 300),)
    # The package tag's detection is off along the line of sight by a depth error of 0.3 m
    # (still matched); off across it by 0.12 m (inconclusive: no view); or by the 0.25 m to
    # the level above (another package's: the slot is in view and empty).
    def shifted(along=0.0, across=0.0):
        loc_det, pkg_det = seen.left
        p = np.asarray(pkg_det.pose[:3])
        ray = p / np.linalg.norm(p)
        side = np.cross(ray, (0.0, 1.0, 0.0))
        q = p + along * ray + across * side / np.linalg.norm(side)
        return camera(left=[loc_det, TagDetection(300, (*q, *pkg_det.pose[3:]))]).value
    seen = location_tag_seen(fmap, name, near, package=300).value
    assert pc.locations_viewed(shifted(along=0.3), near, fmap) == ((name, 300),)
    assert pc.locations_viewed(shifted(along=-0.3), near, fmap) == ((name, 300),)
    assert pc.locations_viewed(shifted(across=0.12), near, fmap) == ()
    assert pc.locations_viewed(shifted(along=0.6), near, fmap) == ()
    assert pc.locations_viewed(shifted(across=0.25), near, fmap) == ((name, 0),)
    # A spot is never checked empty (its package is still matched when seen).
    spot = fmap.locations["a_in"]
    sx, sy, _, syaw = spot.grasp
    facing_spot = (sx + 2.0 * math.cos(syaw), sy + 2.0 * math.sin(syaw), syaw + math.pi - math.radians(60))
    assert pc.locations_viewed(location_tag_seen(fmap, "a_in", facing_spot).value, facing_spot, fmap) == ()
    seen = location_tag_seen(fmap, "a_in", facing_spot, package=300).value
    assert pc.locations_viewed(seen, facing_spot, fmap) == (("a_in", 300),)
    # Seen side-on the package's face would be too oblique.
    oblique = (gx - 1.8, gy - 0.8, math.radians(-20))
    assert pc.locations_viewed(location_tag_seen(fmap, name, oblique).value, oblique, fmap) == ()
    mem = None
    for k, t in enumerate((1.0, 1.1, 1.2, 1.4)):      # frames at 1.0, 1.2, 1.4 (1.1 repeats the 1.0 frame)
        stamp = {1.0: 1.0, 1.1: 1.0, 1.2: 1.2, 1.4: 1.4}[t]
        out, mem = perceive(fmap, mem, t=t, pose=near, camera=location_tag_seen(fmap, name, near, stamp=stamp))
        assert out["percept"].value.checked == (((name, 1.4),) if t == 1.4 else ())
    # Package 201 belongs at shelf_1.L0S0, not here: nothing is missing at shelf_1.L1S1.
    assert out["percept"].value.discrepancies == ()
    # With a package in view there, each frame is a sighting and the location is not checked empty.
    mem = None
    for stamp in (1.0, 1.2, 1.4):
        out, mem = perceive(fmap, mem, t=stamp, pose=near,
                            camera=location_tag_seen(fmap, name, near, stamp=stamp, package=300))
    percept = out["percept"].value
    assert percept.checked == () and percept.sightings == ((name, 300, 1.4),)


def test_unknown_tags_are_unresolved_until_the_gm_explains_them(fmap):
    det = TagDetection(777, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0))
    out, mem = perceive(fmap, t=0.0, camera=camera(left=[det]))
    assert out["percept"].value.unresolved_tags == (777,)
    info = msgs.tag_info("gm", ROBOT, 1, 0.0, 777, True, "package", "777", "a_in")
    out, mem = perceive(fmap, mem, t=0.1, camera=camera(), socket=socket(info))
    p = out["percept"].value
    assert p.unresolved_tags == () and p.known_tag(777).kind == "package"


# ---- messages ------------------------------------------------------------------------------


def test_messages_update_requests_grants_rejections_and_answers(fmap):
    reqs = msgs.requests("gm", ROBOT, 10, 0.0, [(5, 200, "a_in", "shelf_1.L1S1", 1.0),
                                                 (6, 201, "shelf_1.L0S0", "a_out", 2.0)])
    granted = msgs.claim_granted("gm", ROBOT, 11, 0.0, 5, 200, "a_in", "shelf_1.L1S1")
    rejected = msgs.claim_rejected("gm", ROBOT, 12, 0.0, 6, "taken by troca_2")
    ok = msgs.accepted("gm", ROBOT, 13, 0.0, 3, "claim")            # answers our msg_id 3
    refused = msgs.rejected("gm", ROBOT, 14, 0.0, 4, "inventory_report", "unknown location")
    stray = msgs.accepted("gm", ROBOT, 15, 0.0, 99, "status")       # a msg_id we never sent
    sent = (("claim.5.65", 3), ("inventory..7", 4))
    out, mem = perceive(fmap, t=3.0, socket=socket(reqs, granted, rejected, ok, refused, stray),
                        feedback=feedback(sent=sent))
    p = out["percept"].value
    assert p.open_requests == (OpenRequest(5, 200, "a_in", "shelf_1.L1S1", 1.0),
                               OpenRequest(6, 201, "shelf_1.L0S0", "a_out", 2.0))
    assert p.open_count == 2 and out["transport_requests"].open_requests == 2
    assert p.grants == (Grant(5, 200, "a_in", "shelf_1.L1S1"),)
    assert p.rejected_claims == ((6, "taken by troca_2"),)
    assert p.acked == (("claim.5.65", "accepted", ""), ("inventory..7", "rejected", "unknown location"))
    assert p.sent == ("claim.5.65", "inventory..7")
    # the same socket window again: messages are applied once (by seq)
    out, mem = perceive(fmap, mem, t=3.1, socket=socket(reqs, granted, rejected, ok, refused, stray),
                        feedback=feedback(sent=sent))
    assert out["percept"].value.acked == p.acked and out["percept"].value.rejected_claims == p.rejected_claims
    # the GM accepts our 'delivered' for request 5: the grant ends, one request attended (3 s -> 10 s)
    delivered_ok = msgs.accepted("gm", ROBOT, 16, 0.0, 8, "delivered")
    window = SocketSensation(((1, reqs), (2, granted), (3, rejected), (4, ok), (5, refused), (6, stray),
                              (7, delivered_ok)))
    out, mem = perceive(fmap, mem, t=10.0, socket=MemoryObject("Socket", window),
                        feedback=feedback(sent=sent + (("delivered.5.70", 8),)))
    p = out["percept"].value
    assert p.grants == ()
    assert p.attended == 1 and p.mean_attend_time == pytest.approx(7.0)
    assert p.acked[-1] == ("delivered.5.70", "accepted", "")


# ---- cargo ----------------------------------------------------------------------------------


def test_pick_success_puts_the_tag_in_the_slot_and_place_clears_it(fmap):
    issued = (ArmIssued(70, "pick", 2, 200),)
    # running: nothing yet
    out, mem = perceive(fmap, t=1.0, feedback=feedback(arm=ActionFeedback("pick", 70, RUNNING), issued=issued))
    assert out["percept"].value.cargo == (0, 0, 0, 0)
    out, mem = perceive(fmap, mem, t=1.1, feedback=feedback(arm=ActionFeedback("pick", 70, SUCCEEDED),
                                                            slots=(False, False, True, False), issued=issued))
    assert out["percept"].value.cargo == (0, 0, 200, 0)
    assert out["percept"].value.free_slots() == (0, 1, 3)
    # a success for an arm request the motor never issued changes nothing
    out, mem = perceive(fmap, mem, t=1.2, feedback=feedback(arm=ActionFeedback("pick", 71, SUCCEEDED),
                                                            slots=(False, False, True, False), issued=issued))
    assert out["percept"].value.cargo == (0, 0, 200, 0)
    # the place of that package succeeds (the slot sensor still reads occupied this cycle)
    issued += (ArmIssued(72, "place", 2, 200),)
    out, mem = perceive(fmap, mem, t=1.3, feedback=feedback(arm=ActionFeedback("place", 72, SUCCEEDED),
                                                            slots=(False, False, True, False), issued=issued))
    assert out["percept"].value.cargo == (0, 0, 0, 0)


def test_a_slot_that_reads_empty_clears_the_cargo(fmap):
    issued = (ArmIssued(70, "pick", 1, 201),)
    done = ActionFeedback("pick", 70, SUCCEEDED)
    _, mem = perceive(fmap, t=1.0, feedback=feedback(arm=done, slots=(False, True, False, False), issued=issued))
    assert mem.cargo == (0, 201, 0, 0)
    out, _ = perceive(fmap, mem, t=1.1, feedback=feedback(arm=done, slots=(False,) * 4, issued=issued))
    assert out["percept"].value.cargo == (0, 0, 0, 0)


# ---- obstacles and humans --------------------------------------------------------------------


def arc(cx, cy, r, a0, a1, n):
    a = np.linspace(a0, a1, n)
    return np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=1)


def test_an_unmapped_cluster_near_the_robot_is_an_obstacle_and_mapped_structure_is_not(fmap):
    pose = (10.0, 5.0, 0.0)
    small = arc(-1.2, -1.0, 0.05, -math.pi / 2, math.pi / 2, 8)      # a small static thing on open floor
    shelf = np.stack([np.linspace(-3.0, -1.0, 40), np.full(40, 9.48 - 5.0)], axis=1)   # the shelf's face
    far = np.array([[-9.0, 3.0]] * 8) + np.arange(8)[:, None] * [0.0, 0.02]   # open floor 9.5 m away
    assert fmap.grid.occupied_at(np.array([[1.0, 8.0], [8.8, 4.0]])).tolist() == [False, False]
    out, _ = perceive(fmap, t=0.0, pose=pose, laser=laser(np.vstack([small, shelf, far])))
    p = out["percept"].value
    assert len(p.obstacles) == 1
    (o,) = p.obstacles
    centroid = small.mean(axis=0) + np.array(pose[:2])
    assert (o.x, o.y) == pytest.approx(tuple(centroid), abs=1e-9)
    assert o.kind == "object"
    assert p.closest_human_distance == math.inf and out["humans"].closest_human_distance == math.inf


def scan_of(fmap, pose, person=None, beams=541, reach=8.0):
    """The base-frame scan points a scanner at `pose` would return from the map's structure
    (marched in 1 cm steps), and from a person (x, y, radius) if given."""
    a = pose[2] + np.linspace(-0.75 * math.pi, 0.75 * math.pi, beams)
    d = np.arange(0.05, reach, 0.01)
    xs = pose[0] + np.cos(a)[:, None] * d
    ys = pose[1] + np.sin(a)[:, None] * d
    hit = fmap.grid.occupied_at(np.stack([xs.ravel(), ys.ravel()], axis=1)).reshape(xs.shape)
    r = np.where(hit.any(axis=1), d[np.argmax(hit, axis=1)], np.inf)
    if person is not None:
        px, py, pr = person[0] - pose[0], person[1] - pose[1], person[2]
        along = np.cos(a) * px + np.sin(a) * py
        miss = np.cos(a) * py - np.sin(a) * px
        inside = (np.abs(miss) < pr) & (along > 0)
        r = np.where(inside, np.minimum(r, along - np.sqrt(np.maximum(pr ** 2 - miss ** 2, 0.0))), r)
    ok = np.isfinite(r)
    world = np.stack([pose[0] + r[ok] * np.cos(a[ok]), pose[1] + r[ok] * np.sin(a[ok])], axis=1)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    rel = world - pose[:2]
    return np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], axis=1)


def test_structure_seen_through_a_pose_error_is_no_obstacle_and_a_person_beside_it_still_is(fmap):
    """The SLAM pose 13 cm off (seed 13, 650 s) put a shelf face's returns 14 cm in front of
    it, outside the map's margin: a standing 'person' the robot waited on for 1200 s.  The
    scan laid onto the map first explains them; a real person beside the shelf stays."""
    truth = (10.0, 8.45, math.pi / 2)                  # 1 m south of the shelf face (y = 9.48)
    estimate = (10.046, 8.322, math.pi / 2 - 0.0017)   # the SLAM pose: seed 13's error at 650 s
    scan = scan_of(fmap, truth)
    out, memory = perceive(fmap, t=0.0, pose=estimate, laser=laser(scan))
    p = out["percept"].value
    assert p.obstacles == () and p.closest_human_distance == math.inf
    dx, dy, dth = memory.map_correction
    # The correction undoes the pose error (in the world frame, at the robot): to a few mm.
    assert (dx, dy) == pytest.approx((truth[0] - estimate[0], truth[1] - estimate[1]), abs=0.01)
    assert dth == pytest.approx(truth[2] - estimate[2], abs=0.002)
    # Without the fit, the shelf face is an obstacle (what the old code saw).
    pts_w = pc.mg.to_world(scan, estimate)
    assert pc.mg.unexplained(pts_w, fmap.grid, pc.MAP_MARGIN).sum() > 20
    # A person 0.3 m in front of the shelf face, right ahead: one human, where they stand.
    person = (10.2, 9.48 - 0.3 - 0.25, 0.25)
    out, _ = perceive(fmap, t=0.0, pose=estimate, laser=laser(scan_of(fmap, truth, person)))
    (o,) = out["percept"].value.obstacles
    assert o.kind == "human"
    seen_at = np.array(estimate[:2]) + (np.array(person[:2]) - truth[:2])   # in the robot's own frame
    assert math.hypot(o.x - seen_at[0], o.y - seen_at[1]) < 0.25


def test_the_fit_is_skipped_only_when_no_correction_could_explain_a_free_point(fmap):
    """_fit_can_explain's bound: a point it calls out of reach stays unexplained under every
    correction align_to_map may return (shift <= ALIGN_MAX_SHIFT, turn <= ALIGN_MAX_TURN)."""
    rng = np.random.default_rng(3)
    centre = (10.0, 5.0)
    pts = np.array(centre) + rng.uniform(-5.0, 5.0, (4000, 2))
    r = np.hypot(pts[:, 0] - centre[0], pts[:, 1] - centre[1])
    near, far = r <= pc.FAR_RANGE, (r > pc.FAR_RANGE) & (r <= pc.MAX_OBSTACLE_RANGE)
    free = pc.mg.unexplained_near_far(pts, fmap.grid, near, pc.MAP_MARGIN, far, pc.FAR_MARGIN)
    out_of_reach = [k for k in np.flatnonzero(free)
                    if not pc._fit_can_explain(pts, np.arange(len(pts)) == k, near, far, fmap.grid)]
    within = [k for k in np.flatnonzero(free) if k not in set(out_of_reach)]
    assert len(out_of_reach) > 500 and len(within) > 50     # both kinds are in the sample
    idx = np.array(out_of_reach)
    for _ in range(200):
        shift = rng.uniform(0.0, pc.mg.ALIGN_MAX_SHIFT)
        angle = rng.uniform(0.0, 2.0 * math.pi)
        correction = (shift * math.cos(angle), shift * math.sin(angle),
                      rng.choice([-1.0, 1.0]) * rng.uniform(0.9, 1.0) * pc.mg.ALIGN_MAX_TURN)
        moved = pc.mg.move_points(pts[idx], centre, correction)
        assert pc.mg.unexplained_near_far(moved, fmap.grid, near[idx], pc.MAP_MARGIN, far[idx], pc.FAR_MARGIN).all()
    # And a lone person in open floor (4 m from any structure) starts no fit: the last
    # correction is kept.
    pose = (6.5, 5.25, 0.0)
    person = arc(1.0, 0.0, 0.25, math.pi / 2, 3 * math.pi / 2, 20)
    assert not pc._fit_can_explain(pc.mg.to_world(person, pose), np.ones(len(person), bool),
                                   np.ones(len(person), bool), np.zeros(len(person), bool), fmap.grid)
    kept = (0.01, -0.02, 0.001)
    memory = pc.replace(pc.initial_memory(fmap), map_correction=kept)
    _, memory = perceive(fmap, memory=memory, t=0.0, pose=pose, laser=laser(person))
    assert memory.map_correction == kept


def test_a_quarter_metre_cluster_is_a_human_at_the_right_distance(fmap):
    pose = (6.0, 5.0, 0.5)
    centre_b = np.array([1.5, 0.4])
    d = float(np.hypot(*centre_b))
    facing = math.atan2(-centre_b[1], -centre_b[0])           # the side facing the robot
    pts = arc(centre_b[0], centre_b[1], 0.25, facing - math.pi / 2, facing + math.pi / 2, 40)
    out, _ = perceive(fmap, t=0.0, pose=pose, laser=laser(pts))
    p = out["percept"].value
    (o,) = p.obstacles
    assert o.kind == "human"
    assert o.radius == pytest.approx(0.25, abs=0.01)
    # Percept.closest_human_distance is "body edge to the robot's outline": from the footprint
    # (0.89 x 0.58 m) to the person's centre, less the 0.25 m body radius (0.81 m here, where the
    # base centre is d - 0.25 = 1.30 m from the body).  The lasers see only the half of the
    # person facing the robot, whose nearest point is the body's edge.
    edge = float(geo.outline_distance([centre_b], (0.0, 0.0, 0.0))[0]) - 0.25
    assert edge < d - 0.25 - 0.4
    assert p.closest_human_distance == pytest.approx(edge, abs=0.02)
    assert out["humans"] == HumanCareInput(p.closest_human_distance)


# ---- exploration --------------------------------------------------------------------------------


def ring(r, n=180):
    return arc(0.0, 0.0, r, 0.0, 2 * math.pi * (1 - 1 / n), n)


def test_unknown_fraction_decreases_as_the_laser_sweeps(fmap):
    out, mem = perceive(fmap, t=0.0)                               # no laser at the first sweep
    u0 = out["percept"].value.unknown_fraction
    assert u0 == 1.0
    assert out["percept"].value.frontiers                          # unseen floor is offered
    for k in range(1, 5):                                          # cycles between sweeps: no change
        out, mem = perceive(fmap, mem, t=0.1 * k, laser=laser(ring(3.0)))
        assert out["percept"].value.unknown_fraction == u0
    out, mem = perceive(fmap, mem, t=0.5, laser=laser(ring(3.0)))  # cycle 5 sweeps
    u1 = out["percept"].value.unknown_fraction
    assert u1 < u0
    assert out["exploration"].unknown_fraction == u1
    for k in range(6, 11):
        out, mem = perceive(fmap, mem, t=0.1 * k, pose=(3.0, 6.0, 0.0), laser=laser(ring(3.0)))
    u2 = out["percept"].value.unknown_fraction
    assert u2 < u1
    f = out["percept"].value.frontiers
    dists = [math.hypot(x - 3.0, y - 6.0) for x, y in f]
    assert dists == sorted(dists)


# ---- pose, battery and the LeafSystem ---------------------------------------------------------------


def test_pose_velocity_and_battery(fmap):
    out, mem = perceive(fmap, t=0.0, pose=(6.0, 5.0, 0.0), battery_level=MemoryObject("Battery", BatterySensation(0.4)))
    assert out["battery"] == EnergyInput(0.4)
    out, mem = perceive(fmap, mem, t=0.5, pose=(6.5, 5.25, 0.1))
    p = out["percept"].value
    assert (p.x, p.y, p.theta) == (6.5, 5.25, 0.1)
    assert (p.vx, p.vy) == pytest.approx((1.0, 0.5))
    assert p.omega == pytest.approx(0.2)
    assert p.battery == 1.0                      # no battery reading: the default
    out, mem = perceive(fmap, mem, t=1.0, pose=(6.5, 5.25, 0.1 - 2 * math.pi + 0.05))   # across the wrap
    assert out["percept"].value.omega == pytest.approx(0.1)


def test_perception_proc_waits_for_slam(fmap):
    memory = pc.initial_memory(fmap)
    assert pc.perception_proc({"time": 0.0, "slam": None}, memory, fmap) == ({}, memory)


def test_perception_codelet_as_a_leaf_system(fmap):
    c = pc.PerceptionCodelet(ROBOT, fmap)
    ctx = c.CreateDefaultContext()
    c.GetInputPort("slam").FixValue(ctx, slam(6.0, 5.0, 0.2))
    c.GetInputPort("battery_level").FixValue(ctx, MemoryObject("Battery", BatterySensation(0.55)))
    c.GetInputPort("camera").FixValue(ctx, camera(left=[TagDetection(30, (0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 1.0))]))
    ctx.SetTime(0.3)
    c.ExecuteForcedEvents(ctx, publish=False)
    percept = c.GetOutputPort("percept").Eval(ctx)
    assert percept.name == "Percept" and percept.timestamp == pytest.approx(0.3)
    p = percept.value
    assert (p.time, p.x, p.y, p.theta, p.battery) == (pytest.approx(0.3), 6.0, 5.0, 0.2, 0.55)
    assert [t.kind for t in p.visible_tags] == ["charger"]
    assert c.GetOutputPort("battery").Eval(ctx) == EnergyInput(0.55)
