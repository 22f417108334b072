"""The robot's left and right RGB cameras and the ARUCO node (paper 4.1.1, Figs. 5-6).

Two modes, chosen by ``scenario.sensing.camera``:

``"rendered"``
    Two Drake ``RgbdSensor`` per robot render 640 x 480 colour images with
    RenderEngineVtk (headless).  One ``ArucoDetector`` per robot decodes them
    with ``cv2.aruco`` and ``solvePnP(SOLVEPNP_IPPE_SQUARE)`` on a periodic
    event at ``camera_rate_hz``; the sensors' image ports are evaluated only
    there, so the scene is rendered at 5 Hz, not at every plant step.

``"geometric"`` (the fleet default)
    One ``GeometricTagDetector`` for the whole fleet, with per-robot outputs.
    No pixels: it reads the QueryObject, finds every tag quad by its geometry
    name (``tags.tag_id_of_geometry``) and decides visibility analytically --
    field of view, range, incidence angle, projected marker size and a 3-D
    occlusion test of the rays to the marker's centre and corners against the
    proximity geometry (boxes and convex prisms as half-space sets; static ones
    cached).  Pose noise is Gaussian, from ``noise.NormalTable``, with a std
    that grows with distance; the figures come from
    ``benchmarks/camera_calibration.py`` (rendered mode against ground truth).

Both modes give, per robot, ``tag_detections`` (``TagDetections``: each tag's
pose relative to the camera, in the camera optical frame: z out of the lens, x
right, y down; the tag frame is the quad's: x right and y up as printed, z out
of the face) and ``aruco_json`` (``TagDetections.to_json()``, the paper's
``[[left...],[right...]]``).  Both are outputs of state (one camera period of
latency).  A camera in fault (``sensing.faults``, window [start, end)) sees
nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (ClippingRange, ColorRenderCamera, DepthRange, DepthRenderCamera,
                              MakeRenderEngineVtk, QueryObject, RenderCameraCore,
                              RenderEngineVtkParams, Role)
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageRgba8U, RgbdSensor

from troca_drake.interfaces import TagDetection, TagDetections, abstract_value
from troca_drake.noise import NormalTable
from troca_drake.systems import tags

# ---- camera model ---------------------------------------------------------------

CAMERAS = ("camera_left", "camera_right")   # URDF frames on base_link, Drake camera convention
IMAGE_WIDTH = 640
IMAGE_HEIGHT = 480
HFOV = math.radians(70.0)                   # horizontal field of view
FOV_Y = 2.0 * math.atan(math.tan(HFOV / 2) * IMAGE_HEIGHT / IMAGE_WIDTH)   # about 55.4 deg
CLIP_NEAR = 0.10    # m: also clips the camera's own housing (a 5 x 9 x 4 cm visual box)
CLIP_FAR = 15.0     # m
RENDERER = "vtk"

# ArUco corner refinement.  On rendered tags (0.10-0.22 m, 0.75-4 m, head-on
# and 40 deg) contour refinement gave the smallest position errors, about
# half those of no refinement or sub-pixel refinement.
CORNER_REFINEMENT = cv2.aruco.CORNER_REFINE_CONTOUR
# Corner calibration.  ArUco puts a corner on the centre of the marker's
# outermost black pixel, so the quad it returns is about one pixel narrower
# than the marker's true extent (measured on rendered tags: depth read
# 0.7-1.3 px "short", +2 to +7 % at 1-3 m).  Each corner is pushed this many
# pixels outward along its two edges before solvePnP, which is the same as
# calibrating the marker side against its border, for every distance at once.
CORNER_OFFSET_PX = 0.5
MIN_MARKER_DISTANCE_RATE = 0.01


def camera_info(width: int = IMAGE_WIDTH, height: int = IMAGE_HEIGHT, fov_y: float = FOV_Y) -> CameraInfo:
    return CameraInfo(width, height, fov_y)


def intrinsic_matrix(info: CameraInfo) -> np.ndarray:
    """The 3x3 pinhole matrix K of a Drake CameraInfo (as OpenCV wants it)."""
    return np.asarray(info.intrinsic_matrix(), dtype=float).reshape(3, 3)


# ---- pure helpers ---------------------------------------------------------------


def tag_sizes(scenario) -> dict[int, float]:
    """Full tag side (white border included, m) of every AR-tag id in the scenario.

    Spots and shelf slots carry 0.10 m tags, chargers 0.16 m, packages
    ``packages.PACKAGE_TAG_SIDE`` and robots ``robot.ROBOT_TAG_SIDE``.
    """
    from troca_drake.scenario import locations
    from troca_drake.systems.packages import PACKAGE_TAG_SIDE
    from troca_drake.systems.robot import ROBOT_TAG_SIDE
    from troca_drake.systems.world import TAG_SIDE_LOCATION
    sizes: dict[int, float] = {}
    for loc in locations(scenario):
        sizes[int(loc.tag)] = TAG_SIDE_LOCATION
    for charger in scenario.chargers:
        sizes[int(charger.tag)] = CHARGER_TAG_SIDE
    for package in scenario.packages:
        sizes[int(package.tag)] = PACKAGE_TAG_SIDE
    for robot in scenario.robots:
        sizes[int(robot.tag)] = ROBOT_TAG_SIDE
    return sizes


CHARGER_TAG_SIDE = 0.16   # systems/world.py registers charger tags at this size


def fault_windows(scenario, robot: str) -> dict[str, tuple[tuple[float, float], ...]]:
    """Per camera ("camera_left", "camera_right"), the [start, end) windows it is in fault."""
    out: dict[str, list[tuple[float, float]]] = {c: [] for c in CAMERAS}
    for fault in scenario.sensing.faults:
        if fault.robot != robot:
            continue
        cams = CAMERAS if fault.sensor == "cameras" else (fault.sensor,) if fault.sensor in CAMERAS else ()
        for cam in cams:
            out[cam].append((float(fault.start), float(fault.end)))
    return {c: tuple(w) for c, w in out.items()}


def in_fault(windows, t: float) -> bool:
    return any(start <= t < end for start, end in windows)


def quaternion_from_rotation(R: np.ndarray) -> tuple[float, float, float, float]:
    """(qx, qy, qz, qw) of a rotation matrix, with qw >= 0."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s)
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = (0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s)
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = ((R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = ((R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s)
    n = math.sqrt(sum(v * v for v in q))
    q = tuple(v / n for v in q)
    return tuple(-v for v in q) if q[3] < 0 else q


def rotation_from_quaternion(q) -> np.ndarray:
    """The rotation matrix of (qx, qy, qz, qw)."""
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def pose7(R: np.ndarray, p) -> tuple:
    """The paper's pose [x, y, z, qx, qy, qz, qw] of rotation R and position p."""
    return tuple(float(v) for v in p) + quaternion_from_rotation(R)


def rotation_angle_between(qa, qb) -> float:
    """The angle (rad) of the rotation taking quaternion qa to qb."""
    d = abs(sum(float(a) * float(b) for a, b in zip(qa, qb)))
    return 2.0 * math.acos(min(1.0, d))


def marker_object_points(marker_side: float) -> np.ndarray:
    """The marker's corners in its own frame, in ArUco's order (for SOLVEPNP_IPPE_SQUARE)."""
    h = marker_side / 2
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def make_aruco_detector(dictionary_name: str) -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = CORNER_REFINEMENT
    # The default (0.125 of the perimeter) drops a close marker's outer contour
    # in favour of its own inner bit contours when seen at an angle (a 0.16 m
    # tag at 1.1 m was missed); duplicates of an id are dropped in decode_image.
    params.minMarkerDistanceRate = MIN_MARKER_DISTANCE_RATE
    return cv2.aruco.ArucoDetector(tags.aruco_dictionary(dictionary_name), params)


def expand_corners(corners: np.ndarray, offset_px: float) -> np.ndarray:
    """A quad's 4 corners (4x2), each moved ``offset_px`` outward along both of its edges."""
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    prev = np.roll(c, 1, axis=0)
    nxt = np.roll(c, -1, axis=0)
    unit = lambda v: v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)
    return c + offset_px * (unit(c - prev) + unit(c - nxt))


def decode_image(image: np.ndarray, detector: cv2.aruco.ArucoDetector, K: np.ndarray,
                 sizes: dict[int, float], offset_px: float = CORNER_OFFSET_PX) -> tuple[TagDetection, ...]:
    """ArUco detections in an RGB(A) image: (id, pose of the tag in the camera frame).

    ``sizes`` maps id -> full tag side (m); ids not in it are ignored (unknown
    size, so no metric pose).  A duplicate id keeps its first detection.
    Sorted by id, so the result is independent of the detector's order.
    """
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img[:, :, :3], cv2.COLOR_RGB2GRAY)
    corners, ids, _ = detector.detectMarkers(np.ascontiguousarray(img))
    if ids is None:
        return ()
    found: dict[int, TagDetection] = {}
    dist = np.zeros(5)
    for c, tag_id in zip(corners, ids.ravel()):
        tag_id = int(tag_id)
        if tag_id not in sizes or tag_id in found:
            continue
        side = tags.tag_marker_side(sizes[tag_id])
        ok, rvec, tvec = cv2.solvePnP(marker_object_points(side), expand_corners(c, offset_px),
                                      K, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not ok:
            continue
        R, _ = cv2.Rodrigues(rvec)
        found[tag_id] = TagDetection(tag_id, pose7(R, tvec.ravel()))
    return tuple(found[k] for k in sorted(found))


# ---- geometric visibility -------------------------------------------------------


@dataclass(frozen=True)
class GeometricParams:
    """The geometric detector's model of the ARUCO node (calibrated against rendered).

    A tag is detected when its black marker lies entirely inside the image
    (``image_margin_px`` from the edges), its centre within ``max_range`` and
    beyond the near clip, its face turned to the camera within
    ``max_incidence`` (angle between the face normal and the direction to the
    camera), its shortest projected marker edge at least ``min_edge_px``
    pixels, and the rays from the camera to the marker's centre and corners
    free of proximity geometry.

    Noise, per detection, from the marker's apparent side ``s_px = f * side / d``
    (f the focal length in pixels, d the distance): the depth along the line
    of sight has std ``d * depth_px / s_px``, each lateral direction
    ``d * lateral_px / f``, and the rotation about each tag axis
    ``rot_px / s_px`` rad -- a corner error of a fraction of a pixel, turned
    into metres the way a pinhole camera does it.
    """

    max_range: float = 6.0
    min_edge_px: float = 11.0
    max_incidence: float = math.radians(70.0)
    image_margin_px: float = 2.0
    depth_px: float = 0.2
    lateral_px: float = 0.3
    rot_px: float = 0.6


@dataclass(frozen=True)
class TagInView:
    """A tag that passes the geometric detector's checks, with its true pose in the camera frame."""

    id: int
    R_CT: np.ndarray = field(compare=False)
    p_CT: np.ndarray = field(compare=False)
    distance: float = 0.0


def _halfspaces_box(size) -> tuple[np.ndarray, np.ndarray]:
    hx, hy, hz = (s / 2 for s in size)
    n = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float)
    return n, np.array([hx, hx, hy, hy, hz, hz])


def _halfspaces_mesh(mesh) -> tuple[np.ndarray, np.ndarray]:
    """Face planes (n . x <= b) of a convex PolygonSurfaceMesh."""
    normals, offsets = [], []
    for f in range(mesh.num_elements()):
        n = np.asarray(mesh.face_normal(f), dtype=float)
        v = np.asarray(mesh.vertex(mesh.element(f).vertex(0)), dtype=float)
        normals.append(n)
        offsets.append(float(n @ v))
    return np.array(normals), np.array(offsets)


def transform_halfspaces(R: np.ndarray, p: np.ndarray, normals: np.ndarray, offsets: np.ndarray):
    """Half-spaces n . x <= b given in a frame G, re-expressed in W for X_WG = (R, p)."""
    nw = normals @ R.T
    return nw, offsets + nw @ p


def pad_polytopes(polys: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Stack half-space sets into (N, P, 3) normals and (N, P) offsets; padding planes are 0 . x <= 1."""
    if not polys:
        return np.zeros((0, 1, 3)), np.zeros((0, 1))
    P = max(len(b) for _, b in polys)
    N = np.zeros((len(polys), P, 3))
    B = np.ones((len(polys), P))
    for i, (n, b) in enumerate(polys):
        N[i, :len(b)] = n
        B[i, :len(b)] = b
    return N, B


def segments_blocked(p0: np.ndarray, p1: np.ndarray, normals: np.ndarray, offsets: np.ndarray,
                     t_max: np.ndarray | float = 1.0) -> np.ndarray:
    """For S segments p0[s] -> p1[s], whether each passes through any convex polytope.

    Polytopes are (N, P, 3) normals and (N, P) offsets (``pad_polytopes``).  A
    segment is parameterised p0 + t (p1 - p0), t in [0, t_max[s]]; it is
    blocked when some polytope's entry and exit parameters overlap that range
    with positive length (Cyrus-Beck clipping).
    """
    p0 = np.atleast_2d(p0)
    p1 = np.atleast_2d(p1)
    S = len(p0)
    if S == 0 or len(normals) == 0:
        return np.zeros(S, dtype=bool)
    d = p1 - p0
    # (S, N, P)
    nd = np.einsum("npk,sk->snp", normals, d)
    n0 = np.einsum("npk,sk->snp", normals, p0)
    slack = offsets[None] - n0          # >= 0 where p0 is inside the plane
    with np.errstate(divide="ignore", invalid="ignore"):
        t = slack / nd
    parallel = np.abs(nd) < 1e-12
    entering = nd < -1e-12
    exiting = nd > 1e-12
    t_enter = np.where(entering, t, -np.inf).max(axis=2)
    t_exit = np.where(exiting, t, np.inf).min(axis=2)
    outside_parallel = (parallel & (slack < 0)).any(axis=2)
    tmax = np.broadcast_to(np.asarray(t_max, dtype=float), (S,))[:, None]
    lo = np.maximum(t_enter, 0.0)
    hi = np.minimum(t_exit, tmax)
    hit = (hi - lo > 1e-9) & ~outside_parallel
    return hit.any(axis=1)


def tags_in_view(R_WC: np.ndarray, p_WC: np.ndarray, K: np.ndarray, width: int, height: int,
                 tag_ids: np.ndarray, R_WT: np.ndarray, p_WT: np.ndarray, marker_sides: np.ndarray,
                 occluder_normals: np.ndarray, occluder_offsets: np.ndarray,
                 params: GeometricParams, stop_short: float = 0.01) -> list[TagInView]:
    """The tags a camera at X_WC = (R_WC, p_WC) detects, by the geometric model (pure numpy).

    Tags: ``tag_ids`` (M,), rotations ``R_WT`` (M, 3, 3), centres ``p_WT`` (M, 3)
    and black-marker sides (M,).  Rays stop ``stop_short`` before the tag so that
    the surface the tag is stuck on does not hide it.
    """
    M = len(tag_ids)
    if M == 0:
        return []
    R_CW = R_WC.T
    p_CT = (p_WT - p_WC) @ R_CW.T                   # (M, 3)
    dist = np.linalg.norm(p_CT, axis=1)
    ok = (p_CT[:, 2] > CLIP_NEAR) & (dist <= params.max_range)
    # Facing: the tag's +z (out of the face) towards the camera.
    normal_W = R_WT[:, :, 2]
    to_cam = (p_WC - p_WT) / np.maximum(dist, 1e-9)[:, None]
    ok &= np.einsum("mk,mk->m", normal_W, to_cam) >= math.cos(params.max_incidence)
    if not ok.any():
        return []
    idx = np.nonzero(ok)[0]
    # Marker corners in world and camera frames.
    h = marker_sides[idx] / 2
    local = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]], dtype=float)
    corners_W = p_WT[idx, None, :] + np.einsum("mij,cj->mci", R_WT[idx], local) * h[:, None, None]
    corners_C = (corners_W - p_WC) @ R_CW.T           # (m, 4, 3)
    z = corners_C[:, :, 2]
    front = (z > CLIP_NEAR).all(axis=1)
    zs = np.where(z > CLIP_NEAR, z, 1.0)
    u = K[0, 0] * corners_C[:, :, 0] / zs + K[0, 2]
    v = K[1, 1] * corners_C[:, :, 1] / zs + K[1, 2]
    m = params.image_margin_px
    inside = front & (u >= m).all(axis=1) & (u <= width - 1 - m).all(axis=1) \
        & (v >= m).all(axis=1) & (v <= height - 1 - m).all(axis=1)
    uv = np.stack([u, v], axis=2)
    edges = np.linalg.norm(uv - np.roll(uv, -1, axis=1), axis=2).min(axis=1)
    keep = inside & (edges >= params.min_edge_px)
    if not keep.any():
        return []
    idx, corners_W = idx[keep], corners_W[keep]
    # Occlusion: centre and four corners must all be visible.
    targets = np.concatenate([p_WT[idx, None, :], corners_W], axis=1).reshape(-1, 3)
    lengths = np.linalg.norm(targets - p_WC, axis=1)
    t_max = np.clip(1.0 - stop_short / np.maximum(lengths, 1e-9), 0.0, 1.0)
    blocked = segments_blocked(np.broadcast_to(p_WC, targets.shape), targets,
                               occluder_normals, occluder_offsets, t_max).reshape(len(idx), 5).any(axis=1)
    out = []
    for j, i in enumerate(idx):
        if blocked[j]:
            continue
        out.append(TagInView(int(tag_ids[i]), R_CW @ R_WT[i], p_CT[i].copy(), float(dist[i])))
    return out


def small_rotation(w: np.ndarray) -> np.ndarray:
    """exp([w]x) for a rotation vector w (Rodrigues)."""
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * Kx + (1 - math.cos(th)) * Kx @ Kx


DRAWS_PER_DETECTION = 6


def noisy_detection(tag: TagInView, z: np.ndarray, params: GeometricParams, focal_px: float,
                    marker_side: float) -> TagDetection:
    """A detection of ``tag`` with Gaussian pose noise from 6 standard normals ``z``."""
    d = max(tag.distance, 1e-9)
    s_px = focal_px * marker_side / d
    los = tag.p_CT / d                               # line of sight, camera frame
    a = np.array([1.0, 0.0, 0.0]) if abs(los[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(los, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(los, e1)
    lat = d * params.lateral_px / focal_px
    dep = d * params.depth_px / s_px
    p = tag.p_CT + lat * (z[0] * e1 + z[1] * e2) + dep * z[2] * los
    R = tag.R_CT @ small_rotation(params.rot_px / s_px * np.asarray(z[3:6]))
    return TagDetection(tag.id, pose7(R, p))


# ---- scene reading (QueryObject) --------------------------------------------------


class SceneTags:
    """Tag quads and proximity occluders of a scene, read once from a QueryObject's inspector.

    Anchored geometry never moves, so its world poses and half-spaces are
    cached; moving geometry (robots, packages) is re-posed from the
    QueryObject at each call of ``poses``.
    """

    def __init__(self, query: QueryObject, sizes: dict[int, float]):
        insp = query.inspector()
        world = insp.world_frame_id()
        static_tags, dynamic_tags = [], []
        static_polys, self._dynamic_polys = [], []
        for gid in insp.GetAllGeometryIds():
            name = insp.GetName(gid)
            tag_id = tags.tag_id_of_geometry(name)
            anchored = insp.GetFrameId(gid) == world
            if tag_id is not None and insp.GetProperties(gid, Role.kPerception) is not None:
                if tag_id not in sizes:
                    continue
                entry = (tag_id, gid, tags.tag_marker_side(sizes[tag_id]))
                (static_tags if anchored else dynamic_tags).append(entry)
                continue
            if insp.GetProperties(gid, Role.kProximity) is None:
                continue
            local = self._local_halfspaces(insp, gid)
            if local is None:
                continue
            if anchored:
                X = query.GetPoseInWorld(gid)
                static_polys.append(transform_halfspaces(X.rotation().matrix(), X.translation(), *local))
            else:
                self._dynamic_polys.append((gid, local))
        self._static_normals, self._static_offsets = pad_polytopes(static_polys)
        self._static_tags = static_tags
        self._dynamic_tags = dynamic_tags
        self._static_tag_poses = [query.GetPoseInWorld(gid) for _, gid, _ in static_tags]

    @staticmethod
    def _local_halfspaces(insp, gid):
        from pydrake.geometry import Box, Convex, Mesh
        shape = insp.GetShape(gid)
        if isinstance(shape, Box):
            return _halfspaces_box((shape.width(), shape.depth(), shape.height()))
        if isinstance(shape, (Convex, Mesh)):
            return _halfspaces_mesh(insp.GetConvexHull(gid))
        # Other shapes (cylinders, spheres) by their bounding box in the geometry frame.
        for attrs in (("radius", "length"),):
            if all(hasattr(shape, a) for a in attrs):
                r, L = shape.radius(), shape.length()
                return _halfspaces_box((2 * r, 2 * r, L))
        if hasattr(shape, "radius"):
            r = shape.radius()
            return _halfspaces_box((2 * r, 2 * r, 2 * r))
        return None

    @property
    def num_tags(self) -> int:
        return len(self._static_tags) + len(self._dynamic_tags)

    def poses(self, query: QueryObject):
        """(ids (M,), R_WT (M,3,3), p_WT (M,3), marker sides (M,), occluder normals, offsets)."""
        entries = self._static_tags + self._dynamic_tags
        Xs = self._static_tag_poses + [query.GetPoseInWorld(gid) for _, gid, _ in self._dynamic_tags]
        ids = np.array([e[0] for e in entries], dtype=int)
        sides = np.array([e[2] for e in entries], dtype=float)
        R = np.array([X.rotation().matrix() for X in Xs]).reshape(-1, 3, 3)
        p = np.array([X.translation() for X in Xs]).reshape(-1, 3)
        dyn = []
        for gid, (n, b) in self._dynamic_polys:
            X = query.GetPoseInWorld(gid)
            dyn.append(transform_halfspaces(X.rotation().matrix(), X.translation(), n, b))
        if dyn:
            dn, db = pad_polytopes(dyn)
            P = max(dn.shape[1], self._static_normals.shape[1])
            normals = np.concatenate([_pad_planes(self._static_normals, P), _pad_planes(dn, P)])
            offsets = np.concatenate([_pad_offsets(self._static_offsets, P), _pad_offsets(db, P)])
        else:
            normals, offsets = self._static_normals, self._static_offsets
        return ids, R, p, sides, normals, offsets


def _pad_planes(n: np.ndarray, P: int) -> np.ndarray:
    return n if n.shape[1] == P else np.concatenate([n, np.zeros((n.shape[0], P - n.shape[1], 3))], axis=1)


def _pad_offsets(b: np.ndarray, P: int) -> np.ndarray:
    return b if b.shape[1] == P else np.concatenate([b, np.ones((b.shape[0], P - b.shape[1]))], axis=1)


# ---- the systems ----------------------------------------------------------------


def _declare_outputs(system: LeafSystem, prefix: str, state_index) -> None:
    system.DeclareStateOutputPort(f"{prefix}tag_detections", state_index)
    system.DeclareAbstractOutputPort(
        f"{prefix}aruco_json", lambda: AbstractValue.Make(TagDetections().to_json()),
        lambda ctx, out, i=state_index: out.set_value(ctx.get_abstract_state(int(i)).get_value().to_json()),
        prerequisites_of_calc={system.abstract_state_ticket(state_index)})


class ArucoDetector(LeafSystem):
    """The paper's ARUCO node on one robot: decodes its left and right camera images.

    .. pydrake_system::

        name: ArucoDetector
        input_ports:
        - left_image
        - right_image
        output_ports:
        - tag_detections
        - aruco_json

    The image inputs are read only in the periodic update (rate ``rate_hz``),
    so the RgbdSensors feeding them render at that rate.  A camera in a fault
    window is not read and sees nothing.
    """

    def __init__(self, robot: str, dictionary_name: str, sizes: dict[int, float],
                 camera_infos: tuple[CameraInfo, CameraInfo], rate_hz: float = 5.0,
                 faults: dict[str, tuple] | None = None, offset_px: float = CORNER_OFFSET_PX):
        super().__init__()
        self.set_name(f"{robot}.aruco")
        self._detector = make_aruco_detector(dictionary_name)
        self._sizes = dict(sizes)
        self._K = tuple(intrinsic_matrix(info) for info in camera_infos)
        self._offset_px = offset_px
        faults = faults or {}
        self._faults = tuple(tuple(faults.get(c, ())) for c in CAMERAS)
        w, h = camera_infos[0].width(), camera_infos[0].height()
        self._images = tuple(self.DeclareAbstractInputPort(f"{side}_image", AbstractValue.Make(ImageRgba8U(w, h)))
                             for side in ("left", "right"))
        self._state = self.DeclareAbstractState(abstract_value(TagDetections()))
        _declare_outputs(self, "", self._state)
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        # For benchmarks and tests: System.ExecuteForcedEvents runs one detection now.
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)

    def _update(self, context, state):
        t = context.get_time()
        sides = []
        for k in range(2):
            if in_fault(self._faults[k], t):
                sides.append(())
                continue
            image = self._images[k].Eval(context)
            sides.append(decode_image(image.data, self._detector, self._K[k], self._sizes, self._offset_px))
        state.get_mutable_abstract_state(int(self._state)).set_value(TagDetections(t, sides[0], sides[1]))


@dataclass(frozen=True)
class CameraMount:
    """Where a camera sits: the body index in the plant's body_poses and X_BC."""

    body_index: int
    X_BC: RigidTransform


class GeometricTagDetector(LeafSystem):
    """The geometric ARUCO model for a whole fleet: no pixels, one pair of outputs per robot.

    .. pydrake_system::

        name: GeometricTagDetector
        input_ports:
        - query_object
        - body_poses
        output_ports:
        - <robot>.tag_detections
        - <robot>.aruco_json

    ``mounts[robot]`` gives the (left, right) ``CameraMount``; ``body_poses``
    is the plant's body_poses output.  Noise: one ``NormalTable`` per robot,
    seeded by (seed, "<robot>.camera"), read with a per-robot counter kept in
    discrete state.
    """

    def __init__(self, mounts: dict[str, tuple[CameraMount, CameraMount]], sizes: dict[int, float],
                 seed: int, rate_hz: float = 5.0, faults: dict[str, dict] | None = None,
                 params: GeometricParams = GeometricParams(), info: CameraInfo | None = None,
                 noise: bool = True):
        super().__init__()
        self.set_name("geometric_tag_detector")
        self._robots = tuple(mounts)
        self._mounts = dict(mounts)
        self._sizes = dict(sizes)
        self._params = params
        self._info = info or camera_info()
        self._K = intrinsic_matrix(self._info)
        self._noise = noise
        faults = faults or {}
        self._faults = {r: tuple(tuple(faults.get(r, {}).get(c, ())) for c in CAMERAS) for r in self._robots}
        self._tables = {r: NormalTable(seed, f"{r}.camera") for r in self._robots}
        self._query = self.DeclareAbstractInputPort("query_object", AbstractValue.Make(QueryObject()))
        self._body_poses = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self._counters = self.DeclareDiscreteState(len(self._robots))
        self._states = {}
        for r in self._robots:
            self._states[r] = self.DeclareAbstractState(abstract_value(TagDetections()))
            _declare_outputs(self, f"{r}.", self._states[r])
        self._scene: SceneTags | None = None   # built from the (fixed) scene at the first update
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)

    @property
    def robots(self) -> tuple[str, ...]:
        return self._robots

    def scene(self, query: QueryObject) -> SceneTags:
        if self._scene is None:
            self._scene = SceneTags(query, self._sizes)
        return self._scene

    def _update(self, context, state):
        t = context.get_time()
        query = self._query.Eval(context)
        ids, R_WT, p_WT, sides, normals, offsets = self.scene(query).poses(query)
        body_poses = self._body_poses.Eval(context)
        counters = context.get_discrete_state(self._counters).get_value().copy()
        w, h = self._info.width(), self._info.height()
        for k, r in enumerate(self._robots):
            out = []
            counter = int(counters[k])
            for c, mount in enumerate(self._mounts[r]):
                if in_fault(self._faults[r][c], t):
                    out.append(())
                    continue
                X_WC = body_poses[mount.body_index] @ mount.X_BC
                seen = tags_in_view(X_WC.rotation().matrix(), X_WC.translation(), self._K, w, h,
                                    ids, R_WT, p_WT, sides, normals, offsets, self._params)
                seen.sort(key=lambda v: (v.id, v.distance))
                dets = []
                for tag in seen:
                    if dets and dets[-1].id == tag.id:
                        continue   # the same id on two faces: keep the nearest
                    if self._noise:
                        z = self._tables[r].draw(counter, DRAWS_PER_DETECTION)
                        counter += DRAWS_PER_DETECTION
                        dets.append(noisy_detection(tag, z, self._params, self._K[0, 0],
                                                    tags.tag_marker_side(self._sizes[tag.id])))
                    else:
                        dets.append(TagDetection(tag.id, pose7(tag.R_CT, tag.p_CT)))
                out.append(tuple(dets))
            counters[k] = counter % (1 << 40)
            state.get_mutable_abstract_state(int(self._states[r])).set_value(TagDetections(t, out[0], out[1]))
        state.get_mutable_discrete_state().get_mutable_vector(int(self._counters)).SetFromVector(counters)


# ---- wiring ---------------------------------------------------------------------


def camera_mounts(plant, handles) -> tuple[CameraMount, CameraMount]:
    """The (left, right) camera mounts of a robot: its MiR base_link and the URDF frames."""
    return tuple(CameraMount(handles.base_body_index,
                             plant.GetFrameByName(c, handles.base).GetFixedPoseInBodyFrame())
                 for c in CAMERAS)


def make_sensor(parent_frame_id, X_PB: RigidTransform, info: CameraInfo | None = None) -> RgbdSensor:
    """A colour RgbdSensor at X_PB on a SceneGraph frame (camera convention: z out of the lens)."""
    info = info or camera_info()
    core = RenderCameraCore(RENDERER, info, ClippingRange(CLIP_NEAR, CLIP_FAR), RigidTransform())
    return RgbdSensor(parent_frame_id, X_PB, ColorRenderCamera(core, False),
                      DepthRenderCamera(core, DepthRange(CLIP_NEAR, CLIP_FAR)))


def ensure_renderer(scene_graph) -> None:
    if not scene_graph.HasRenderer(RENDERER):
        scene_graph.AddRenderer(RENDERER, MakeRenderEngineVtk(RenderEngineVtkParams()))


def add_cameras(builder, plant, scene_graph, robots: dict, scenario, tag_dictionary: str, *,
                sizes: dict[int, float] | None = None, params: GeometricParams = GeometricParams(),
                mode: str | None = None) -> dict[str, dict]:
    """Add every robot's cameras and ARUCO node in ``scenario.sensing.camera`` mode.

    ``robots`` maps name -> an object with ``.handles`` (``RobotHandles``).
    Returns ``{robot: {"tag_detections": OutputPort, "aruco_json": OutputPort}}``.
    ``sizes`` overrides ``tag_sizes(scenario)``; ``mode`` overrides the scenario's.
    """
    mode = mode or scenario.sensing.camera
    sizes = tag_sizes(scenario) if sizes is None else dict(sizes)
    rate = scenario.sensing.camera_rate_hz
    faults = {name: fault_windows(scenario, name) for name in robots}
    out: dict[str, dict] = {}
    if mode == "rendered":
        ensure_renderer(scene_graph)
        info = camera_info()
        for name, robot in robots.items():
            h = robot.handles
            body = plant.GetBodyByName("base_link", h.base)
            frame_id = plant.GetBodyFrameIdOrThrow(body.index())
            detector = builder.AddSystem(ArucoDetector(name, tag_dictionary, sizes, (info, info), rate,
                                                       faults[name]))
            for cam, port in zip(CAMERAS, ("left_image", "right_image")):
                X_BC = plant.GetFrameByName(cam, h.base).GetFixedPoseInBodyFrame()
                sensor = builder.AddSystem(make_sensor(frame_id, X_BC, info))
                sensor.set_name(f"{name}.{cam}")
                builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
                builder.Connect(sensor.color_image_output_port(), detector.GetInputPort(port))
            out[name] = {"tag_detections": detector.GetOutputPort("tag_detections"),
                         "aruco_json": detector.GetOutputPort("aruco_json")}
        return out
    if mode != "geometric":
        raise ValueError(f"sensing.camera: unknown camera mode {mode!r}; use 'rendered' or 'geometric'")
    if not robots:
        return out
    mounts = {name: camera_mounts(plant, robot.handles) for name, robot in robots.items()}
    detector = builder.AddSystem(GeometricTagDetector(mounts, sizes, scenario.seed, rate, faults, params))
    builder.Connect(scene_graph.get_query_output_port(), detector.GetInputPort("query_object"))
    builder.Connect(plant.get_body_poses_output_port(), detector.GetInputPort("body_poses"))
    for name in robots:
        out[name] = {"tag_detections": detector.GetOutputPort(f"{name}.tag_detections"),
                     "aruco_json": detector.GetOutputPort(f"{name}.aruco_json")}
    return out
