"""Route planning on a 2D occupancy grid: the A* the paper's System 2 asks for.

Paper 4.1.4 leaves the Move To Location Codelet blind: it drives a straight
line to each pose it is given, so whoever writes a plan (the scripted
controller, the baseline, the TROCA Planning codelet with its Visuo-Spatial map)
must hand it waypoints whose straight segments are free.  This module gives
them one shared planner:

- ``grid_from_polygons`` rasterises the floor's no-go polygons (cells, shelves,
  chargers) into an ``OccupancyGrid``;
- ``inflate`` grows obstacles by the robot's radius, so the robot's centre can
  be planned as a point;
- ``astar`` finds an 8-connected cell path (octile heuristic, no corner
  cutting, deterministic tie-breaking);
- ``simplify`` shortcuts it by line of sight to a few straight segments, which
  the base driver follows rotate-drive-rotate;
- ``plan_route`` chains the two and returns waypoints without the start and
  with the exact goal.

Grid conventions: ``occupied[row, col]``, rows along +y, columns along +x; cell
(r, c) covers ``[ox + c*res, ox + (c+1)*res) x [oy + r*res, oy + (r+1)*res)``.
Anything off the grid counts as occupied.  Everything is pure numpy and Python,
deterministic, with no Drake.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Optional, Sequence

import cv2
import numpy as np

Point = tuple[float, float]
Cell = tuple[int, int]

DEFAULT_RESOLUTION = 0.1        # m per cell
SNAP_RADIUS = 0.5               # m, how far start and goal may move to reach a free cell
SQRT2 = math.sqrt(2.0)

# Neighbour order is fixed so that equal-cost paths always resolve the same way:
# (d_row, d_col, step cost in cells).
_NEIGHBOURS = (
    (0, 1, 1.0), (1, 0, 1.0), (0, -1, 1.0), (-1, 0, 1.0),
    (1, 1, SQRT2), (1, -1, SQRT2), (-1, -1, SQRT2), (-1, 1, SQRT2),
)


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """A boolean occupancy map of the floor; the array is copied and made read-only."""

    origin_xy: tuple[float, float]  # world (x, y) of the lower-left corner of cell (0, 0), m
    resolution: float               # m per cell side
    occupied: np.ndarray            # bool [rows (y), cols (x)]

    def __post_init__(self):
        occ = np.array(self.occupied, dtype=bool, copy=True)
        if occ.ndim != 2:
            raise ValueError(f"occupied must be 2-D, got shape {occ.shape}")
        if not self.resolution > 0:
            raise ValueError(f"resolution must be positive, got {self.resolution}")
        occ.setflags(write=False)
        object.__setattr__(self, "occupied", occ)
        object.__setattr__(self, "origin_xy", (float(self.origin_xy[0]), float(self.origin_xy[1])))
        object.__setattr__(self, "resolution", float(self.resolution))

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape

    def cell_of(self, x: float, y: float) -> Cell:
        """The (row, col) holding world point (x, y); may be off the grid."""
        ox, oy = self.origin_xy
        return (math.floor((y - oy) / self.resolution), math.floor((x - ox) / self.resolution))

    def center_of(self, cell: Cell) -> Point:
        r, c = cell
        ox, oy = self.origin_xy
        return (ox + (c + 0.5) * self.resolution, oy + (r + 0.5) * self.resolution)

    def with_discs(self, centres, radius: float) -> "OccupancyGrid":
        """This grid with every cell whose centre lies within `radius` of a centre (x, y) occupied."""
        occ = np.array(self.occupied, dtype=bool)
        rows, cols = np.indices(occ.shape)
        xs = self.origin_xy[0] + (cols + 0.5) * self.resolution
        ys = self.origin_xy[1] + (rows + 0.5) * self.resolution
        for x, y in centres:
            occ |= np.hypot(xs - x, ys - y) < radius
        return OccupancyGrid(self.origin_xy, self.resolution, occ)

    def in_bounds(self, cell: Cell) -> bool:
        r, c = cell
        rows, cols = self.occupied.shape
        return 0 <= r < rows and 0 <= c < cols

    def is_free(self, cell: Cell) -> bool:
        return self.in_bounds(cell) and not self.occupied[cell]

    def occupied_at(self, xy: np.ndarray) -> np.ndarray:
        """Bool per world point of an (N, 2) array: True where occupied or off the grid."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        ox, oy = self.origin_xy
        cols = np.floor((xy[:, 0] - ox) / self.resolution).astype(np.int64)
        rows = np.floor((xy[:, 1] - oy) / self.resolution).astype(np.int64)
        n_rows, n_cols = self.occupied.shape
        inside = (rows >= 0) & (rows < n_rows) & (cols >= 0) & (cols < n_cols)
        out = np.ones(len(xy), dtype=bool)
        out[inside] = self.occupied[rows[inside], cols[inside]]
        return out


# ---- building the map ------------------------------------------------------------


def _points_in_polygon(px: np.ndarray, py: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule for many points against one closed polygon (vertices (N, 2), unrepeated)."""
    inside = np.zeros(px.shape, dtype=bool)
    n = len(poly)
    for i in range(n):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % n]
        if y1 == y2:
            continue
        straddles = (y1 > py) != (y2 > py)
        x_cross = x1 + (py - y1) * (x2 - x1) / (y2 - y1)
        inside ^= straddles & (px < x_cross)
    return inside


def _mark_polygon(occ: np.ndarray, origin: Point, res: float, poly: np.ndarray) -> None:
    """Mark every cell the polygon covers: cell centres inside it, plus cells its edges cross.

    Edges are traced densely so a wall thinner than a cell still blocks.
    """
    ox, oy = origin
    rows, cols = occ.shape
    c0 = max(0, math.floor((poly[:, 0].min() - ox) / res))
    c1 = min(cols, math.floor((poly[:, 0].max() - ox) / res) + 1)
    r0 = max(0, math.floor((poly[:, 1].min() - oy) / res))
    r1 = min(rows, math.floor((poly[:, 1].max() - oy) / res) + 1)
    if c0 >= c1 or r0 >= r1:
        return
    cc, rr = np.meshgrid(np.arange(c0, c1), np.arange(r0, r1))
    inside = _points_in_polygon(ox + (cc + 0.5) * res, oy + (rr + 0.5) * res, poly)
    occ[r0:r1, c0:c1] |= inside
    closed = np.vstack([poly, poly[:1]])
    for a, b in zip(closed[:-1], closed[1:]):
        samples = _segment_samples(a, b, res / 4.0)
        cols_s = np.floor((samples[:, 0] - ox) / res).astype(np.int64)
        rows_s = np.floor((samples[:, 1] - oy) / res).astype(np.int64)
        ok = (rows_s >= 0) & (rows_s < rows) & (cols_s >= 0) & (cols_s < cols)
        occ[rows_s[ok], cols_s[ok]] = True


def grid_from_polygons(floor_size: Sequence[float], polygons: Sequence[np.ndarray],
                       resolution: float = DEFAULT_RESOLUTION,
                       margin_cells: int = 1) -> OccupancyGrid:
    """The floor [0, w] x [0, h] with every polygon ([[x, y], ...]) marked occupied.

    The grid reaches `margin_cells` beyond the floor on every side, and cells
    whose centres lie outside the floor are occupied, so the walls block and
    inflation pushes routes off them.
    """
    w, h = float(floor_size[0]), float(floor_size[1])
    res = float(resolution)
    origin = (-margin_cells * res, -margin_cells * res)
    cols = math.ceil(w / res) + 2 * margin_cells
    rows = math.ceil(h / res) + 2 * margin_cells
    centres_x = origin[0] + (np.arange(cols) + 0.5) * res
    centres_y = origin[1] + (np.arange(rows) + 0.5) * res
    occ = np.zeros((rows, cols), dtype=bool)
    occ[:, (centres_x < 0.0) | (centres_x > w)] = True
    occ[(centres_y < 0.0) | (centres_y > h), :] = True
    for poly in polygons:
        poly = np.asarray(poly, dtype=float).reshape(-1, 2)
        if len(poly) > 1 and np.array_equal(poly[0], poly[-1]):
            poly = poly[:-1]
        if len(poly) >= 3:
            _mark_polygon(occ, origin, res, poly)
    return OccupancyGrid(origin, res, occ)


def _disk_offsets(radius_cells: float) -> list[Cell]:
    # The tolerance keeps e.g. 0.3 m / 0.1 m = 2.9999999999999996 a radius of 3 cells.
    radius_cells += 1e-9
    n = math.floor(radius_cells)
    return [(dr, dc) for dr in range(-n, n + 1) for dc in range(-n, n + 1)
            if dr * dr + dc * dc <= radius_cells * radius_cells]


def inflate(grid: OccupancyGrid, radius_m: float) -> OccupancyGrid:
    """Grow obstacles by `radius_m`: a cell becomes occupied if an occupied cell's centre is that close to its centre.

    Off-grid space is not grown into the grid; ``grid_from_polygons`` already
    marks a band of occupied cells beyond the floor for that.
    """
    if radius_m <= 0.0:
        return grid
    src = grid.occupied
    rows, cols = src.shape
    out = src.copy()
    for dr, dc in _disk_offsets(radius_m / grid.resolution):
        # out[r, c] |= src[r + dr, c + dc] over the overlap.
        out[max(0, -dr):rows - max(0, dr), max(0, -dc):cols - max(0, dc)] |= \
            src[max(0, dr):rows - max(0, -dr), max(0, dc):cols - max(0, -dc)]
    return OccupancyGrid(grid.origin_xy, grid.resolution, out)


# ---- search ---------------------------------------------------------------------


def snap_to_free(grid: OccupancyGrid, xy: Point, radius_m: float = SNAP_RADIUS) -> Optional[Cell]:
    """The free cell nearest to `xy` within `radius_m` (ties: lowest row, then column), or None."""
    cell = grid.cell_of(*xy)
    if grid.is_free(cell):
        return cell
    n = math.ceil(radius_m / grid.resolution)
    best, best_key = None, None
    for dr in range(-n, n + 1):
        for dc in range(-n, n + 1):
            cand = (cell[0] + dr, cell[1] + dc)
            if not grid.is_free(cand):
                continue
            cx, cy = grid.center_of(cand)
            d = math.hypot(cx - xy[0], cy - xy[1])
            if d > radius_m:
                continue
            key = (round(d, 9), cand)
            if best_key is None or key < best_key:
                best, best_key = cand, key
    return best


# The last grid searched and its padded free list: a plan's legs search the same grid.
# The grid itself is kept, so a recycled id can never return another grid's cells.
_PADDED: list = [None, None]


def _padded_free(grid: OccupancyGrid) -> list:
    if _PADDED[0] is not grid:
        _PADDED[:] = [grid, np.pad(~grid.occupied, 1, constant_values=False).ravel().tolist()]
    return _PADDED[1]


def astar_cells(grid: OccupancyGrid, start: Cell, goal: Cell) -> Optional[list[Cell]]:
    """8-connected A* between two free cells; None if the goal is unreachable.

    Octile heuristic (admissible and consistent for these step costs).  A
    diagonal step needs both orthogonal neighbours free, so paths never squeeze
    between two diagonal obstacles.  Heap entries are (f, h, insertion count,
    cell), f rounded to 1e-9 cells: among equal f the node nearer the goal
    wins, then the earlier one.
    """
    if not (grid.is_free(start) and grid.is_free(goal)):
        return None
    rows, cols = grid.shape
    # A one-cell occupied border: a neighbour is then one index offset away, never out of
    # bounds (the search's inner loop is the planner's cost).
    width = cols + 2
    free = _padded_free(grid)
    s = (start[0] + 1) * width + start[1] + 1
    g_idx = (goal[0] + 1) * width + goal[1] + 1
    gr, gc = goal[0] + 1, goal[1] + 1
    steps = [(dr * width + dc, dr * width if dr and dc else 0, dc if dr and dc else 0, cost)
             for dr, dc, cost in _NEIGHBOURS]
    octile = SQRT2 - 2.0

    inf = math.inf
    n = (rows + 2) * width
    g = [inf] * n
    parent = [-1] * n
    closed = bytearray(n)
    g[s] = 0.0
    dr0, dc0 = abs(s // width - gr), abs(s % width - gc)
    h0 = (dr0 + dc0) + octile * min(dr0, dc0)
    heap = [(h0, h0, 0, s)]
    push, pop = heapq.heappush, heapq.heappop
    counter = 1
    while heap:
        cur = pop(heap)[3]
        if closed[cur]:
            continue
        if cur == g_idx:
            break
        closed[cur] = 1
        gcur = g[cur]
        for off, row_side, col_side, cost in steps:
            nxt = cur + off
            if not free[nxt] or closed[nxt]:
                continue
            if row_side and not (free[cur + col_side] and free[cur + row_side]):
                continue
            ng = gcur + cost
            if ng < g[nxt]:
                g[nxt] = ng
                parent[nxt] = cur
                dr, dc = abs(nxt // width - gr), abs(nxt % width - gc)
                h = (dr + dc) + octile * min(dr, dc)
                # Rounding f makes equal-cost paths tie exactly, so the h tie-break applies.
                push(heap, (round(ng + h, 9), h, counter, nxt))
                counter += 1
    if g[g_idx] == inf:
        return None
    path = [g_idx]
    while path[-1] != s:
        path.append(parent[path[-1]])
    path.reverse()
    return [(i // width - 1, i % width - 1) for i in path]


def astar(grid: OccupancyGrid, start_xy: Point, goal_xy: Point,
          snap_radius: float = SNAP_RADIUS) -> Optional[list[Point]]:
    """Cell-centre path from start to goal, both snapped to the nearest free cell within `snap_radius`; or None."""
    start = snap_to_free(grid, start_xy, snap_radius)
    goal = snap_to_free(grid, goal_xy, snap_radius)
    if start is None or goal is None:
        return None
    cells = astar_cells(grid, start, goal)
    if cells is None:
        return None
    return [grid.center_of(c) for c in cells]


# ---- shortcutting ---------------------------------------------------------------


def _segment_samples(a, b, step: float) -> np.ndarray:
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(1, math.ceil(float(np.hypot(*(b - a))) / step))
    t = np.linspace(0.0, 1.0, n + 1)[:, None]
    return a + t * (b - a)


def line_of_sight(grid: OccupancyGrid, a: Point, b: Point) -> bool:
    """True if the straight segment a-b passes through no occupied (or off-grid) cell."""
    return bool(lines_of_sight(grid, a, np.array([b], dtype=float))[0])


def lines_of_sight(grid: OccupancyGrid, a: Point, ends: np.ndarray) -> np.ndarray:
    """For each row b of `ends` (K, 2): does the segment a-b pass through no occupied (or
    off-grid) cell?  Exact traversal, all segments in one pass: each segment's grid-line
    crossings (its t in [0, 1], with 0 and 1) are sorted and made unique within the
    segment, and the midpoint of each piece between consecutive crossings names a cell
    the segment passes through."""
    ends = np.asarray(ends, dtype=float).reshape(-1, 2)
    K = len(ends)
    if K == 0:
        return np.zeros(0, dtype=bool)
    ax, ay = float(a[0]), float(a[1])
    res = grid.resolution
    seg_parts, t_parts = [np.arange(K), np.arange(K)], [np.zeros(K), np.ones(K)]
    d = {}
    for axis, p0, o in ((0, ax, grid.origin_xy[0]), (1, ay, grid.origin_xy[1])):
        dk = ends[:, axis] - p0
        d[axis] = dk
        e0, e1 = (p0 - o) / res, (p0 + dk - o) / res
        first = np.ceil(np.minimum(e0, e1)).astype(np.int64)
        count = np.where(dk != 0.0, np.floor(np.maximum(e0, e1)).astype(np.int64) - first + 1, 0)
        count = np.maximum(count, 0)
        total = int(count.sum())
        if total == 0:
            continue
        seg = np.repeat(np.arange(K), count)
        local = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
        lines = o + (first[seg] + local) * res
        seg_parts.append(seg)
        t_parts.append((lines - p0) / dk[seg])
    seg = np.concatenate(seg_parts)
    t = np.clip(np.concatenate(t_parts), 0.0, 1.0)
    order = np.lexsort((t, seg))
    seg, t = seg[order], t[order]
    keep = np.ones(len(t), dtype=bool)
    keep[1:] = (seg[1:] != seg[:-1]) | (t[1:] != t[:-1])
    seg, t = seg[keep], t[keep]
    pair = seg[1:] == seg[:-1]                 # consecutive crossings of one segment
    mid = (t[:-1][pair] + t[1:][pair]) / 2.0
    owner = seg[1:][pair]
    points = np.column_stack([ax + mid * d[0][owner], ay + mid * d[1][owner]])
    blocked = np.zeros(K, dtype=bool)
    blocked[owner[grid.occupied_at(points)]] = True
    return ~blocked


# Candidates checked at once by simplify: its jump from a point usually ends within these.
_SIGHT_BATCH = 32


def simplify(grid: OccupancyGrid, path: Sequence[Point]) -> list[Point]:
    """Greedy line-of-sight shortcutting: from each kept point, jump to the farthest point still visible.

    The first and last points are kept; consecutive points are always allowed,
    so a path whose ends sit in occupied cells still simplifies.  "Farthest" is
    the last of the consecutive visible points: the jump stops at the first one hidden.
    """
    path = [(float(x), float(y)) for x, y in path]
    if len(path) <= 2:
        return path
    points = np.array(path)
    out = [path[0]]
    i = 0
    n = len(path)
    while i < n - 1:
        j = i + 1
        while j + 1 < n:
            seen = lines_of_sight(grid, path[i], points[j + 1:j + 1 + _SIGHT_BATCH])
            hidden = np.flatnonzero(~seen)
            if len(hidden):
                j += int(hidden[0])
                break
            j += len(seen)
        out.append(path[j])
        i = j
    return out


def plan_route(grid_inflated: OccupancyGrid, start_xy: Point, goal_xy: Point,
               snap_radius: float = SNAP_RADIUS) -> Optional[list[Point]]:
    """Waypoints from start to goal on an inflated grid: excludes the start, ends at the exact goal.

    Returns None when no route exists, [] when start and goal are the same point.
    When the start had to be snapped out of an obstacle, the first waypoint is
    that free cell's centre; when the goal had to be snapped, the route reaches
    the free cell next to it and then the exact goal.
    """
    start_xy = (float(start_xy[0]), float(start_xy[1]))
    goal_xy = (float(goal_xy[0]), float(goal_xy[1]))
    if start_xy == goal_xy:
        return []
    cells = astar(grid_inflated, start_xy, goal_xy, snap_radius)
    if cells is None:
        return None
    start_free = grid_inflated.is_free(grid_inflated.cell_of(*start_xy))
    goal_free = grid_inflated.is_free(grid_inflated.cell_of(*goal_xy))
    points = list(cells)
    if start_free:
        points[0] = start_xy
    else:
        points.insert(0, start_xy)
    if goal_free:
        if len(points) == 1:
            points.append(goal_xy)
        else:
            points[-1] = goal_xy
    else:
        points.append(goal_xy)
    # An occupied start or goal sees nothing, so simplify keeps the snapped cells next to them.
    return simplify(grid_inflated, points)[1:]


def clearance_along(grid: OccupancyGrid, path: Sequence[Point], step: Optional[float] = None) -> float:
    """Smallest distance (m) from samples along the polyline to the nearest occupied cell centre.

    Samples are every `step` m (default resolution / 2).  0.0 means some sample
    lies in an occupied or off-grid cell.  Distances are between cell centres,
    so they are multiples of the resolution's lattice distances.
    """
    step = grid.resolution / 2.0 if step is None else step
    free = (~grid.occupied).astype(np.uint8)
    dist = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * grid.resolution
    pts = [np.asarray(path[0], float).reshape(1, 2)]
    for a, b in zip(path[:-1], path[1:]):
        pts.append(_segment_samples(a, b, step))
    samples = np.vstack(pts)
    if grid.occupied_at(samples).any():
        return 0.0
    ox, oy = grid.origin_xy
    cols = np.floor((samples[:, 0] - ox) / grid.resolution).astype(np.int64)
    rows = np.floor((samples[:, 1] - oy) / grid.resolution).astype(np.int64)
    return float(dist[rows, cols].min())
