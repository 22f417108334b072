"""The robot's SLAM node: GTSAM iSAM2 pose-graph SLAM (paper 4.1.1, the SLAM Codelet).

The paper's SLAM Codelet reads "ROS SLAM packages" that, from the laser range
finders and odometry, return the robot's (x, y, theta) in 2D absolute (map)
coordinates and an environment map.  `Slam` is that node for one robot, on the
world side of the robot interface (outside the mind):

* a factor graph over keyframe poses X(k) and AR-tag landmarks L(id), solved
  incrementally by iSAM2 (only the new factors go to each update);
* odometry factors: the wheel-odometry increment between keyframes;
* scan-matching factors: point-to-line ICP of the two S300 scans merged into
  the base frame, against the previous scanned keyframe and, for loop closure,
  against older keyframes the current estimate places nearby;
* landmark factors: a Pose2 between the keyframe and the tag, from the camera
  detections moved into the base frame (a tag seen again closes a loop);
* the occupancy map: log-odds counts of the scans ray-traced at the optimised
  keyframe poses (the metric map), and the landmarks (the semantic map).

Accuracy rests on two things (paper_factory, 3 robots and people, 600 s: ATE
0.18 -> 0.02 m).  First, the map is anchored to the first scans at once, not to
a keyframe the odometry placed.  Second, the scan-factor sigmas (3 mm, 0.5 mrad)
match the measured accuracy of accepted matches, so the odometry's per-robot
bias cannot pull the chain.  A sequential match must agree with the odometry
within ICP_MAX_CORRECTION, and loop closures carry a Cauchy kernel, so a false
closure has almost no pull.

Ports:
  inputs   odometry (3: x, y, theta, the base driver's drifting odometry),
           scan_front, scan_back (abstract ``LaserScan``; ``ranges=()`` while the
           scanner is faulted), tag_detections (abstract ``TagDetections``);
           unconnected inputs read as "nothing sensed"
  outputs  slam_pose (3: x, y, theta in the map = world frame, discrete state),
           degraded (1: 1.0 while running on odometry alone: no scan for more
           than SCAN_TIMEOUT), landmarks (abstract tuple of ``Landmark``),
           occupancy_map (abstract ``OccupancyMap``, computed on demand, memoised)

Cost: a period without a keyframe reads the odometry and one scanner; the
second scanner (they share a clock) and the camera are read only for a
keyframe, or for the tags when they can decide one.

Time alignment: a keyframe sits at its newest scan's stamp; the odometry is
interpolated there from the last two readings (a reading at t is the pose at
t - `odometry_delay`; pass the base driver's period when its updates coincide
with SLAM's), and an older scan or the tags are moved in by the odometry
between stamps.  `slam_pose` is the estimate at the update time.

State contract (Drake idioms: heavy objects out of abstract state).  The
context holds only a small ``SlamState`` (keyframe count, the latest keyframe
estimate, the odometry at that keyframe, and a digest chaining every keyframe's
inputs).  The iSAM2 object, the keyframe scans and the map counts live in a
``SlamGraph`` owned by the system, together with a journal of the keyframe
inputs.  Every update and output first checks that the context's digest is the
one the graph was built to: a fresh (initial) state resets the graph, a digest
of an earlier keyframe rebuilds the graph by replaying the journal (so a
rewound context gives the same results), and any other state raises
``SlamContextMismatch``.  Run one simulation per context at a time: two
contexts stepped alternately are correct but rebuild the graph each time.

Everything is deterministic: numpy reductions are plain sums (no threaded
BLAS reductions), ties break by index, and the digest is BLAKE2b, so the same
inputs give bit-identical outputs in any process.
"""

from __future__ import annotations

import functools
import hashlib
import math
import struct
from dataclasses import dataclass
from typing import Callable, Collection, Optional, Sequence, Union

import gtsam
import numpy as np
from scipy.spatial import cKDTree
from gtsam.symbol_shorthand import L, X

from troca_drake import robot_geometry as geo
from troca_drake.interfaces import LaserScan, TagDetections, abstract_value, value_type
from troca_drake.leaf import LeafSystem, eval_or
from troca_drake.systems.robot import wrap_angle

# ---- keyframes -------------------------------------------------------------------

KEYFRAME_DISTANCE = 1.0                 # m of odometry travel that makes a keyframe
KEYFRAME_ROTATION = math.radians(60)    # rad of odometry turn that makes a keyframe
KEYFRAME_INTERVAL = 4.0                 # s; a slowly creeping robot still gets keyframes ...
KEYFRAME_CREEP = 0.02                   # m ... once it has moved at least this far
KEYFRAME_CREEP_ROTATION = math.radians(1.0)  # rad ... or turned this much
TAG_KEYFRAME_INTERVAL = 1.0             # s; a newly seen tag makes a keyframe at most this often
SCAN_TIMEOUT = 1.0                      # s without a scan before SLAM reports `degraded`
SCAN_MAX_AGE = 0.5                      # s; an older scan (by its stamp) counts as missing
ODOMETRY_MAX_EXTRAPOLATION = 0.25       # s past the latest odometry reading

# ---- noise models (sigmas in m, m, rad) ---------------------------------------------

PRIOR_NOISE = gtsam.noiseModel.Diagonal.Sigmas([0.01, 0.01, 0.005])  # initial pose is given
# Odometry sigmas grow with the increment: floor + per metre travelled + per radian turned.
ODOMETRY_SIGMA_FLOOR = (0.005, 0.005, 0.002)     # m, m, rad
ODOMETRY_SIGMA_PER_M = (0.03, 0.02, 0.01)        # m/m, m/m, rad/m
ODOMETRY_SIGMA_PER_RAD = (0.005, 0.005, 0.03)    # m/rad, m/rad, rad/rad
# Scan matches are far better than odometry: on paper_factory (3 robots, people) the
# accepted matches err by 1.6 mm median, 3 mm p90 and 0.0003 rad p90 against the
# truth.  Looser sigmas (they were 2 cm and 5 mrad) let the odometry's per-robot yaw
# bias pull every keyframe, skewing the map by ~0.5 deg (ATE 0.14 -> 0.02 m).
SCAN_MATCH_SIGMAS = (0.003, 0.003, 0.0005)       # m, m, rad
LOOP_CLOSURE_SIGMAS = (0.005, 0.005, 0.001)      # m, m, rad
TAG_SIGMAS = (0.05, 0.05, 0.05)                  # m, m, rad
HUBER_K = 1.345                                  # Huber threshold, in sigmas
CAUCHY_K = 3.0                                   # Cauchy scale, in sigmas
SCAN_MATCH_NOISE = gtsam.noiseModel.Robust.Create(
    gtsam.noiseModel.mEstimator.Huber.Create(HUBER_K), gtsam.noiseModel.Diagonal.Sigmas(SCAN_MATCH_SIGMAS))
# A false loop closure (a look-alike shelf bay) is the one gross outlier a scan
# factor can be: Cauchy's influence falls to zero far out, where Huber's stays.
LOOP_CLOSURE_NOISE = gtsam.noiseModel.Robust.Create(
    gtsam.noiseModel.mEstimator.Cauchy.Create(CAUCHY_K), gtsam.noiseModel.Diagonal.Sigmas(LOOP_CLOSURE_SIGMAS))
TAG_NOISE = gtsam.noiseModel.Robust.Create(
    gtsam.noiseModel.mEstimator.Huber.Create(HUBER_K), gtsam.noiseModel.Diagonal.Sigmas(TAG_SIGMAS))

# ---- iSAM2 (as GTSAM's Pose2ISAM2Example; a finer threshold for cm-level maps) ------

RELINEARIZE_THRESHOLD = 0.01  # tangent-space units (m, rad)
RELINEARIZE_SKIP = 1
LOOP_CLOSURE_EXTRA_UPDATES = 2  # more iSAM2 iterations after a loop closure

# ---- scans and scan matching --------------------------------------------------------

SCAN_MIN_RANGE = 0.05           # m; closer returns are the scanner's own window
SELF_MARGIN = 0.05              # m around the footprint: returns there are the robot itself
SCAN_VOXEL = 0.10               # m; the matching cloud keeps one centroid per voxel
MATCH_SOURCE_POINTS = 160       # at most this many points of the scan being matched
MATCH_TARGET_POINTS = 400       # at most this many points of the keyframe matched against
MATCH_MIN_POINTS = 30           # fewer points than this: no scan factor
NORMAL_BEAMS = 3                # beams each side that fit a return's local line ...
NORMAL_RADIUS = 0.25            # m ... if they lie this close to it
NORMAL_MIN_NEIGHBOURS = 3       # returns (itself included) a line needs
ICP_ITERATIONS = 25
ICP_CORRESPONDENCE_START = 0.4  # m; correspondence gate of the first iteration ...
ICP_CORRESPONDENCE_END = 0.15   # m ... shrinking to this ...
ICP_GATE_ITERATIONS = 2         # ... over this many iterations
ICP_HUBER = 0.03                # m; point-to-line residual where ICP weights start to fall
ICP_CONVERGED = 1e-4            # m and rad; an ICP step this small has converged
ICP_INLIER_DISTANCE = 0.10      # m; a matched point this close counts as an inlier
ICP_MIN_INLIER_FRACTION = 0.5   # sequential matches need this many inliers
LOOP_MIN_INLIER_FRACTION = 0.6  # loop closures need more
ICP_MAX_RMS = 0.05              # m; point-to-line RMS of an accepted match
ICP_MIN_TRANSLATION_INFO = 0.05  # per-point information in the weakest direction (1 = wall-normal)
# A sequential match moving the odometry guess more than this is rejected: beyond the
# first correspondence gate ICP cannot have found it (paper_factory: at most 6 cm, 0.04 rad).
ICP_MAX_CORRECTION = 0.3        # m
ICP_MAX_CORRECTION_ROTATION = 0.15  # rad
LOOP_CLOSURE_RADIUS = 2.5       # m between the estimates of the current and an older keyframe
LOOP_CLOSURE_MIN_GAP = 10       # keyframes; nearer ones are the sequential chain
LOOP_CLOSURE_CANDIDATES = 2     # older keyframes tried per keyframe, nearest first
LOOP_CLOSURE_SPACING = 3        # keyframes between accepted loop closures

# ---- AR tags ------------------------------------------------------------------------

CAMERA_PITCH = math.radians(15)   # the MiR URDF camera frames look 15 deg down
TAG_MAX_RANGE = 5.0               # m; farther detections are too noisy to use
TAG_HORIZONTAL_NORMAL = math.cos(math.radians(45))  # a normal this horizontal: a wall tag

# ---- occupancy map ------------------------------------------------------------------

MAP_HIT_LOG_ODDS = 0.85
MAP_MISS_LOG_ODDS = -0.4
MAP_LOG_ODDS_MIN, MAP_LOG_ODDS_MAX = -2.0, 3.5
MAP_OCCUPIED_LOG_ODDS = 0.6       # log odds above which a cell counts as occupied (p > 0.65)
MAP_FREE_RANGE = 8.0              # m; beams are traced free up to this (no-return beams too)
MAP_BEAM_STRIDE = 2               # every n-th beam is traced for free space
MAP_POSE_QUANTUM = np.array([0.005, 0.005, 0.001])  # m, m, rad: keyframe poses snapped for the map
MAP_DEFAULT_HALF_SIZE = 25.0      # m around the initial pose when no map extent is given


# ---- plain 2D pose algebra (x, y, theta) ---------------------------------------------


def compose(a, b) -> tuple[float, float, float]:
    """a ⊕ b: pose b given in frame a, expressed in a's parent frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap_angle(a[2] + b[2]))


def between(a, b) -> tuple[float, float, float]:
    """a⁻¹ ⊕ b: pose b expressed in frame a."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return (c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[2] - a[2]))


def transform_points(pose, points: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    out = np.empty_like(points)
    out[:, 0] = pose[0] + c * points[:, 0] - s * points[:, 1]
    out[:, 1] = pose[1] + s * points[:, 0] + c * points[:, 1]
    return out


# ---- frozen output values ------------------------------------------------------------


@value_type
class Landmark:
    """An AR tag in the semantic map: its pose in the map frame and its uncertainty.

    `theta` is the yaw of the tag's normal for a tag on a vertical face, else
    the yaw of its x axis.  `covariance` is the 3x3 marginal covariance of
    (x, y, theta) in the map frame (m², rad²), row-major as nested tuples.
    """

    tag_id: int
    x: float
    y: float
    z: float
    theta: float
    covariance: tuple[tuple[float, float, float], ...]
    observations: int = 0


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """The metric map: log odds per cell, [rows (y), cols (x)], read-only."""

    origin_xy: tuple[float, float]   # world (x, y) of the lower-left corner of cell (0, 0), m
    resolution: float                # m per cell side
    log_odds: np.ndarray             # float64 [rows, cols]; 0 unknown, > 0 occupied, < 0 free
    keyframes: int = 0               # keyframes the map was built from

    def __post_init__(self):
        grid = np.array(self.log_odds, dtype=float, copy=True)
        grid.setflags(write=False)
        object.__setattr__(self, "log_odds", grid)

    # Immutable all the way down (the array is read-only): Drake's copies are the value.
    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self

    def probability(self) -> np.ndarray:
        return 1.0 - 1.0 / (1.0 + np.exp(self.log_odds))

    def occupied(self, threshold: float = MAP_OCCUPIED_LOG_ODDS) -> np.ndarray:
        return self.log_odds > threshold

    def to_grid(self, threshold: float = MAP_OCCUPIED_LOG_ODDS):
        """The map as a navigation.OccupancyGrid (unknown cells count as free)."""
        from troca_drake.navigation import OccupancyGrid
        return OccupancyGrid(self.origin_xy, self.resolution, self.occupied(threshold))


# ---- sensing: scans and tags into the base frame ----------------------------------------


@dataclass(frozen=True, eq=False)
class ScanRays:
    """One scan in the base frame: the scanner origin and each beam's end point."""

    origin: np.ndarray   # (2,) m
    ends: np.ndarray     # (N, 2) m: the return, or MAP_FREE_RANGE along a no-return beam
    hit: np.ndarray      # (N,) bool: the beam returned
    stamp: float = 0.0   # s, when the scan was taken

    def moved(self, delta) -> "ScanRays":
        """The same scan with its base frame at pose `delta` of another (keyframe) frame."""
        return ScanRays(transform_points(delta, self.origin.reshape(1, 2))[0],
                        transform_points(delta, self.ends), self.hit, self.stamp)


@dataclass(frozen=True)
class TagMeasurement:
    """An AR tag's pose in the base frame (planar part) and height."""

    tag_id: int
    x: float
    y: float
    z: float
    theta: float

    def moved(self, delta) -> "TagMeasurement":
        x, y, theta = compose(delta, (self.x, self.y, self.theta))
        return TagMeasurement(self.tag_id, x, y, self.z, theta)


class PendingScan:
    """A fresh scan not yet turned into rays: its stamp, and the rays on demand."""

    __slots__ = ("scan", "mount", "stamp")

    def __init__(self, scan: LaserScan, mount):
        self.scan, self.mount, self.stamp = scan, mount, float(scan.stamp)

    def rays(self) -> "ScanRays":
        return scan_rays(self.scan, self.mount)


def pending_scan(scan: Optional[LaserScan], mount) -> Optional[PendingScan]:
    """A PendingScan, or None for a missing or faulted scan (as scan_rays would say)."""
    if scan is None or len(scan.ranges) == 0:
        return None
    return PendingScan(scan, mount)


def scan_rays(scan: Optional[LaserScan], mount) -> Optional[ScanRays]:
    """The scan's beams in the base frame, or None for a missing or faulted scan."""
    if scan is None or len(scan.ranges) == 0:
        return None
    ranges = np.asarray(scan.ranges, dtype=float)
    angles = scan.angle_min + scan.angle_increment * np.arange(len(ranges)) + mount[3]
    hit = np.isfinite(ranges) & (ranges >= SCAN_MIN_RANGE) & (ranges < scan.range_max)
    length = np.where(hit, ranges, MAP_FREE_RANGE)
    ends = np.column_stack([mount[0] + length * np.cos(angles), mount[1] + length * np.sin(angles)])
    return ScanRays(np.array(mount[:2], dtype=float), ends, hit, float(scan.stamp))


def _on_robot(points: np.ndarray) -> np.ndarray:
    return ((np.abs(points[:, 0]) <= geo.BASE_LENGTH / 2 + SELF_MARGIN)
            & (np.abs(points[:, 1]) <= geo.BASE_WIDTH / 2 + SELF_MARGIN))


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


# Optical frame (z out of the lens, x right, y down) in the camera body frame (x forward, z up).
R_CAMERA_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def camera_optical_in_base(mount) -> tuple[np.ndarray, np.ndarray]:
    """(R_BO, p_BO) of a camera mount (x, y, z, yaw[, pitch down]) in the base frame (read-only)."""
    return _camera_optical_in_base(tuple(float(v) for v in mount))


@functools.lru_cache(maxsize=64)
def _camera_optical_in_base(mount: tuple) -> tuple[np.ndarray, np.ndarray]:
    # Every SLAM period asks for the same few mounts: computed once each.
    pitch = mount[4] if len(mount) > 4 else CAMERA_PITCH
    R, p = _rot_z(mount[3]) @ _rot_y(pitch) @ R_CAMERA_OPTICAL, np.array(mount[:3], dtype=float)
    R.setflags(write=False)
    p.setflags(write=False)
    return R, p


def _rotation_of_quaternion(qx, qy, qz, qw) -> np.ndarray:
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
    return np.array([
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
        [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
        [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]])


def tag_heading(R_BT: np.ndarray) -> float:
    """The planar yaw of a tag: its normal's for a tag on a vertical face, else its x axis'."""
    normal = R_BT[:, 2]
    if math.hypot(normal[0], normal[1]) >= TAG_HORIZONTAL_NORMAL:
        return math.atan2(normal[1], normal[0])
    return math.atan2(R_BT[1, 0], R_BT[0, 0])


def tag_measurements(detections: Optional[TagDetections], camera_mounts,
                     landmark_tags: Optional[frozenset]) -> tuple[TagMeasurement, ...]:
    """The usable tags of both cameras in the base frame, sorted by id (one per id)."""
    if detections is None:
        return ()
    seen: dict[int, TagMeasurement] = {}
    for side, mount in zip((detections.left, detections.right), camera_mounts):
        R_BO, p_BO = camera_optical_in_base(mount)
        for d in side:
            if landmark_tags is not None and d.id not in landmark_tags:
                continue
            if not all(map(math.isfinite, d.pose)):
                continue
            p_O = np.array(d.pose[:3], dtype=float)
            if math.sqrt(p_O.dot(p_O)) > TAG_MAX_RANGE:   # np.linalg.norm's own sum, unwrapped
                continue
            p_B = R_BO @ p_O + p_BO
            R_BT = R_BO @ _rotation_of_quaternion(*d.pose[3:])
            m = TagMeasurement(int(d.id), float(p_B[0]), float(p_B[1]), float(p_B[2]),
                               tag_heading(R_BT))
            # Both cameras on one tag: keep the nearer view.
            old = seen.get(m.tag_id)
            if old is None or math.hypot(m.x, m.y) < math.hypot(old.x, old.y):
                seen[m.tag_id] = m
    return tuple(seen[k] for k in sorted(seen))


# ---- scan matching (point-to-line ICP, brute-force nearest neighbours) -------------------


@dataclass(frozen=True, eq=False)
class MatchCloud:
    """A keyframe's downsampled scan with the unit normals of its local lines."""

    points: np.ndarray    # (M, 2) m, base frame
    normals: np.ndarray   # (M, 2)

    def table(self) -> np.ndarray:
        """(M, 5) rows [x, y, nx, ny, n.p]: what ICP needs of a correspondence, in one gather."""
        table = self.__dict__.get("_table")
        if table is None:
            p, n = self.points, self.normals
            table = np.column_stack([p, n, n[:, 0] * p[:, 0] + n[:, 1] * p[:, 1]])
            object.__setattr__(self, "_table", table)
        return table

    def tree(self) -> cKDTree:
        """The points' k-d tree, built on first use and kept (a cloud is matched many times)."""
        tree = self.__dict__.get("_tree")
        if tree is None:
            tree = cKDTree(self.points)
            object.__setattr__(self, "_tree", tree)
        return tree


@dataclass(frozen=True)
class ScanMatch:
    """The result of matching a scan to a keyframe: the scan's pose in the keyframe's frame."""

    pose: tuple[float, float, float]
    inlier_fraction: float
    rms: float                 # m, point-to-line
    translation_info: float    # per-point information in the weakest translation direction
    iterations: int


def _thin(points: np.ndarray, limit: int) -> np.ndarray:
    """`limit` of the points, evenly spread over their order (integer arithmetic: exact)."""
    n = len(points)
    if n <= limit:
        return points
    return points[np.arange(limit, dtype=np.int64) * (n - 1) // max(limit - 1, 1)]


@functools.lru_cache(maxsize=8)
def _edge_index(n: int) -> np.ndarray:
    """Beam indices -K .. n + K - 1 clamped to the scan (read-only: every scan has the same n)."""
    edge = np.clip(np.arange(-NORMAL_BEAMS, n + NORMAL_BEAMS), 0, n - 1)
    edge.setflags(write=False)
    return edge


def _shifts(v: np.ndarray, n: int) -> np.ndarray:
    """The (2K + 1, n) view whose row j is v[j:j + n]."""
    return np.lib.stride_tricks.sliding_window_view(v, n)


def _beam_normals(rays: ScanRays) -> tuple[np.ndarray, np.ndarray]:
    """(points, normal angles) of a scan's returns, each normal fitted to the beams beside it.

    Neighbours in beam order are neighbours on the surface, so the local line
    costs O(beams) rather than a search over all points: one shifted slice per
    neighbour offset (the ends repeat the first and last beam).
    """
    P, hit = rays.ends, rays.hit
    n, K = len(P), NORMAL_BEAMS
    px, py = P[:, 0], P[:, 1]
    edge = _edge_index(n)
    x, y, h = px[edge], py[edge], hit[edge]
    # Row j is the beams shifted by j - K (contiguous copies: the same sums as row by row).
    X, Y = np.ascontiguousarray(_shifts(x, n)), np.ascontiguousarray(_shifts(y, n))
    W = (_shifts(h, n) & ((X - px) ** 2 + (Y - py) ** 2 <= NORMAL_RADIUS ** 2)).astype(float)
    W *= hit
    count = W.sum(axis=0)
    keep = hit & (count >= NORMAL_MIN_NEIGHBOURS)
    count = np.maximum(count, 1.0)
    dx, dy = X - (W * X).sum(axis=0) / count, Y - (W * Y).sum(axis=0) / count
    sxx, syy, sxy = (W * dx * dx).sum(axis=0), (W * dy * dy).sum(axis=0), (W * dx * dy).sum(axis=0)
    # The normal is the direction of least spread: the line direction plus 90 degrees.
    angle = 0.5 * np.arctan2(2 * sxy, sxx - syy) + math.pi / 2
    return P[keep], angle[keep]


def match_cloud(scans: Sequence[ScanRays]) -> Optional[MatchCloud]:
    """A keyframe's cloud to match later scans against (None if too few points).

    One point per voxel: the centroid of the returns in it, with their mean
    line normal (averaged as a doubled angle, so opposite normals agree).
    """
    if not scans:
        return None
    fitted = [_beam_normals(s) for s in scans]
    points = np.concatenate([f[0] for f in fitted])
    angle = np.concatenate([f[1] for f in fitted])
    mine = ~_on_robot(points)
    points, angle = points[mine], angle[mine]
    if len(points) < MATCH_MIN_POINTS:
        return None
    cells = np.floor(points / SCAN_VOXEL).astype(np.int64)
    keys, inverse = np.unique((cells[:, 0] << 32) + (cells[:, 1] & 0xFFFFFFFF), return_inverse=True)
    inverse = inverse.reshape(-1)
    m = len(keys)
    count = np.bincount(inverse, minlength=m).astype(float)
    mean = lambda v: np.bincount(inverse, weights=v, minlength=m) / count
    a = 0.5 * np.arctan2(mean(np.sin(2 * angle)), mean(np.cos(2 * angle)))
    pts = np.column_stack([mean(points[:, 0]), mean(points[:, 1])])
    keep = _thin(np.arange(m), MATCH_TARGET_POINTS)
    if len(keep) < MATCH_MIN_POINTS:
        return None
    return MatchCloud(pts[keep], np.column_stack([np.cos(a[keep]), np.sin(a[keep])]))


def icp(source: np.ndarray, target: MatchCloud, guess) -> ScanMatch:
    """Point-to-line ICP: the pose of `source`'s frame in `target`'s, starting from `guess`.

    Gauss-Newton on Huber-weighted point-to-line residuals, the correspondence
    gate shrinking over the first ICP_GATE_ITERATIONS.  Sums are einsum's plain
    loops (no BLAS), so the result is bit-identical in any process.
    """
    x, y, th = guess
    q, nq = target.points, target.normals
    tree, table = target.tree(), target.table()   # exact nearest neighbours
    iterations = 0
    for it in range(ICP_ITERATIONS):
        iterations = it + 1
        frac = min(1.0, it / ICP_GATE_ITERATIONS)
        gate = ICP_CORRESPONDENCE_START * (ICP_CORRESPONDENCE_END / ICP_CORRESPONDENCE_START) ** frac
        P = transform_points((x, y, th), source)
        distance, nearest = tree.query(P, distance_upper_bound=gate)
        inlier = distance < gate
        if np.count_nonzero(inlier) < MATCH_MIN_POINTS:
            return ScanMatch((x, y, th), 0.0, math.inf, 0.0, iterations)
        Pi, A = P[inlier], table[nearest[inlier]]
        J = np.empty((len(Pi), 3))
        J[:, :2] = A[:, 2:4]
        J[:, 2] = A[:, 3] * Pi[:, 0] - A[:, 2] * Pi[:, 1]
        r = A[:, 2] * Pi[:, 0] + A[:, 3] * Pi[:, 1] - A[:, 4]
        w = np.minimum(1.0, ICP_HUBER / np.maximum(np.abs(r), 1e-12))
        wJ = J * w[:, None]
        H = np.einsum("ni,nj->ij", wJ, J)
        g = np.einsum("ni,n->i", wJ, r)
        H[0, 0] += 1e-9
        H[1, 1] += 1e-9
        H[2, 2] += 1e-9
        step = -np.linalg.solve(H, g)
        c, s = math.cos(step[2]), math.sin(step[2])
        x, y, th = c * x - s * y + step[0], s * x + c * y + step[1], wrap_angle(th + step[2])
        if frac >= 1.0 and abs(step[0]) + abs(step[1]) < ICP_CONVERGED and abs(step[2]) < ICP_CONVERGED:
            break
    P = transform_points((x, y, th), source)
    distance, nearest = tree.query(P, distance_upper_bound=ICP_INLIER_DISTANCE)
    inlier = distance < ICP_INLIER_DISTANCE
    count = int(np.count_nonzero(inlier))
    if count < MATCH_MIN_POINTS:
        return ScanMatch((x, y, th), count / len(source), math.inf, 0.0, iterations)
    ni = nq[nearest[inlier]]
    r = np.einsum("ni,ni->n", ni, P[inlier] - q[nearest[inlier]])
    info = np.einsum("ni,nj->ij", ni, ni) / count
    weakest = float(np.linalg.eigvalsh(info)[0])
    return ScanMatch((float(x), float(y), float(th)), count / len(source),
                     float(math.sqrt(np.einsum("n,n->", r, r) / count)), weakest, iterations)


def match_accepted(match: ScanMatch, min_inlier_fraction: float) -> bool:
    return (match.inlier_fraction >= min_inlier_fraction and match.rms <= ICP_MAX_RMS
            and match.translation_info >= ICP_MIN_TRANSLATION_INFO)


# ---- factors: one function per kind ------------------------------------------------------


def add_prior_factor(graph: gtsam.NonlinearFactorGraph, k: int, pose) -> None:
    graph.add(gtsam.PriorFactorPose2(X(k), gtsam.Pose2(*pose), PRIOR_NOISE))


def odometry_noise(delta) -> gtsam.noiseModel.Base:
    """The odometry sigmas for one keyframe increment (see ODOMETRY_SIGMA_*)."""
    dist, turn = math.hypot(delta[0], delta[1]), abs(delta[2])
    return gtsam.noiseModel.Diagonal.Sigmas(
        [f + m * dist + r * turn for f, m, r in
         zip(ODOMETRY_SIGMA_FLOOR, ODOMETRY_SIGMA_PER_M, ODOMETRY_SIGMA_PER_RAD)])


def add_odometry_factor(graph, i: int, k: int, delta) -> None:
    graph.add(gtsam.BetweenFactorPose2(X(i), X(k), gtsam.Pose2(*delta), odometry_noise(delta)))


def add_scan_match_factor(graph, i: int, k: int, match: ScanMatch) -> None:
    graph.add(gtsam.BetweenFactorPose2(X(i), X(k), gtsam.Pose2(*match.pose), SCAN_MATCH_NOISE))


def add_loop_closure_factor(graph, i: int, k: int, match: ScanMatch) -> None:
    graph.add(gtsam.BetweenFactorPose2(X(i), X(k), gtsam.Pose2(*match.pose), LOOP_CLOSURE_NOISE))


def add_tag_factor(graph, k: int, tag: TagMeasurement) -> None:
    graph.add(gtsam.BetweenFactorPose2(X(k), L(tag.tag_id), gtsam.Pose2(tag.x, tag.y, tag.theta),
                                       TAG_NOISE))


# ---- the graph (the heavy object, outside the context) -----------------------------------


@dataclass(frozen=True, eq=False)
class KeyframeInput:
    """Everything a keyframe adds to the graph; the journal replays these."""

    time: float
    odometry: tuple[float, float, float]
    scans: tuple[ScanRays, ...]
    tags: tuple[TagMeasurement, ...]

    def to_bytes(self) -> bytes:
        parts = [struct.pack("<4d", self.time, *self.odometry), struct.pack("<2q", len(self.scans), len(self.tags))]
        for s in self.scans:
            parts += [struct.pack("<d", s.stamp), s.origin.astype("<f8").tobytes(),
                      s.ends.astype("<f8").tobytes(), s.hit.astype(np.uint8).tobytes()]
        for t in self.tags:
            parts.append(struct.pack("<q4d", t.tag_id, t.x, t.y, t.z, t.theta))
        return b"".join(parts)


INITIAL_DIGEST = ""


def chain_digest(previous: str, keyframe: KeyframeInput) -> str:
    h = hashlib.blake2b(previous.encode(), digest_size=16)
    h.update(keyframe.to_bytes())
    return h.hexdigest()


class SlamGraph:
    """The iSAM2 pose graph of one robot, its keyframes and its map counts."""

    def __init__(self, initial_pose, map_resolution: float, map_extent):
        self.initial_pose = tuple(float(v) for v in initial_pose)
        self.map_resolution = float(map_resolution)
        self.map_extent = tuple(float(v) for v in map_extent)
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(RELINEARIZE_THRESHOLD)
        params.relinearizeSkip = RELINEARIZE_SKIP
        self.isam = gtsam.ISAM2(params)
        self.journal: list[KeyframeInput] = []
        self.digests: list[str] = []
        self.digest = INITIAL_DIGEST
        self.clouds: list[Optional[MatchCloud]] = []
        self.poses = np.zeros((0, 3))                     # keyframe estimates
        self.landmark_ids: list[int] = []                 # sorted
        self.landmark_z: dict[int, list[float]] = {}
        self.landmark_last_seen: dict[int, int] = {}
        self.landmark_poses = np.zeros((0, 3))
        self.last_loop_closure = -LOOP_CLOSURE_SPACING
        self.loop_closures = 0
        self.scan_matches = 0
        self._landmarks_memo: tuple[str, tuple] = ("", ())
        self._map = _MapCounts(self.map_resolution, self.map_extent)
        self._map_memo: tuple[Optional[str], Optional[OccupancyMap]] = (None, None)

    @property
    def keyframes(self) -> int:
        return len(self.journal)

    def add_keyframe(self, kf: KeyframeInput) -> tuple[float, float, float]:
        """Add one keyframe's factors, update iSAM2 with them alone, return its estimate."""
        k = self.keyframes
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if k == 0:
            guess = self.initial_pose
            add_prior_factor(graph, 0, guess)
        else:
            delta = between(self.journal[-1].odometry, kf.odometry)
            guess = compose(self.poses[k - 1], delta)
            add_odometry_factor(graph, k - 1, k, delta)
        cloud = match_cloud(kf.scans)
        loop_closed = False
        if cloud is not None:
            source = _thin(cloud.points, MATCH_SOURCE_POINTS)
            guess = self._add_sequential_match(graph, k, source, guess)
            loop_closed = self._add_loop_closures(graph, k, source, guess)
        values.insert(X(k), gtsam.Pose2(*guess))
        for tag in kf.tags:
            if tag.tag_id not in self.landmark_z:
                values.insert(L(tag.tag_id), gtsam.Pose2(*compose(guess, (tag.x, tag.y, tag.theta))))
                self.landmark_z[tag.tag_id] = []
                self.landmark_ids = sorted(self.landmark_z)
            elif k - self.landmark_last_seen[tag.tag_id] > LOOP_CLOSURE_MIN_GAP:
                loop_closed = True   # a tag seen again after a while closes a loop
            self.landmark_last_seen[tag.tag_id] = k
            self.landmark_z[tag.tag_id].append(tag.z)
            add_tag_factor(graph, k, tag)
        self.isam.update(graph, values)
        if loop_closed:
            for _ in range(LOOP_CLOSURE_EXTRA_UPDATES):
                self.isam.update()
        estimate = self.isam.calculateEstimate()
        poses = gtsam.utilities.extractPose2(estimate).reshape(-1, 3)
        nl = len(self.landmark_ids)      # L keys sort before X keys
        self.landmark_poses, self.poses = poses[:nl], poses[nl:]
        self.clouds.append(cloud)
        self.journal.append(kf)
        self.digest = chain_digest(self.digest, kf)
        self.digests.append(self.digest)
        return tuple(float(v) for v in self.poses[k])

    def _add_sequential_match(self, graph, k: int, source: np.ndarray, guess):
        """Match against the latest scanned keyframe; returns the refined guess of X(k)."""
        j = next((i for i in range(k - 1, -1, -1) if self.clouds[i] is not None), None)
        if j is None:
            return guess
        relative = between(self.poses[j], guess)
        match = icp(source, self.clouds[j], relative)
        correction = between(relative, match.pose)
        if (match_accepted(match, ICP_MIN_INLIER_FRACTION)
                and math.hypot(correction[0], correction[1]) <= ICP_MAX_CORRECTION
                and abs(correction[2]) <= ICP_MAX_CORRECTION_ROTATION):
            add_scan_match_factor(graph, j, k, match)
            self.scan_matches += 1
            return compose(self.poses[j], match.pose)
        return guess

    def _add_loop_closures(self, graph, k: int, source: np.ndarray, guess) -> bool:
        """Match against older keyframes the estimate places nearby; True if any closed."""
        if k - self.last_loop_closure < LOOP_CLOSURE_SPACING or k <= LOOP_CLOSURE_MIN_GAP:
            return False
        older = self.poses[:k - LOOP_CLOSURE_MIN_GAP]
        dist = np.hypot(older[:, 0] - guess[0], older[:, 1] - guess[1])
        order = np.lexsort((np.arange(len(older)), dist))
        closed, tried = False, 0
        for i in order:
            if dist[i] > LOOP_CLOSURE_RADIUS or tried >= LOOP_CLOSURE_CANDIDATES:
                break
            if self.clouds[i] is None:
                continue
            tried += 1
            match = icp(source, self.clouds[i], between(self.poses[i], guess))
            if match_accepted(match, LOOP_MIN_INLIER_FRACTION):
                add_loop_closure_factor(graph, int(i), k, match)
                closed = True
        if closed:
            self.last_loop_closure = k
            self.loop_closures += 1
        return closed

    # -- the semantic and metric maps, memoised on the digest --

    def landmarks(self) -> tuple[Landmark, ...]:
        if self._landmarks_memo[0] == self.digest:
            return self._landmarks_memo[1]
        out = []
        for tag_id, pose in zip(self.landmark_ids, self.landmark_poses):
            cov_local = np.asarray(self.isam.marginalCovariance(L(tag_id)))
            c, s = math.cos(pose[2]), math.sin(pose[2])
            J = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            cov = J @ cov_local @ J.T
            zs = self.landmark_z[tag_id]
            out.append(Landmark(tag_id, float(pose[0]), float(pose[1]), float(sum(zs) / len(zs)),
                                float(pose[2]), tuple(tuple(float(v) for v in row) for row in cov),
                                len(zs)))
        self._landmarks_memo = (self.digest, tuple(out))
        return self._landmarks_memo[1]

    def occupancy_map(self) -> OccupancyMap:
        if self._map_memo[0] != self.digest:
            self._map_memo = (self.digest, self._map.build(self.journal, self.poses))
        return self._map_memo[1]


class _MapCounts:
    """Integer hit/miss counts per cell, kept per keyframe so only moved keyframes are redone.

    Counts are integers, so updating them incrementally gives exactly the map a
    full rebuild at the current poses gives, whenever it is asked for.
    """

    def __init__(self, resolution: float, extent):
        x0, y0, x1, y1 = extent
        self.resolution = resolution
        self.origin = (x0, y0)
        self.shape = (max(1, int(math.ceil((y1 - y0) / resolution))),
                      max(1, int(math.ceil((x1 - x0) / resolution))))
        self.hits = np.zeros(self.shape[0] * self.shape[1], dtype=np.int64)
        self.misses = np.zeros_like(self.hits)
        self.applied: list[tuple[bytes, np.ndarray, np.ndarray]] = []   # per keyframe

    def _cells(self, xy: np.ndarray) -> np.ndarray:
        cols = np.floor((xy[:, 0] - self.origin[0]) / self.resolution).astype(np.int64)
        rows = np.floor((xy[:, 1] - self.origin[1]) / self.resolution).astype(np.int64)
        inside = (rows >= 0) & (rows < self.shape[0]) & (cols >= 0) & (cols < self.shape[1])
        # Marking a flat mask is O(samples + cells), far cheaper than sorting the samples.
        mark = np.zeros(self.hits.shape, dtype=bool)
        mark[rows[inside] * self.shape[1] + cols[inside]] = True
        return np.flatnonzero(mark)

    def contribution(self, kf: KeyframeInput, pose) -> tuple[np.ndarray, np.ndarray]:
        hits, free = [], []
        step = self.resolution
        for s in kf.scans:
            ends = transform_points(pose, s.ends)
            origin = transform_points(pose, s.origin.reshape(1, 2))[0]
            hits.append(ends[s.hit])
            ends_b = ends[::MAP_BEAM_STRIDE]
            vec = ends_b - origin
            length = np.hypot(vec[:, 0], vec[:, 1])
            hit_b = s.hit[::MAP_BEAM_STRIDE]
            # Free space stops a cell short of a return, and at the end of a no-return beam.
            reach = np.where(hit_b, length - step, length)
            n = int(math.ceil(MAP_FREE_RANGE / step))
            dist = np.arange(n) * step
            along = dist[None, :] < reach[:, None]
            unit = vec / np.maximum(length, 1e-9)[:, None]
            px = origin[0] + unit[:, 0:1] * dist[None, :]
            py = origin[1] + unit[:, 1:2] * dist[None, :]
            free.append(np.column_stack([px[along], py[along]]))
        hit_cells = self._cells(np.concatenate(hits)) if hits else np.zeros(0, np.int64)
        free_cells = self._cells(np.concatenate(free)) if free else np.zeros(0, np.int64)
        return hit_cells, free_cells[~np.isin(free_cells, hit_cells, assume_unique=True)]

    def build(self, journal: Sequence[KeyframeInput], poses: np.ndarray) -> OccupancyMap:
        # Scans are traced at the keyframe pose snapped to MAP_POSE_QUANTUM: a pure
        # function of the estimate, so a keyframe that moved less is not redone.
        snapped = np.round(poses / MAP_POSE_QUANTUM) * MAP_POSE_QUANTUM
        for k, kf in enumerate(journal):
            key = snapped[k].tobytes()
            if k < len(self.applied):
                if self.applied[k][0] == key:
                    continue
                _, old_hits, old_free = self.applied[k]
                self.hits[old_hits] -= 1
                self.misses[old_free] -= 1
            hit_cells, free_cells = self.contribution(kf, snapped[k])
            self.hits[hit_cells] += 1
            self.misses[free_cells] += 1
            entry = (key, hit_cells, free_cells)
            if k < len(self.applied):
                self.applied[k] = entry
            else:
                self.applied.append(entry)
        log_odds = np.clip(self.hits * MAP_HIT_LOG_ODDS + self.misses * MAP_MISS_LOG_ODDS,
                           MAP_LOG_ODDS_MIN, MAP_LOG_ODDS_MAX)
        return OccupancyMap(self.origin, self.resolution, log_odds.reshape(self.shape), len(journal))


# ---- the step: when to make a keyframe, and the pose between keyframes --------------------


@value_type
class SlamState:
    """What the context holds (small): enough to check the graph and give the pose."""

    keyframes: int = 0
    keyframe_time: float = 0.0
    keyframe_odometry: tuple[float, float, float] = (0.0, 0.0, 0.0)
    keyframe_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    keyframe_tags: tuple[int, ...] = ()
    keyframe_scanned: bool = False
    last_scan_time: float = 0.0
    digest: str = INITIAL_DIGEST
    # The last two odometry readings, (time of the pose they give, x, y, theta).
    odometry_history: tuple[tuple[float, float, float, float], ...] = ()


def odometry_at(history, t: float) -> tuple[float, float, float]:
    """Odometry at time t, linear between the readings (extrapolated a little past the last)."""
    if len(history) == 1 or history[-1][0] <= history[-2][0]:
        return tuple(history[-1][1:])
    (t0, *a), (t1, *b) = history[-2], history[-1]
    f = (min(max(t, t0), t1 + ODOMETRY_MAX_EXTRAPOLATION) - t0) / (t1 - t0)
    return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), wrap_angle(a[2] + f * wrap_angle(b[2] - a[2])))


def needs_keyframe(state: SlamState, t: float, odometry, scanned: bool,
                   tags: Union[Sequence[TagMeasurement], Callable[[], Sequence[TagMeasurement]]]) -> bool:
    """Whether to make a keyframe now.  `tags` may be a function giving them: it is
    called only when the tags decide (a keyframe more than TAG_KEYFRAME_INTERVAL old)."""
    if state.keyframes == 0:
        return True
    d = between(state.keyframe_odometry, odometry)
    dist, turn, age = math.hypot(d[0], d[1]), abs(d[2]), t - state.keyframe_time
    if dist >= KEYFRAME_DISTANCE or turn >= KEYFRAME_ROTATION:
        return True
    if age >= KEYFRAME_INTERVAL and (dist >= KEYFRAME_CREEP or turn >= KEYFRAME_CREEP_ROTATION):
        return True
    if scanned and not state.keyframe_scanned and state.keyframes == 1:
        # The first scans: anchor the map to them at once.  A keyframe the odometry
        # alone places (here, after an initial turn) would skew the whole map by
        # the odometry's error, since every later match is relative to it.
        return True
    if age >= TAG_KEYFRAME_INTERVAL:
        if any(m.tag_id not in state.keyframe_tags for m in (tags() if callable(tags) else tags)):
            return True
        if scanned and not state.keyframe_scanned:   # scans are back: re-anchor soon
            return True
    return False


def slam_step(graph: SlamGraph, state: SlamState, t: float, odometry,
              scans: Sequence[ScanRays], tags: Union[Sequence[TagMeasurement], Callable] = (),
              tags_stamp: Optional[float] = None, odometry_delay: float = 0.0,
              more_scans: Optional[Callable[[], Sequence]] = None
              ) -> tuple[SlamState, tuple[float, float, float], bool]:
    """One SLAM period: maybe a keyframe; returns (state, pose in the map at t, degraded).

    Sensors and odometry are time-aligned as ROS does with TF: the odometry read
    at t is the pose at t - `odometry_delay`; a keyframe sits at its newest scan's
    stamp, and each scan and the tags are moved into it by the odometry between
    their stamps.  Scans older than SCAN_MAX_AGE are ignored.  `tags` may be a
    function giving (tags, tags_stamp), called only if a keyframe needs them (the
    LeafSystem reads its camera port that way: most periods make no keyframe).
    `more_scans`, likewise, gives scans read only for a keyframe: scanners that
    share one clock (as S300Scanners' do) decide the keyframe by one of them.
    """
    t = float(t)
    reading = (t - odometry_delay, *(float(v) for v in odometry))
    history = tuple(h for h in state.odometry_history[-1:] if h[0] < reading[0]) + (reading,)
    scans = [r for r in scans if t - SCAN_MAX_AGE <= r.stamp <= t]
    scanned = len(scans) > 0
    last_scan_time = t if scanned else state.last_scan_time
    t_kf = max(r.stamp for r in scans) if scanned else reading[0]
    odo_kf = odometry_at(history, t_kf)
    lazy_tags = tags if callable(tags) else None
    if lazy_tags is not None:
        # Read the tags only when they are needed (a keyframe, or deciding on one):
        # `tags()` gives (tags, tags_stamp); it is called at most once.
        read: list = []

        def tags():
            if not read:
                read.append(lazy_tags())
            return read[0][0]
    if needs_keyframe(state, t_kf, odo_kf, scanned, tags):
        if lazy_tags is not None:
            tags()
            tags, tags_stamp = read[0]
        if more_scans is not None:
            scans += [r for r in more_scans() if t - SCAN_MAX_AGE <= r.stamp <= t]
            t_kf = max(r.stamp for r in scans) if scans else reading[0]
            odo_kf = odometry_at(history, t_kf)
        # Raw scans are turned into rays only here, when a keyframe needs them.
        scans = [r.rays() if isinstance(r, PendingScan) else r for r in scans]
        at = lambda stamp: between(odo_kf, odometry_at(history, stamp))
        scans = tuple(r if r.stamp == t_kf else r.moved(at(r.stamp)) for r in scans)
        if tags and tags_stamp is not None and tags_stamp != t_kf:
            tags = tuple(m.moved(at(tags_stamp)) for m in tags)
        pose = graph.add_keyframe(KeyframeInput(t_kf, odo_kf, scans, tuple(tags)))
        state = SlamState(graph.keyframes, t_kf, odo_kf, pose, tuple(m.tag_id for m in tags),
                          scanned, last_scan_time, graph.digest, history)
    else:   # positional: cheaper than dataclasses.replace, and this runs every period
        state = SlamState(state.keyframes, state.keyframe_time, state.keyframe_odometry,
                          state.keyframe_pose, state.keyframe_tags, state.keyframe_scanned,
                          last_scan_time, state.digest, history)
    pose = compose(state.keyframe_pose, between(state.keyframe_odometry, odometry_at(history, t)))
    return state, pose, t - last_scan_time > SCAN_TIMEOUT


def static_landmark_tags(scenario) -> frozenset[int]:
    """The tag ids that never move (spots, shelf slots, chargers): the `landmark_tags` to map.

    Package tags travel with their packages and robot tags with the robots, so
    they would drag the map along; they are left out.
    """
    from troca_drake.scenario import all_tags
    return frozenset(tag for tag, what in all_tags(scenario).items()
                     if not what.startswith(("package", "robot")))


class SlamContextMismatch(RuntimeError):
    """The context's SLAM state is not one this system's graph was built through."""


# ---- the LeafSystem --------------------------------------------------------------------


class Slam(LeafSystem):
    """The robot's SLAM node (paper 4.1.1); see the module docstring for ports and contract."""

    def __init__(self, name: str, initial_pose, laser_mounts=(geo.LASER_FRONT, geo.LASER_BACK),
                 camera_mounts=(geo.CAMERA_LEFT, geo.CAMERA_RIGHT), period: float = 0.2,
                 map_resolution: float = 0.05, map_extent=None,
                 landmark_tags: Optional[Collection[int]] = None, odometry_delay: float = 0.0):
        """`landmark_tags`: the ids of static tags (spots, shelf slots, chargers) to map;
        None maps every tag seen.  Package and robot tags move and should be left out.
        `odometry_delay`: how old the odometry input is when read (s).  The odometry is
        the base driver's state, so when both update at the same instant SLAM reads
        the driver's previous update: pass the driver's period if it divides SLAM's."""
        super().__init__()
        self.set_name(f"{name}.slam")
        self._initial_pose = tuple(float(v) for v in initial_pose)
        if map_extent is None:
            x, y = self._initial_pose[:2]
            h = MAP_DEFAULT_HALF_SIZE
            map_extent = (x - h, y - h, x + h, y + h)
        self._graph_args = (self._initial_pose, map_resolution, tuple(map_extent))
        self._graph = SlamGraph(*self._graph_args)
        self._empty_map = self._graph.occupancy_map()
        self._laser_mounts = tuple(tuple(m) for m in laser_mounts)
        self._camera_mounts = tuple(tuple(m) for m in camera_mounts)
        self._landmark_tags = None if landmark_tags is None else frozenset(landmark_tags)
        self._odometry_delay = float(odometry_delay)

        self._odometry = self.DeclareVectorInputPort("odometry", 3)
        self._scan_front = self.DeclareAbstractInputPort("scan_front", abstract_value(LaserScan()))
        self._scan_back = self.DeclareAbstractInputPort("scan_back", abstract_value(LaserScan()))
        self._tags = self.DeclareAbstractInputPort("tag_detections", abstract_value(TagDetections()))

        initial_state = SlamState(keyframe_odometry=self._initial_pose, keyframe_pose=self._initial_pose)
        self._pose = self.DeclareDiscreteState(np.array(self._initial_pose))
        self._degraded = self.DeclareDiscreteState(np.zeros(1))
        self._state = self.DeclareAbstractState(abstract_value(initial_state))
        self.DeclareStateOutputPort("slam_pose", self._pose)
        self.DeclareStateOutputPort("degraded", self._degraded)
        ticket = {self.abstract_state_ticket(self._state)}
        self.DeclareAbstractOutputPort("landmarks", lambda: abstract_value(()),
                                       self._calc_landmarks, prerequisites_of_calc=ticket)
        self.DeclareAbstractOutputPort(
            "occupancy_map", lambda: abstract_value(None), self._calc_map, prerequisites_of_calc=ticket)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    @property
    def graph(self) -> SlamGraph:
        """The graph as of the last update or output (for tests and metrics; do not mutate)."""
        return self._graph

    def graph_for(self, state: SlamState) -> SlamGraph:
        """The graph built to `state`: as is, reset, or rebuilt from the journal; else raise."""
        graph = self._graph
        if state.digest == graph.digest and state.keyframes == graph.keyframes:
            return graph
        if state.keyframes == 0:
            self._graph = SlamGraph(*self._graph_args)
            return self._graph
        if 0 < state.keyframes <= graph.keyframes and graph.digests[state.keyframes - 1] == state.digest:
            rebuilt = SlamGraph(*self._graph_args)
            for kf in graph.journal[:state.keyframes]:
                rebuilt.add_keyframe(kf)
            self._graph = rebuilt
            return rebuilt
        raise SlamContextMismatch(
            f"{self.get_name()}: the context holds SLAM state after {state.keyframes} keyframes "
            f"(digest {state.digest[:12]}), but this system's graph was built through "
            f"{graph.keyframes} keyframes of a different history.  Run one simulation per "
            f"context and do not copy SLAM state between systems.")

    def _read_scan(self, port, context) -> Optional[LaserScan]:
        return eval_or(port, context)

    def _update(self, context, state):
        slam_state: SlamState = context.get_abstract_state(int(self._state)).get_value()
        graph = self.graph_for(slam_state)
        t = context.get_time()
        odometry = eval_or(self._odometry, context)
        if odometry is None:
            odometry = slam_state.keyframe_odometry
        # The scanners share a clock: one fresh scan tells whether there are scans and
        # their stamp, so the other is read only for a keyframe (or if the first is
        # faulted).  Each read builds a LaserScan upstream: half the reads, half that.
        readers = [lambda p=p, m=m: pending_scan(self._read_scan(p, context), m)
                   for p, m in zip((self._scan_front, self._scan_back), self._laser_mounts)]
        scans, more_scans = [], None
        for i, read in enumerate(readers):
            scan = read()
            if scan is not None and t - SCAN_MAX_AGE <= scan.stamp <= t:
                scans.append(scan)
                rest = readers[i + 1:]
                more_scans = (lambda rest=rest: [r for r in (f() for f in rest) if r is not None]) if rest else None
                break

        def tags():   # read only if slam_step needs them
            detections = eval_or(self._tags, context)
            return (tag_measurements(detections, self._camera_mounts, self._landmark_tags),
                    None if detections is None else float(detections.stamp))
        new_state, pose, degraded = slam_step(
            graph, slam_state, t, odometry, scans, tags,
            odometry_delay=self._odometry_delay, more_scans=more_scans)
        state.get_mutable_abstract_state(int(self._state)).set_value(new_state)
        state.get_mutable_discrete_state(self._pose).set_value(np.array(pose))
        # `state` starts as a copy of the context's: the flag is written only when it flips.
        flag = 1.0 if degraded else 0.0
        if context.get_discrete_state(self._degraded).GetAtIndex(0) != flag:
            state.get_mutable_discrete_state(self._degraded).set_value(np.array([flag]))

    # Outputs of an initial state leave the graph alone: a context made only to
    # look at the ports must not reset the graph of a simulation in progress.

    def _calc_landmarks(self, context, output):
        slam_state = context.get_abstract_state(int(self._state)).get_value()
        output.set_value(() if slam_state.keyframes == 0 else self.graph_for(slam_state).landmarks())

    def _calc_map(self, context, output):
        slam_state = context.get_abstract_state(int(self._state)).get_value()
        output.set_value(self._empty_map if slam_state.keyframes == 0
                         else self.graph_for(slam_state).occupancy_map())


# ---- metrics (pure) ----------------------------------------------------------------------


def ate_rmse(truth_xy_t, estimate_xy_t) -> float:
    """Absolute trajectory error (RMS, m) of an estimate against the truth.

    Both are sequences of (x, y, t) (extra columns ignored).  The estimate is
    interpolated at the truth's times inside its own time span; no SE(2)
    alignment, since the map frame is the world frame.
    """
    truth = np.asarray(truth_xy_t, dtype=float).reshape(-1, np.shape(truth_xy_t)[-1])
    est = np.asarray(estimate_xy_t, dtype=float).reshape(-1, np.shape(estimate_xy_t)[-1])
    if len(truth) == 0 or len(est) == 0:
        raise ValueError("ate_rmse needs at least one truth and one estimate sample")
    order = np.argsort(est[:, 2], kind="stable")
    est = est[order]
    t = truth[:, 2]
    inside = (t >= est[0, 2]) & (t <= est[-1, 2])
    if not inside.any():
        raise ValueError("the truth and estimate time spans do not overlap")
    ex = np.interp(t[inside], est[:, 2], est[:, 0])
    ey = np.interp(t[inside], est[:, 2], est[:, 1])
    err2 = (ex - truth[inside, 0]) ** 2 + (ey - truth[inside, 1]) ** 2
    return float(math.sqrt(err2.mean()))


def map_cells_on_walls_occupied(grid, wall_segments, tolerance_cells: int = 1) -> float:
    """The fraction of cells along known walls that the map has occupied.

    `grid` is an ``OccupancyMap`` or a ``navigation.OccupancyGrid``;
    `wall_segments` is a sequence of ((x0, y0), (x1, y1)).  A wall cell counts
    as occupied if an occupied cell lies within `tolerance_cells` of it (a wall
    lying on a cell border is seen in either neighbour).  Wall cells off the
    grid are ignored.
    """
    occupied = grid.occupied() if isinstance(grid, OccupancyMap) else np.asarray(grid.occupied)
    origin, res = grid.origin_xy, grid.resolution
    rows_n, cols_n = occupied.shape
    cells = set()
    for (x0, y0), (x1, y1) in wall_segments:
        n = max(2, int(math.ceil(math.hypot(x1 - x0, y1 - y0) / (res / 2))) + 1)
        for s in np.linspace(0.0, 1.0, n):
            r = math.floor((y0 + s * (y1 - y0) - origin[1]) / res)
            c = math.floor((x0 + s * (x1 - x0) - origin[0]) / res)
            if 0 <= r < rows_n and 0 <= c < cols_n:
                cells.add((r, c))
    if not cells:
        raise ValueError("no wall cell lies on the grid")
    k = tolerance_cells
    padded = np.pad(occupied, k)
    near = np.zeros_like(occupied)
    for dr in range(-k, k + 1):
        for dc in range(-k, k + 1):
            near |= padded[k + dr:k + dr + rows_n, k + dc:k + dc + cols_n]
    return sum(bool(near[c]) for c in cells) / len(cells)
