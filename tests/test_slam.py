"""SLAM (systems/slam.py) on a scripted loop in a synthetic room.

The room, the ground-truth loop, the drifting odometry, the S300 scans (a pure
2D ray caster over the walls and boxes) and the AR-tag detections are all made
here, so the test needs neither the laser nor the camera system.
"""

from __future__ import annotations

import hashlib
import math
import subprocess
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator

from troca_drake import robot_geometry as geo
from troca_drake.interfaces import (SCAN_ANGLE_INCREMENT, SCAN_ANGLE_MIN, SCAN_BEAMS,
                                    SCAN_RANGE_MAX, LaserScan, TagDetection, TagDetections)
from troca_drake.systems import slam as S
from troca_drake.systems.base_driver import OdometryNoise, odometry_step

PERIOD = 0.2            # s, the SLAM period
SPEED = 0.8             # m/s along the loop
TURN_RATE = 0.8         # rad/s on the spot
RANGE_NOISE = 0.01      # m, per beam
TAG_POSITION_NOISE = 0.01  # m, per axis in the optical frame
TAG_ROTATION_NOISE = 0.01  # rad, per axis
CAMERA_HALF_FOV = (math.radians(35), math.radians(27))  # horizontal, vertical
CAMERA_MAX_RANGE = 4.5  # m
ODOMETRY_BIAS = (0.02, 0.015, 0.004)   # distance scale, turn scale, heading drift rad/m

# The room: 12 x 9 m, four boxes.
ROOM = (12.0, 9.0)
BOXES = ((4.0, 3.5, 5.5, 4.5), (7.0, 5.0, 8.0, 5.8), (3.0, 7.8, 4.0, 8.5), (10.8, 4.0, 11.5, 5.0))
MAP_EXTENT = (-1.0, -1.0, 13.0, 10.0)


def _rect(x0, y0, x1, y1):
    return [((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)), ((x0, y1), (x0, y0))]


WALLS = _rect(0.0, 0.0, *ROOM)
SEGMENTS = WALLS + [s for b in BOXES for s in _rect(*b)]

# Static wall tags: id -> (x, y, z, yaw of the tag's normal, into the room).
TAGS = {
    10: (6.0, 0.0, 0.6, math.pi / 2), 11: (12.0, 4.5, 0.6, math.pi), 12: (6.0, 9.0, 0.6, -math.pi / 2),
    13: (0.0, 4.5, 0.6, 0.0), 14: (12.0, 1.0, 0.6, math.pi), 15: (1.0, 9.0, 0.6, -math.pi / 2),
    16: (4.75, 3.5, 0.6, -math.pi / 2), 17: (7.5, 5.8, 0.6, math.pi / 2),
}

LOOP = [(2.0, 2.0), (10.0, 2.0), (10.0, 7.0), (2.0, 7.0), (2.0, 2.0)]
START = (2.0, 2.0, 0.0)


def truth_trajectory(laps: int = 2) -> np.ndarray:
    """(x, y, theta) every PERIOD along the loop: rotate on the spot, then drive straight."""
    poses = [START]
    x, y, th = START
    waypoints = LOOP[1:] * laps
    for gx, gy in waypoints:
        heading = math.atan2(gy - y, gx - x)
        turn = S.wrap_angle(heading - th)
        for k in range(1, int(math.ceil(abs(turn) / (TURN_RATE * PERIOD))) + 1):
            poses.append((x, y, S.wrap_angle(th + turn * min(1.0, k * TURN_RATE * PERIOD / abs(turn)))))
        th = heading
        dist = math.hypot(gx - x, gy - y)
        n = int(math.ceil(dist / (SPEED * PERIOD)))
        for k in range(1, n + 1):
            f = k / n
            poses.append((x + f * (gx - x), y + f * (gy - y), th))
        x, y = gx, gy
    for _ in range(5):          # stand still at the end
        poses.append((x, y, th))
    return np.array(poses)


def drifting_odometry(truth: np.ndarray, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    odo = [truth[0].copy()]
    for k in range(1, len(truth)):
        odo.append(odometry_step(odo[-1], truth[k - 1], truth[k], rng.normal(size=2),
                                 ODOMETRY_BIAS, OdometryNoise()))
    return np.array(odo)


def ray_cast(origin, angles: np.ndarray, segments=SEGMENTS) -> np.ndarray:
    """Distance along each ray from `origin` to the nearest segment (inf if none)."""
    a = np.array([s[0] for s in segments])
    b = np.array([s[1] for s in segments])
    d = np.column_stack([np.cos(angles), np.sin(angles)])           # (B, 2)
    e = b - a                                                      # (S, 2)
    w = a - np.asarray(origin)                                     # (S, 2)
    denom = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[None, :, 0] * e[None, :, 1] - w[None, :, 1] * e[None, :, 0]) / denom
        u = (w[None, :, 0] * d[:, None, 1] - w[None, :, 1] * d[:, None, 0]) / denom
    valid = (np.abs(denom) > 1e-12) & (t > 1e-6) & (u >= 0) & (u <= 1)
    return np.where(valid, t, np.inf).min(axis=1)


def synthetic_scan(pose, mount, rng, stamp: float, segments=SEGMENTS) -> LaserScan:
    ox, oy, _ = S.compose(pose, (mount[0], mount[1], 0.0))
    angles = pose[2] + mount[3] + SCAN_ANGLE_MIN + SCAN_ANGLE_INCREMENT * np.arange(SCAN_BEAMS)
    r = ray_cast((ox, oy), angles, segments)
    r = r + RANGE_NOISE * rng.normal(size=r.shape)
    r[r > SCAN_RANGE_MAX] = np.inf
    return LaserScan(stamp, "laser", tuple(float(v) for v in r))


def _X_WT(tag_id) -> RigidTransform:
    x, y, z, yaw = TAGS[tag_id]
    # Tag frame: z out of the face (the normal), x along the face, y up.
    R = RotationMatrix(np.column_stack([[-math.sin(yaw), math.cos(yaw), 0.0], [0.0, 0.0, 1.0],
                                        [math.cos(yaw), math.sin(yaw), 0.0]]))
    return RigidTransform(R, [x, y, z])


def _X_BO(mount) -> RigidTransform:
    R_BO, p_BO = S.camera_optical_in_base(mount)
    return RigidTransform(RotationMatrix(R_BO), p_BO)


def synthetic_detections(pose, rng, stamp: float) -> TagDetections:
    X_WB = RigidTransform(RotationMatrix.MakeZRotation(pose[2]), [pose[0], pose[1], 0.0])
    sides = []
    for mount in (geo.CAMERA_LEFT, geo.CAMERA_RIGHT):
        X_WO = X_WB @ _X_BO(mount)
        seen = []
        for tag_id in sorted(TAGS):
            X_OT = X_WO.inverse() @ _X_WT(tag_id)
            p = X_OT.translation()
            facing = X_OT.rotation().matrix()[2, 2] < -0.2   # tag normal points back at the lens
            if (p[2] > 0.3 and np.linalg.norm(p) < CAMERA_MAX_RANGE and facing
                    and abs(math.atan2(p[0], p[2])) < CAMERA_HALF_FOV[0]
                    and abs(math.atan2(p[1], p[2])) < CAMERA_HALF_FOV[1]
                    and _line_of_sight(X_WO.translation()[:2], _X_WT(tag_id).translation()[:2])):
                noise = RollPitchYaw(*(TAG_ROTATION_NOISE * rng.normal(size=3))).ToRotationMatrix()
                R = X_OT.rotation() @ noise
                q = R.ToQuaternion()
                p = p + TAG_POSITION_NOISE * rng.normal(size=3)
                seen.append(TagDetection(tag_id, (*map(float, p), q.x(), q.y(), q.z(), q.w())))
        sides.append(tuple(seen))
    return TagDetections(stamp, sides[0], sides[1])


def _line_of_sight(a, b) -> bool:
    d = np.asarray(b) - np.asarray(a)
    dist = float(np.linalg.norm(d))
    return ray_cast(a, np.array([math.atan2(d[1], d[0])]))[0] >= dist - 0.05


@dataclass(frozen=True)
class Sample:
    t: float
    truth: tuple
    odometry: tuple
    scan_front: LaserScan
    scan_back: LaserScan
    detections: TagDetections


@lru_cache(maxsize=None)
def synthetic_run(laps: int = 2, fault: tuple = ()) -> tuple[Sample, ...]:
    """The loop's inputs every PERIOD; scans are empty (faulted) for t in [fault[0], fault[1])."""
    truth = truth_trajectory(laps)
    odo = drifting_odometry(truth)
    rng = np.random.default_rng(11)
    out = []
    for k, pose in enumerate(truth):
        t = k * PERIOD   # as Drake times the periodic event
        pose = tuple(float(v) for v in pose)
        faulted = bool(fault) and fault[0] <= t < fault[1]
        front = LaserScan(t, "front") if faulted else synthetic_scan(pose, geo.LASER_FRONT, rng, t)
        back = LaserScan(t, "back") if faulted else synthetic_scan(pose, geo.LASER_BACK, rng, t)
        out.append(Sample(t, pose, tuple(float(v) for v in odo[k]), front, back,
                          synthetic_detections(pose, rng, t)))
    return tuple(out)


def make_system(period: float = PERIOD) -> S.Slam:
    return S.Slam("troca_1", START, (geo.LASER_FRONT, geo.LASER_BACK),
                  (geo.CAMERA_LEFT, geo.CAMERA_RIGHT), period=period, map_resolution=0.05,
                  map_extent=MAP_EXTENT, landmark_tags=TAGS.keys())


@dataclass
class RunResult:
    system: S.Slam
    context: object
    poses: np.ndarray          # (x, y, theta, t) of slam_pose after each update
    degraded: np.ndarray
    landmarks: tuple
    occupancy: S.OccupancyMap


def run_system(samples, system: S.Slam | None = None) -> RunResult:
    """Drive the LeafSystem with a Simulator: fix the inputs for t_k, advance past t_k."""
    system = system or make_system()
    context = system.CreateDefaultContext()
    simulator = Simulator(system, context)
    poses, degraded = [], []
    for s in samples:
        system.GetInputPort("odometry").FixValue(context, np.array(s.odometry))
        system.GetInputPort("scan_front").FixValue(context, s.scan_front)
        system.GetInputPort("scan_back").FixValue(context, s.scan_back)
        system.GetInputPort("tag_detections").FixValue(context, s.detections)
        simulator.AdvanceTo(s.t + PERIOD / 2)
        poses.append((*system.GetOutputPort("slam_pose").Eval(context), s.t))
        degraded.append(system.GetOutputPort("degraded").Eval(context)[0])
    return RunResult(system, context, np.array(poses), np.array(degraded),
                     system.GetOutputPort("landmarks").Eval(context),
                     system.GetOutputPort("occupancy_map").Eval(context))


def run_pure(samples):
    """The same loop through slam_step alone (no Drake): states and poses."""
    graph = S.SlamGraph(START, 0.05, MAP_EXTENT)
    state = S.SlamState(keyframe_odometry=START, keyframe_pose=START)
    poses, flags = [], []
    tags = frozenset(TAGS)
    for s in samples:
        scans = [r for r in (S.scan_rays(s.scan_front, geo.LASER_FRONT),
                             S.scan_rays(s.scan_back, geo.LASER_BACK)) if r is not None]
        meas = S.tag_measurements(s.detections, (geo.CAMERA_LEFT, geo.CAMERA_RIGHT), tags)
        state, pose, degraded = S.slam_step(graph, state, s.t, s.odometry, scans, meas, s.detections.stamp)
        poses.append((*pose, s.t))
        flags.append(degraded)
    return graph, state, np.array(poses), np.array(flags)


def outputs_digest(result: RunResult) -> str:
    h = hashlib.sha256(result.poses.tobytes())
    h.update(result.degraded.tobytes())
    h.update(repr(result.landmarks).encode())
    h.update(result.occupancy.log_odds.tobytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def loop_run() -> RunResult:
    return run_system(synthetic_run())


def _truth_xyt(samples):
    return np.array([(*s.truth[:2], s.t) for s in samples])


# ---- the scripted loop ----------------------------------------------------------------


def test_slam_beats_odometry_on_the_loop(loop_run):
    samples = synthetic_run()
    truth = _truth_xyt(samples)
    odometry = np.array([(*s.odometry[:2], s.t) for s in samples])
    ate_odo = S.ate_rmse(truth, odometry)
    ate_slam = S.ate_rmse(truth, loop_run.poses[:, [0, 1, 3]])
    print(f"\nATE odometry {ate_odo:.3f} m, SLAM {ate_slam:.3f} m, "
          f"{loop_run.system.graph.keyframes} keyframes, {loop_run.system.graph.loop_closures} loop closures")
    assert ate_odo > 0.3, "the synthetic odometry should drift visibly"
    assert ate_slam < 0.1
    assert ate_slam < ate_odo / 4
    final_error = math.hypot(*(loop_run.poses[-1, :2] - np.array(samples[-1].truth[:2])))
    assert final_error < 0.1
    assert loop_run.system.graph.loop_closures > 0
    assert not loop_run.degraded.any()


def test_map_cells_on_walls_are_occupied(loop_run):
    occ = loop_run.occupancy
    assert isinstance(occ, S.OccupancyMap)
    assert occ.keyframes == loop_run.system.graph.keyframes
    assert not occ.log_odds.flags.writeable
    fraction = S.map_cells_on_walls_occupied(occ, WALLS)
    boxes = S.map_cells_on_walls_occupied(occ, [s for b in BOXES for s in _rect(*b)])
    print(f"\nwall cells occupied {fraction:.3f}, box sides {boxes:.3f}")
    assert fraction > 0.9
    assert boxes > 0.7
    # The free floor along the loop is not occupied.
    grid = occ.to_grid()
    path = np.array([s.truth[:2] for s in synthetic_run()])
    assert grid.occupied_at(path).mean() < 0.02


def test_landmarks_near_their_true_positions(loop_run):
    by_id = {lm.tag_id: lm for lm in loop_run.landmarks}
    assert len(by_id) >= 4, f"only tags {sorted(by_id)} were mapped"
    for tag_id, lm in by_id.items():
        x, y, z, yaw = TAGS[tag_id]
        assert math.hypot(lm.x - x, lm.y - y) < 0.12, (tag_id, lm)
        assert abs(lm.z - z) < 0.05
        assert abs(S.wrap_angle(lm.theta - yaw)) < 0.1
        cov = np.array(lm.covariance)
        assert cov.shape == (3, 3) and np.all(np.linalg.eigvalsh(cov) > 0)
        assert lm.observations >= 1
    revisited = [lm for lm in by_id.values() if lm.observations > 3]
    assert revisited, "some tag is seen on both laps"


# ---- faults ------------------------------------------------------------------------------


def test_scan_fault_runs_on_odometry_and_recovers():
    fault = (12.0, 20.0)
    samples = synthetic_run(1, fault)
    result = run_system(samples)
    t = result.poses[:, 3]
    during = (t > fault[0] + S.SCAN_TIMEOUT + PERIOD) & (t < fault[1])
    before = t < fault[0] + S.SCAN_TIMEOUT - PERIOD
    after = t >= fault[1] + PERIOD
    assert result.degraded[during].all()
    assert not result.degraded[before].any()
    assert not result.degraded[after].any()
    truth = _truth_xyt(samples)
    ate = S.ate_rmse(truth, result.poses[:, [0, 1, 3]])
    odometry = S.ate_rmse(truth, np.array([(*s.odometry[:2], s.t) for s in samples]))
    print(f"\nscan fault {fault}: ATE SLAM {ate:.3f} m, odometry {odometry:.3f} m")
    assert ate < 0.25
    # After the fault the scans re-anchor the pose on the map already built.
    final = math.hypot(*(result.poses[-1, :2] - np.array(samples[-1].truth[:2])))
    assert final < 0.15


def test_tags_alone_close_the_loop_when_every_scan_is_faulted():
    samples = synthetic_run(2, (0.0, math.inf))
    graph, _, poses, degraded = run_pure(samples)
    truth = _truth_xyt(samples)
    ate_odo = S.ate_rmse(truth, np.array([(*s.odometry[:2], s.t) for s in samples]))
    ate = S.ate_rmse(truth, poses[:, [0, 1, 3]])
    print(f"\nno scans, tags only: ATE SLAM {ate:.3f} m, odometry {ate_odo:.3f} m")
    assert degraded[poses[:, 3] > S.SCAN_TIMEOUT].all()
    assert graph.scan_matches == 0 and len(graph.landmarks()) >= 4
    assert ate < ate_odo / 3


def test_unconnected_and_empty_inputs_do_not_crash():
    system = make_system()
    context = system.CreateDefaultContext()
    simulator = Simulator(system, context)
    simulator.AdvanceTo(1.5)           # nothing connected: odometry held, no scans
    assert np.allclose(system.GetOutputPort("slam_pose").Eval(context), START)
    assert system.GetOutputPort("degraded").Eval(context)[0] == 1.0
    assert system.GetOutputPort("landmarks").Eval(context) == ()
    system.GetInputPort("odometry").FixValue(context, np.array([2.5, 2.0, 0.1]))
    system.GetInputPort("scan_front").FixValue(context, LaserScan(1.6, "front"))
    system.GetInputPort("scan_back").FixValue(context, LaserScan(1.6, "back", (math.inf,) * SCAN_BEAMS))
    system.GetInputPort("tag_detections").FixValue(context, TagDetections())
    simulator.AdvanceTo(2.5)
    assert np.allclose(system.GetOutputPort("slam_pose").Eval(context), [2.5, 2.0, 0.1])
    # A scan with no returns is a scan (the scanner works, the room is big): not degraded.
    assert system.GetOutputPort("degraded").Eval(context)[0] == 0.0
    assert system.GetOutputPort("occupancy_map").Eval(context).log_odds.shape == (220, 280)


# ---- the LeafSystem, state contract and determinism ---------------------------------------------


def test_leaf_system_update_from_fixed_inputs():
    s0 = synthetic_run()[0]
    system = make_system()
    context = system.CreateDefaultContext()
    for name, value in (("odometry", np.array(s0.odometry)), ("scan_front", s0.scan_front),
                        ("scan_back", s0.scan_back), ("tag_detections", s0.detections)):
        system.GetInputPort(name).FixValue(context, value)
    assert [system.get_output_port(i).get_name() for i in range(system.num_output_ports())] == \
        ["slam_pose", "degraded", "landmarks", "occupancy_map"]
    simulator = Simulator(system, context)
    simulator.AdvanceTo(PERIOD / 2)
    slam_state = context.get_abstract_state(0).get_value()
    assert slam_state.keyframes == 1
    assert np.allclose(system.GetOutputPort("slam_pose").Eval(context), START, atol=1e-6)
    occ = system.GetOutputPort("occupancy_map").Eval(context)
    assert S.map_cells_on_walls_occupied(occ, WALLS) > 0.3


def test_system_matches_pure_step_and_is_deterministic(loop_run):
    samples = synthetic_run()
    graph, state, poses, _ = run_pure(samples)
    assert np.array_equal(poses, loop_run.poses)
    assert state == loop_run.context.get_abstract_state(0).get_value()
    again = run_system(samples)
    assert outputs_digest(again) == outputs_digest(loop_run)


def _subprocess_digest() -> str:
    code = ("import sys; sys.path.insert(0, %r); import test_slam as T; "
            "print(T.outputs_digest(T.run_system(T.synthetic_run(1))))" % str(Path(__file__).parent))
    return subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                          text=True).stdout.strip().splitlines()[-1]


def test_bit_identical_in_another_process():
    here = outputs_digest(run_system(synthetic_run(1)))
    assert _subprocess_digest() == here


def test_rewound_context_rebuilds_the_graph_and_a_foreign_state_raises():
    samples = synthetic_run(1)[:60]
    system = make_system()
    context = system.CreateDefaultContext()
    simulator = Simulator(system, context)

    def step(s):
        for name, value in (("odometry", np.array(s.odometry)), ("scan_front", s.scan_front),
                            ("scan_back", s.scan_back), ("tag_detections", s.detections)):
            system.GetInputPort(name).FixValue(context, value)
        simulator.AdvanceTo(s.t + PERIOD / 2)

    for s in samples[:30]:
        step(s)
    saved = context.Clone()
    for s in samples[30:]:
        step(s)
    end_pose = system.GetOutputPort("slam_pose").Eval(context).copy()
    keyframes = system.graph.keyframes
    # Rewind: the saved context's state is an earlier keyframe of the journal.
    context.SetTimeStateAndParametersFrom(saved)
    simulator.Initialize()
    saved_keyframes = saved.get_abstract_state(0).get_value().keyframes
    assert 0 < saved_keyframes < keyframes
    system.GetOutputPort("landmarks").Eval(context)      # the graph is rebuilt from the journal
    assert system.graph.keyframes == saved_keyframes
    # A context made only to inspect the ports leaves the graph alone.
    assert system.GetOutputPort("landmarks").Eval(system.CreateDefaultContext()) == ()
    assert system.graph.keyframes == saved_keyframes
    for s in samples[30:]:
        step(s)
    assert np.array_equal(system.GetOutputPort("slam_pose").Eval(context), end_pose)
    # A state from another history: a clear error.
    foreign = make_system()
    fctx = foreign.CreateDefaultContext()
    fctx.get_mutable_abstract_state(0).set_value(
        S.SlamState(keyframes=3, digest="0" * 32, keyframe_odometry=START, keyframe_pose=START))
    with pytest.raises(S.SlamContextMismatch, match="one simulation per"):
        foreign.GetOutputPort("landmarks").Eval(fctx)


# ---- pure pieces --------------------------------------------------------------------------------


def test_icp_recovers_a_known_offset():
    rng = np.random.default_rng(0)
    pose = (6.0, 2.5, 0.3)
    scans = [S.scan_rays(synthetic_scan(pose, m, rng, 0.0), m) for m in (geo.LASER_FRONT, geo.LASER_BACK)]
    target = S.match_cloud(scans)
    moved = (6.25, 2.4, 0.38)
    scans2 = [S.scan_rays(synthetic_scan(moved, m, rng, 0.0), m) for m in (geo.LASER_FRONT, geo.LASER_BACK)]
    source = S.match_cloud(scans2).points
    truth = S.between(pose, moved)
    match = S.icp(source, target, (0.0, 0.0, 0.0))
    assert S.match_accepted(match, S.ICP_MIN_INLIER_FRACTION)
    assert math.hypot(match.pose[0] - truth[0], match.pose[1] - truth[1]) < 0.02
    assert abs(match.pose[2] - truth[2]) < 0.005


def test_beam_normals_match_the_row_by_row_fit():
    # The shifted-beam windows, built at once, must give the exact numbers of
    # filling one neighbour offset at a time.
    rays = S.scan_rays(synthetic_scan((6.0, 2.5, 0.3), geo.LASER_FRONT, np.random.default_rng(1), 0.0),
                       geo.LASER_FRONT)
    P, hit = rays.ends, rays.hit
    n, K = len(P), S.NORMAL_BEAMS
    edge = np.clip(np.arange(-K, n + K), 0, n - 1)
    assert np.array_equal(S._edge_index(n), edge) and not S._edge_index(n).flags.writeable
    px, py = P[:, 0], P[:, 1]
    X, Y, W = np.empty((2 * K + 1, n)), np.empty((2 * K + 1, n)), np.empty((2 * K + 1, n))
    for j in range(2 * K + 1):
        X[j], Y[j] = px[edge][j:j + n], py[edge][j:j + n]
        W[j] = hit[edge][j:j + n] & ((X[j] - px) ** 2 + (Y[j] - py) ** 2 <= S.NORMAL_RADIUS ** 2)
    W *= hit
    count = W.sum(axis=0)
    keep = hit & (count >= S.NORMAL_MIN_NEIGHBOURS)
    count = np.maximum(count, 1.0)
    dx, dy = X - (W * X).sum(axis=0) / count, Y - (W * Y).sum(axis=0) / count
    angle = 0.5 * np.arctan2(2 * (W * dx * dy).sum(axis=0), (W * dx * dx).sum(axis=0) - (W * dy * dy).sum(axis=0))
    points, normals = S._beam_normals(rays)
    assert keep.sum() > 100
    assert points.tobytes() == P[keep].tobytes()
    assert normals.tobytes() == (angle + math.pi / 2)[keep].tobytes()


def _scans_at(pose, rng, segments=SEGMENTS):
    return [S.scan_rays(synthetic_scan(pose, m, rng, 0.0, segments), m) for m in (geo.LASER_FRONT, geo.LASER_BACK)]


def test_icp_ignores_moving_obstacles():
    # Two people (0.5 m boxes) walk near the robot between two scans: their returns
    # in either scan have no static counterpart, so the correspondence gate and the
    # Huber weights keep them out of the match.
    rng = np.random.default_rng(4)
    pose, moved = (6.0, 2.5, 0.3), (6.4, 2.6, 0.35)
    people = lambda *xy: [seg for x, y in xy for seg in _rect(x - 0.25, y - 0.25, x + 0.25, y + 0.25)]
    target = S.match_cloud(_scans_at(pose, rng, SEGMENTS + people((7.3, 2.4), (5.0, 3.2))))
    source = S.match_cloud(_scans_at(moved, rng, SEGMENTS + people((7.9, 2.9), (5.3, 2.5)))).points
    truth = S.between(pose, moved)
    guess = S.compose(truth, (0.05, -0.04, 0.02))   # an odometry-grade guess
    match = S.icp(source, target, guess)
    assert S.match_accepted(match, S.ICP_MIN_INLIER_FRACTION)
    assert math.hypot(match.pose[0] - truth[0], match.pose[1] - truth[1]) < 0.01
    assert abs(match.pose[2] - truth[2]) < 0.002


def test_bad_matches_are_rejected():
    rng = np.random.default_rng(5)
    # A scan of another part of the room: too few inliers.
    target = S.match_cloud(_scans_at((2.0, 2.0, 0.0), rng))
    elsewhere = S.match_cloud(_scans_at((9.5, 7.0, 2.5), rng)).points
    assert not S.match_accepted(S.icp(elsewhere, target, (0.0, 0.0, 0.0)), S.ICP_MIN_INLIER_FRACTION)
    # A corridor (two long parallel walls): nothing pins the position along it.
    corridor = [((-30.0, -1.0), (30.0, -1.0)), ((30.0, 1.0), (-30.0, 1.0))]
    cloud = S.match_cloud(_scans_at((0.0, 0.0, 0.0), rng, corridor))
    along = S.icp(S.match_cloud(_scans_at((0.3, 0.0, 0.0), rng, corridor)).points, cloud, (0.0, 0.0, 0.0))
    assert along.translation_info < S.ICP_MIN_TRANSLATION_INFO
    assert not S.match_accepted(along, S.ICP_MIN_INLIER_FRACTION)


def test_a_match_far_from_the_odometry_is_not_a_factor():
    # The odometry claims 0.6 m of travel the scans do not show: ICP cannot bridge
    # that from the guess, and whatever it returns moves the guess past the gate.
    rng = np.random.default_rng(6)
    graph = S.SlamGraph(START, 0.05, MAP_EXTENT)
    graph.add_keyframe(S.KeyframeInput(0.0, START, tuple(_scans_at(START, rng)), ()))
    slipped = S.compose(START, (0.6, 0.0, 0.0))
    graph.add_keyframe(S.KeyframeInput(1.0, slipped, tuple(_scans_at(START, rng)), ()))
    assert graph.scan_matches == 0
    assert math.hypot(graph.poses[1][0] - slipped[0], graph.poses[1][1] - slipped[1]) < 0.01


def test_a_false_loop_closure_barely_moves_the_map():
    samples = synthetic_run()
    graph, _, _, _ = run_pure(samples)
    before = graph.poses.copy()
    k = graph.keyframes - 1
    # Claim the last keyframe sits 1.5 m and 0.5 rad away from where keyframe 5 sees it.
    wrong = S.ScanMatch(S.compose(S.between(before[5], before[k]), (1.5, 0.0, 0.5)), 1.0, 0.01, 0.5, 1)
    factors = S.gtsam.NonlinearFactorGraph()
    S.add_loop_closure_factor(factors, 5, k, wrong)
    graph.isam.update(factors, S.gtsam.Values())
    for _ in range(S.LOOP_CLOSURE_EXTRA_UPDATES):
        graph.isam.update()
    after = S.gtsam.utilities.extractPose2(graph.isam.calculateEstimate()).reshape(-1, 3)[-len(before):]
    shift = np.hypot(*(after[:, :2] - before[:, :2]).T)
    print(f"\nfalse loop closure: keyframes moved by {shift.max() * 1000:.1f} mm at most")
    assert shift.max() < 0.002   # Huber would let it pull ~5 mm


def test_the_first_scans_make_a_keyframe_at_once():
    # Without scans at t = 0 the first keyframe has none; the first scans anchor the
    # map immediately, not once the robot has moved (or a second has passed).
    rng = np.random.default_rng(7)
    graph = S.SlamGraph(START, 0.05, MAP_EXTENT)
    state = S.SlamState(keyframe_odometry=START, keyframe_pose=START)
    state, _, _ = S.slam_step(graph, state, 0.0, START, [])
    assert graph.keyframes == 1 and not state.keyframe_scanned
    state, _, _ = S.slam_step(graph, state, 0.2, START, _scans_at(START, rng))
    assert graph.keyframes == 2 and state.keyframe_scanned
    state, _, _ = S.slam_step(graph, state, 0.4, START, _scans_at(START, rng))
    assert graph.keyframes == 2   # then only motion (or time) makes keyframes


def test_tags_are_read_only_when_they_can_matter():
    calls = []

    def tags():
        calls.append(1)
        return (), None
    graph = S.SlamGraph(START, 0.05, MAP_EXTENT)
    state = S.SlamState(keyframe_odometry=START, keyframe_pose=START)
    state, _, _ = S.slam_step(graph, state, 0.0, START, [], tags)
    assert graph.keyframes == 1 and calls == [1]          # a keyframe reads them
    state, _, _ = S.slam_step(graph, state, 0.2, START, [], tags)
    assert calls == [1]                                   # young keyframe, no motion: not read
    state, _, _ = S.slam_step(graph, state, 0.2 + S.TAG_KEYFRAME_INTERVAL, START, [], tags)
    assert calls == [1, 1] and graph.keyframes == 1       # old enough for a new tag to count


def test_camera_mount_matches_the_urdf_and_tags_land_in_the_base_frame():
    # models/mir100/mir100.urdf: camera_left rpy="-1.832596 0 -0.523599".
    R_urdf = RollPitchYaw(-1.832596, 0.0, -0.523599).ToRotationMatrix().matrix()
    R_BO, _ = S.camera_optical_in_base(geo.CAMERA_LEFT)
    assert np.allclose(R_BO, R_urdf, atol=1e-5)
    pose = (2.0, 2.0, 0.0)
    rng = np.random.default_rng(1)
    det = TagDetections(0.0, left=(), right=())
    for th in np.linspace(-math.pi, math.pi, 24, endpoint=False):
        det = synthetic_detections((pose[0], pose[1], th), rng, 0.0)
        if det.left or det.right:
            pose = (pose[0], pose[1], th)
            break
    meas = S.tag_measurements(det, (geo.CAMERA_LEFT, geo.CAMERA_RIGHT), None)
    assert meas
    for m in meas:
        x, y, z, yaw = TAGS[m.tag_id]
        wx, wy, wth = S.compose(pose, (m.x, m.y, m.theta))
        assert math.hypot(wx - x, wy - y) < 0.05 and abs(m.z - z) < 0.03
        assert abs(S.wrap_angle(wth - yaw)) < 0.05
    assert S.tag_measurements(det, (geo.CAMERA_LEFT, geo.CAMERA_RIGHT), frozenset()) == ()


def test_ate_and_wall_metrics():
    truth = [(0.0, 0.0, 0.0), (1.0, 0.0, 1.0), (2.0, 0.0, 2.0)]
    est = [(0.0, 0.3, 0.0), (2.0, 0.3, 2.0)]          # interpolated at t=1
    assert S.ate_rmse(truth, est) == pytest.approx(0.3)
    occ = np.zeros((20, 20))
    occ[10, :] = 3.0
    grid = S.OccupancyMap((0.0, 0.0), 0.1, occ)
    assert S.map_cells_on_walls_occupied(grid, [((0.0, 1.05), (2.0, 1.05))]) == 1.0
    assert S.map_cells_on_walls_occupied(grid, [((0.0, 1.55), (2.0, 1.55))], 0) == 0.0
    assert S.map_cells_on_walls_occupied(grid.to_grid(), [((0.0, 1.05), (1.0, 1.05))]) == 1.0


def test_static_landmark_tags_leave_out_packages_and_robots(one_cell):
    from troca_drake.scenario import all_tags
    tags = S.static_landmark_tags(one_cell)
    owners = all_tags(one_cell)
    assert tags and tags <= set(owners)
    assert all(not owners[t].startswith(("package", "robot")) for t in tags)
    assert any(owners[t].startswith("package") for t in owners)


def test_odometry_is_interpolated_to_the_scan_stamp():
    history = ((1.0, 0.0, 0.0, 0.0), (1.2, 0.2, 0.0, 0.1))
    assert S.odometry_at(history, 1.1) == pytest.approx((0.1, 0.0, 0.05))
    assert S.odometry_at(history, 1.3) == pytest.approx((0.3, 0.0, 0.15))      # extrapolated
    assert S.odometry_at(history, 5.0) == pytest.approx(S.odometry_at(history, 1.2 + S.ODOMETRY_MAX_EXTRAPOLATION))
    # A stale scan counts as missing.
    graph = S.SlamGraph(START, 0.05, MAP_EXTENT)
    state = S.SlamState(keyframe_odometry=START, keyframe_pose=START)
    s0 = synthetic_run(1)[0]
    stale = S.scan_rays(s0.scan_front, geo.LASER_FRONT)
    state, _, _ = S.slam_step(graph, state, 2.0, START, [stale])
    assert not state.keyframe_scanned and graph.keyframes == 1
