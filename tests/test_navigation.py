"""Grid A* route planning: maps, inflation, search, shortcutting."""

import math
import time

import numpy as np

from troca_drake import robot_geometry as geo
from troca_drake.navigation import (
    OccupancyGrid, astar, clearance_along, grid_from_polygons, inflate, line_of_sight, lines_of_sight,
    plan_route, simplify, snap_to_free)

RES = 0.1


def box(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def wall_map():
    """10 x 6 m floor, a wall from the bottom up to y = 4 at x = 5."""
    return grid_from_polygons([10.0, 6.0], [box(4.9, 0.0, 5.1, 4.0)], RES)


def assert_free_route(grid, start, route):
    polyline = [start] + route
    # Sample every segment at resolution / 2: no sample in an occupied cell.
    for a, b in zip(polyline[:-1], polyline[1:]):
        n = max(1, math.ceil(math.dist(a, b) / (grid.resolution / 2)))
        pts = [(a[0] + (b[0] - a[0]) * k / n, a[1] + (b[1] - a[1]) * k / n) for k in range(n + 1)]
        assert not grid.occupied_at(np.array(pts)).any(), (a, b)
    assert clearance_along(grid, polyline) > 0.0


def test_grid_marks_polygons_and_outside_the_floor():
    g = wall_map()
    assert g.occupied_at(np.array([[5.0, 2.0], [-0.05, 3.0], [10.05, 3.0], [3.0, 6.05]])).all()
    assert not g.occupied_at(np.array([[3.0, 3.0], [5.0, 5.0], [0.05, 0.05]])).any()
    assert not g.occupied.flags.writeable


def test_thin_wall_still_blocks():
    g = grid_from_polygons([4.0, 4.0], [box(1.99, 0.0, 2.01, 4.0)], RES)
    assert astar(g, (1.0, 2.0), (3.0, 2.0)) is None


def test_inflate_is_a_disk_dilation():
    occ = np.zeros((21, 21), bool)
    occ[10, 10] = True
    g = inflate(OccupancyGrid((0.0, 0.0), RES, occ), 0.3)
    rows, cols = np.nonzero(g.occupied)
    d = np.hypot(rows - 10, cols - 10)
    assert d.max() <= 3.0 + 1e-9 and g.occupied.sum() == 29  # lattice points in a radius-3 disk
    assert inflate(g, 0.0) is g


def test_route_around_a_wall_is_clear_of_the_inflated_grid():
    g = inflate(wall_map(), geo.FOOTPRINT_RADIUS)
    start, goal = (2.0, 1.0), (8.0, 1.0)
    route = plan_route(g, start, goal)
    assert route is not None and route[-1] == goal
    assert 2 <= len(route) <= 6  # a few straight segments, not a staircase of cells
    assert max(y for _, y in route) > 4.0  # it went over the top of the wall
    assert_free_route(g, start, route)
    # The robot's centre keeps its footprint radius from the raw obstacles (to a cell).
    assert clearance_along(wall_map(), [start] + route) >= geo.FOOTPRINT_RADIUS - RES


def test_straight_route_when_nothing_is_in_the_way():
    g = inflate(wall_map(), 0.3)
    assert plan_route(g, (1.0, 5.0), (9.0, 5.2)) == [(9.0, 5.2)]
    assert plan_route(g, (1.0, 5.0), (1.0, 5.0)) == []


def test_enclosed_goal_has_no_route():
    ring = [box(6.0, 1.0, 9.0, 1.2), box(6.0, 4.0, 9.0, 4.2), box(6.0, 1.0, 6.2, 4.2), box(8.8, 1.0, 9.0, 4.2)]
    g = inflate(grid_from_polygons([10.0, 6.0], ring, RES), 0.3)
    assert astar(g, (2.0, 2.0), (7.5, 2.6)) is None
    assert plan_route(g, (2.0, 2.0), (7.5, 2.6)) is None


def test_deterministic():
    g = inflate(wall_map(), 0.4)
    a = plan_route(g, (1.0, 3.0), (9.0, 0.8))
    b = plan_route(inflate(wall_map(), 0.4), (1.0, 3.0), (9.0, 0.8))
    assert a == b and astar(g, (1.0, 3.0), (9.0, 0.8)) == astar(g, (1.0, 3.0), (9.0, 0.8))


def test_start_in_an_occupied_cell_snaps_out():
    g = inflate(wall_map(), 0.4)
    start = (4.55, 2.0)  # inside the inflated band beside the wall
    assert g.occupied_at(np.array([start]))[0]
    cell = snap_to_free(g, start)
    assert cell is not None and g.is_free(cell)
    route = plan_route(g, start, (2.0, 2.0))
    assert route is not None and route[-1] == (2.0, 2.0)
    first = route[0]
    assert math.dist(first, start) <= 0.5 and not g.occupied_at(np.array([first]))[0]
    assert_free_route(g, first, route[1:])
    # Too deep inside an obstacle to snap: no route.
    assert plan_route(inflate(wall_map(), 1.0), (5.0, 2.0), (2.0, 2.0)) is None


def test_goal_in_an_occupied_cell_ends_at_the_exact_goal():
    g = inflate(wall_map(), 0.4)
    goal = (4.6, 1.0)
    route = plan_route(g, (1.0, 1.0), goal)
    assert route[-1] == goal and len(route) >= 2
    assert_free_route(g, (1.0, 1.0), route[:-1])


def test_simplify_keeps_endpoints_and_line_of_sight():
    g = wall_map()
    path = astar(g, (2.0, 1.0), (8.0, 1.0))
    short = simplify(g, path)
    assert short[0] == path[0] and short[-1] == path[-1] and len(short) < len(path) / 5
    assert all(line_of_sight(g, a, b) for a, b in zip(short[:-1], short[1:]))
    assert not line_of_sight(g, (2.0, 1.0), (8.0, 1.0))


def test_lines_of_sight_answers_as_line_of_sight_does_for_each_end():
    g = grid_from_polygons([10.0, 6.0], [box(4.9, 0.0, 5.1, 4.0), box(2.0, 4.5, 2.3, 4.8)], RES)
    rng = np.random.default_rng(3)
    for a in [(1.0, 1.0), (5.0, 5.0), (2.15, 2.0), (3.0, 4.6)]:
        ends = np.column_stack([rng.uniform(0.0, 10.0, 60), rng.uniform(0.0, 6.0, 60)])
        ends[:10] = np.round(ends[:10], 1)                    # on grid lines and corners
        ends[10] = a                                          # no length
        ends[11], ends[12] = (a[0], 3.3), (7.7, a[1])         # along a grid axis
        ends[13] = (a[0] + 0.3, a[1] + 0.3)                   # through a cell corner
        seen = lines_of_sight(g, a, ends)
        assert seen.tolist() == [line_of_sight(g, a, tuple(b)) for b in ends]
        assert seen.any() and not seen.all()
    assert lines_of_sight(g, (1.0, 1.0), np.zeros((0, 2))).shape == (0,)


def test_simplify_jumps_to_the_last_point_of_the_visible_run():
    g = grid_from_polygons([10.0, 6.0], [box(4.9, 0.0, 5.1, 4.0), box(6.5, 4.6, 6.8, 6.0)], RES)
    path = astar(g, (2.0, 1.0), (8.0, 1.0))

    def one_at_a_time(path):
        out, i = [path[0]], 0
        while i < len(path) - 1:
            j = i + 1
            while j + 1 < len(path) and line_of_sight(g, path[i], path[j + 1]):
                j += 1
            out.append(path[j])
            i = j
        return out
    assert len(path) > 40                                     # more than one batch of candidates
    assert simplify(g, path) == one_at_a_time([(float(x), float(y)) for x, y in path])


def test_factory_sized_map_plans_quickly():
    shelves = [box(x, y, x + 2.0, y + 0.5) for x in range(14, 36, 4) for y in (3, 7, 11, 15, 19)]
    cells = [box(2.0, 2.0, 8.0, 8.0), box(2.0, 14.0, 8.0, 22.0)]
    walls = [box(11.0, 0.0, 11.2, 18.0)]
    t0 = time.perf_counter()
    g = inflate(grid_from_polygons([40.0, 25.0], shelves + cells + walls, RES), geo.FOOTPRINT_RADIUS)
    t1 = time.perf_counter()
    route = plan_route(g, (1.0, 1.0), (37.5, 23.5))
    t2 = time.perf_counter()
    print(f"\n40x25 m at {RES} m: map+inflate {t1 - t0:.3f} s, plan {t2 - t1:.3f} s, {len(route)} waypoints")
    assert route is not None and route[-1] == (37.5, 23.5)
    assert_free_route(g, (1.0, 1.0), route)
