"""S300 scanners: cross-sections, ray casting against analytic distances, and the fleet LeafSystem."""

import math

import numpy as np
import pytest
import yaml
from pydrake.geometry import (Box, Convex, Cylinder, GeometryInstance, ProximityProperties, SceneGraph,
                              Sphere)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from troca_drake import factory, robot_geometry as geo
from troca_drake.interfaces import SCAN_ANGLE_INCREMENT, SCAN_ANGLE_MIN, SCAN_BEAMS, LaserScan
from troca_drake.noise import NormalTable
from troca_drake.scenario import load_scenario, locations
from troca_drake.systems import laser as ls
from troca_drake.systems.robot import add_robot, add_robot_footprint, set_arm_default
from troca_drake.systems.ur5_kinematics import Q_HOME
from troca_drake.systems.world import add_world

ANGLES = SCAN_ANGLE_MIN + SCAN_ANGLE_INCREMENT * np.arange(SCAN_BEAMS)


# ---- analytic references ------------------------------------------------------------------


def ray_box(origin, direction, center, yaw, size):
    """Distance along a ray to a yawed rectangle (slab method), inf if missed."""
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, s], [-s, c]])
    o = R @ (np.asarray(origin) - center)
    d = R @ np.asarray(direction)
    lo, hi = -np.inf, np.inf
    for k in range(2):
        half = size[k] / 2
        if abs(d[k]) < 1e-15:
            if abs(o[k]) > half:
                return np.inf
            continue
        t1, t2 = (-half - o[k]) / d[k], (half - o[k]) / d[k]
        lo, hi = max(lo, min(t1, t2)), min(hi, max(t1, t2))
    return lo if lo <= hi and lo > 0 else np.inf


def ray_room(origin, direction, size):
    """Distance from inside the room [0, sx] x [0, sy] to its walls along a ray."""
    t = np.inf
    for k in range(2):
        if direction[k] > 1e-15:
            t = min(t, (size[k] - origin[k]) / direction[k])
        elif direction[k] < -1e-15:
            t = min(t, -origin[k] / direction[k])
    return t


def anchored_scene(shapes):
    """A bare SceneGraph with anchored proximity geometry: shapes = [(shape, RigidTransform)]."""
    sg = SceneGraph()
    source = sg.RegisterSource("test")
    for k, (shape, X) in enumerate(shapes):
        instance = GeometryInstance(X, shape, f"g{k}")
        instance.set_proximity_properties(ProximityProperties())
        sg.RegisterAnchoredGeometry(source, instance)
    return sg


def room_walls(size=(10.0, 10.0), thickness=0.2, height=2.0):
    sx, sy = size
    t = thickness
    return [(Box(sx + 2 * t, t, height), RigidTransform([sx / 2, -t / 2, height / 2])),
            (Box(sx + 2 * t, t, height), RigidTransform([sx / 2, sy + t / 2, height / 2])),
            (Box(t, sy, height), RigidTransform([-t / 2, sy / 2, height / 2])),
            (Box(t, sy, height), RigidTransform([sx + t / 2, sy / 2, height / 2]))]


def polygon_area(p):
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


# ---- cross-sections ---------------------------------------------------------------------


def test_box_rotated_about_z_cuts_to_its_rectangle():
    X = RigidTransform(RotationMatrix.MakeZRotation(0.5), [2.0, 1.0, 0.3])
    seg = ls.section_segments(Box(2.0, 1.0, 0.6), X, geo.LASER_HEIGHT)
    assert seg.shape == (4, 4)
    corners = seg[:, :2]
    c, s = math.cos(0.5), math.sin(0.5)
    expected = np.array([[x * c - y * s + 2.0, x * s + y * c + 1.0]
                         for x, y in ((-1, -0.5), (1, -0.5), (1, 0.5), (-1, 0.5))])
    assert sorted(map(tuple, np.round(corners, 9))) == sorted(map(tuple, np.round(expected, 9)))
    assert polygon_area(corners) == pytest.approx(2.0)    # counter-clockwise: positive area
    assert np.allclose(seg[:, 2:], np.roll(seg[:, :2], -1, axis=0))   # closed chain
    # The plane misses the box above its top and below its bottom.
    assert len(ls.section_segments(Box(2.0, 1.0, 0.1), X, geo.LASER_HEIGHT)) == 0
    assert len(ls.section_segments(Box(2.0, 1.0, 0.6), RigidTransform([0, 0, 1.0]), geo.LASER_HEIGHT)) == 0


def test_tilted_box_cuts_through_its_edges():
    # A box of (w, d, h) rolled by a about x, centred on the plane: a w x d / cos(a) rectangle.
    a = math.radians(30)
    X = RigidTransform(RollPitchYaw(a, 0.0, 0.0), [0.0, 0.0, 0.2])
    poly = ls.section_of_vertices(ls.box_vertices(1.0, 1.0, 2.0) @ X.rotation().matrix().T + [0, 0, 0.2], 0.2)
    assert len(poly) == 4
    assert polygon_area(poly) == pytest.approx(1.0 / math.cos(a))
    assert np.ptp(poly[:, 0]) == pytest.approx(1.0)
    assert np.ptp(poly[:, 1]) == pytest.approx(1.0 / math.cos(a))
    # The general cut of an upright box equals the fast one.
    X_up = RigidTransform(RotationMatrix.MakeZRotation(1.1), [3.0, -1.0, 0.5]).GetAsMatrix34()
    local = ls.local_section(Box(0.4, 0.7, 1.0))
    fast = ls.section_polygon(local, X_up, 0.2)
    general = ls.section_of_vertices(local.vertices @ X_up[:, :3].T + X_up[:, 3], 0.2)
    assert polygon_area(fast) == pytest.approx(polygon_area(general))
    assert sorted(map(tuple, np.round(fast, 9))) == sorted(map(tuple, np.round(general, 9)))


def test_vertical_cylinder_cuts_to_a_circle_polygon_and_a_lying_one_to_a_rectangle():
    seg = ls.section_segments(Cylinder(0.3, 1.0), RigidTransform([1.0, 2.0, 0.5]), 0.2)
    assert len(seg) == ls.CIRCLE_SIDES
    assert np.allclose(np.hypot(seg[:, 0] - 1.0, seg[:, 1] - 2.0), 0.3)
    lying = RigidTransform(RotationMatrix.MakeXRotation(math.pi / 2), [0.0, 0.0, 0.2])
    poly = ls.section_of_vertices(ls.local_section(Cylinder(0.3, 2.0)).vertices
                                  @ lying.rotation().matrix().T + [0, 0, 0.2], 0.2)
    assert np.ptp(poly[:, 0]) == pytest.approx(0.6)
    assert np.ptp(poly[:, 1]) == pytest.approx(2.0)


def test_sphere_cuts_to_the_circle_at_that_height():
    seg = ls.section_segments(Sphere(0.5), RigidTransform([0.0, 0.0, 0.5]), 0.2)
    assert np.allclose(np.hypot(seg[:, 0], seg[:, 1]), math.sqrt(0.5 ** 2 - 0.3 ** 2))
    assert len(ls.section_segments(Sphere(0.5), RigidTransform([0.0, 0.0, 0.8]), 0.2)) == 0


def test_convex_prism_from_its_obj_file(tmp_path):
    tri = [(0.0, 0.0), (4.0, 0.0), (0.0, 3.0)]
    lines = [f"v {x} {y} 0" for x, y in tri] + [f"v {x} {y} 1.5" for x, y in tri]
    lines += ["f 3 2 1", "f 4 5 6", "f 1 2 5 4", "f 2 3 6 5", "f 3 1 4 6"]
    path = tmp_path / "prism.obj"
    path.write_text("\n".join(lines) + "\n")
    seg = ls.section_segments(Convex(str(path)), RigidTransform(), 0.2)    # read from the file
    assert len(seg) == 3
    assert polygon_area(seg[:, :2]) == pytest.approx(6.0)
    assert sorted(map(tuple, np.round(seg[:, :2], 9))) == sorted(tri)
    # Through a SceneGraph, by the inspector's convex hull.
    section = ls.SceneSection(anchored_scene([(Convex(str(path)), RigidTransform([1.0, 0.0, 0.0]))]).model_inspector(),
                              0.2)
    assert polygon_area(section.static_segments[:, :2]) == pytest.approx(6.0)
    assert section.static_segments[:, [0, 2]].min() == pytest.approx(1.0)


def test_scene_section_caches_anchored_geometry_and_skips_what_the_plane_misses():
    shapes = room_walls() + [(Box(1, 1, 0.1), RigidTransform([5, 5, 0.05])),      # below the scanners
                             (Cylinder(0.2, 1.0), RigidTransform([3, 3, 0.5]))]
    section = ls.SceneSection(anchored_scene(shapes).model_inspector(), geo.LASER_HEIGHT)
    assert len(section.static_segments) == 4 * 4 + ls.CIRCLE_SIDES
    assert section.dynamic_ids == [] and section.dynamic_frames == ()


# ---- ray casting --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def room():
    return ls.SceneSection(anchored_scene(room_walls()).model_inspector(), geo.LASER_HEIGHT).static_segments


@pytest.mark.parametrize("one_sided", [False, True])
def test_scanner_in_a_room_reads_the_wall_distances(room, one_sided):
    origin, yaw = (3.0, 4.0), 0.0
    ranges = ls.cast(origin, yaw, room, one_sided=one_sided)
    assert ranges.shape == (SCAN_BEAMS,)
    assert ranges[SCAN_BEAMS // 2] == pytest.approx(7.0, abs=1e-9)   # straight ahead to x = 10
    yaw = 0.3
    ranges = ls.cast(origin, yaw, room, one_sided=one_sided)
    expected = [ray_room(origin, (math.cos(yaw + a), math.sin(yaw + a)), (10.0, 10.0)) for a in ANGLES]
    assert np.max(np.abs(ranges - expected)) < 1e-6


def test_box_at_a_known_pose_reads_its_analytic_distance(room):
    center, yaw, size = np.array([6.0, 4.5]), 0.4, (1.0, 0.6)
    box = ls.section_segments(Box(size[0], size[1], 1.0), RigidTransform(RotationMatrix.MakeZRotation(yaw),
                                                                          [*center, 0.5]), geo.LASER_HEIGHT)
    segments = np.vstack([room, box])
    origin, scan_yaw = np.array([3.0, 4.0]), 0.2
    for one_sided in (False, True):
        ranges = ls.cast(origin, scan_yaw, segments, one_sided=one_sided)
        expected = []
        for a in ANGLES:
            d = (math.cos(scan_yaw + a), math.sin(scan_yaw + a))
            expected.append(min(ray_box(origin, d, center, yaw, size), ray_room(origin, d, (10.0, 10.0))))
        assert np.max(np.abs(ranges - np.array(expected))) < 1e-6
        hits = [i for i, a in enumerate(ANGLES)
                if ray_box(origin, (math.cos(scan_yaw + a), math.sin(scan_yaw + a)), center, yaw, size) < np.inf]
        assert len(hits) > 10   # the box really shadows part of the scan


def test_open_space_and_beyond_range_read_inf():
    wall = np.array([[5.0, -1.0, 5.0, 1.0]])          # a short wall ahead, nothing else
    ranges = ls.cast((0.0, 0.0), 0.0, wall)
    assert ranges[SCAN_BEAMS // 2] == pytest.approx(5.0)
    assert np.isinf(ranges[0]) and np.isinf(ranges[-1])
    assert np.isfinite(ranges).sum() == np.sum(np.abs(np.tan(ANGLES[np.abs(ANGLES) < math.pi / 2])) <= 0.2 + 1e-12)
    far = np.array([[35.0, -1.0, 35.0, 1.0]])          # beyond the S300's 30 m
    assert np.isinf(ls.cast((0.0, 0.0), 0.0, far)).all()
    assert np.isinf(ls.cast((0.0, 0.0), 0.0, np.zeros((0, 4)))).all()


def test_a_segment_across_the_blind_sector_is_seen_at_both_edges_of_the_scan():
    # A wall 2 m behind the scanner spans the blind sector (135..225 degrees) and the wrap at 180.
    wall = np.array([[-2.0, 5.0, -2.0, -5.0]])
    ranges = ls.cast((0.0, 0.0), 0.0, wall)
    for i in list(range(0, 60)) + list(range(481, 541)):
        a = ANGLES[i]
        expected = -2.0 / math.cos(a) if math.cos(a) < 0 and abs(2.0 * math.tan(a)) <= 5.0 else np.inf
        assert ranges[i] == pytest.approx(expected, abs=1e-9)
    assert np.isfinite(ranges[0]) and np.isfinite(ranges[-1])
    assert np.isinf(ranges[270])


def test_cast_many_batches_scanners_and_exclusion(room):
    box = ls.section_segments(Box(1, 1, 1), RigidTransform([5.0, 5.0, 0.5]), 0.2)
    segments = np.vstack([room, box])
    origins, yaws = np.array([[2.0, 5.0], [8.0, 5.0], [5.0, 2.0]]), np.array([0.0, math.pi, 1.0])
    exclude = np.zeros((3, len(segments)), dtype=bool)
    exclude[1, len(room):] = True                 # scanner 1 does not see the box
    batch = ls.cast_many(origins, yaws, segments, exclude=exclude, one_sided=True)
    assert np.array_equal(batch[0], ls.cast(origins[0], yaws[0], segments))
    assert np.array_equal(batch[1], ls.cast(origins[1], yaws[1], room))
    assert np.array_equal(batch[2], ls.cast(origins[2], yaws[2], segments))
    assert batch[0, 270] == pytest.approx(2.5) and batch[1, 270] == pytest.approx(8.0)


def test_line_of_sight():
    wall = np.array([[1.0, -1.0, 1.0, 1.0]])
    assert ls.line_of_sight((0, 0), [[2.0, 0.0], [0.5, 0.0], [2.0, 3.0], [1.0, 0.5]], wall).tolist() == \
        [False, True, True, True]


def test_noise_only_on_finite_ranges_and_never_negative():
    r = np.array([1.0, np.inf, 0.001])
    noisy = ls.add_range_noise(r, np.array([1.0, 1.0, -1.0]), 0.01)
    assert noisy.tolist() == [1.01, np.inf, 0.0]


def test_fault_windows_name_one_scanner_or_both():
    faults = [("troca_1", "laser_front", 1.0, 2.0), ("troca_1", "lasers", 5.0, 6.0), ("troca_2", "lasers", 0, 9)]
    assert ls.fault_windows(faults, "troca_1", "laser_front") == ((1.0, 2.0), (5.0, 6.0))
    assert ls.fault_windows(faults, "troca_1", "laser_back") == ((5.0, 6.0),)
    windows = ls.fault_windows(faults, "troca_1", "laser_front")
    assert [ls.in_fault(windows, t) for t in (0.99, 1.0, 1.99, 2.0)] == [False, True, True, False]


# ---- the LeafSystem in a factory scene -----------------------------------------------------

SLOT = "shelf_1.L0S0"       # package 201 stands there, on the shelf's lowest level (0.15..0.27 m)


def scene_text(one_cell_text, noise=0.0, faults=()):
    """one_cell with troca_1 serving shelf_1.L0S0 and troca_2 standing to its west."""
    data = yaml.safe_load(one_cell_text)
    approach = next(loc.approach for loc in locations(load_scenario(data=one_cell_text)) if loc.name == SLOT)
    data["robots"][0]["pose"] = [approach[0], approach[1], math.degrees(approach[2])]
    data["robots"].append({"name": "troca_2", "tag": 41, "pose": [4.0, 8.85, 0.0]})
    data["sensing"] = {"laser_noise_m": noise, "faults": [dict(zip(("robot", "sensor", "start", "end"), f))
                                                          for f in faults]}
    return yaml.safe_dump(data)


class Scene:
    """plant + world + robots + packages + S300Scanners, with the plant held still."""

    def __init__(self, text):
        self.scenario = load_scenario(data=text)
        builder = DiagramBuilder()
        self.plant, self.scene_graph = factory.add_plant(builder, self.scenario)
        world = add_world(self.plant, self.scenario, scene_graph=self.scene_graph)
        self.handles = [add_robot(self.plant, r.name, (r.pose[0], r.pose[1], math.radians(r.pose[2])))
                        for r in self.scenario.robots]
        for h in self.handles:
            set_arm_default(self.plant, h, Q_HOME)
        self.plant.Finalize()
        for h in self.handles:
            add_robot_footprint(self.plant, self.scene_graph, h)
        self.custody = factory.add_packages(builder, self.scene_graph, self.plant, self.scenario, world,
                                            self.handles)
        self.ports = ls.add_lasers(builder, self.plant, self.scene_graph, {h.name: h for h in self.handles},
                                   self.scenario)
        self.lasers = self.ports[self.handles[0].name]["scan_front"].get_system()
        self.diagram = builder.Build()
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        plant_ctx = self.plant.GetMyContextFromRoot(self.context)
        custody_ctx = self.custody.GetMyContextFromRoot(self.context)
        for h, r in zip(self.handles, self.scenario.robots):
            self.custody.GetInputPort(f"{h.name}.gripper_event").FixValue(custody_ctx, None)
            pose = [r.pose[0], r.pose[1], math.radians(r.pose[2])]
            self.plant.get_desired_state_input_port(h.base).FixValue(plant_ctx, pose + [0.0] * 3)
            self.plant.get_desired_state_input_port(h.arm).FixValue(plant_ctx, list(Q_HOME) + [0.0] * 6)
        self.simulator.Initialize()

    def scan(self, robot, which) -> LaserScan:
        return self.ports[robot][which].Eval(self.lasers.GetMyContextFromRoot(self.context))

    def query(self):
        return self.lasers.get_query_input_port().Eval(self.lasers.GetMyContextFromRoot(self.context))

    def scanner_pose(self, robot, mount):
        x, y, yaw_deg = next(r.pose for r in self.scenario.robots if r.name == robot)
        yaw = math.radians(yaw_deg)
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([x + c * mount[0] - s * mount[1], y + s * mount[0] + c * mount[1]]), yaw + mount[3]


@pytest.fixture(scope="module")
def scene(one_cell_text):
    s = Scene(scene_text(one_cell_text))
    s.simulator.AdvanceTo(0.01)
    return s


def nearest_beam(origin, scan_yaw, target):
    bearing = math.atan2(target[1] - origin[1], target[0] - origin[0]) - scan_yaw
    bearing = math.remainder(bearing, 2 * math.pi)
    i = int(round((bearing - SCAN_ANGLE_MIN) / SCAN_ANGLE_INCREMENT))
    assert 0 <= i < SCAN_BEAMS, "target outside the field of view"
    return i, (math.cos(scan_yaw + ANGLES[i]), math.sin(scan_yaw + ANGLES[i]))


def test_ports_frames_and_stamp(scene):
    assert set(scene.ports) == {"troca_1", "troca_2"}
    scan = scene.scan("troca_1", "scan_front")
    assert scan.frame_id == "troca_1/laser_front" and scene.scan("troca_2", "scan_back").frame_id == "troca_2/laser_back"
    assert scan.stamp == 0.0 and len(scan.ranges) == SCAN_BEAMS
    assert scene.lasers.GetInputPort("query_object").get_index() == 0


def test_the_robot_sees_the_package_on_the_shelf_level_at_scanner_height(scene):
    loc = next(loc for loc in scene.custody.locations.values() if loc.name == SLOT)
    origin, scan_yaw = scene.scanner_pose("troca_1", geo.LASER_FRONT)
    i, d = nearest_beam(origin, scan_yaw, loc.grasp[:2])
    expected = ray_box(origin, d, np.array(loc.grasp[:2]), loc.grasp[3], geo.PACKAGE_SIZE[:2])
    assert expected < 0.6
    assert scene.scan("troca_1", "scan_front").ranges[i] == pytest.approx(expected, abs=1e-6)


def test_the_robot_sees_another_robot_but_not_itself(scene):
    origin, scan_yaw = scene.scanner_pose("troca_1", geo.LASER_FRONT)
    i, d = nearest_beam(origin, scan_yaw, (4.0, 8.85))
    expected = ray_box(origin, d, np.array([4.0, 8.85]), 0.0, (geo.BASE_LENGTH, geo.BASE_WIDTH))
    assert scene.scan("troca_1", "scan_front").ranges[i] == pytest.approx(expected, abs=1e-6)
    # Its own footprint, which the scanner sits on the corner of, is in the scene but never read.
    section = scene.lasers.section(scene.query().inspector())
    segments, frame = section.dynamic_segments(scene.query())
    own = ls.scanned_robot(scene.plant, scene.handles[0]).base_frame
    mine = segments[[section.dynamic_frames[f] == own for f in frame]]
    assert len(mine) == 4
    for robot in ("troca_1", "troca_2"):
        for which in ("scan_front", "scan_back"):
            assert min(scene.scan(robot, which).ranges) > 0.05
    # A scanner just inside the corner would read its own body if it were not excluded.
    inside = origin + 0.01 * np.array([math.cos(scan_yaw + math.pi), math.sin(scan_yaw + math.pi)])
    assert ls.cast(inside, scan_yaw, mine).min() < 0.05


def test_scene_ranges_match_the_pure_cast_of_the_scene_section(scene):
    query = scene.query()
    section = scene.lasers.section(query.inspector())
    dynamic, frame = section.dynamic_segments(query)
    own = set(ls.scanned_robot(scene.plant, scene.handles[1]).own_frames)
    others = dynamic[[section.dynamic_frames[f] not in own for f in frame]]
    origin, scan_yaw = scene.scanner_pose("troca_2", geo.LASER_BACK)
    expected = ls.cast(origin, scan_yaw, np.vstack([section.static_segments, others]))
    assert np.allclose(scene.scan("troca_2", "scan_back").ranges, expected, atol=1e-9, equal_nan=False)


def test_faults_give_empty_scans_inside_their_window_only(one_cell_text):
    s = Scene(scene_text(one_cell_text, faults=[("troca_1", "laser_front", 0.1, 0.3), ("troca_2", "lasers", 0.0, 0.2)]))
    seen = {}
    for t in (0.0, 0.08, 0.16, 0.24, 0.32):
        s.simulator.AdvanceTo(t + 0.005)
        for robot in ("troca_1", "troca_2"):
            for which in ("scan_front", "scan_back"):
                scan = s.scan(robot, which)
                assert scan.stamp == pytest.approx(t)
                seen[(robot, which, t)] = len(scan.ranges)
    n = SCAN_BEAMS
    assert [seen[("troca_1", "scan_front", t)] for t in (0.0, 0.08, 0.16, 0.24, 0.32)] == [n, n, 0, 0, n]
    assert [seen[("troca_1", "scan_back", t)] for t in (0.0, 0.08, 0.16, 0.24, 0.32)] == [n] * 5
    for which in ("scan_front", "scan_back"):
        assert [seen[("troca_2", which, t)] for t in (0.0, 0.08, 0.16, 0.24, 0.32)] == [0, 0, 0, n, n]


def run_scans(one_cell_text, noise, until=0.33):
    s = Scene(scene_text(one_cell_text, noise=noise))
    scans = []
    for k in range(int(until / 0.08) + 1):
        s.simulator.AdvanceTo(k * 0.08 + 0.005)
        scans.append({(r, w): s.scan(r, w) for r in ("troca_1", "troca_2") for w in ("scan_front", "scan_back")})
    return s, scans


def test_runs_are_deterministic_and_noise_has_the_configured_sigma(one_cell_text):
    sigma = 0.01
    s, first = run_scans(one_cell_text, sigma)
    _, second = run_scans(one_cell_text, sigma)
    assert first == second
    # Against the noise-free ranges of the same scene: the seeded table, scaled by sigma.
    true = s.lasers.true_ranges(s.query())
    errors = []
    for k, scans in enumerate(first):
        assert scans[("troca_1", "scan_front")].ranges != first[0][("troca_1", "scan_front")].ranges or k == 0
        for row, frame_id in enumerate(s.lasers.frame_ids):
            robot, which = frame_id.split("/")
            ranges = np.array(scans[(robot, "scan_front" if which == "laser_front" else "scan_back")].ranges)
            finite = np.isfinite(true[row])
            assert np.array_equal(finite, np.isfinite(ranges))
            z = NormalTable(s.scenario.seed, frame_id).draw(k * SCAN_BEAMS, SCAN_BEAMS)
            assert np.allclose(ranges[finite], np.maximum(true[row][finite] + sigma * z[finite], 0), atol=1e-6)
            errors.append(ranges[finite] - true[row][finite])
    errors = np.concatenate(errors)
    assert len(errors) > 5000
    assert abs(errors.mean()) < 4 * sigma / math.sqrt(len(errors))
    assert errors.std() == pytest.approx(sigma, rel=0.05)


def test_geometry_poses_follow_moved_frames_and_reuse_the_others():
    """SceneSection.geometry_poses reads poses per frame and re-reads a geometry only when its
    frame moved: after each move every pose is bit for bit SceneGraph's own GetPoseInWorld."""
    from pydrake.geometry import FramePoseVector, GeometryFrame
    sg = SceneGraph()
    source = sg.RegisterSource("test")
    frames = [sg.RegisterFrame(source, GeometryFrame(f"f{i}")) for i in range(2)]
    X_FG = [RigidTransform(RollPitchYaw(0.0, 0.0, 0.3), [0.2, -0.1, 0.25]), RigidTransform([0.0, 0.0, 0.25])]
    gids = []
    for f in frames:
        for X in X_FG:
            gid = sg.RegisterGeometry(source, f, GeometryInstance(X, Box(0.3, 0.2, 0.5), f"box{len(gids)}"))
            sg.AssignRole(source, gid, ProximityProperties())
            gids.append(gid)
    context = sg.CreateDefaultContext()
    port = sg.get_source_pose_port(source)

    def posed(X0, X1):
        poses = FramePoseVector()
        poses.set_value(frames[0], X0)
        poses.set_value(frames[1], X1)
        port.FixValue(context, poses)
        return sg.get_query_output_port().Eval(context)

    section = ls.SceneSection(sg.model_inspector(), geo.LASER_HEIGHT)
    truth = lambda q: np.array([q.GetPoseInWorld(g).GetAsMatrix34() for g in section.dynamic_ids])
    X_a = RigidTransform(RollPitchYaw(0.0, 0.0, 1.1), [1.0, 2.0, 0.0])
    X_b = RigidTransform(RollPitchYaw(0.0, 0.0, -0.4), [3.0, -1.0, 0.0])
    moves = [(X_a, X_b), (X_a, RigidTransform([0.5, 0.5, 0.0])), (X_b, RigidTransform([0.5, 0.5, 0.0])),
             (X_b, RigidTransform([0.5, 0.5, 0.0]))]
    for X0, X1 in moves:
        q = posed(X0, X1)
        assert section.geometry_poses(q).tobytes() == truth(q).tobytes()
        X_WF = section.frame_poses(q)
        assert section.geometry_poses(q, X_WF).tobytes() == truth(q).tobytes()
        segments, _ = section.dynamic_segments(q)
        assert len(segments) == 16
