"""Laser geometry for the mind's Perception and AvoidCollision codelets.

Pure numpy (plus OSQP for the one-step clearance QP), no Drake, deterministic:
the same inputs always give bit-identical outputs.

Pipeline, as Perception runs it each cycle:

1. ``scan_points``   S300 ``LaserScan`` -> beam endpoints in the robot base frame;
2. ``to_world``      base frame -> world frame with the robot pose (x, y, theta);
3. ``unexplained``   drop points the static occupancy map already explains;
4. ``cluster_points`` group what is left into objects (``Cluster``);
5. ``track``         associate clusters over time, estimate velocity, classify.

``free_distance`` is the DangerAvoidance drive's "laser distance along the
velocity vector"; ``clearance_correction`` is AvoidCollision's correction step
(paper 4.1.6).

Units: metres, seconds, radians.  Frames: base frame B (+x forward, origin at
the footprint centre, see ``robot_geometry``), world frame W (the floor).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from troca_drake.navigation import OccupancyGrid, inflate

# ---- constants ------------------------------------------------------------------

MIN_RANGE = 0.05            # m, shorter returns are the scanner's own cover / noise

# Classification.  A person is a 0.25 m-radius cylinder (systems/humans.py); the
# scanners see at most half of it, so its cluster has a 0.12-0.45 m half-extent.
# A robot is a 0.89 x 0.58 m box: half-extent up to its half-diagonal, 0.53 m.
HUMAN_MAX_RADIUS = 0.45          # m, larger clusters are not a person
HUMAN_STATIC_MIN_RADIUS = 0.15   # m, a cluster this big is a person even standing still
HUMAN_MIN_SPEED = 0.15           # m/s, a smaller cluster moving this fast is a person
ROBOT_MAX_RADIUS = 0.80          # m, larger clusters are walls / furniture ("object")

# AvoidCollision QP.
MAX_QP_POINTS = 64               # keep-out constraints, nearest points first
_OSQP_SETTINGS = {              # OSQP >= 1.0 setting names
    "verbose": False,
    "polishing": True,
    "eps_abs": 1e-8,
    "eps_rel": 1e-8,
    "max_iter": 4000,
    # A fixed interval: OSQP's default (0) adapts rho on wall-clock time, which
    # would make the iterates, and so the answer, machine-load dependent.
    "adaptive_rho_interval": 25,
    "warm_starting": False,
}
_QP_FEAS_TOL = 1e-6              # m, slack accepted on the QP's constraints

# Extent directions for cluster radius: the max width over 16 directions is the
# diameter within 1 - cos(pi/32) = 0.5 % (1 mm on a person), in O(16 N) instead of O(N^2).
# Perception clusters every scan, and 64 directions cost it as much as all the rest.
_N_DIRS = 16
_DIRS = np.stack([np.cos(np.arange(_N_DIRS) * math.pi / _N_DIRS),
                  np.sin(np.arange(_N_DIRS) * math.pi / _N_DIRS)], axis=1)


# ---- scan -> points ---------------------------------------------------------------


def point_segment(p, a, b) -> tuple[float, float]:
    """Distance from point p to segment a-b, and the parameter u in [0, 1] of its closest point."""
    ax, ay = b[0] - a[0], b[1] - a[1]
    n2 = ax * ax + ay * ay
    u = 0.0 if n2 < 1e-12 else max(0.0, min(1.0, ((p[0] - a[0]) * ax + (p[1] - a[1]) * ay) / n2))
    return math.hypot(a[0] + u * ax - p[0], a[1] + u * ay - p[1]), u


def scan_points(scan, mount: Sequence[float]) -> np.ndarray:
    """Beam endpoints of `scan` in the robot BASE frame, shape (N, 2), in beam order.

    `mount` is the scanner pose (x, y, z, yaw) in the base frame (m, rad), e.g.
    ``robot_geometry.LASER_FRONT``.  Only returns with MIN_RANGE < range <
    scan.range_max (finite) are kept; no-hit beams read inf or > range_max.
    A None scan or empty ranges (faulted scanner) gives an empty (0, 2) array.
    """
    if scan is None or len(scan.ranges) == 0:
        return np.zeros((0, 2))
    r = np.asarray(scan.ranges, dtype=float)
    ok = np.isfinite(r) & (r < scan.range_max) & (r > MIN_RANGE)
    idx = np.nonzero(ok)[0]
    cos_a, sin_a = _beam_directions(mount[3], scan.angle_min, scan.angle_increment, len(r))
    rr = r[idx]
    return np.stack([mount[0] + rr * cos_a[idx], mount[1] + rr * sin_a[idx]], axis=1)


_BEAMS: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def _beam_directions(yaw: float, angle_min: float, increment: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of every beam's angle in the base frame (scanner yaw + beam angle in the
    scanner frame), by beam index.  A scanner's beams never change, so they are kept: the
    same values, element by element, as computing them for the returning beams each scan."""
    key = (float(yaw), float(angle_min), float(increment), int(n))
    hit = _BEAMS.get(key)
    if hit is None:
        a = yaw + angle_min + np.arange(n) * increment
        hit = (np.cos(a), np.sin(a))
        for v in hit:
            v.setflags(write=False)
        if len(_BEAMS) >= 16:
            _BEAMS.pop(next(iter(_BEAMS)))
        _BEAMS[key] = hit
    return hit


def to_world(points_base: np.ndarray, pose: Sequence[float]) -> np.ndarray:
    """Points (N, 2) from the base frame into the world frame; `pose` = (x, y, theta) of B in W."""
    p = np.asarray(points_base, dtype=float).reshape(-1, 2)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    out = np.empty_like(p)
    out[:, 0] = pose[0] + c * p[:, 0] - s * p[:, 1]
    out[:, 1] = pose[1] + s * p[:, 0] + c * p[:, 1]
    return out


# ---- static-map filtering ------------------------------------------------------------

_INFLATED_MAX = 8     # entries kept in each per-grid cache


def kept_for(store: dict, grid, key, build):
    """``build()``, made once and kept in `store` under `key`, a key naming ``id(grid)``.

    The grid itself is kept with its entry, so a recycled id of a collected grid can never
    return a stale value.  At most _INFLATED_MAX entries, the oldest dropped first."""
    hit = store.get(key)
    if hit is not None and hit[0] is grid:
        return hit[1]
    if len(store) >= _INFLATED_MAX:
        store.pop(next(iter(store)))             # oldest first: insertion order
    value = build()
    store[key] = (grid, value)
    return value


# Inflated grids by (id(grid), margin); both margins of a banded test as bits, by
# (id(grid), near margin, far margin).
_INFLATED: dict[tuple[int, float], tuple[OccupancyGrid, OccupancyGrid]] = {}
_BANDED: dict[tuple[int, float, float], tuple[OccupancyGrid, np.ndarray]] = {}


def _inflated(grid: OccupancyGrid, margin: float) -> OccupancyGrid:
    return kept_for(_INFLATED, grid, (id(grid), float(margin)), lambda: inflate(grid, margin))


def unexplained(points_world: np.ndarray, grid: OccupancyGrid, margin: float) -> np.ndarray:
    """Bool per world point (N, 2): True where no occupied cell of `grid` lies within `margin` m.

    Those are returns the static map does not explain (humans, robots, moved
    things).  Points off the grid count as explained: they are the walls.
    Distances are cell-centre to cell-centre (``navigation.inflate``), so the
    test is accurate to about half a cell.
    """
    pts = np.asarray(points_world, dtype=float).reshape(-1, 2)
    if len(pts) == 0:
        return np.zeros(0, dtype=bool)
    # occupied_at is True off the grid too, which is exactly "explained"; the walls
    # beyond the grid's edge are not inflated into it, so the edge band counts too.
    ox, oy = grid.origin_xy
    rows, cols = grid.shape
    inside = (pts[:, 0] >= ox + margin) & (pts[:, 0] <= ox + cols * grid.resolution - margin) & \
        (pts[:, 1] >= oy + margin) & (pts[:, 1] <= oy + rows * grid.resolution - margin)
    return ~_inflated(grid, margin).occupied_at(pts) & inside


def unexplained_near_far(points_world: np.ndarray, grid: OccupancyGrid, near: np.ndarray, near_margin: float,
                         far: np.ndarray, far_margin: float) -> np.ndarray:
    """``unexplained`` with `near_margin` for the points `near` marks and `far_margin` for those
    `far` marks (the two disjoint); False for the rest.  The same test as two calls on the
    subsets, in one pass over the points: the cell indices are computed once, and the two
    inflated maps are read as the two bits of one raster."""
    pts = np.asarray(points_world, dtype=float).reshape(-1, 2)
    bits = kept_for(_BANDED, grid, (id(grid), float(near_margin), float(far_margin)),
                    lambda: _inflated(grid, near_margin).occupied.astype(np.uint8)
                    | (_inflated(grid, far_margin).occupied.astype(np.uint8) << 1))
    ox, oy = grid.origin_xy
    rows, cols = grid.shape
    x, y = pts[:, 0], pts[:, 1]
    margin = np.where(near, near_margin, far_margin)
    inside = (x >= ox + margin) & (x <= ox + cols * grid.resolution - margin) & \
        (y >= oy + margin) & (y <= oy + rows * grid.resolution - margin)
    # occupied_at's cells, for the points inside only: off the grid is explained, and with
    # positive margins every point inside lies on the grid.
    on = np.flatnonzero(inside)
    c = np.floor((x[on] - ox) / grid.resolution).astype(np.int64)
    r = np.floor((y[on] - oy) / grid.resolution).astype(np.int64)
    if min(near_margin, far_margin) <= 0.0:
        ok = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
        on, r, c = on[ok], r[ok], c[ok]
    occupied = np.ones(len(pts), dtype=np.uint8)
    occupied[on] = bits[r, c] & np.where(near[on], 1, 2)
    return (occupied == 0) & (near | far)


# ---- scan-to-map alignment -----------------------------------------------------------

# The scan is fitted to the map inside this reach of structure, with a Cauchy kernel
# of this scale: a person or a robot beside a wall pulls the fit little.
ALIGN_REACH = 0.35        # m
ALIGN_SCALE = 0.10        # m
ALIGN_MIN_POINTS = 20     # fewer points near structure: too little to fit to
ALIGN_MAX_SHIFT = 0.30    # m, a larger correction is no pose error SLAM makes here...
ALIGN_MAX_TURN = math.radians(3.0)   # ... nor a larger heading error
ALIGN_ITERATIONS = 6

_FIELDS: dict[int, tuple[OccupancyGrid, np.ndarray]] = {}
_COEFFICIENTS: dict[int, tuple[OccupancyGrid, np.ndarray]] = {}


def signed_distance(grid: OccupancyGrid) -> np.ndarray:
    """Per cell of `grid` (rows, cols): the distance (m) from its centre to the nearest
    structure edge, negative inside structure.  Cell edges sit half a cell from the
    centres the Euclidean transform measures between.  Cached per grid."""
    def build():
        from scipy.ndimage import distance_transform_edt
        occ = grid.occupied
        r = grid.resolution
        outside = distance_transform_edt(~occ) * r - r / 2      # free cells: to the nearest occupied centre
        inside = distance_transform_edt(occ) * r - r / 2        # occupied: to the nearest free centre
        field = np.where(occ, -inside, outside)
        field.setflags(write=False)
        return field
    return kept_for(_FIELDS, grid, id(grid), build)


def bilinear_coefficients(grid: OccupancyGrid) -> np.ndarray:
    """The signed-distance field's bilinear patch per cell square (flat, (rows-1)*(cols-1), 4):
    (f00, f01 - f00, f10 - f00, f11 - f01 - f10 + f00), so value = a + b u + c v + d u v and
    the gradient is (b + d v, c + d u) per cell.  One row gathered per point replaces four
    corner lookups.  Cached per grid."""
    def build():
        f = signed_distance(grid)
        f00, f01, f10, f11 = f[:-1, :-1], f[:-1, 1:], f[1:, :-1], f[1:, 1:]
        coef = np.stack([f00, f01 - f00, f10 - f00, f11 - f01 - f10 + f00], axis=-1).reshape(-1, 4)
        coef.setflags(write=False)
        return coef
    return kept_for(_COEFFICIENTS, grid, id(grid), build)


def _solve_symmetric3(H, g) -> tuple[float, float, float]:
    """H^-1 g for a symmetric positive definite 3x3 H (nested lists) by its adjugate: the
    scan fit solves one each iteration, and np.linalg.solve's call costs ten times this."""
    (a, b, c), (_, d, e), (_, _, f) = H
    A, B, C = d * f - e * e, c * e - b * f, b * e - c * d
    D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * A + b * B + c * C
    g0, g1, g2 = g
    return (A * g0 + B * g1 + C * g2) / det, (B * g0 + D * g1 + E * g2) / det, (C * g0 + E * g1 + F * g2) / det


def move_points(points_world: np.ndarray, centre, correction) -> np.ndarray:
    """Points (N, 2) turned by correction's angle about `centre` (x, y), then shifted by its (dx, dy)."""
    dx, dy, dth = correction
    c, s = math.cos(dth), math.sin(dth)
    rel = np.asarray(points_world, dtype=float).reshape(-1, 2) - (centre[0], centre[1])
    out = np.empty_like(rel)
    out[:, 0] = centre[0] + dx + c * rel[:, 0] - s * rel[:, 1]
    out[:, 1] = centre[1] + dy + s * rel[:, 0] + c * rel[:, 1]
    return out


def align_to_map(points_world: np.ndarray, centre, grid: OccupancyGrid,
                 start=(0.0, 0.0, 0.0)) -> tuple[float, float, float] | None:
    """The small rigid correction (dx, dy, dtheta about `centre`) that lays a scan, put in
    the world with the robot's pose estimate, onto the structure of `grid`; None when too
    few points lie near structure, or the fit wants more than a pose error (ALIGN_MAX_*).

    A pose estimate a few centimetres off puts a wall's returns beside the wall, where
    the static map no longer explains them: seed 13, 650 s, SLAM 13 cm off, a shelf
    face seen 14 cm in front of itself read as a person standing still, and the robot
    waited for them to pass for the rest of the run.  Gauss-Newton on the signed
    distance to structure of the points within ALIGN_REACH of it, Cauchy-weighted, from
    `start` (the last cycle's correction: the pose error changes slowly).  Points deep in a
    thin wall, where the field is flat, do not pull; they are explained anyway."""
    pts = np.asarray(points_world, dtype=float).reshape(-1, 2)
    if len(pts) < ALIGN_MIN_POINTS:
        return None
    coef = bilinear_coefficients(grid)
    r = grid.resolution
    rows, cols = grid.shape
    top, stride = np.array([cols - 2.0, rows - 2.0]), np.array([1, cols - 1])
    # Everything in cells: the points relative to the centre are made once, and each iteration
    # turns them by one 2x2 product.
    rel = (pts - (centre[0], centre[1])) * (1.0 / r)
    u0, v0 = (centre[0] - grid.origin_xy[0]) / r - 0.5, (centre[1] - grid.origin_xy[1]) / r - 0.5
    dx, dy, dth = (float(v) for v in start)
    for _ in range(ALIGN_ITERATIONS):
        c, s = math.cos(dth), math.sin(dth)
        turned = rel @ np.array([[c, s], [-s, c]])
        uv = turned + np.array([u0 + dx / r, v0 + dy / r])
        corner = np.minimum(np.maximum(np.floor(uv), 0.0), top)
        f = np.minimum(np.maximum(uv - corner, 0.0), 1.0)
        a = coef[corner.astype(np.int64) @ stride]
        fu, fv = f[:, 0], f[:, 1]
        value = a[:, 0] + a[:, 1] * fu + a[:, 2] * fv + a[:, 3] * (fu * fv)
        near = np.abs(value) < ALIGN_REACH
        m = int(np.count_nonzero(near))
        if m < ALIGN_MIN_POINTS:
            return None
        # The gradient is needed only near structure.
        a, f, value, turned = a[near], f[near], value[near], turned[near]
        J = np.empty((m, 3))
        J[:, :2] = a[:, 1:3] + a[:, 3:4] * f[:, ::-1]        # the gradient, per cell
        J[:, 2] = J[:, 1] * turned[:, 0] - J[:, 0] * turned[:, 1]
        J[:, :2] *= 1.0 / r                                  # per m; the turn's column is per radian
        w = 1.0 / (1.0 + (value * (1.0 / ALIGN_SCALE)) ** 2)
        Jw = J * w[:, None]
        H = (Jw.T @ J).tolist()
        H[0][0] += 1e-6
        H[1][1] += 1e-6
        H[2][2] += 1e-6
        s0, s1, s2 = _solve_symmetric3(H, (Jw.T @ value).tolist())
        dx, dy, dth = dx - s0, dy - s1, dth - s2
        if math.hypot(dx, dy) > ALIGN_MAX_SHIFT or abs(dth) > ALIGN_MAX_TURN:
            return None
        if max(abs(s0), abs(s1), abs(s2)) < 1e-4:
            break
    return dx, dy, dth


# ---- lines of sight ---------------------------------------------------------------------


def segments_hit_box(p0: np.ndarray, p1: np.ndarray, centre, size) -> np.ndarray:
    """Bool per segment p0[i] -> p1[i] (N, 3): does it cross the box?  `centre` is
    (x, y, z, yaw), `size` the box's extents along its own x, y, z (a slab test in the
    box frame)."""
    return segments_hit_boxes(p0, p1, (centre,), (size,))[0]


def segments_hit_boxes(p0: np.ndarray, p1: np.ndarray, centres, sizes) -> np.ndarray:
    """``segments_hit_box`` for B boxes at once: bool (B, N), box by segment."""
    centres = np.asarray(centres, float).reshape(-1, 4)
    c, s = np.cos(centres[:, 3]), np.sin(centres[:, 3])
    # World -> box frame, one rotation about z per box: x' = c x + s y, y' = -s x + c y.
    a = np.asarray(p0, float).reshape(1, -1, 3) - centres[:, None, :3]
    e = np.asarray(p1, float).reshape(1, -1, 3) - centres[:, None, :3]

    def turned(v):
        out = np.empty_like(v)
        out[..., 0] = c[:, None] * v[..., 0] + s[:, None] * v[..., 1]
        out[..., 1] = -s[:, None] * v[..., 0] + c[:, None] * v[..., 1]
        out[..., 2] = v[..., 2]
        return out
    a = turned(a)
    d = turned(e) - a
    half = np.asarray(sizes, float).reshape(-1, 1, 3) / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (-half - a) / d, (half - a) / d
    lo = np.where(d == 0, np.where(np.abs(a) <= half, -np.inf, np.inf), np.minimum(t0, t1))
    hi = np.where(d == 0, np.where(np.abs(a) <= half, np.inf, -np.inf), np.maximum(t0, t1))
    enter, leave = np.maximum(lo.max(axis=2), 0.0), np.minimum(hi.min(axis=2), 1.0)
    return enter <= leave


# ---- clustering -----------------------------------------------------------------------


@dataclass(frozen=True)
class Cluster:
    """A group of laser points in the world frame: centroid (m), radius = half the max extent (m), point count."""

    x: float
    y: float
    radius: float
    n: int


def _cluster_of(pts: np.ndarray) -> Cluster:
    """The cluster of merged segments' points (a lone segment's comes from cluster_points' reduceat)."""
    proj = pts @ _DIRS.T
    extent = float(np.max(proj.max(axis=0) - proj.min(axis=0)))
    c = pts.mean(axis=0)
    return Cluster(float(c[0]), float(c[1]), 0.5 * extent, len(pts))


def cluster_points(points: np.ndarray, gap: float = 0.2, min_points: int = 3) -> tuple[Cluster, ...]:
    """Segment `points` (N, 2), given in beam order, into clusters sorted by (x, y).

    A new segment starts wherever consecutive points are more than `gap` m apart;
    segments with fewer than `min_points` points are dropped (noise).  Segments
    whose centroids are closer than `gap` are then merged: one object seen by both
    scanners, or split by a dropout.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts) == 0:
        return ()
    step = np.hypot(*np.diff(pts, axis=0).T)
    starts = np.concatenate(([0], np.nonzero(step > gap)[0] + 1))
    counts = np.diff(np.append(starts, len(pts)))
    keep = counts >= min_points
    if not keep.any():
        return ()
    # Segments are runs of consecutive points, so one reduceat per statistic serves them all
    # (a Perception cycle has tens of them).
    centroids = (np.add.reduceat(pts, starts) / counts[:, None])[keep]
    proj = pts @ _DIRS.T
    extents = (np.maximum.reduceat(proj, starts) - np.minimum.reduceat(proj, starts)).max(axis=1)[keep]
    starts, counts = starts[keep], counts[keep]
    # Merge transitively (union-find over segment indices) so the result does not
    # depend on which pair is looked at first.
    parent = list(range(len(starts)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    if len(starts) > 1:
        c = centroids
        d = np.hypot(c[:, None, 0] - c[None, :, 0], c[:, None, 1] - c[None, :, 1])
        for i, j in zip(*np.nonzero(np.triu(d < gap, k=1))):
            ri, rj = root(int(i)), root(int(j))
            if ri != rj:
                parent[max(ri, rj)] = min(ri, rj)
    groups: dict[int, list[int]] = {}
    for i in range(len(starts)):
        groups.setdefault(root(i), []).append(i)
    cl, el, nl = centroids.tolist(), extents.tolist(), counts.tolist()
    clusters = [Cluster(cl[g[0]][0], cl[g[0]][1], 0.5 * el[g[0]], nl[g[0]]) if len(g) == 1 else
                _cluster_of(np.vstack([pts[starts[i]:starts[i] + counts[i]] for i in g])) for g in groups.values()]
    return tuple(sorted(clusters, key=lambda c: (c.x, c.y)))


# ---- tracking ---------------------------------------------------------------------------


@dataclass(frozen=True)
class TrackedObstacle:
    """A cluster followed over time, world frame: position (m), radius (m), velocity (m/s), kind."""

    x: float
    y: float
    radius: float
    vx: float
    vy: float
    kind: str       # "human", "robot" or "object"


def classify(radius: float, speed: float) -> str:
    """Kind of a tracked cluster from its radius (m) and speed (m/s): "human", "robot" or "object".

    A person is known by size alone (so one standing still stays "human"), or by
    moving when partly occluded; small static clutter is an "object".
    """
    if radius <= HUMAN_MAX_RADIUS and (speed >= HUMAN_MIN_SPEED or radius >= HUMAN_STATIC_MIN_RADIUS):
        return "human"
    if HUMAN_MAX_RADIUS < radius <= ROBOT_MAX_RADIUS:
        return "robot"
    return "object"


def track(previous: Sequence[TrackedObstacle], clusters: Sequence[Cluster], dt: float,
          gate: float = 0.6) -> tuple[TrackedObstacle, ...]:
    """Update tracks with this cycle's `clusters`; `dt` (s) since `previous`; one track per cluster, same order.

    Greedy nearest-neighbour association: all (cluster, track) pairs within `gate`
    m, shortest first (ties: lower cluster index, then lower track index), each
    used once.  An associated cluster's velocity is its displacement / dt,
    averaged 0.5/0.5 with the track's previous velocity (laser centroids jitter);
    a new cluster starts at rest.  With dt <= 0 the previous velocity is kept.
    """
    prev = tuple(previous)
    pairs = []
    for i, c in enumerate(clusters):
        for j, t in enumerate(prev):
            d = math.hypot(c.x - t.x, c.y - t.y)
            if d <= gate:
                pairs.append((d, i, j))
    pairs.sort()
    match: dict[int, int] = {}
    used: set[int] = set()
    for _, i, j in pairs:
        if i not in match and j not in used:
            match[i] = j
            used.add(j)
    out = []
    for i, c in enumerate(clusters):
        vx = vy = 0.0
        if i in match:
            t = prev[match[i]]
            if dt > 0.0:
                vx = 0.5 * (c.x - t.x) / dt + 0.5 * t.vx
                vy = 0.5 * (c.y - t.y) / dt + 0.5 * t.vy
            else:
                vx, vy = t.vx, t.vy
        out.append(TrackedObstacle(c.x, c.y, c.radius, vx, vy, classify(c.radius, math.hypot(vx, vy))))
    return tuple(out)


# ---- distances and avoidance --------------------------------------------------------------


def free_distance(points_base: np.ndarray, heading: float, half_width: float,
                  max_range: float = 30.0) -> float:
    """Distance (m) along `heading` to the nearest point in the corridor ahead; inf if none.

    `points_base` (N, 2) in the base frame; `heading` (rad) in the base frame; the
    corridor is `half_width` m either side of the ray from the base origin.  Only
    points ahead (0 < along <= max_range) count.  The raw along-heading distance
    is returned: subtracting the footprint is the caller's business.
    """
    pts = np.asarray(points_base, dtype=float).reshape(-1, 2)
    c, s = math.cos(heading), math.sin(heading)
    along = pts[:, 0] * c + pts[:, 1] * s
    lateral = -pts[:, 0] * s + pts[:, 1] * c
    ok = (along > 0.0) & (along <= max_range) & (np.abs(lateral) <= half_width)
    return float(along[ok].min()) if ok.any() else math.inf


def _step_away(pose: np.ndarray, nearest: np.ndarray, dist: float, clearance: float,
               max_step: float) -> tuple[float, float]:
    # Straight away from the nearest point; from on top of it, +x by convention.
    n = (pose - nearest) / dist if dist > 1e-9 else np.array([1.0, 0.0])
    step = min(clearance - dist, max_step)
    return (float(pose[0] + step * n[0]), float(pose[1] + step * n[1]))


def occupied_points_near(grid, xy, radius: float) -> np.ndarray:
    """Centres (N x 2) of the grid's occupied cells within `radius` of world point `xy`."""
    r0, c0 = grid.cell_of(xy[0] - radius, xy[1] - radius)
    r1, c1 = grid.cell_of(xy[0] + radius, xy[1] + radius)
    rows, cols = grid.occupied.shape
    r0, c0, r1, c1 = max(r0, 0), max(c0, 0), min(r1, rows - 1), min(c1, cols - 1)
    if r0 > r1 or c0 > c1:
        return np.zeros((0, 2))
    rr, cc = np.nonzero(grid.occupied[r0:r1 + 1, c0:c1 + 1])
    ox, oy = grid.origin_xy
    pts = np.column_stack([ox + (cc + c0 + 0.5) * grid.resolution, oy + (rr + r0 + 0.5) * grid.resolution])
    return pts[np.hypot(pts[:, 0] - xy[0], pts[:, 1] - xy[1]) <= radius]


def clearance_correction(points_world: np.ndarray, pose_xy: Sequence[float], clearance: float,
                         max_step: float = 0.5) -> tuple[float, float] | None:
    """AvoidCollision's one-step correction (paper 4.1.6): a corrected world (x, y), or None.

    None when no obstacle point (world frame, (N, 2)) is closer than `clearance`
    m to `pose_xy`.  Otherwise solves, with OSQP, the least displacement d:

        min ||d||^2  s.t.  n_p . (pose + d - p) >= clearance,  |d_i| <= max_step

    for the nearest MAX_QP_POINTS points p within clearance + max_step, n_p the
    unit vector from p to the pose.  Each constraint is the tangent half-plane of
    p's keep-out disc, so a solution keeps at least `clearance` from every such
    point.  If the QP is infeasible (e.g. squeezed between two points) or OSQP
    does not solve, steps straight away from the nearest point by
    (clearance - distance), at most max_step.
    """
    pts = np.asarray(points_world, dtype=float).reshape(-1, 2)
    pose = np.array([float(pose_xy[0]), float(pose_xy[1])])
    if len(pts) == 0:
        return None
    diff = pose - pts
    dist = np.hypot(diff[:, 0], diff[:, 1])
    order = np.argsort(dist, kind="stable")          # ties by index
    if not dist[order[0]] < clearance:
        return None
    nearest = order[0]
    near = order[dist[order] <= clearance + max_step][:MAX_QP_POINTS]
    near = near[dist[near] > 1e-9]                    # no normal from on top of a point
    if len(near) == 0:
        return _step_away(pose, pts[nearest], float(dist[nearest]), clearance, max_step)
    normals = diff[near] / dist[near, None]
    # n.(pose + d - p) >= c  <=>  n.d >= c - |pose - p|.
    A = np.vstack([normals, np.eye(2)])
    lo = np.concatenate([clearance - dist[near], [-max_step, -max_step]])
    hi = np.concatenate([np.full(len(near), np.inf), [max_step, max_step]])
    solver = osqp.OSQP()                              # fresh each call: no warm start
    solver.setup(sp.csc_matrix(2.0 * np.eye(2)), np.zeros(2), sp.csc_matrix(A), lo, hi,
                 **_OSQP_SETTINGS)
    res = solver.solve(raise_error=False)   # failures take the fallback below
    d = None if res.x is None else np.asarray(res.x, dtype=float)
    solved = (res.info.status_val == 1                # OSQP_SOLVED (exact, not "inaccurate")
              and d is not None and np.all(np.isfinite(d))
              and np.all(A @ d >= lo - _QP_FEAS_TOL) and np.all(A @ d <= hi + _QP_FEAS_TOL))
    if not solved:
        return _step_away(pose, pts[nearest], float(dist[nearest]), clearance, max_step)
    d = np.clip(d, -max_step, max_step)
    return (float(pose[0] + d[0]), float(pose[1] + d[1]))
