"""Laser geometry for Perception / AvoidCollision: scans, map filtering, clusters, tracks, QP."""

import math

import numpy as np
import pytest

from troca_drake import robot_geometry as geo
from troca_drake.interfaces import LaserScan
from troca_drake.mind import geometry
from troca_drake.mind.geometry import (
    HUMAN_MAX_RADIUS,
    Cluster,
    TrackedObstacle,
    classify,
    clearance_correction,
    cluster_points,
    free_distance,
    scan_points,
    to_world,
    track,
    unexplained,
)
from troca_drake.navigation import grid_from_polygons

N_BEAMS = 541
FOV = math.radians(270.0)


def make_scan(mount, hit):
    """A 541-beam scan; `hit(origin, direction)` -> range along the base-frame ray, or inf."""
    angle_min, inc = -FOV / 2, FOV / (N_BEAMS - 1)
    origin = np.array(mount[:2])
    ranges = []
    for i in range(N_BEAMS):
        a = mount[3] + angle_min + i * inc
        ranges.append(hit(origin, np.array([math.cos(a), math.sin(a)])))
    return LaserScan(ranges=tuple(ranges), angle_min=angle_min, angle_increment=inc, range_max=30.0)


def wall_x(x_wall):
    def hit(o, u):
        if abs(u[0]) < 1e-9:
            return math.inf
        t = (x_wall - o[0]) / u[0]
        return t if t > 0 else math.inf
    return hit


def disc(centre, radius):
    def hit(o, u):
        oc = o - np.asarray(centre)
        b = float(oc @ u)
        disc_ = b * b - (float(oc @ oc) - radius * radius)
        if disc_ < 0:
            return math.inf
        t = -b - math.sqrt(disc_)
        return t if t > 0 else math.inf
    return hit


# ---- scan_points / to_world ----------------------------------------------------------


@pytest.mark.parametrize("mount, x_wall", [(geo.LASER_FRONT, 3.0), (geo.LASER_BACK, -3.0)])
def test_scan_points_land_on_wall_in_base_frame(mount, x_wall):
    scan = make_scan(mount, wall_x(x_wall))
    pts = scan_points(scan, mount)
    # Rays longer than range_max (30 m) are dropped; everything else is on the wall.
    assert len(pts) > 100
    np.testing.assert_allclose(pts[:, 0], x_wall, atol=1e-9)
    assert np.all(np.hypot(pts[:, 0] - mount[0], pts[:, 1] - mount[1]) < 30.0)
    # Beam order is counter-clockwise: the wall is swept monotonically in y.
    dy = np.diff(pts[:, 1])
    assert np.all(dy > 0) if x_wall > 0 else np.all(dy < 0)


def test_scan_points_filters_and_faults():
    r = [math.inf] * N_BEAMS
    r[0], r[1], r[2], r[3] = 0.01, 31.0, float("nan"), 2.0   # too close, beyond max, NaN, valid
    scan = LaserScan(ranges=tuple(r), angle_min=0.0, angle_increment=0.01, range_max=30.0)
    pts = scan_points(scan, (0.0, 0.0, 0.2, 0.0))
    np.testing.assert_allclose(pts, [[2.0 * math.cos(0.03), 2.0 * math.sin(0.03)]])
    assert scan_points(None, geo.LASER_FRONT).shape == (0, 2)
    assert scan_points(LaserScan(ranges=()), geo.LASER_FRONT).shape == (0, 2)


def test_to_world_rotates_then_translates():
    out = to_world(np.array([[1.0, 0.0], [0.0, 2.0]]), (5.0, 1.0, math.pi / 2))
    np.testing.assert_allclose(out, [[5.0, 2.0], [3.0, 1.0]], atol=1e-12)
    assert to_world(np.zeros((0, 2)), (1.0, 2.0, 0.3)).shape == (0, 2)


# ---- unexplained ------------------------------------------------------------------------


def test_unexplained_flags_box_not_on_map_only():
    # 10 x 6 m floor with a wall x in [4.9, 5.1], y in [0, 4].
    grid = grid_from_polygons([10.0, 6.0], [np.array([[4.9, 0], [5.1, 0], [5.1, 4], [4.9, 4]])], 0.1)
    box = np.array([[2.0 + 0.05 * k, 2.0] for k in range(9)])          # an unmapped box's face
    wall = np.array([[4.88, 1.0], [4.85, 2.0], [5.12, 3.0]])           # on or just off the wall
    outer = np.array([[-0.5, 3.0], [10.5, 2.0], [3.0, 6.3]])           # beyond the floor: walls
    flags = unexplained(np.vstack([box, wall, outer]), grid, margin=0.2)
    assert flags[:9].all()
    assert not flags[9:].any()
    # Same grid again (cached inflation) and 1000 points: still exact and vectorised.
    many = np.tile(box, (112, 1))[:1000]
    assert unexplained(many, grid, 0.2).all()
    assert unexplained(np.zeros((0, 2)), grid, 0.2).shape == (0,)


def test_unexplained_near_far_is_unexplained_on_each_subset():
    grid = grid_from_polygons([10.0, 6.0], [np.array([[4.9, 0], [5.1, 0], [5.1, 4], [4.9, 4]])], 0.1)
    rng = np.random.default_rng(5)
    pts = np.column_stack([rng.uniform(-1.0, 11.0, 400), rng.uniform(-1.0, 7.0, 400)])
    pts[:40, 0] = rng.uniform(4.5, 5.5, 40)                          # about the wall
    band = rng.integers(0, 3, 400)                                   # near, far, neither
    near, far = band == 0, band == 1
    for m_near, m_far in ((0.15, 0.3), (0.0, 0.2), (0.3, 0.0)):
        expected = np.zeros(400, dtype=bool)
        expected[near] = unexplained(pts[near], grid, m_near)
        expected[far] = unexplained(pts[far], grid, m_far)
        got = geometry.unexplained_near_far(pts, grid, near, m_near, far, m_far)
        assert got.tolist() == expected.tolist()
        assert got.any() and not got.all()


def test_align_to_map_undoes_a_small_pose_error_and_refuses_a_large_one():
    # A room corner: walls x in [4.9, 5.1] and y in [3.9, 4.1] (x < 5); the robot at (3, 2).
    grid = grid_from_polygons([10.0, 6.0], [np.array([[4.9, 0], [5.1, 0], [5.1, 4.1], [4.9, 4.1]]),
                                            np.array([[0, 3.9], [5.0, 3.9], [5.0, 4.1], [0, 4.1]])], 0.1)
    field = geometry.signed_distance(grid)
    assert field is geometry.signed_distance(grid)                     # cached
    assert field[grid.cell_of(3.0, 2.0)] == pytest.approx(1.9, abs=0.06)    # 1.9 m from either face
    assert field[grid.cell_of(5.0, 2.0)] < 0.0                              # inside structure
    faces = np.vstack([np.stack([np.full(60, 4.9), np.linspace(0.5, 3.8, 60)], axis=1),
                       np.stack([np.linspace(1.0, 4.8, 60), np.full(60, 3.9)], axis=1)])
    centre = (3.0, 2.0)
    # The estimate's error, undone below.  It puts both faces nearer the robot, as on seed 13
    # (in front of structure: a point inside a wall two cells thick feels no pull either way).
    error = (0.04, 0.12, 0.01)
    seen = geometry.move_points(faces, centre, (-error[0], -error[1], 0.0))
    seen = geometry.move_points(seen, (centre[0] - error[0], centre[1] - error[1]), (0.0, 0.0, -error[2]))
    dx, dy, dth = geometry.align_to_map(seen, (centre[0] - error[0], centre[1] - error[1]), grid)
    back = geometry.move_points(seen, (centre[0] - error[0], centre[1] - error[1]), (dx, dy, dth))
    assert np.abs(back - faces).max() < 0.02
    assert not unexplained(back, grid, 0.15).any() and unexplained(seen, grid, 0.15).sum() > 10
    # From the answer as the start it stays there (the next cycle's warm start).
    assert geometry.align_to_map(seen, (centre[0] - error[0], centre[1] - error[1]), grid, (dx, dy, dth)) == \
        pytest.approx((dx, dy, dth), abs=1e-3)
    # 0.35 m off is no pose error SLAM makes: no correction; nor from a handful of points.
    assert geometry.align_to_map(faces - (0.25, 0.25), centre, grid) is None
    assert geometry.align_to_map(faces - (0.15, 0.15), centre, grid) == pytest.approx((0.15, 0.15, 0.0), abs=0.01)
    assert geometry.align_to_map(faces[:10], centre, grid) is None


# ---- clusters ---------------------------------------------------------------------------


def test_cluster_points_splits_merges_and_drops():
    a = np.array([[1.0, 1.0 + 0.05 * k] for k in range(5)])       # object A
    b = np.array([[3.0, 0.0 + 0.05 * k] for k in range(5)])       # object B, 2 m away
    a_again = a[::-1] + [0.03, 0.0]                               # A again from the other scanner
    stray = np.array([[6.0, 6.0], [6.05, 6.0]])                   # 2 points: noise
    clusters = cluster_points(np.vstack([b, a, stray, a_again]), gap=0.2, min_points=3)
    assert len(clusters) == 2
    ca, cb = clusters                                             # sorted by x
    assert (ca.n, cb.n) == (10, 5)
    assert ca.x == pytest.approx(1.015) and ca.y == pytest.approx(1.1)
    assert cb.x == pytest.approx(3.0) and cb.y == pytest.approx(0.1)
    assert cb.radius == pytest.approx(0.1, rel=1e-3)              # 0.2 m long face
    assert cluster_points(np.zeros((0, 2))) == ()


def test_scanned_human_cylinder_is_a_human_sized_cluster():
    # A 0.25 m-radius person 2 m ahead of the front scanner, seen as a partial arc.
    mount = geo.LASER_FRONT
    scan = make_scan(mount, disc((mount[0] + 2.0, mount[1]), 0.25))
    clusters = cluster_points(scan_points(scan, mount))
    assert len(clusters) == 1
    assert 0.12 <= clusters[0].radius <= 0.25
    assert track((), clusters, 0.1)[0].kind == "human"


# ---- tracking ---------------------------------------------------------------------------


def test_track_velocity_association_and_kinds():
    prev = (TrackedObstacle(1.0, 0.0, 0.25, 1.0, 0.0, "human"),   # moving at 1 m/s in +x
            TrackedObstacle(5.0, 5.0, 0.6, 0.0, 0.0, "robot"))    # at rest
    clusters = (Cluster(1.1, 0.0, 0.25, 20),                      # first moved 0.1 m in 0.1 s
                Cluster(5.0, 5.1, 0.6, 40),                       # second moved 0.1 m in +y
                Cluster(8.0, 0.0, 0.05, 3))                       # new, small, beyond the gate
    out = track(prev, clusters, dt=0.1)
    assert len(out) == 3
    # 1 m/s measured, 1 m/s before: stays 1 m/s.
    assert (out[0].vx, out[0].vy) == (pytest.approx(1.0), pytest.approx(0.0))
    # 1 m/s measured from rest: smoothed to 0.5 m/s.
    assert (out[1].vx, out[1].vy) == (pytest.approx(0.0), pytest.approx(0.5))
    assert (out[2].vx, out[2].vy) == (0.0, 0.0)
    assert [o.kind for o in out] == ["human", "robot", "object"]
    assert (out[0].x, out[0].y, out[0].radius) == (1.1, 0.0, 0.25)


def test_track_greedy_takes_nearest_pair_first():
    prev = (TrackedObstacle(0.0, 0.0, 0.2, 0.0, 0.0, "human"),)
    # Both within the gate; only the nearer one (index 1) inherits the track.
    clusters = (Cluster(0.4, 0.0, 0.2, 5), Cluster(0.1, 0.0, 0.2, 5))
    out = track(prev, clusters, dt=0.1)
    assert out[0].vx == 0.0                                       # new track
    assert out[1].vx == pytest.approx(0.5)                        # 0.5 * 0.1 / 0.1


def test_classify_thresholds():
    assert classify(0.25, 0.0) == "human"            # a person standing still
    assert classify(0.05, 0.5) == "human"            # a small, moving (occluded) person
    assert classify(0.05, 0.0) == "object"           # static clutter
    assert classify(HUMAN_MAX_RADIUS, 0.0) == "human"
    assert classify(0.6, 0.0) == "robot"
    assert classify(0.6, 1.0) == "robot"
    assert classify(1.5, 0.0) == "object"            # wall / furniture


# ---- free_distance ----------------------------------------------------------------------


def test_free_distance_sees_corridor_only():
    pts = np.array([[3.0, 0.1],     # in the corridor ahead
                    [1.0, 0.8],     # beside it
                    [-0.5, 0.0]])   # behind
    assert free_distance(pts, 0.0, 0.4) == pytest.approx(3.0)
    assert free_distance(pts[1:], 0.0, 0.4) == math.inf
    # Heading left (pi/2): the point beside becomes the one ahead, 0.8 m along.
    assert free_distance(pts, math.pi / 2, 1.05) == pytest.approx(0.8)
    assert free_distance(np.zeros((0, 2)), 0.0, 0.4) == math.inf
    assert free_distance(np.array([[40.0, 0.0]]), 0.0, 0.4, max_range=30.0) == math.inf


# ---- clearance_correction -------------------------------------------------------------


def test_clearance_single_point_moves_directly_away(monkeypatch):
    fallbacks = []
    monkeypatch.setattr(geometry, "_step_away", lambda *a: fallbacks.append(a))
    p = np.array([[1.0 + 0.3 * math.cos(0.7), 2.0 + 0.3 * math.sin(0.7)]])
    x, y = clearance_correction(p, (1.0, 2.0), clearance=0.5)
    assert math.hypot(x - p[0, 0], y - p[0, 1]) == pytest.approx(0.5, abs=1e-3)
    # Along the away direction (angle 0.7 + pi), i.e. 0.2 m straight back.
    assert math.atan2(y - 2.0, x - 1.0) == pytest.approx(0.7 - math.pi, abs=1e-3)
    assert fallbacks == []                                        # solved by the QP itself


def test_clearance_between_two_points_keeps_both():
    # Squeezed from both sides ahead: the least move backs off in -x.
    pts = np.array([[0.2, 0.4], [0.2, -0.4]])                     # 0.447 m each
    x, y = clearance_correction(pts, (0.0, 0.0), clearance=0.5)
    assert x < 0.0 and y == pytest.approx(0.0, abs=1e-6)
    assert np.all(np.hypot(pts[:, 0] - x, pts[:, 1] - y) >= 0.5 - 1e-6)
    # A 1.2 m corridor (walls y = +-0.6), robot 0.2 m off-centre: back to 0.5 from the near wall.
    walls = np.array([[0.05 * k, s * 0.6] for k in range(-20, 21) for s in (1, -1)])
    x, y = clearance_correction(walls, (0.0, 0.2), clearance=0.5)
    d = np.hypot(walls[:, 0] - x, walls[:, 1] - y)
    assert d.min() == pytest.approx(0.5, abs=1e-3) and y == pytest.approx(0.1, abs=1e-3)
    assert x == pytest.approx(0.0, abs=1e-6)


def test_clearance_infeasible_falls_back_to_nearest():
    # 0.5 m gap and 0.5 m clearance: no QP solution; step away from the nearer (y = 0.2).
    pts = np.array([[0.0, 0.2], [0.0, -0.3]])
    x, y = clearance_correction(pts, (0.0, 0.0), clearance=0.5)
    assert (x, y) == (pytest.approx(0.0), pytest.approx(-0.3))
    # Capped at max_step.
    x, y = clearance_correction(np.array([[0.0, 0.05], [0.0, -0.05]]), (0.0, 0.0), 0.5, max_step=0.1)
    assert math.hypot(x, y) == pytest.approx(0.1)


def test_clearance_none_when_clear():
    pts = np.array([[0.6, 0.0], [0.0, -0.51], [3.0, 3.0]])
    assert clearance_correction(pts, (0.0, 0.0), clearance=0.5) is None
    assert clearance_correction(np.zeros((0, 2)), (0.0, 0.0), clearance=0.5) is None


def test_clearance_deterministic(monkeypatch):
    # Clutter ahead (x > 0.3): a feasible QP with many constraints, capped at 64.
    rng = np.random.default_rng(7)
    pts = rng.uniform(-1.0, 1.0, size=(400, 2))
    pts = pts[pts[:, 0] > 0.3]
    fallbacks = []
    monkeypatch.setattr(geometry, "_step_away", lambda *a: fallbacks.append(a))
    runs = {clearance_correction(pts, (0.0, 0.0), clearance=0.45) for _ in range(5)}
    assert fallbacks == []                                        # the QP answered every time
    assert len(runs) == 1
    (x, y), = runs
    assert x < 0.0
    assert np.hypot(pts[:, 0] - x, pts[:, 1] - y).min() >= 0.45 - 1e-6


def test_segments_hit_box_with_a_turned_box():
    # A 1 x 0.2 x 0.2 box at (2, 0, 0.5) turned 90 degrees: it spans y in [-0.5, 0.5], x in [1.9, 2.1].
    box = ((2.0, 0.0, 0.5, math.pi / 2), (1.0, 0.2, 0.2))
    p0 = np.array([[0.0, 0.4, 0.5], [0.0, 0.7, 0.5], [0.0, 0.0, 0.5], [0.0, 0.0, 0.7], [2.0, 0.0, 0.5]])
    p1 = np.array([[4.0, 0.4, 0.5], [4.0, 0.7, 0.5], [1.8, 0.0, 0.5], [4.0, 0.0, 0.7], [2.0, 0.0, 0.55]])
    assert geometry.segments_hit_box(p0, p1, *box).tolist() == [True, False, False, False, True]
