"""The cameras and the ARUCO node (systems/camera.py), in both modes.

A one-robot scene with tags placed relative to the left camera: decoded poses
at 1, 2 and 3 m, occlusion by a box, out-of-view tags, fault windows, the
paper's JSON format and the geometric mode's determinism.
"""

from __future__ import annotations

import json
import math
import types

import numpy as np
import pytest
from pydrake.geometry import Box, GeometryInstance, IllustrationProperties, Mesh, PerceptionProperties
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from troca_drake.interfaces import TagDetections
from troca_drake.scenario import Fault, Robot, Scenario, Sensing
from troca_drake.systems import camera, tags
from troca_drake.systems.robot import add_robot, set_arm_default
from troca_drake.systems.ur5_kinematics import Q_HOME

DICT = "DICT_4X4_50"
# Measured in this scene (0.16 m tags, contour refinement, 0.5 px corner offset):
# position error 8.5 mm at 1.1 m, 31 mm at 2 m, 47 mm at 3.1 m (rotation <= 0.6 deg).  The rendered
# tolerance is 1.5 % of the distance plus 2 cm.
POS_TOL = lambda d: 0.02 + 0.015 * d
# A fronto-parallel tag is where IPPE's two solutions are closest: allow 30 deg.
ROT_TOL = math.radians(30.0)


def facing(x: float, y: float, z: float) -> RigidTransform:
    """A tag at (x, y, z) in the camera frame, facing the camera, upright in the image."""
    return RigidTransform(RotationMatrix(np.diag([1.0, -1.0, -1.0])), [x, y, z])


# id, full side, pose in camera_left's frame.  Far apart enough that none hides another.
TAGS = ((3, 0.16, facing(-0.4, 0.0, 1.0)),    # 1 m
        (7, 0.16, facing(0.0, 0.0, 2.0)),     # 2 m
        (11, 0.16, facing(0.6, 0.1, 3.0)),    # 3 m
        (13, 0.16, facing(2.5, 0.0, 1.0)),    # outside the field of view (68 deg off axis)
        (14, 0.16, facing(0.3, -0.3, 1.5)),   # behind the box below
        (15, 0.16, RigidTransform(RotationMatrix(np.diag([1.0, 1.0, 1.0])), [-0.3, 0.3, 1.5])))  # back to the camera
BOX = (RigidTransform([0.3, -0.3, 0.9]), (0.3, 0.3, 0.05))   # a plate between the camera and tag 14
SIZES = {tid: side for tid, side, _ in TAGS}


def build(mode: str, faults=(), seed: int = 0, cache_dir=None):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.01), builder)
    handles = add_robot(plant, "bot", (0.0, 0.0, 0.0))
    X_BC = plant.GetFrameByName("camera_left", handles.base).GetFixedPoseInBodyFrame()
    for tag_id, side, X_CT in TAGS:
        instance = GeometryInstance(X_BC @ X_CT, Mesh(tags.tag_mesh(tag_id, DICT, side, cache_dir)),
                                    tags.tag_geometry_name("test", tag_id))
        instance.set_illustration_properties(IllustrationProperties())
        instance.set_perception_properties(PerceptionProperties())
        plant.RegisterVisualGeometry(plant.world_body(), instance)
    X_CB, size = BOX
    plant.RegisterVisualGeometry(plant.world_body(), X_BC @ X_CB, Box(*size), "plate", np.array([0.5, 0.5, 0.5, 1]))
    plant.RegisterCollisionGeometry(plant.world_body(), X_BC @ X_CB, Box(*size), "plate", CoulombFriction(0.5, 0.5))
    plant.Finalize()
    set_arm_default(plant, handles, Q_HOME)
    nb, na = plant.num_actuated_dofs(handles.base), plant.num_actuated_dofs(handles.arm)
    builder.Connect(builder.AddSystem(ConstantVectorSource(np.zeros(2 * nb))).get_output_port(),
                    plant.get_desired_state_input_port(handles.base))
    builder.Connect(builder.AddSystem(ConstantVectorSource(np.concatenate([Q_HOME, np.zeros(na)]))).get_output_port(),
                    plant.get_desired_state_input_port(handles.arm))
    scenario = Scenario(seed=seed, robots=[Robot(name="bot", tag=40, pose=[0.0, 0.0, 0.0])],
                        sensing=Sensing(camera=mode, faults=[Fault("bot", *f) for f in faults]))
    ports = camera.add_cameras(builder, plant, scene_graph, {"bot": types.SimpleNamespace(handles=handles)},
                               scenario, DICT, sizes=SIZES)
    return builder.Build(), ports["bot"]


def run(mode: str, t: float, **kw):
    """Simulate to t; returns a function reading an output port, and the simulator."""
    diagram, ports = build(mode, **kw)
    simulator = Simulator(diagram)
    simulator.AdvanceTo(t)
    ctx = simulator.get_context()
    read = lambda name: ports[name].Eval(ports[name].get_system().GetMyContextFromRoot(ctx))
    return read, simulator


@pytest.fixture(scope="module")
def tag_cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("tags"))


@pytest.fixture(scope="module")
def rendered(tag_cache):
    read, _ = run("rendered", 0.25, cache_dir=tag_cache)
    return read


@pytest.fixture(scope="module")
def geometric(tag_cache):
    read, _ = run("geometric", 0.25, cache_dir=tag_cache)
    return read


def _truth(tag_id):
    X = next(X for tid, _, X in TAGS if tid == tag_id)
    return X.translation(), camera.quaternion_from_rotation(X.rotation().matrix())


@pytest.mark.parametrize("tag_id,distance", [(3, 1.0), (7, 2.0), (11, 3.0)])
def test_rendered_tag_decoded_at_distance(rendered, tag_id, distance):
    dets = rendered("tag_detections")
    by_id = {d.id: d for d in dets.left}
    assert tag_id in by_id, f"tag {tag_id} at {distance} m not decoded; saw {sorted(by_id)}"
    p, q = _truth(tag_id)
    pose = by_id[tag_id].pose
    assert np.linalg.norm(np.array(pose[:3]) - p) < POS_TOL(distance)
    assert camera.rotation_angle_between(q, pose[3:]) < ROT_TOL


@pytest.mark.parametrize("reader", ["rendered", "geometric"])
def test_occluded_out_of_view_and_turned_away_not_detected(request, reader):
    dets = request.getfixturevalue(reader)("tag_detections")
    ids = {d.id for d in dets.left}
    assert {3, 7, 11} <= ids
    assert 14 not in ids, "tag behind the plate"
    assert 13 not in ids, "tag outside the field of view"
    assert 15 not in ids, "tag with its back to the camera"
    assert dets.right == ()   # the right camera looks the other way


def test_geometric_pose_close_to_truth(geometric):
    for d in geometric("tag_detections").left:
        p, q = _truth(d.id)
        dist = float(np.linalg.norm(p))
        assert np.linalg.norm(np.array(d.pose[:3]) - p) < POS_TOL(dist)
        assert camera.rotation_angle_between(q, d.pose[3:]) < ROT_TOL


@pytest.mark.parametrize("reader", ["rendered", "geometric"])
def test_json_is_the_papers_format(request, reader):
    read = request.getfixturevalue(reader)
    text = read("aruco_json")
    data = json.loads(text)
    assert isinstance(data, list) and len(data) == 2
    for side in data:
        for entry in side:
            assert set(entry) == {"id", "pose"} and isinstance(entry["id"], int) and len(entry["pose"]) == 7
    parsed = TagDetections.from_json(text)
    typed = read("tag_detections")
    assert [d.id for d in parsed.left] == [d.id for d in typed.left]
    for a, b in zip(parsed.left, typed.left):
        assert np.allclose(a.pose, b.pose, atol=1e-6)
    q = np.array(parsed.left[0].pose[3:])
    assert abs(np.linalg.norm(q) - 1.0) < 1e-5


@pytest.mark.parametrize("mode", ["rendered", "geometric"])
def test_fault_window_gives_no_detections(mode, tag_cache):
    diagram, ports = build(mode, faults=[("camera_left", 0.3, 0.7)], cache_dir=tag_cache)
    simulator = Simulator(diagram)
    port = ports["tag_detections"]
    seen = {}
    for t in (0.25, 0.45, 0.65, 0.85):
        simulator.AdvanceTo(t)
        seen[t] = port.Eval(port.get_system().GetMyContextFromRoot(simulator.get_context()))
    assert seen[0.25].left and seen[0.85].left          # before and after the window
    assert seen[0.45].left == () and seen[0.65].left == ()
    assert seen[0.45].stamp == pytest.approx(0.4)


def test_cameras_fault_covers_both(tag_cache):
    windows = camera.fault_windows(Scenario(sensing=Sensing(faults=[Fault("bot", "cameras", 1.0, 2.0),
                                                                   Fault("other", "camera_left", 0.0, 9.0)])),
                                   "bot")
    assert windows == {"camera_left": ((1.0, 2.0),), "camera_right": ((1.0, 2.0),)}
    assert camera.in_fault(windows["camera_left"], 1.0) and not camera.in_fault(windows["camera_left"], 2.0)


def test_geometric_deterministic_and_seeded(tag_cache):
    a, _ = run("geometric", 0.85, cache_dir=tag_cache)
    b, _ = run("geometric", 0.85, cache_dir=tag_cache)
    c, _ = run("geometric", 0.85, seed=5, cache_dir=tag_cache)
    assert a("aruco_json") == b("aruco_json")
    assert a("aruco_json") != c("aruco_json")
    assert [d.id for d in a("tag_detections").left] == [d.id for d in c("tag_detections").left]


# ---- pure functions ----------------------------------------------------------


def test_quaternion_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        R = RotationMatrix(camera.small_rotation(rng.normal(size=3) * 2.0)).matrix()
        q = camera.quaternion_from_rotation(R)
        assert q[3] >= 0
        assert np.allclose(camera.rotation_from_quaternion(q), R, atol=1e-9)


def test_segments_blocked_by_box():
    n, b = camera.transform_halfspaces(np.eye(3), np.array([1.0, 0.0, 0.0]), *camera._halfspaces_box((0.2, 0.2, 0.2)))
    N, B = camera.pad_polytopes([(n, b)])
    p0 = np.zeros((3, 3))
    p1 = np.array([[2.0, 0.0, 0.0], [2.0, 1.0, 0.0], [0.85, 0.0, 0.0]])
    assert camera.segments_blocked(p0, p1, N, B).tolist() == [True, False, False]


def test_tag_sizes_from_scenario(one_cell):
    sizes = camera.tag_sizes(one_cell)
    assert sizes[1] == 0.10 and sizes[10] == 0.10 and sizes[30] == 0.16
    assert sizes[200] == pytest.approx(0.12) and sizes[40] == pytest.approx(0.22)


def test_expand_corners_grows_a_square():
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], dtype=float)
    grown = camera.expand_corners(square, 0.5)
    assert np.allclose(grown, [[-0.5, -0.5], [10.5, -0.5], [10.5, 10.5], [-0.5, 10.5]])


# ---- the geometric model's thresholds (fitted by benchmarks/camera_calibration.py) ----------


def _facing_tag_at(distance: float, yaw: float = 0.0):
    """One tag straight ahead of a camera at the origin (camera frame = world), turned `yaw` about its y."""
    R = RotationMatrix.MakeYRotation(yaw) @ RotationMatrix(np.diag([1.0, -1.0, -1.0]))
    return R.matrix()[None], np.array([[0.0, 0.0, distance]])


def _observe(distance, marker_side=tags.tag_marker_side(0.10), yaw=0.0):
    K = camera.intrinsic_matrix(camera.camera_info())
    R_WT, p_WT = _facing_tag_at(distance, yaw)
    return camera.tag_observables(np.eye(3), np.zeros(3), K, camera.IMAGE_WIDTH, camera.IMAGE_HEIGHT,
                                  R_WT, p_WT, np.array([marker_side]), None)


def test_geometric_model_rejects_a_marker_below_the_size_limit():
    params = camera.GeometricParams()
    assert params.min_outline_px == camera.MIN_MARKER_CONTOUR_PX     # the rendered detector's limit, not a fit
    f = camera.intrinsic_matrix(camera.camera_info())[0, 0]
    side = tags.tag_marker_side(0.10)
    # Head-on, side_px = f * side / d and the outline 4 (side_px + growth - 1).
    d_limit = f * side / (params.min_outline_px / 4 + 1 - camera.OUTLINE_GROWTH_PX)
    near, far = _observe(0.97 * d_limit), _observe(1.03 * d_limit)
    assert near.outline_px[0] > params.min_outline_px > far.outline_px[0]
    assert near.side_px[0] == pytest.approx(near.width_px[0], rel=0.02)   # a square head-on
    assert near.outline_px[0] == pytest.approx(4 * (near.side_px[0] + camera.OUTLINE_GROWTH_PX - 1))
    W, H = camera.IMAGE_WIDTH, camera.IMAGE_HEIGHT
    assert camera.detected_by_model(near, params, W, H).tolist() == [True]
    assert camera.detected_by_model(far, params, W, H).tolist() == [False]


def _image_with_marker(side_px: float, phase: float, tag_id: int = 7) -> np.ndarray:
    """A white 640x480 grey image with one ArUco marker ``side_px`` across, ``phase`` px off the pixel grid."""
    import cv2
    big = cv2.aruco.generateImageMarker(tags.aruco_dictionary(DICT), tag_id, 600)
    n = int(math.ceil(side_px)) + 4
    M = np.array([[side_px / 600, 0, 2 + phase], [0, side_px / 600, 2 + phase]])
    image = np.full((camera.IMAGE_HEIGHT, camera.IMAGE_WIDTH), 255, np.uint8)
    image[200:200 + n, 300:300 + n] = cv2.warpAffine(big, M, (n, n), flags=cv2.INTER_AREA, borderValue=255)
    return image


def test_rendered_detector_size_limit():
    """Markers below MIN_MARKER_SIDE_PX are rejected by ArUco's perimeter filter, legible or not; above, decoded."""
    assert int(camera.min_perimeter_rate() * max(camera.IMAGE_WIDTH, camera.IMAGE_HEIGHT)) == camera.MIN_MARKER_CONTOUR_PX
    assert camera.MIN_MARKER_CONTOUR_PX == 4 * (camera.MIN_MARKER_SIDE_PX - 1)
    K = camera.intrinsic_matrix(camera.camera_info())
    limited, unlimited = camera.make_aruco_detector(DICT), camera.make_aruco_detector(DICT, legacy=True)
    decoded = lambda img, det: [d.id for d in camera.decode_image(img, det, K, {7: 0.1})]
    small = camera.MIN_MARKER_SIDE_PX - 1.0
    large = camera.MIN_MARKER_SIDE_PX + 2.0
    for phase in (0.0, 0.25, 0.5, 0.75):
        assert decoded(_image_with_marker(small, phase), unlimited) == [7]     # legible ...
        assert decoded(_image_with_marker(small, phase), limited) == []        # ... but below the limit
        assert decoded(_image_with_marker(large, phase), limited) == [7]


def test_width_is_the_narrow_side_of_an_oblique_marker():
    head_on, oblique = _observe(1.5), _observe(1.5, yaw=math.radians(70.0))
    assert oblique.width_px[0] < 0.45 * head_on.width_px[0]      # cos 70 deg = 0.34, plus perspective
    assert oblique.edge_px[0] < oblique.width_px[0] * 1.2


def test_geometric_model_rejects_an_unlit_face():
    # A tag seen 80 deg off the optical axis... facing the camera but not the headlight.
    params = camera.GeometricParams()
    obs = _observe(1.5)
    assert obs.light_cos[0] == pytest.approx(1.0)
    dark = camera.TagObservables(**{**obs.__dict__, "light_cos": np.array([params.min_contrast / 2])})
    assert camera.detected_by_model(obs, params, camera.IMAGE_WIDTH, camera.IMAGE_HEIGHT).tolist() == [True]
    behind_glass = camera.TagObservables(**{**obs.__dict__, "see_through": np.array([params.min_contrast / 2])})
    assert camera.detected_by_model(behind_glass, params, camera.IMAGE_WIDTH, camera.IMAGE_HEIGHT).tolist() == [False]
    assert camera.detected_by_model(dark, params, camera.IMAGE_WIDTH, camera.IMAGE_HEIGHT).tolist() == [False]
    hidden = camera.TagObservables(**{**obs.__dict__, "border_hidden": np.array([0.5]), "border_shade": np.array([0.0])})
    assert camera.detected_by_model(hidden, params, camera.IMAGE_WIDTH, camera.IMAGE_HEIGHT).tolist() == [False]


@pytest.mark.parametrize("grey,detected", [(0.6, True), (0.1, False)])
def test_quiet_zone_hidden_by_a_lit_face_still_outlines_the_marker(grey, detected):
    """A plate across the lower quiet zone (not the marker): a light face facing the headlight
    outlines the black border as the white would; a dark one merges with it."""
    params = camera.GeometricParams()
    h = tags.tag_marker_side(0.10) / 2
    d = 1.5
    # Camera frame = world: the tag faces the camera at z = d; image-down is +y.  The plate's front
    # face (normal -z) is lit head-on; it spans y from just below the marker's data bits' samples.
    n, b = camera._halfspaces_box((0.4, 0.06, 0.04))
    centre = np.array([0.0, 1.05 * h * (d - 0.03) / d + 0.03, d - 0.03])
    occ = camera._stack_occluders([(*camera.transform_halfspaces(np.eye(3), centre, n, b), centre, 0.3)], grey=[grey])
    K = camera.intrinsic_matrix(camera.camera_info())
    R_WT, p_WT = _facing_tag_at(d)
    obs = camera.tag_observables(np.eye(3), np.zeros(3), K, camera.IMAGE_WIDTH, camera.IMAGE_HEIGHT,
                                 R_WT, p_WT, np.array([2 * h]), occ)
    assert not obs.marker_hidden[0]
    assert obs.border_hidden[0] == pytest.approx(3 / 8)            # the lower corners and midpoint
    assert obs.border_shade[0] == pytest.approx(grey)
    assert camera.detected_by_model(obs, params, camera.IMAGE_WIDTH, camera.IMAGE_HEIGHT).tolist() == [detected]


def test_occluder_broadphase_matches_the_exact_test():
    rng = np.random.default_rng(1)
    polys = []
    for _ in range(30):
        c = rng.uniform(-3, 3, size=3)
        n, b = camera._halfspaces_box(rng.uniform(0.1, 0.8, size=3))
        size_r = 0.5 * float(np.linalg.norm([0.8, 0.8, 0.8]))
        polys.append((*camera.transform_halfspaces(np.eye(3), c, n, b), c, size_r))
    occ = camera._stack_occluders(polys)
    p0 = rng.uniform(-4, 4, size=(200, 3))
    p1 = rng.uniform(-4, 4, size=(200, 3))
    exact = camera.segments_blocked(p0, p1, occ.normals, occ.offsets, 1.0)
    assert occ.blocked(p0, p1, np.ones(200)).tolist() == exact.tolist()
    assert 0 < exact.sum() < 200


def test_geometric_agrees_with_rendering_on_the_fixed_scene(rendered, geometric):
    """On this test scene's six tags (1-3 m, occluded, out of view, turned away) both modes agree."""
    r = rendered("tag_detections")
    g = geometric("tag_detections")
    assert [d.id for d in r.left] == [d.id for d in g.left]
    assert [d.id for d in r.right] == [d.id for d in g.right]


def test_to_gray_is_one_conversion_of_rgba():
    import cv2
    rgba = np.random.default_rng(0).integers(0, 255, size=(48, 64, 4), dtype=np.uint8)
    grey = camera.to_gray(rgba)
    assert grey.shape == (48, 64) and grey.flags["C_CONTIGUOUS"]
    assert np.array_equal(grey, cv2.cvtColor(rgba[:, :, :3], cv2.COLOR_RGB2GRAY))


def test_rendered_decoding_is_deterministic(tag_cache):
    a, _ = run("rendered", 0.25, cache_dir=tag_cache)
    b, _ = run("rendered", 0.25, cache_dir=tag_cache)
    assert a("aruco_json") == b("aruco_json")


def test_many_cameras_in_one_pass_see_what_each_sees_alone():
    """tags_in_view_many runs every camera's cheap tests in one vectorised pass; each camera's
    detections are exactly those of tags_in_view for that camera alone (ids, poses, distances)."""
    rng = np.random.default_rng(5)
    K = camera.intrinsic_matrix(camera.camera_info())
    W, H = camera.IMAGE_WIDTH, camera.IMAGE_HEIGHT
    M = 40
    yaw = rng.uniform(-math.pi, math.pi, M)
    R_WT = np.array([(RotationMatrix.MakeZRotation(a) @ RotationMatrix.MakeXRotation(math.pi / 2)).matrix()
                     for a in yaw])
    p_WT = np.column_stack([rng.uniform(-4, 4, M), rng.uniform(-4, 4, M), rng.uniform(0.2, 1.0, M)])
    sides = np.full(M, tags.tag_marker_side(0.10))
    ids = np.arange(100, 100 + M)
    # Upright cameras at 0.5 m looking along the floor, in several headings (z out of the lens).
    cams = []
    for k, a in enumerate(np.linspace(0.0, 2 * math.pi, 7, endpoint=False)):
        R = RotationMatrix.MakeZRotation(a) @ RotationMatrix(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0],
                                                                         [0.0, -1.0, 0.0]]))
        cams.append((R.matrix(), np.array([0.3 * k - 1.0, 0.2 * k - 0.5, 0.5])))
    params = camera.GeometricParams()
    many = camera.tags_in_view_many(cams, K, W, H, ids, R_WT, p_WT, sides, None, params)
    alone = [camera.tags_in_view(R, p, K, W, H, ids, R_WT, p_WT, sides, None, params) for R, p in cams]
    assert sum(len(v) for v in many) >= 5                      # the scene shows tags to several cameras
    for a, b in zip(many, alone):
        assert [(v.id, v.distance) for v in a] == [(v.id, v.distance) for v in b]
        for u, w in zip(a, b):
            assert np.array_equal(u.p_CT, w.p_CT) and np.array_equal(u.R_CT, w.R_CT)
    assert camera.tags_in_view_many([], K, W, H, ids, R_WT, p_WT, sides, None, params) == []


def test_scene_tags_repose_moving_geometry_from_their_frames(tag_cache):
    """SceneTags.poses re-poses a robot's tags and links from one pose per frame; the result
    is each geometry's own world pose (GetPoseInWorld of the geometry) to rounding."""
    from pydrake.geometry import Role
    from troca_drake.systems.robot import ROBOT_TAG_SIDE, add_robot_tags
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.01), builder)
    handles = add_robot(plant, "bot", (0.0, 0.0, 0.0))
    add_robot_tags(plant, handles, 40, DICT, tag_cache)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_ctx = plant.GetMyMutableContextFromRoot(context)
    plant.SetPositions(plant_ctx, handles.base, [1.3, -0.7, 0.8])
    plant.SetPositions(plant_ctx, handles.arm, np.asarray(Q_HOME) + 0.3)
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    scene = camera.SceneTags(query, {40: ROBOT_TAG_SIDE})
    ids, R, p, sides, occluders = scene.poses(query)
    insp = query.inspector()
    gids = [g for g in insp.GetAllGeometryIds(Role.kPerception) if tags.tag_id_of_geometry(insp.GetName(g)) == 40]
    assert ids.tolist() == [40, 40, 40] and len(gids) == 3
    for k, gid in enumerate(gids):
        X = query.GetPoseInWorld(gid)
        assert np.allclose(R[k], X.rotation().matrix(), atol=1e-12) and np.allclose(p[k], X.translation(), atol=1e-12)
    # The links' occluders: every one's centre where its geometry's pose puts it, the base moved off the origin.
    expected = []
    for gid in insp.GetAllGeometryIds(Role.kPerception):
        local = camera.SceneTags._local_polytope(insp, gid)
        if tags.tag_id_of_geometry(insp.GetName(gid)) is None and local is not None:
            X = query.GetPoseInWorld(gid)
            expected.append(X.rotation().matrix() @ local[2] + X.translation())
    assert len(expected) >= 10 and len(occluders.centres) == len(expected)
    assert np.allclose(np.sort(occluders.centres, axis=0), np.sort(np.array(expected), axis=0), atol=1e-12)
    assert np.abs(occluders.centres[:, :2] - [1.3, -0.7]).max() < 1.5    # posed with the robot, not at the origin


def test_every_shelf_slot_is_checked_on_its_shelf_pass():
    """The Exploration codelet's inventory pass along a shelf puts every slot of it in close
    view (troca_drake.shelf_checks), empty or not.  It once checked only the top level and
    a few of the middle one (22 of 54 slots): the lowest level's tags reached into the
    floor, which hid them, and the lip of the level above hid the package face below it
    (levels 0.25 m apart, and the check asked for the tag's white border too)."""
    from troca_drake import paths
    from troca_drake.scenario import load_scenario
    from troca_drake.shelf_checks import pass_checks

    for shelf, (checked, slots) in pass_checks(load_scenario(str(paths.SCENARIOS / "paper_factory.yaml"))).items():
        assert len(slots) == 9 and checked == slots, f"{shelf}: the pass never checks {sorted(slots - checked)}"


def test_row_norms_and_unit_clip_are_numpys_bit_for_bit():
    """The geometric model's shortcuts for np.linalg.norm(axis=-1) and np.clip(0, 1) must not
    change a single bit (the simulation is byte-for-byte deterministic)."""
    rng = np.random.default_rng(3)
    for shape in ((7, 3), (5, 4, 2), (0, 3)):
        v = rng.normal(size=shape) * 10.0 ** rng.integers(-6, 4, size=shape)
        assert camera._norms(v).tobytes() == np.linalg.norm(v, axis=-1).tobytes()
    x = np.concatenate([rng.normal(size=50), [0.0, -0.0, 1.0, np.inf, -np.inf, np.nan, -np.nan]])
    assert camera._unit_clip(x).tobytes() == np.clip(x, 0.0, 1.0).tobytes()
