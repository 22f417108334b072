"""SICK S300 laser scanners: 2D ray casting against SceneGraph geometry (paper 4.1.1, Fig. 7).

Each robot carries two S300s at LASER_HEIGHT on the front-left and rear-right
corners of its footprint, looking out at +-45 degrees, each scanning 270 degrees
in 541 beams.  Drake has no ray casting, so this module works in 2D:

1. **Cross-sections** (pure): the proximity geometry of the scene cut by the
   horizontal plane z = h.  Every shape becomes a convex polygon (Box, Convex,
   Mesh via its convex hull, Cylinder, Capsule and Ellipsoid via a polytope,
   Sphere exactly as a circle n-gon), returned as counter-clockwise boundary
   segments, an ``(N, 4)`` array of ``[x1, y1, x2, y2]`` with the solid on the
   left of each segment.  `SceneSection` caches the anchored geometry once and
   poses the dynamic geometry (robots, packages) from a QueryObject.
2. **Ray casting** (pure, numpy): `cast` / `cast_many` give the ranges of a
   fan of beams against segments; a beam that hits nothing reads +inf.
   `line_of_sight` answers occlusion questions (for cameras).
3. `S300Scanners`: one LeafSystem for the whole fleet, a periodic discrete
   update at the scan rate that casts every scanner at once.

Ports of `S300Scanners`:
  input    query_object      (SceneGraph's query output)
  outputs  <robot>.scan_front, <robot>.scan_back   abstract `interfaces.LaserScan`
           (frame_id "<robot>/laser_front" / "<robot>/laser_back", stamp = scan
           time), computed from discrete state only.  While a fault covers a
           scanner, and before its first scan, it publishes ``ranges=()``.

Discrete state: the ranges of every scanner (K x 541), a validity flag per
scanner, and [stamp, scan counter].  The counter reads each scanner's own
`NormalTable` (seeded by (seed, "<robot>/<scanner>")).  The geometry caches are
plain Python attributes: a pure function of the SceneGraph's geometry (rebuilt if
its proximity geometry version changes), never state.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np
from pydrake.geometry import (Box, Capsule, Convex, Cylinder, Ellipsoid, Mesh, Role, SceneGraph,
                              Sphere)

from troca_drake import robot_geometry as geo
from troca_drake.interfaces import (SCAN_ANGLE_INCREMENT, SCAN_ANGLE_MIN, SCAN_BEAMS, SCAN_RANGE_MAX,
                                    LaserScan, abstract_value)
from troca_drake.leaf import LeafSystem
from troca_drake.noise import NormalTable

# Vertices of the polygon that stands for a circle (inscribed; error r(1 - cos(pi/n))).
CIRCLE_SIDES = 48
# The two scanners of a robot: name -> (x, y, z, yaw) mount in the base frame.
SCANNERS = (("laser_front", geo.LASER_FRONT), ("laser_back", geo.LASER_BACK))

Segments = np.ndarray  # (N, 4) float: x1, y1, x2, y2


# ---- cross-sections (pure) ------------------------------------------------------------


def convex_hull_2d(points: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """The convex hull (counter-clockwise, no repeated point) of 2D points (Andrew's monotone chain)."""
    pts = np.unique(np.round(np.asarray(points, dtype=float).reshape(-1, 2), 12), axis=0)
    if len(pts) < 3:
        return pts

    def half(seq):
        chain: list = []
        for p in seq:
            while len(chain) >= 2:
                (ax, ay), (bx, by) = chain[-2], chain[-1]
                if (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax) <= tol:
                    chain.pop()
                else:
                    break
            chain.append((p[0], p[1]))
        return chain

    seq = pts.tolist()
    lower, upper = half(seq), half(reversed(seq))
    return np.array(lower[:-1] + upper[:-1], dtype=float)


def polygon_segments(polygon: np.ndarray) -> Segments:
    """The boundary segments of a polygon (its vertices in order), closing it."""
    p = np.asarray(polygon, dtype=float).reshape(-1, 2)
    if len(p) < 2:
        return np.zeros((0, 4))
    return np.hstack([p, np.roll(p, -1, axis=0)])


def section_of_vertices(vertices: np.ndarray, height: float, tol: float = 1e-12) -> np.ndarray:
    """The cross-section at z = height of the convex hull of 3D `vertices`: a CCW polygon (M x 2).

    It is the hull of the vertices lying on the plane and of the crossings of
    every segment joining a vertex above to a vertex below (for a box: its edges
    and diagonals), so any pose of any convex polytope works.  Empty (0 x 2)
    when the plane misses it or only touches it in a point or an edge.
    """
    v = np.asarray(vertices, dtype=float).reshape(-1, 3)
    dz = v[:, 2] - height
    above, below, on = v[dz > tol], v[dz < -tol], v[np.abs(dz) <= tol]
    if len(above) == 0 and len(below) == 0 and len(on) == 0:
        return np.zeros((0, 2))
    points = [on[:, :2]]
    if len(above) and len(below):
        a, b = above[:, None, :], below[None, :, :]
        t = (height - b[..., 2]) / (a[..., 2] - b[..., 2])
        points.append((b[..., :2] + t[..., None] * (a[..., :2] - b[..., :2])).reshape(-1, 2))
    hull = convex_hull_2d(np.vstack(points))
    return hull if len(hull) >= 3 else np.zeros((0, 2))


def circle_polygon(cx: float, cy: float, r: float, n: int = CIRCLE_SIDES) -> np.ndarray:
    """A CCW n-gon inscribed in the circle of radius r about (cx, cy)."""
    a = 2 * math.pi * np.arange(n) / n
    return np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)])


def box_vertices(width: float, depth: float, height: float) -> np.ndarray:
    """The 8 corners of a Box centred on its frame."""
    s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=float)
    return s * [width / 2, depth / 2, height / 2]


def cylinder_vertices(radius: float, length: float, n: int = CIRCLE_SIDES) -> np.ndarray:
    """A prism of two n-gon caps standing for a Cylinder along its frame's z."""
    ring = circle_polygon(0.0, 0.0, radius, n)
    return np.vstack([np.column_stack([ring, np.full(n, -length / 2)]),
                      np.column_stack([ring, np.full(n, length / 2)])])


def ellipsoid_vertices(a: float, b: float, c: float, n: int = 16) -> np.ndarray:
    """A polytope inscribed in an ellipsoid with semi-axes (a, b, c) (latitude rings)."""
    lat = np.linspace(-math.pi / 2, math.pi / 2, n // 2 + 1)
    lon = 2 * math.pi * np.arange(n) / n
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    pts = np.column_stack([(np.cos(la) * np.cos(lo)).ravel(), (np.cos(la) * np.sin(lo)).ravel(),
                           np.sin(la).ravel()])
    return np.unique(np.round(pts * [a, b, c], 12), axis=0)


def obj_vertices(path: str, scale=(1.0, 1.0, 1.0)) -> np.ndarray:
    """The vertices ('v x y z' lines) of an OBJ file, scaled."""
    rows = []
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                rows.append([float(x) for x in line.split()[1:4]])
    return np.array(rows, dtype=float).reshape(-1, 3) * np.asarray(scale, dtype=float)


@dataclass(frozen=True)
class LocalSection:
    """How to cut one shape, in its geometry frame G.

    kind "prism": a z-extruded polygon `polygon` (CCW, in G) spanning z in [z0, z1]
      of G (Box, Cylinder) - cut exactly when G's z axis is vertical;
    kind "sphere": radius `radius`;
    kind "hull": any convex polytope of `vertices` (in G).
    """

    kind: str
    vertices: np.ndarray                 # (m, 3) in G, for every kind but "sphere"
    polygon: np.ndarray | None = None    # (p, 2), for "prism"
    z0: float = 0.0
    z1: float = 0.0
    radius: float = 0.0


def local_section(shape, hull_vertices: np.ndarray | None = None,
                  circle_sides: int = CIRCLE_SIDES) -> LocalSection | None:
    """The `LocalSection` of a SceneGraph shape; None for shapes with no 2D footprint (HalfSpace...).

    Convex and Mesh use `hull_vertices` (e.g. ``inspector.GetConvexHull(gid)``'s
    vertices, already scaled) or else read their OBJ file.
    """
    if isinstance(shape, Box):
        w, d, h = shape.width(), shape.depth(), shape.height()
        rect = np.array([[-w / 2, -d / 2], [w / 2, -d / 2], [w / 2, d / 2], [-w / 2, d / 2]])
        return LocalSection("prism", box_vertices(w, d, h), rect, -h / 2, h / 2)
    if isinstance(shape, Cylinder):
        r, length = shape.radius(), shape.length()
        return LocalSection("prism", cylinder_vertices(r, length, circle_sides),
                            circle_polygon(0.0, 0.0, r, circle_sides), -length / 2, length / 2)
    if isinstance(shape, Sphere):
        return LocalSection("sphere", np.zeros((1, 3)), radius=shape.radius())
    if isinstance(shape, Capsule):
        r, length = shape.radius(), shape.length()
        caps = ellipsoid_vertices(r, r, r, circle_sides // 2)
        verts = np.vstack([caps + [0, 0, length / 2], caps - [0, 0, length / 2]])
        return LocalSection("hull", verts)
    if isinstance(shape, Ellipsoid):
        return LocalSection("hull", ellipsoid_vertices(shape.a(), shape.b(), shape.c(), circle_sides // 2))
    if isinstance(shape, (Convex, Mesh)):
        if hull_vertices is None:
            source = shape.source()
            hull_vertices = obj_vertices(str(source.path()), shape.scale3())
        return LocalSection("hull", np.asarray(hull_vertices, dtype=float).reshape(-1, 3))
    return None


def section_polygon(local: LocalSection, X_WG: np.ndarray, height: float) -> np.ndarray:
    """The CCW polygon (M x 2, possibly empty) where z = height cuts `local` posed at X_WG (3 x 4)."""
    X = np.asarray(X_WG, dtype=float)
    R, p = X[:, :3], X[:, 3]
    if local.kind == "sphere":
        dz = height - p[2]
        if abs(dz) >= local.radius:
            return np.zeros((0, 2))
        return circle_polygon(p[0], p[1], math.sqrt(local.radius ** 2 - dz * dz))
    if local.kind == "prism" and R[2, 2] > 1 - 1e-12:
        z = height - p[2]
        if not (local.z0 - 1e-12 <= z <= local.z1 + 1e-12):
            return np.zeros((0, 2))
        return local.polygon @ R[:2, :2].T + p[:2]
    return section_of_vertices(local.vertices @ R.T + p, height)


def section_segments(shape, X_WG, height: float, hull_vertices: np.ndarray | None = None) -> Segments:
    """The boundary segments (N x 4, CCW) of `shape` posed at X_WG (RigidTransform or 3 x 4) cut at z = height."""
    local = local_section(shape, hull_vertices)
    if local is None:
        return np.zeros((0, 4))
    X = X_WG.GetAsMatrix34() if hasattr(X_WG, "GetAsMatrix34") else X_WG
    return polygon_segments(section_polygon(local, X, height))


class SceneSection:
    """The cross-section at z = height of a SceneGraph's geometry with one role (proximity by default).

    Anchored geometry (on the world frame) is cut once, into `static_segments`.
    Every other geometry is cut on demand by `dynamic_segments(query)` from its
    pose in a QueryObject; each dynamic segment carries the index of its
    geometry's frame in `dynamic_frames`, so a caller can drop, say, a robot's
    own body.  Works for any inspector (`scene_graph.model_inspector()` or
    `query.inspector()`).

    Geometry poses are read through their frames (`frame_poses`): a geometry
    whose frame has not moved (bit for bit) since the last call keeps its
    cached pose, which SceneGraph computes from the frame's pose alone; only
    the geometries of moved frames are read again.  So a scene of parked
    packages costs one pose query a frame, not a geometry.
    """

    def __init__(self, inspector, height: float, role: Role = Role.kProximity,
                 circle_sides: int = CIRCLE_SIDES):
        self.height = float(height)
        self.role = role
        self.version = inspector.geometry_version()
        world = inspector.world_frame_id()
        static, frames, frame_index = [], [], {}
        self.dynamic_ids, self._dyn_local, dyn_frame = [], [], []
        for gid in inspector.GetAllGeometryIds(role):
            local = local_section(inspector.GetShape(gid), self._hull(inspector, gid), circle_sides)
            if local is None:
                continue
            fid = inspector.GetFrameId(gid)
            if fid == world:
                X = inspector.GetPoseInFrame(gid).GetAsMatrix34()
                static.append(polygon_segments(section_polygon(local, X, self.height)))
            else:
                if fid not in frame_index:
                    frame_index[fid] = len(frames)
                    frames.append(fid)
                self.dynamic_ids.append(gid)
                self._dyn_local.append(local)
                dyn_frame.append(frame_index[fid])
        self.static_segments: Segments = np.vstack(static) if static else np.zeros((0, 4))
        self.dynamic_frames = tuple(frames)
        self._dyn_frame = np.array(dyn_frame, dtype=int)
        # Vertical prisms (boxes, cylinders) are cut in one vectorised step when upright.
        prism = [k for k, loc in enumerate(self._dyn_local) if loc.kind == "prism"]
        self._prism = np.array(prism, dtype=int)
        edges = [polygon_segments(self._dyn_local[k].polygon) for k in prism]
        self._prism_edges = np.vstack(edges) if edges else np.zeros((0, 4))
        self._prism_edge_geom = np.repeat(np.arange(len(prism)), [len(e) for e in edges]).astype(int)
        self._prism_z = np.array([[self._dyn_local[k].z0, self._dyn_local[k].z1] for k in prism]).reshape(-1, 2)
        self._other = [k for k, loc in enumerate(self._dyn_local) if loc.kind != "prism"]
        # The frame poses (F x 3 x 4) and geometry poses (N x 3 x 4) of the last call.
        self._X_WF: np.ndarray | None = None
        self._X_WG: np.ndarray | None = None

    @staticmethod
    def _hull(inspector, gid):
        shape = inspector.GetShape(gid)
        if not isinstance(shape, (Convex, Mesh)):
            return None
        try:
            mesh = inspector.GetConvexHull(gid)
        except RuntimeError:
            return None
        if mesh is None:
            return None
        return np.array([mesh.vertex(i) for i in range(mesh.num_vertices())], dtype=float)

    def is_current(self, inspector) -> bool:
        """Whether `inspector`'s geometry (of this role) is still what this section was cut from."""
        return inspector.geometry_version().IsSameAs(self.version, self.role)

    def frame_poses(self, query) -> np.ndarray:
        """The world poses (F x 3 x 4) of `dynamic_frames` in `query`."""
        if not self.dynamic_frames:
            return np.zeros((0, 3, 4))
        return np.array([query.GetPoseInWorld(f).GetAsMatrix34() for f in self.dynamic_frames])

    def geometry_poses(self, query, X_WF: np.ndarray | None = None) -> np.ndarray:
        """The world poses (N x 3 x 4) of `dynamic_ids` in `query`; `X_WF` (from `frame_poses`) if known.

        A geometry's pose is X_WF X_FG with X_FG fixed, so one whose frame pose
        is bit-identical to the last call's is taken from the cache; the others
        are read from `query` (Drake's own product, so the same bits either way).
        """
        X_WF = self.frame_poses(query) if X_WF is None else X_WF
        if self._X_WG is None:
            moved = range(len(self.dynamic_ids))
            self._X_WG = np.zeros((len(self.dynamic_ids), 3, 4))
        else:
            # Bytes, not ==: a pose whose only change is the sign of a zero is read again.
            frame_moved = (X_WF.view(np.uint64) != self._X_WF.view(np.uint64)).any(axis=(1, 2))
            moved = np.flatnonzero(frame_moved[self._dyn_frame]).tolist()
        for k in moved:
            self._X_WG[k] = query.GetPoseInWorld(self.dynamic_ids[k]).GetAsMatrix34()
        self._X_WF = X_WF.copy()
        return self._X_WG.copy()

    def dynamic_segments(self, query, X_WF: np.ndarray | None = None) -> tuple[Segments, np.ndarray]:
        """(segments N x 4, frame index N) of the dynamic geometry posed as in `query`.

        `X_WF`: the poses of `dynamic_frames` in `query` (`frame_poses`), if the caller has them.
        """
        n = len(self.dynamic_ids)
        if n == 0:
            return np.zeros((0, 4)), np.zeros(0, dtype=int)
        X = self.geometry_poses(query, X_WF)
        out_segments, out_frames = [], []
        if len(self._prism):
            Xp = X[self._prism]
            z = self.height - Xp[:, 2, 3]
            upright = Xp[:, 2, 2] > 1 - 1e-12
            cut = upright & (z >= self._prism_z[:, 0] - 1e-12) & (z <= self._prism_z[:, 1] + 1e-12)
            e = cut[self._prism_edge_geom]
            g = self._prism_edge_geom[e]
            edges = self._prism_edges[e]
            R, p = Xp[g, :2, :2], Xp[g, :2, 3]
            a = np.einsum("nij,nj->ni", R, edges[:, :2]) + p
            b = np.einsum("nij,nj->ni", R, edges[:, 2:]) + p
            out_segments.append(np.hstack([a, b]))
            out_frames.append(self._dyn_frame[self._prism[g]])
            tilted = self._prism[~upright]
        else:
            tilted = np.zeros(0, dtype=int)
        for k in list(tilted) + self._other:
            seg = polygon_segments(section_polygon(self._dyn_local[k], X[k], self.height))
            if not len(seg):
                continue    # the plane misses it (a person's head)
            out_segments.append(seg)
            out_frames.append(np.full(len(seg), self._dyn_frame[k], dtype=int))
        if not out_segments:
            return np.zeros((0, 4)), np.zeros(0, dtype=int)
        return np.vstack(out_segments), np.concatenate(out_frames).astype(int)


# ---- ray casting (pure) ---------------------------------------------------------------


def beam_angles(n_beams: int = SCAN_BEAMS, angle_min: float = SCAN_ANGLE_MIN,
                angle_increment: float = SCAN_ANGLE_INCREMENT) -> np.ndarray:
    """The scanner-frame angle of every beam."""
    return angle_min + angle_increment * np.arange(n_beams)


@functools.lru_cache(maxsize=8)
def _beam_table(n_beams: int, angle_min: float, angle_increment: float) -> tuple[np.ndarray, np.ndarray]:
    a = beam_angles(n_beams, angle_min, angle_increment)
    c, s = np.cos(a), np.sin(a)
    c.flags.writeable = False
    s.flags.writeable = False
    return c, s


def cast_many(origins_xy, yaws, segments: Segments, *, n_beams: int = SCAN_BEAMS,
              angle_min: float = SCAN_ANGLE_MIN, angle_increment: float = SCAN_ANGLE_INCREMENT,
              range_max: float = SCAN_RANGE_MAX, exclude: np.ndarray | None = None,
              one_sided: bool = False) -> np.ndarray:
    """Ranges (K x n_beams) of K scanners at `origins_xy` (K x 2) facing `yaws` (K) against `segments`.

    Beam i of a scanner points at yaw + angle_min + i * angle_increment.  A beam
    reads the distance to the first segment it crosses, or +inf if none lies
    within range_max.  `exclude` (K x N bool) hides segment j from scanner k.
    `one_sided` skips segments seen from behind (the solid's side): correct for
    the CCW outlines of closed solids that the section functions produce, and
    about twice as fast.

    All scanners and segments are handled at once: each visible (scanner,
    segment) pair spans a run of beams (two when it straddles the wrap at
    angle_min + 2 pi), the runs are expanded with np.repeat into (beam, segment)
    pairs, every pair is intersected, and np.minimum.at keeps the nearest hit
    per beam.  A beam inside a segment's angular span always crosses it, so a
    pair needs only its distance along the beam.
    """
    origins = np.asarray(origins_xy, dtype=float).reshape(-1, 2)
    yaws = np.asarray(yaws, dtype=float).reshape(-1)
    K = len(origins)
    out = np.full((K, n_beams), np.inf)
    seg = np.asarray(segments, dtype=float).reshape(-1, 4)
    if K == 0 or len(seg) == 0:
        return out
    c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    ox, oy = origins[:, :1], origins[:, 1:]
    # Segment vector (world) and cross(P1 - O, E), both rotation invariant.
    ex_w, ey_w = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
    cr = (seg[None, :, 0] - ox) * ey_w - (seg[None, :, 1] - oy) * ex_w   # K x N
    # cr < 0: the scanner is on the segment's right, outside the solid it bounds.
    keep = (cr < -1e-15) if one_sided else (np.abs(cr) > 1e-15)
    # The segment's line lies beyond range_max: nothing on it can be seen.
    keep &= cr * cr <= (range_max * range_max) * (ex_w * ex_w + ey_w * ey_w)
    if exclude is not None:
        keep &= ~np.asarray(exclude, dtype=bool).reshape(K, len(seg))
    kk, jj = np.nonzero(keep)
    if len(kk) == 0:
        return out
    ck, sk = c[kk, 0], s[kk, 0]
    dx1, dy1 = seg[jj, 0] - ox[kk, 0], seg[jj, 1] - oy[kk, 0]
    dx2, dy2 = seg[jj, 2] - ox[kk, 0], seg[jj, 3] - oy[kk, 0]
    EX, EY = ex_w[jj] * ck + ey_w[jj] * sk, ey_w[jj] * ck - ex_w[jj] * sk   # E in the scanner frame
    CR = cr[kk, jj]
    a1 = np.arctan2(dy1 * ck - dx1 * sk, dx1 * ck + dy1 * sk)
    a2 = np.arctan2(dy2 * ck - dx2 * sk, dx2 * ck + dy2 * sk)
    d = np.remainder(a2 - a1 + math.pi, 2 * math.pi) - math.pi
    width = np.abs(d)
    phi = np.remainder(np.where(d >= 0, a1, a2) - angle_min, 2 * math.pi)
    tol = 1e-9
    j0 = np.maximum(np.ceil((phi - tol) / angle_increment), 0).astype(np.int64)
    j1 = np.minimum(np.floor((phi + width + tol) / angle_increment), n_beams - 1).astype(np.int64)
    run_pair, run_start, run_count = np.arange(len(kk)), j0, np.maximum(j1 - j0 + 1, 0)
    wrap = np.nonzero(phi + width + tol > 2 * math.pi)[0]
    if len(wrap):
        w1 = np.minimum(np.floor((phi[wrap] + width[wrap] - 2 * math.pi + tol) / angle_increment),
                        n_beams - 1).astype(np.int64)
        run_pair = np.concatenate([run_pair, wrap])
        run_start = np.concatenate([run_start, np.zeros(len(wrap), dtype=np.int64)])
        run_count = np.concatenate([run_count, np.maximum(w1 + 1, 0)])
    total = int(run_count.sum())
    if total == 0:
        return out
    first = np.cumsum(run_count) - run_count
    pair = np.repeat(run_pair, run_count)
    beam = np.repeat(run_start - first, run_count) + np.arange(total)
    cb, sb = _beam_table(n_beams, float(angle_min), float(angle_increment))
    t = CR[pair] / (cb[beam] * EY[pair] - sb[beam] * EX[pair])
    np.minimum.at(out.reshape(-1), kk[pair] * n_beams + beam, t)
    out[(out > range_max) | (out <= 0)] = np.inf
    return out


def cast(origin_xy, yaw: float, segments: Segments, n_beams: int = SCAN_BEAMS,
         angle_min: float = SCAN_ANGLE_MIN, angle_increment: float = SCAN_ANGLE_INCREMENT,
         range_max: float = SCAN_RANGE_MAX, one_sided: bool = False) -> np.ndarray:
    """Ranges (n_beams) of one scanner at `origin_xy` facing `yaw`; see `cast_many`."""
    return cast_many([origin_xy], [yaw], segments, n_beams=n_beams, angle_min=angle_min,
                     angle_increment=angle_increment, range_max=range_max, one_sided=one_sided)[0]


def line_of_sight(origin_xy, points_xy, segments: Segments, margin: float = 1e-6) -> np.ndarray:
    """For each point (P x 2): True when the straight line from `origin_xy` reaches it
    with no segment crossing it more than `margin` before the point."""
    o = np.asarray(origin_xy, dtype=float).reshape(2)
    q = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    seg = np.asarray(segments, dtype=float).reshape(-1, 4)
    if len(q) == 0 or len(seg) == 0:
        return np.ones(len(q), dtype=bool)
    D = (q - o)[:, None, :]                         # P x 1 x 2
    length = np.linalg.norm(D[..., 0:2], axis=-1)    # P x 1
    P1 = (seg[:, :2] - o)[None, :, :]
    E = (seg[:, 2:] - seg[:, :2])[None, :, :]
    den = D[..., 0] * E[..., 1] - D[..., 1] * E[..., 0]
    safe = np.where(den != 0, den, 1.0)
    t = (P1[..., 0] * E[..., 1] - P1[..., 1] * E[..., 0]) / safe   # along D, 1 = the point
    v = (P1[..., 0] * D[..., 1] - P1[..., 1] * D[..., 0]) / safe
    blocked = (den != 0) & (t > 0) & (t * length < length - margin) & (v >= 0) & (v <= 1)
    return ~blocked.any(axis=1)


# ---- faults, noise (pure) -------------------------------------------------------------


def fault_windows(faults: Iterable, robot: str, scanner: str) -> tuple[tuple[float, float], ...]:
    """The [start, end) windows of the faults (scenario `Fault`s or (robot, sensor, start, end)) of one scanner."""
    out = []
    for f in faults:
        r, sensor, start, end = ((f.robot, f.sensor, f.start, f.end) if hasattr(f, "sensor") else tuple(f))
        if r == robot and sensor in (scanner, "lasers"):
            out.append((float(start), float(end)))
    return tuple(out)


def in_fault(windows: Sequence[tuple[float, float]], t: float) -> bool:
    return any(start <= t < end for start, end in windows)


def add_range_noise(ranges: np.ndarray, normals: np.ndarray, sigma: float) -> np.ndarray:
    """Ranges with Gaussian noise sigma * normals on the finite ones, never below 0."""
    r = np.asarray(ranges, dtype=float)
    if sigma <= 0:
        return r.copy()
    noisy = np.maximum(r + sigma * np.asarray(normals, dtype=float), 0.0)
    return np.where(np.isfinite(r), noisy, r)


def scanner_poses(X_WB: np.ndarray, mounts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World (x, y) (K x 2) and yaw (K) of scanners mounted at `mounts` (K x 4: x, y, z, yaw)
    on bases posed at X_WB (K x 3 x 4)."""
    X = np.asarray(X_WB, dtype=float).reshape(-1, 3, 4)
    m = np.asarray(mounts, dtype=float).reshape(-1, 4)
    xy = np.einsum("kij,kj->ki", X[:, :2, :3], m[:, :3]) + X[:, :2, 3]
    yaw = np.arctan2(X[:, 1, 0], X[:, 0, 0]) + m[:, 3]
    return xy, yaw


# ---- the LeafSystem -------------------------------------------------------------------


@dataclass(frozen=True)
class ScannedRobot:
    """What S300Scanners needs of one robot: its name, the SceneGraph frame of its base
    body, and every frame whose geometry is the robot itself (never seen by its own scanners)."""

    name: str
    base_frame: object                   # geometry FrameId
    own_frames: tuple = ()               # geometry FrameIds (base frame included or not)


def scanned_robot(plant, handles) -> ScannedRobot:
    """The ScannedRobot of a robot added by systems.robot.add_robot (its RobotHandles)."""
    from pydrake.multibody.tree import BodyIndex
    base = plant.GetBodyFrameIdOrThrow(BodyIndex(handles.base_body_index))
    own = [plant.GetBodyFrameIdOrThrow(b) for mi in (handles.base, handles.arm)
           for b in plant.GetBodyIndices(mi)]
    return ScannedRobot(handles.name, base, tuple(own))


class S300Scanners(LeafSystem):
    """Both S300s of every robot, scanned together at `rate_hz` (see the module doc)."""

    def __init__(self, robots: Sequence[ScannedRobot], seed: int = 0, rate_hz: float = 12.5,
                 noise_sigma: float = 0.01, faults: Iterable = (), height: float = geo.LASER_HEIGHT,
                 scanners=SCANNERS, n_beams: int = SCAN_BEAMS, angle_min: float = SCAN_ANGLE_MIN,
                 angle_increment: float = SCAN_ANGLE_INCREMENT, range_max: float = SCAN_RANGE_MAX):
        super().__init__()
        self.set_name("s300_scanners")
        self._robots = tuple(robots)
        self._height = float(height)
        self._sigma = float(noise_sigma)
        self._period = 1.0 / float(rate_hz)
        self._beams = dict(n_beams=int(n_beams), angle_min=float(angle_min),
                           angle_increment=float(angle_increment), range_max=float(range_max))
        faults = tuple(faults)
        # One row per scanner, robot-major: robot k's scanner s is row k * S + s.
        self._rows = [(k, r.name, s_name, mount) for k, r in enumerate(self._robots)
                      for s_name, mount in scanners]
        self._frame_ids = tuple(f"{name}/{s_name}" for _, name, s_name, _ in self._rows)
        self._mounts = np.array([m for *_, m in self._rows], dtype=float).reshape(-1, 4)
        self._row_robot = np.array([k for k, *_ in self._rows], dtype=int)
        self._windows = tuple(fault_windows(faults, name, s_name) for _, name, s_name, _ in self._rows)
        # Each scanner reads its own table (seeded by (seed, frame id)), all in one gather.
        tables = [NormalTable(seed, fid) for fid in self._frame_ids]
        self._noise = np.array([t.samples for t in tables]) if tables else np.zeros((0, 1))
        self._section: SceneSection | None = None
        self._frame_owner = np.zeros(0, dtype=int)
        self._base_row: list[int] = []

        K, n = len(self._rows), self._beams["n_beams"]
        self._query = self.DeclareAbstractInputPort("query_object", _query_model())
        self._ranges = self.DeclareDiscreteState(np.full(K * n, np.inf))
        self._valid = self.DeclareDiscreteState(np.zeros(K))
        self._clock = self.DeclareDiscreteState(np.zeros(2))      # [stamp, scan counter]
        tickets = {self.discrete_state_ticket(i) for i in (self._ranges, self._valid, self._clock)}
        for row, (_, name, s_name, _) in enumerate(self._rows):
            port = "scan_front" if s_name == "laser_front" else "scan_back" if s_name == "laser_back" \
                else f"scan_{s_name}"
            self.DeclareAbstractOutputPort(
                f"{name}.{port}", lambda: abstract_value(LaserScan()),
                lambda ctx, out, row=row: out.set_value(self.scan_from_state(ctx, row)),
                prerequisites_of_calc=tickets)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)

    # -- read-only helpers --

    @property
    def frame_ids(self) -> tuple[str, ...]:
        """The scanners' frame ids, in row order ("<robot>/laser_front", "<robot>/laser_back", ...)."""
        return self._frame_ids

    def get_query_input_port(self):
        return self._query

    def scan_from_state(self, context, row: int) -> LaserScan:
        n = self._beams["n_beams"]
        stamp = float(context.get_discrete_state(self._clock).GetAtIndex(0))
        valid = context.get_discrete_state(self._valid).GetAtIndex(row) > 0.5
        ranges = ()
        if valid:
            ranges = tuple(context.get_discrete_state(self._ranges).value()[row * n:(row + 1) * n].tolist())
        return LaserScan(stamp=stamp, frame_id=self._frame_ids[row], ranges=ranges,
                         angle_min=self._beams["angle_min"], angle_increment=self._beams["angle_increment"],
                         range_max=self._beams["range_max"])

    def section(self, inspector) -> SceneSection:
        """The cached cross-section at the scanners' height (recut if the proximity geometry changed)."""
        if self._section is None or not self._section.is_current(inspector):
            section = SceneSection(inspector, self._height)
            index = {fid: k for k, r in enumerate(self._robots) for fid in (r.base_frame, *r.own_frames)}
            self._frame_owner = np.array([index.get(fid, -1) for fid in section.dynamic_frames], dtype=int)
            # Each robot's base pose, as a row of section.frame_poses (-1: not a dynamic frame).
            rows = {fid: i for i, fid in enumerate(section.dynamic_frames)}
            self._base_row = [rows.get(r.base_frame, -1) for r in self._robots]
            self._section = section
        return self._section

    def true_ranges(self, query) -> np.ndarray:
        """Noise-free ranges (K x n_beams) of every scanner in the scene of `query`."""
        section = self.section(query.inspector())
        # One pose query a frame serves the bases and the dynamic geometry alike.
        X_WF = section.frame_poses(query)
        X_WB = np.array([X_WF[i] if i >= 0 else query.GetPoseInWorld(r.base_frame).GetAsMatrix34()
                         for i, r in zip(self._base_row, self._robots)])
        xy, yaw = scanner_poses(X_WB[self._row_robot], self._mounts) if len(self._rows) else \
            (np.zeros((0, 2)), np.zeros(0))
        dynamic, frame = section.dynamic_segments(query, X_WF)
        segments = np.vstack([section.static_segments, dynamic])
        owner = np.concatenate([np.full(len(section.static_segments), -1, dtype=int), self._frame_owner[frame]])
        exclude = owner[None, :] == self._row_robot[:, None]
        return cast_many(xy, yaw, segments, exclude=exclude, one_sided=True, **self._beams)

    # -- the event --

    def _update(self, context, discrete_state):
        t = context.get_time()
        counter = int(context.get_discrete_state(self._clock).GetAtIndex(1))
        n = self._beams["n_beams"]
        K = len(self._rows)
        valid = np.array([0.0 if in_fault(w, t) else 1.0 for w in self._windows])
        ranges = np.full((K, n), np.inf)
        if valid.any():
            true = self.true_ranges(self._query.Eval(context))
            normals = self._noise[:, (counter * n + np.arange(n)) % self._noise.shape[1]]
            ranges = np.where(valid[:, None] > 0.5, add_range_noise(true, normals, self._sigma), np.inf)
        discrete_state.get_mutable_vector(self._ranges).SetFromVector(ranges.reshape(-1))
        discrete_state.get_mutable_vector(self._valid).SetFromVector(valid)
        discrete_state.get_mutable_vector(self._clock).SetFromVector([t, counter + 1])


def _query_model():
    from pydrake.common.value import AbstractValue
    from pydrake.geometry import QueryObject
    return AbstractValue.Make(QueryObject())


def add_lasers(builder, plant, scene_graph: SceneGraph, robots: dict, scenario) -> dict[str, dict]:
    """Add one S300Scanners for the fleet: {robot: {"scan_front": OutputPort, "scan_back": OutputPort}}.

    `robots` maps names to anything with `.handles` (factory.RobotHardware) or to
    RobotHandles themselves.  Call after every geometry source is registered
    (packages included) - though the scanners recut the scene if it changes.
    """
    handles = [getattr(hw, "handles", hw) for hw in robots.values()]
    sensing = scenario.sensing
    lasers = builder.AddSystem(S300Scanners(
        [scanned_robot(plant, h) for h in handles], seed=scenario.seed, rate_hz=sensing.laser_rate_hz,
        noise_sigma=sensing.laser_noise_m, faults=sensing.faults))
    builder.Connect(scene_graph.get_query_output_port(), lasers.get_query_input_port())
    return {h.name: {"scan_front": lasers.GetOutputPort(f"{h.name}.scan_front"),
                     "scan_back": lasers.GetOutputPort(f"{h.name}.scan_back")} for h in handles}
