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

import dataclasses
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (ClippingRange, ColorRenderCamera, DepthRange, DepthRenderCamera,
                              MakeRenderEngineVtk, QueryObject, RenderCameraCore,
                              RenderEngineVtkParams, Role)
from pydrake.math import RigidTransform
from pydrake.systems.sensors import CameraInfo, ImageRgba8U, RgbdSensor

from troca_drake.interfaces import TagDetection, TagDetections, abstract_value
from troca_drake.leaf import LeafSystem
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
# Bit reading.  A marker's cells are sampled after removing its perspective at
# this many pixels per cell, ignoring this fraction of each cell's margin.  The
# defaults (4 px, 0.13) misread small rendered markers whose cells are 1-2 px
# and whose edges FXAA blurs: with 8 px and 0.2, markers 8-12 px wide were
# decoded 45 % of the time instead of 36 %, at no extra cost and with no
# extra (wrong) ids (benchmarks/camera_calibration.py images, December 2026).
PERSPECTIVE_PX_PER_CELL = 8
PERSPECTIVE_IGNORED_MARGIN = 0.2
# Smallest marker decoded, in pixels of side.  Markers 6-12 px across have
# bits of 1-2 px that FXAA blurs: they decoded or not with 3 mm moves of the
# robot, and their poses were poor (p90 rotation error near 70 deg beyond 2 m).
# ArUco's perimeter filter rejects such outlines before decoding, so the size
# decision follows the outline, which the geometric model estimates
# (``TagObservables.outline_px``).  The filter counts the outline's pixels
# (findContours, CHAIN_APPROX_NONE): a blob n px across has 4 (n - 1).  13 px
# keeps mind/perception.py's CHECK_WIDTH_PX (14 px) a pixel clear of the limit.
MIN_MARKER_SIDE_PX = 13
MIN_MARKER_CONTOUR_PX = 4 * (MIN_MARKER_SIDE_PX - 1)
# The thresholded blob of a rendered marker is this much wider than the
# marker's projection (edge pixels less than half covered still fall below
# the local mean): agreement peaked there (benchmarks/camera_calibration.py).
OUTLINE_GROWTH_PX = 0.25
# ArUco's adaptive-threshold constant (grey levels below the local mean).  The
# default 7 is for camera noise, which renders have none of; it lost the
# blurred bits of markers dimmed by the headlight or a 0.9-alpha work cell
# (black and white 20-25 grey levels apart).  2 decoded those and matched the
# geometric model best, with no wrong ids (same benchmark).
ADAPTIVE_THRESH_CONSTANT = 2.0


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
    from troca_drake.scenario import all_packages, locations
    from troca_drake.systems.packages import PACKAGE_TAG_SIDE
    from troca_drake.systems.robot import ROBOT_TAG_SIDE
    from troca_drake.systems.world import TAG_SIDE_LOCATION
    sizes: dict[int, float] = {}
    for loc in locations(scenario):
        sizes[int(loc.tag)] = TAG_SIDE_LOCATION
    for charger in scenario.chargers:
        sizes[int(charger.tag)] = CHARGER_TAG_SIDE
    # The demand's pool too: a package brought in later carries its tag like any other.
    for package in all_packages(scenario):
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


def min_perimeter_rate(width: int = IMAGE_WIDTH, height: int = IMAGE_HEIGHT,
                       contour_px: int = MIN_MARKER_CONTOUR_PX) -> float:
    """ArUco's minMarkerPerimeterRate for outlines of at least ``contour_px`` pixels.

    ArUco truncates rate * max(width, height) to an integer; half a pixel over
    keeps that exactly ``contour_px``.
    """
    return (contour_px + 0.5) / max(width, height)


def make_aruco_detector(dictionary_name: str, legacy: bool = False) -> cv2.aruco.ArucoDetector:
    """The ARUCO node's detector.  ``legacy`` keeps OpenCV's default perimeter filter (markers
    from about 5 px) and threshold constant, as before the size limit (the benchmark's "before")."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = CORNER_REFINEMENT
    if not legacy:
        params.minMarkerPerimeterRate = min_perimeter_rate()
        params.adaptiveThreshConstant = ADAPTIVE_THRESH_CONSTANT
    # The default (0.125 of the perimeter) drops a close marker's outer contour
    # in favour of its own inner bit contours when seen at an angle (a 0.16 m
    # tag at 1.1 m was missed); duplicates of an id are dropped in decode_image.
    params.minMarkerDistanceRate = MIN_MARKER_DISTANCE_RATE
    params.perspectiveRemovePixelPerCell = PERSPECTIVE_PX_PER_CELL
    params.perspectiveRemoveIgnoredMarginPerCell = PERSPECTIVE_IGNORED_MARGIN
    return cv2.aruco.ArucoDetector(tags.aruco_dictionary(dictionary_name), params)


_UNREFINED: dict[int, cv2.aruco.ArucoDetector] = {}


def _unrefined(detector: cv2.aruco.ArucoDetector) -> cv2.aruco.ArucoDetector:
    """The same detector without corner refinement (built once per detector)."""
    key = id(detector)
    if key not in _UNREFINED:
        params = detector.getDetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
        _UNREFINED[key] = cv2.aruco.ArucoDetector(detector.getDictionary(), params)
    return _UNREFINED[key]


def expand_corners(corners: np.ndarray, offset_px: float) -> np.ndarray:
    """A quad's 4 corners (4x2), each moved ``offset_px`` outward along both of its edges."""
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    prev = np.roll(c, 1, axis=0)
    nxt = np.roll(c, -1, axis=0)
    unit = lambda v: v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)
    return c + offset_px * (unit(c - prev) + unit(c - nxt))


def to_gray(image: np.ndarray) -> np.ndarray:
    """One contiguous uint8 grey image from an RGBA, RGB or grey array (one conversion, no copy of grey)."""
    img = np.asarray(image)
    if img.ndim == 3:
        code = cv2.COLOR_RGBA2GRAY if img.shape[2] == 4 else cv2.COLOR_RGB2GRAY
        return cv2.cvtColor(img, code)
    return np.ascontiguousarray(img)


def _perimeter(c: np.ndarray) -> float:
    return float(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1).sum())


def decode_image(image: np.ndarray, detector: cv2.aruco.ArucoDetector, K: np.ndarray,
                 sizes: dict[int, float], offset_px: float = CORNER_OFFSET_PX) -> tuple[TagDetection, ...]:
    """ArUco detections in an RGB(A) image: (id, pose of the tag in the camera frame).

    ``sizes`` maps id -> full tag side (m); ids not in it are ignored (unknown
    size, so no metric pose).  A duplicate id (the same outline found at two
    threshold windows, or one id on two faces) keeps its largest quad.  Sorted
    by id, so the result is independent of the detector's order.
    """
    img = to_gray(image)
    try:
        corners, ids, _ = detector.detectMarkers(img)
    except cv2.error:
        # OpenCV's contour corner refinement asserts on some degenerate outlines
        # (seen once on a 600 s tour): decode that frame without refinement.
        corners, ids, _ = _unrefined(detector).detectMarkers(img)
    if ids is None:
        return ()
    largest: dict[int, np.ndarray] = {}
    for c, tag_id in zip(corners, ids.ravel()):
        tag_id = int(tag_id)
        if tag_id not in sizes:
            continue
        c = c.reshape(4, 2)
        if tag_id not in largest or _perimeter(c) > _perimeter(largest[tag_id]):
            largest[tag_id] = c
    found: dict[int, TagDetection] = {}
    dist = np.zeros(5)
    for tag_id, c in largest.items():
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

    A tag is detected when all of these hold (``benchmarks/camera_calibration.py``
    fits the thresholds to the rendered detector; the defaults are its fit):

    - its black marker lies entirely inside the image, ``image_margin_px``
      from the edges, and its centre is within ``max_range`` and beyond the
      near clip;
    - its face is turned to the camera within ``max_incidence`` (the angle
      between the face normal and the direction to the camera);
    - it shows contrast: RenderEngineVtk's only light is a headlight along
      the camera's optical axis, so a face renders with brightness
      ``light_cos`` (the cosine between its normal and the reversed axis),
      and each see-through volume on the line of sight (diffuse alpha a < 1,
      e.g. the 0.9-alpha work cells) keeps (1 - a) of the tag's contrast;
      ``light_cos * see_through`` must be at least ``min_contrast``;
    - its marker passes the rendered detector's size limit: the outline's
      estimated pixel count (``TagObservables.outline_px``) is at least
      ``min_outline_px``, which is ``MIN_MARKER_CONTOUR_PX``, the limit
      ``make_aruco_detector`` sets (not fitted: the two must not drift apart);
    - its marker is at least ``min_width_px`` pixels wide in its narrowest
      direction (projected area over longest projected edge: a tag seen
      obliquely is a thin parallelogram whose edges stay long);
    - nothing opaque hides the marker (rays to its centre, corners and edge
      midpoints), and the white quiet zone around it (rays to 8 points in the
      middle of the border), which ArUco needs to find the marker's outline,
      has at most ``max_border_hidden`` of it hidden -- or whatever hides it
      renders at least ``min_quiet_shade`` bright (grey level times the
      headlight's cosine on the face seen), which outlines the marker as well
      (a lit shelf lip does; the floor, seen edge-on, does not).  Occluders are
      the scene's *perception* geometry -- what the renderer draws -- with
      diffuse alpha >= ``OPAQUE_ALPHA``; see-through volumes (the work cells)
      do not hide.

    Noise, per detection, from the marker's apparent side ``s_px = f * side / d``
    (f the focal length in pixels, d the distance): the depth along the line
    of sight has std ``d * depth_px / s_px``, each lateral direction
    ``d * lateral_px / f``, and the rotation about each tag axis
    ``rot_px / s_px`` rad -- a corner error of a fraction of a pixel, turned
    into metres the way a pinhole camera does it.  The three are robust fits
    to the rendered detector's errors (``fit_noise`` in the calibration
    benchmark); its IPPE mirror solutions (about 11 % of rendered poses off
    by more than 30 deg) are not reproduced.
    """

    max_range: float = 7.0
    min_width_px: float = 9.5
    max_incidence: float = math.radians(85.0)
    min_contrast: float = 0.05
    image_margin_px: float = 2.0
    max_border_hidden: float = 0.0
    min_quiet_shade: float = 0.2
    min_outline_px: float = MIN_MARKER_CONTOUR_PX
    depth_px: float = 0.20
    lateral_px: float = 0.56
    rot_px: float = 0.41


# Perception geometry with a diffuse alpha below this is see-through for the
# geometric model: it does not hide a tag but dims its contrast by (1 - alpha)
# (RenderEngineVtk blends it; well-lit tags behind the 0.9-alpha work-cell
# volumes still decode).
OPAQUE_ALPHA = 1.0
# Rays stop this short of the tag: tags sit 1-2 mm proud of their surfaces.
RAY_STOP_SHORT = 0.0005   # m
# Sample points on a tag, in units of the black marker's half side: the
# marker's centre, corners and edge midpoints, then the middle of the white
# quiet zone (the marker is 6 cells, the tag 8) at its corners and midpoints.
# Marker samples lie on the outline of its 4x4 data bits (2/3 of the half
# side): ArUco tolerates a sliver of its black border hidden (a shelf lip over
# a package's tag still decodes), not a hidden bit.
_MARKER_SAMPLES = np.array([[0, 0, 0], [-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0],
                            [0, 1, 0], [1, 0, 0], [0, -1, 0], [-1, 0, 0]], dtype=float) * (2.0 / 3.0)
_CORNERS = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]], dtype=float)
_BORDER_SAMPLES = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0],
                            [0, 1, 0], [1, 0, 0], [0, -1, 0], [-1, 0, 0]], dtype=float) * (7.0 / 6.0)
_SAMPLES = np.concatenate([_MARKER_SAMPLES, _BORDER_SAMPLES])   # one ray pass casts both sets
_NEXT_CORNER = np.array([1, 2, 3, 0])                          # np.roll(corners, -1) as an index


def _norms(v: np.ndarray) -> np.ndarray:
    """np.linalg.norm(v, axis=-1) by the same products and sum, without its dispatch (the arrays
    here are small: the call's set-up costs more than the arithmetic)."""
    return np.sqrt(np.add.reduce(v * v, axis=-1))


def _unit_clip(x: np.ndarray) -> np.ndarray:
    """np.clip(x, 0.0, 1.0) as the two comparisons it is, without its dispatch (in this
    argument order, -0.0 and NaN come out as np.clip gives them)."""
    return np.minimum(1.0, np.maximum(0.0, x))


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


def pad_polytopes(polys: list[tuple[np.ndarray, np.ndarray]],
                  planes: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Stack half-space sets into (N, P, 3) normals and (N, P) offsets; padding planes are 0 . x <= 1.

    ``planes`` fixes P (at least the largest set's plane count).
    """
    P = max([len(b) for _, b in polys] + [planes or 1])
    if not polys:
        return np.zeros((0, P, 3)), np.zeros((0, P))
    N = np.zeros((len(polys), P, 3))
    B = np.ones((len(polys), P))
    for i, (n, b) in enumerate(polys):
        N[i, :len(b)] = n
        B[i, :len(b)] = b
    return N, B


def _clip_segments(p0: np.ndarray, p1: np.ndarray, normals: np.ndarray, offsets: np.ndarray, t_max):
    """Cyrus-Beck clipping of S segments against N polytopes: (hit (S, N), t_enter (S, N), entry plane (S, N))."""
    d = p1 - p0
    # (S, N, P)
    nd = np.einsum("npk,sk->snp", normals, d)
    n0 = np.einsum("npk,sk->snp", normals, p0)
    slack = offsets[None] - n0          # >= 0 where p0 is inside the plane
    parallel = np.abs(nd) < 1e-12
    entering = nd < -1e-12
    exiting = nd > 1e-12
    # slack / nd only where the plane is crossed (no division by zero to silence).
    t_in = np.divide(slack, nd, out=np.full(nd.shape, -np.inf), where=entering)
    plane = t_in.argmax(axis=2)
    t_enter = t_in.max(axis=2)
    t_exit = np.divide(slack, nd, out=np.full(nd.shape, np.inf), where=exiting).min(axis=2)
    outside_parallel = (parallel & (slack < 0)).any(axis=2)
    tmax = np.asarray(t_max, dtype=float)
    tmax = tmax[:, None] if tmax.ndim else tmax     # one t_max per segment, or one for all
    lo = np.maximum(t_enter, 0.0)
    hi = np.minimum(t_exit, tmax)
    return (hi - lo > 1e-9) & ~outside_parallel, t_enter, plane


def segments_blocked(p0: np.ndarray, p1: np.ndarray, normals: np.ndarray, offsets: np.ndarray,
                     t_max: np.ndarray | float = 1.0, per_polytope: bool = False) -> np.ndarray:
    """For S segments p0[s] -> p1[s], whether each passes through any convex polytope.

    Polytopes are (N, P, 3) normals and (N, P) offsets (``pad_polytopes``).  A
    segment is parameterised p0 + t (p1 - p0), t in [0, t_max[s]]; it is
    blocked when some polytope's entry and exit parameters overlap that range
    with positive length (Cyrus-Beck clipping).  ``per_polytope`` gives the
    (S, N) hits instead of their any over N.
    """
    p0 = np.atleast_2d(p0)
    p1 = np.atleast_2d(p1)
    S = len(p0)
    if S == 0 or len(normals) == 0:
        return np.zeros((S, len(normals)) if per_polytope else S, dtype=bool)
    hit = _clip_segments(p0, p1, normals, offsets, t_max)[0]
    return hit if per_polytope else hit.any(axis=1)


def segments_first_hit(p0: np.ndarray, p1: np.ndarray, normals: np.ndarray, offsets: np.ndarray,
                       t_max: np.ndarray | float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """For S segments, the first polytope each enters (-1 if none) and that face's outward normal (S, 3).

    A segment starting inside its first polytope gets a zero normal (no face seen).
    """
    p0 = np.atleast_2d(p0)
    p1 = np.atleast_2d(p1)
    S = len(p0)
    if S == 0 or len(normals) == 0:
        return np.full(S, -1), np.zeros((S, 3))
    return _first_hit(*_clip_segments(p0, p1, normals, offsets, t_max), normals)


def _first_hit(hit, t_enter, plane, normals):
    """``segments_first_hit`` from ``_clip_segments``' (hit, t_enter, plane)."""
    S = len(hit)
    first = np.where(hit, t_enter, np.inf).argmin(axis=1)
    s = np.arange(S)
    any_hit = hit[s, first]
    normal = normals[first, plane[s, first]] * (np.isfinite(t_enter[s, first]) & any_hit)[:, None]
    return np.where(any_hit, first, -1), normal


@dataclass
class TagObservables:
    """What the geometric model sees of each tag in front of a camera (arrays over tags).

    ``index`` indexes the scene's tag arrays; ``width_px`` is the marker's
    narrowest projected width (area over longest edge), ``edge_px`` its
    shortest projected edge, ``side_px`` its mean projected side counted in
    pixel steps (each edge's larger of |du|, |dv|, as a pixel outline runs),
    ``outline_px`` the pixel count of the outline ArUco's perimeter filter
    reads, 4 (side_px + ``OUTLINE_GROWTH_PX`` - 1), ``margin_px`` the smallest distance of a marker
    corner to the image border (negative when outside), ``incidence`` the
    angle (rad) between the face normal and the direction to the camera,
    ``light_cos`` the cosine between the face normal and the reversed optical
    axis (the headlight), ``see_through`` the product of (1 - alpha) over the
    see-through volumes on the line of sight, ``marker_hidden`` whether an opaque occluder cuts a
    ray to the marker, ``border_hidden`` the fraction of quiet-zone samples
    hidden, ``border_shade`` the brightness of the darkest occluder face
    hiding one (``Occluders.hiding_shade``; inf when none is hidden),
    ``p_CT``/``R_CT`` the true pose in the camera frame.
    """

    index: np.ndarray
    distance: np.ndarray
    width_px: np.ndarray
    edge_px: np.ndarray
    side_px: np.ndarray
    outline_px: np.ndarray
    margin_px: np.ndarray
    incidence: np.ndarray
    light_cos: np.ndarray
    see_through: np.ndarray
    marker_hidden: np.ndarray
    border_hidden: np.ndarray
    border_shade: np.ndarray
    uv_centre: np.ndarray
    p_CT: np.ndarray
    R_CT: np.ndarray


def tag_observables(R_WC: np.ndarray, p_WC: np.ndarray, K: np.ndarray, width: int, height: int,
                    R_WT: np.ndarray, p_WT: np.ndarray, marker_sides: np.ndarray, occluders,
                    max_incidence: float = math.radians(89.0), max_range: float = 1e9,
                    occlusion: bool = True) -> TagObservables:
    """The geometric model's observables of every tag whose marker is in front of the camera.

    Tags facing away (incidence above ``max_incidence``), beyond ``max_range``
    or with a corner behind the near clip are left out.  ``occluders`` is an
    ``Occluders`` (``SceneTags.poses``); ``occlusion=False`` skips the ray
    tests (they report nothing hidden).  ``R_WC`` (M, 3, 3) and ``p_WC`` (M, 3)
    give each tag row a camera of its own: many cameras' cheap tests in one
    pass (``tags_in_view_many``), without occlusion.
    """
    per_row = R_WC.ndim == 3
    if per_row and occlusion:
        raise ValueError("tag_observables: one camera per tag row is for the tests without occlusion")
    R_CW = np.swapaxes(R_WC, -1, -2)
    p_CT = _into_camera(R_CW, p_WT - p_WC)          # (M, 3)
    dist = _norms(p_CT)
    normal_W = R_WT[:, :, 2] if len(R_WT) else np.zeros((0, 3))
    to_cam = (p_WC - p_WT) / np.maximum(dist, 1e-9)[:, None]
    cos_inc = np.einsum("mk,mk->m", normal_W, to_cam)
    ok = (p_CT[:, 2] > CLIP_NEAR) & (dist <= max_range) & (cos_inc >= math.cos(max_incidence))
    idx = np.nonzero(ok)[0]
    h = marker_sides[idx] / 2
    corners_W = p_WT[idx, None, :] + np.einsum("mij,cj->mci", R_WT[idx], _CORNERS) * h[:, None, None]
    corners_C = _into_camera(R_CW[idx] if per_row else R_CW,
                             corners_W - (p_WC[idx, None, :] if per_row else p_WC))     # (m, 4, 3)
    front = (corners_C[:, :, 2] > CLIP_NEAR).all(axis=1)
    idx, h, corners_C = idx[front], h[front], corners_C[front]
    z = corners_C[:, :, 2]
    u = K[0, 0] * corners_C[:, :, 0] / z + K[0, 2]
    v = K[1, 1] * corners_C[:, :, 1] / z + K[1, 2]
    uv = np.stack([u, v], axis=2)
    edge_vec = uv[:, _NEXT_CORNER] - uv
    edges = _norms(edge_vec)
    side_px = np.abs(edge_vec).max(axis=2).sum(axis=1) / 4
    d1, d2 = uv[:, 2] - uv[:, 0], uv[:, 3] - uv[:, 1]
    area = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    width_px = area / np.maximum(edges.max(axis=1), 1e-9)
    margin = np.minimum.reduce([u.min(axis=1), v.min(axis=1), (width - 1) - u.max(axis=1),
                                (height - 1) - v.max(axis=1)]) if len(idx) else np.zeros(0)
    R_CT = np.einsum("mij,mjk->mik", R_CW[idx], R_WT[idx]) if per_row else np.einsum("ij,mjk->mik", R_CW, R_WT[idx])
    light_cos = -R_CT[:, 2, 2]
    pc = p_CT[idx]
    uvc = np.stack([K[0, 0] * pc[:, 0] / pc[:, 2] + K[0, 2], K[1, 1] * pc[:, 1] / pc[:, 2] + K[1, 2]], axis=1)
    m = len(idx)
    marker_hidden = np.zeros(m, dtype=bool)
    border_hidden = np.zeros(m)
    border_shade = np.full(m, np.inf)
    see_through = np.ones(m)
    if occlusion and m and occluders is not None and len(occluders.see_through_alpha):
        see_through = occluders.see_through(p_WC, p_WT[idx])
    if occlusion and m and occluders is not None and len(occluders.offsets):
        targets = (p_WT[idx, None, :] + np.einsum("mij,cj->mci", R_WT[idx], _SAMPLES) * h[:, None, None]).reshape(-1, 3)
        # Rays start on the near clip plane (the camera's own housing is clipped there too).
        z_t = (targets - p_WC) @ R_CW[2]
        start = p_WC + (targets - p_WC) * (CLIP_NEAR / np.maximum(z_t, CLIP_NEAR))[:, None]
        t_max = _unit_clip(1.0 - RAY_STOP_SHORT / np.maximum(_norms(targets - start), 1e-9))
        nm = len(_MARKER_SAMPLES)
        # One ray pass for both sample sets: a marker sample hidden, a border sample's hiding shade.
        hidden, shade = occluders.hits(start, targets, t_max, R_WC[:, 2])
        marker_hidden = hidden.reshape(m, -1)[:, :nm].any(axis=1)
        shade = shade.reshape(m, -1)[:, nm:]
        border_hidden = (~np.isnan(shade)).mean(axis=1)
        border_shade = np.where(np.isnan(shade), np.inf, shade).min(axis=1)
    return TagObservables(idx, dist[idx], width_px, edges.min(axis=1) if m else np.zeros(0), side_px,
                          4.0 * (side_px + OUTLINE_GROWTH_PX - 1.0), margin,
                          np.arccos(np.clip(cos_inc[idx], -1.0, 1.0)), light_cos, see_through, marker_hidden,
                          border_hidden, border_shade, uvc, pc, R_CT)


def _into_camera(R_CW: np.ndarray, v_W: np.ndarray) -> np.ndarray:
    """World vectors (M, ..., 3) in the camera frame: R_CW (3, 3) for one camera, (M, 3, 3) one per row."""
    if R_CW.ndim == 2:
        return v_W @ R_CW.T
    return np.einsum("mij,m...j->m...i", R_CW, v_W)


def detected_by_model(obs: TagObservables, params: GeometricParams, width: int, height: int) -> np.ndarray:
    """The geometric model's detect / no-detect decision for each tag of ``obs``."""
    return ((obs.distance <= params.max_range) & (obs.incidence <= params.max_incidence)
            & (obs.margin_px >= params.image_margin_px) & (obs.light_cos * obs.see_through >= params.min_contrast)
            & (obs.width_px >= params.min_width_px) & (obs.outline_px >= params.min_outline_px) & ~obs.marker_hidden
            & ((obs.border_hidden <= params.max_border_hidden + 1e-9) | (obs.border_shade >= params.min_quiet_shade)))


def tags_in_view(R_WC: np.ndarray, p_WC: np.ndarray, K: np.ndarray, width: int, height: int,
                 tag_ids: np.ndarray, R_WT: np.ndarray, p_WT: np.ndarray, marker_sides: np.ndarray,
                 occluders, params: GeometricParams) -> list[TagInView]:
    """The tags a camera at X_WC = (R_WC, p_WC) detects, by the geometric model (pure numpy).

    Tags: ``tag_ids`` (M,), rotations ``R_WT`` (M, 3, 3), centres ``p_WT`` (M, 3)
    and black-marker sides (M,); ``occluders`` from ``SceneTags.poses``.
    """
    return tags_in_view_many([(R_WC, p_WC)], K, width, height, tag_ids, R_WT, p_WT, marker_sides, occluders,
                             params)[0]


def tags_in_view_many(cameras, K: np.ndarray, width: int, height: int, tag_ids: np.ndarray, R_WT: np.ndarray,
                      p_WT: np.ndarray, marker_sides: np.ndarray, occluders,
                      params: GeometricParams) -> list[list[TagInView]]:
    """``tags_in_view`` for each camera (R_WC, p_WC) of ``cameras``, in their order.

    The cheap tests run first, for every camera and tag in one vectorised pass (a
    fleet's cameras cost about one camera's Python); rays are cast, camera by
    camera, only for the tags that pass them.
    """
    out: list[list[TagInView]] = [[] for _ in cameras]
    M = len(tag_ids)
    if M == 0 or not cameras:
        return out
    C = len(cameras)
    R_C = np.array([np.asarray(R, float) for R, _ in cameras]).reshape(C, 3, 3)
    p_C = np.array([np.asarray(p, float) for _, p in cameras]).reshape(C, 3)
    # Rows (camera c, tag m) = c * M + m.  Tags out of range or behind a camera never pass the
    # cheap tests: a looser pre-test (1 um of slack for the rounding of the rotation) leaves
    # them out before those tests, whose per-row results do not depend on the other rows.
    v = p_WT[None, :, :] - p_C[:, None, :]                                   # (C, M, 3)
    ahead = np.einsum("ck,cmk->cm", R_C[:, :, 2], v)                         # depth along the optical axis
    near = (np.einsum("cmk,cmk->cm", v, v) <= (params.max_range + 1e-6) ** 2) & (ahead > CLIP_NEAR - 1e-6)
    cand = np.flatnonzero(near.ravel())
    obs = tag_observables(R_C[cand // M], p_C[cand // M], K, width, height, R_WT[cand % M], p_WT[cand % M],
                          marker_sides[cand % M], None, params.max_incidence, params.max_range, occlusion=False)
    rows = cand[obs.index[detected_by_model(obs, params, width, height)]]
    for c, (R_WC, p_WC) in enumerate(cameras):
        sel = rows[rows // M == c] % M
        if len(sel) == 0:
            continue
        obs = tag_observables(R_WC, p_WC, K, width, height, R_WT[sel], p_WT[sel], marker_sides[sel], occluders,
                              params.max_incidence, params.max_range)
        keep = detected_by_model(obs, params, width, height)
        out[c] = [TagInView(int(tag_ids[sel[i]]), obs.R_CT[j], obs.p_CT[j].copy(), float(obs.distance[j]))
                  for j, i in enumerate(obs.index) if keep[j]]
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


_X_AXIS, _Y_AXIS = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross of two 3-vectors by np.cross's own products and differences, without its
    generic-shape set-up (a tenth of the call)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def noisy_detection(tag: TagInView, z: np.ndarray, params: GeometricParams, focal_px: float,
                    marker_side: float) -> TagDetection:
    """A detection of ``tag`` with Gaussian pose noise from 6 standard normals ``z``."""
    d = max(tag.distance, 1e-9)
    s_px = focal_px * marker_side / d
    los = tag.p_CT / d                               # line of sight, camera frame
    a = _X_AXIS if abs(los[0]) < 0.9 else _Y_AXIS
    e1 = _cross(los, a)
    e1 /= np.linalg.norm(e1)
    e2 = _cross(los, e1)
    lat = d * params.lateral_px / focal_px
    dep = d * params.depth_px / s_px
    p = tag.p_CT + lat * (z[0] * e1 + z[1] * e2) + dep * z[2] * los
    R = tag.R_CT @ small_rotation(params.rot_px / s_px * np.asarray(z[3:6]))
    return TagDetection(tag.id, pose7(R, p))


# ---- scene reading (QueryObject) --------------------------------------------------


@dataclass
class Occluders:
    """Convex occluders in world: (N, P, 3) plane normals, (N, P) offsets, bounding spheres, and
    the grey level of each one's diffuse colour (N,); the see-through volumes (Q, P', 3), (Q, P')
    with their alphas (Q,)."""

    normals: np.ndarray
    offsets: np.ndarray
    centres: np.ndarray
    radii: np.ndarray
    see_through_normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 1, 3)))
    see_through_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 1)))
    see_through_alpha: np.ndarray = field(default_factory=lambda: np.zeros(0))
    grey: np.ndarray | None = None    # None: all white

    def see_through(self, p_WC: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Per target, the product of (1 - alpha) over the see-through volumes between it and the camera."""
        p0 = np.broadcast_to(p_WC, targets.shape)
        t_max = _unit_clip(1.0 - RAY_STOP_SHORT / np.maximum(_norms(targets - p0), 1e-9))
        hits = segments_blocked(p0, targets, self.see_through_normals, self.see_through_offsets, t_max,
                                per_polytope=True)
        return np.prod(np.where(hits, 1.0 - self.see_through_alpha[None, :], 1.0), axis=1)

    def _near(self, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
        """Indices of the occluders whose bounding sphere some segment p0[s] -> p1[s] touches."""
        if len(self.radii) == 0 or len(p0) == 0:
            return np.zeros(0, dtype=int)
        # Cheapest first: spheres outside the segments' bounding box, then spheres off every segment.
        lo = np.minimum(p0.min(axis=0), p1.min(axis=0))
        hi = np.maximum(p0.max(axis=0), p1.max(axis=0))
        cand = np.nonzero(((self.centres >= lo - self.radii[:, None]) & (self.centres <= hi + self.radii[:, None]))
                          .all(axis=1))[0]
        if len(cand) == 0:
            return cand
        d = p1 - p0
        dd = np.maximum(np.einsum("sk,sk->s", d, d), 1e-18)
        w = self.centres[None, cand, :] - p0[:, None, :]                    # (S, N', 3)
        t = _unit_clip(np.einsum("snk,sk->sn", w, d) / dd[:, None])
        gap = _norms(w - t[:, :, None] * d[:, None, :])
        return cand[(gap <= self.radii[None, cand]).any(axis=0)]

    def blocked(self, p0: np.ndarray, p1: np.ndarray, t_max) -> np.ndarray:
        """Whether each segment p0[s] -> p1[s] (t in [0, t_max[s]]) passes through an occluder."""
        return self.hits(p0, p1, t_max)[0]

    def hiding_shade(self, p0: np.ndarray, p1: np.ndarray, t_max, axis: np.ndarray) -> np.ndarray:
        """Per segment, how bright the first occluder it enters renders (NaN where none does)."""
        return self.hits(p0, p1, t_max, axis)[1]

    def hits(self, p0: np.ndarray, p1: np.ndarray, t_max, axis: np.ndarray | None = None):
        """Per segment p0[s] -> p1[s] (t in [0, t_max[s]]): (whether it passes through an
        occluder, how bright the first one it enters renders -- NaN where none does).

        A bounding-sphere test picks the occluders near any segment first, so
        the exact (Cyrus-Beck) test runs on a few polytopes, not the fleet.
        RenderEngineVtk's headlight lights a face by the cosine between its
        normal and the reversed optical ``axis``, times its diffuse grey
        (``axis`` None: the shades are not computed).
        """
        S = len(p0)
        blocked, shade = np.zeros(S, dtype=bool), np.full(S, np.nan)
        near = self._near(p0, p1)
        if len(near) == 0:
            return blocked, shade
        normals = self.normals[near]
        hit, t_enter, plane = _clip_segments(p0, p1, normals, self.offsets[near], t_max)
        blocked = hit.any(axis=1)
        if axis is not None:
            first, normal = _first_hit(hit, t_enter, plane, normals)
            hit = first >= 0
            grey = np.ones(len(near)) if self.grey is None else self.grey[near]
            shade[hit] = grey[first[hit]] * np.maximum(-normal[hit] @ np.asarray(axis, dtype=float), 0.0)
        return blocked, shade


def grey_level(r: float, g: float, b: float) -> float:
    """The grey of a colour as cv2's RGB -> grey conversion computes it."""
    return 0.299 * r + 0.587 * g + 0.114 * b


def _stack_occluders(polys, see_through=(), planes: int | None = None, grey=None) -> Occluders:
    """Occluders from a list of (normals, offsets, centre, radius) in world, and (poly, alpha) see-through ones;
    ``grey`` is each one's diffuse grey level (None: white)."""
    N, B = pad_polytopes([(n, b) for n, b, _, _ in polys], planes=planes)
    centres = np.array([c for _, _, c, _ in polys], dtype=float).reshape(-1, 3)
    radii = np.array([r for _, _, _, r in polys], dtype=float)
    TN, TB = pad_polytopes([(n, b) for (n, b, _, _), _ in see_through])
    alpha = np.array([a for _, a in see_through], dtype=float)
    grey = None if grey is None else np.asarray(grey, dtype=float).reshape(len(polys))
    return Occluders(N, B, centres, radii, TN, TB, alpha, grey)


def _pose_polytope(X: RigidTransform, local):
    n, b, c, r = local
    R, t = X.rotation().matrix(), X.translation()
    nw, bw = transform_halfspaces(R, t, n, b)
    return nw, bw, R @ c + t, r


class SceneTags:
    """Tag quads and opaque occluders of a scene, read once from a QueryObject's inspector.

    Occluders are the *perception* geometry (what RenderEngineVtk draws) other
    than the tag quads, with diffuse alpha >= ``OPAQUE_ALPHA``, each as a
    convex half-space set (boxes exactly, meshes by their convex hull,
    cylinders and spheres by their bounding box).  Anchored geometry never
    moves, so its world poses and half-spaces are cached; moving geometry
    (robots, packages) is re-posed from the QueryObject at each call of ``poses``.
    """

    def __init__(self, query: QueryObject, sizes: dict[int, float]):
        from pydrake.geometry import Rgba
        insp = query.inspector()
        world = insp.world_frame_id()
        static_tags, dynamic_tags = [], []
        static_polys, static_grey, self._dynamic_polys, dyn_grey = [], [], [], []
        static_clear, self._dynamic_clear = [], []
        for gid in insp.GetAllGeometryIds(Role.kPerception):
            name = insp.GetName(gid)
            tag_id = tags.tag_id_of_geometry(name)
            anchored = insp.GetFrameId(gid) == world
            if tag_id is not None:
                if tag_id not in sizes:
                    continue
                entry = (tag_id, gid, tags.tag_marker_side(sizes[tag_id]))
                (static_tags if anchored else dynamic_tags).append(entry)
                continue
            props = insp.GetPerceptionProperties(gid)
            diffuse = props.GetPropertyOrDefault("phong", "diffuse", Rgba(1, 1, 1, 1))
            alpha = diffuse.a()
            local = self._local_polytope(insp, gid)
            if local is None or alpha <= 0.0:
                continue
            if alpha < OPAQUE_ALPHA:
                if anchored:
                    static_clear.append((_pose_polytope(query.GetPoseInWorld(gid), local), alpha))
                else:
                    self._dynamic_clear.append((gid, local, alpha))
                continue
            if anchored:
                static_polys.append(_pose_polytope(query.GetPoseInWorld(gid), local))
                static_grey.append(grey_level(diffuse.r(), diffuse.g(), diffuse.b()))
            else:
                self._dynamic_polys.append((gid, local))
                dyn_grey.append(grey_level(diffuse.r(), diffuse.g(), diffuse.b()))
        self._static_clear = static_clear
        # Everything padded to one plane count, so that an update only re-poses the
        # moving occluders (vectorised) and concatenates them to the cached static ones.
        P = max([len(l[1]) for _, l in self._dynamic_polys] + [len(p_[1]) for p_ in static_polys] + [1])
        self._static_occluders = _stack_occluders(static_polys, static_clear, planes=P, grey=static_grey)
        self._dyn_grey = np.array(dyn_grey, dtype=float)
        # Moving geometry is re-posed from its frame's pose (a robot's links, a package):
        # one GetPoseInWorld a frame, not a geometry.  Everything below is in its frame F.
        frames: dict = {}

        def frame_of(gid) -> int:
            return frames.setdefault(insp.GetFrameId(gid), len(frames))
        locals_ = [_pose_polytope(insp.GetPoseInFrame(gid), l) for gid, l in self._dynamic_polys]
        self._dyn_frame = np.array([frame_of(gid) for gid, _ in self._dynamic_polys], dtype=int)
        self._dyn_normals, self._dyn_offsets = pad_polytopes([(n, b) for n, b, _, _ in locals_], planes=P)
        self._dyn_centres = np.array([c for _, _, c, _ in locals_], dtype=float).reshape(-1, 3)
        self._dyn_radii = np.array([r for _, _, _, r in locals_], dtype=float)
        self._tag_frame = np.array([frame_of(gid) for _, gid, _ in dynamic_tags], dtype=int)
        X_FT = np.array([insp.GetPoseInFrame(gid).GetAsMatrix34() for _, gid, _ in dynamic_tags]).reshape(-1, 3, 4)
        self._R_FT, self._p_FT = X_FT[:, :, :3], X_FT[:, :, 3]
        self._frames = tuple(frames)
        # The tags' ids and sides, and the anchored ones' poses, never change.
        entries = static_tags + dynamic_tags
        self._ids = np.array([e[0] for e in entries], dtype=int)
        self._sides = np.array([e[2] for e in entries], dtype=float)
        self._ids.setflags(write=False)       # handed out by every call of poses
        self._sides.setflags(write=False)
        static_X = np.array([query.GetPoseInWorld(gid).GetAsMatrix34() for _, gid, _ in static_tags]).reshape(-1, 3, 4)
        self._static_R, self._static_p = static_X[:, :, :3], static_X[:, :, 3]

    @staticmethod
    def _local_polytope(insp, gid):
        """(normals, offsets, centre, radius) of a geometry in its own frame, or None."""
        from pydrake.geometry import Box, Convex, Mesh
        shape = insp.GetShape(gid)
        if isinstance(shape, Box):
            size = (shape.width(), shape.depth(), shape.height())
            return (*_halfspaces_box(size), np.zeros(3), 0.5 * float(np.linalg.norm(size)))
        if isinstance(shape, (Convex, Mesh)):
            hull = insp.GetConvexHull(gid)
            if hull is None:
                return None
            verts = np.array([hull.vertex(i) for i in range(hull.num_vertices())], dtype=float)
            centre = 0.5 * (verts.min(axis=0) + verts.max(axis=0))
            return (*_halfspaces_mesh(hull), centre, float(np.linalg.norm(verts - centre, axis=1).max()))
        # Other shapes (cylinders, spheres, capsules) by their bounding box in the geometry frame.
        if hasattr(shape, "radius") and hasattr(shape, "length"):
            r, L = shape.radius(), shape.length()
            size = (2 * r, 2 * r, L + (2 * r if type(shape).__name__ == "Capsule" else 0.0))
        elif hasattr(shape, "radius"):
            size = (2 * shape.radius(),) * 3
        else:
            return None
        return (*_halfspaces_box(size), np.zeros(3), 0.5 * float(np.linalg.norm(size)))

    @property
    def num_tags(self) -> int:
        return len(self._ids)

    def poses(self, query: QueryObject):
        """(ids (M,), R_WT (M,3,3), p_WT (M,3), marker sides (M,), Occluders)."""
        X_WF = np.array([query.GetPoseInWorld(f).GetAsMatrix34() for f in self._frames]).reshape(-1, 3, 4)
        R_WF, p_WF = np.ascontiguousarray(X_WF[:, :, :3]), np.ascontiguousarray(X_WF[:, :, 3])
        Rt, pt = R_WF[self._tag_frame], p_WF[self._tag_frame]
        R = np.concatenate([self._static_R, np.einsum("nij,njk->nik", Rt, self._R_FT)])
        p = np.concatenate([self._static_p, np.einsum("nij,nj->ni", Rt, self._p_FT) + pt])
        occluders = self._static_occluders
        if len(self._dyn_frame):
            Rd, td = R_WF[self._dyn_frame], p_WF[self._dyn_frame]
            nw = np.einsum("nij,npj->npi", Rd, self._dyn_normals)
            bw = self._dyn_offsets + np.einsum("npi,ni->np", nw, td)
            cw = np.einsum("nij,nj->ni", Rd, self._dyn_centres) + td
            occluders = Occluders(np.concatenate([occluders.normals, nw]), np.concatenate([occluders.offsets, bw]),
                                  np.concatenate([occluders.centres, cw]), np.concatenate([occluders.radii, self._dyn_radii]),
                                  occluders.see_through_normals, occluders.see_through_offsets,
                                  occluders.see_through_alpha, np.concatenate([occluders.grey, self._dyn_grey]))
        if self._dynamic_clear:
            clear = [(_pose_polytope(query.GetPoseInWorld(gid), local), a) for gid, local, a in self._dynamic_clear]
            moved = _stack_occluders([], self._static_clear + clear)
            occluders = dataclasses.replace(occluders, see_through_normals=moved.see_through_normals,
                                            see_through_offsets=moved.see_through_offsets,
                                            see_through_alpha=moved.see_through_alpha)
        return self._ids, R, p, self._sides, occluders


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
        self._dictionary_name = dictionary_name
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
        ids, R_WT, p_WT, sides, occluders = self.scene(query).poses(query)
        body_poses = self._body_poses.Eval(context)
        counters = context.get_discrete_state(self._counters).get_value().copy()
        w, h = self._info.width(), self._info.height()
        working = [(r, c) for r in self._robots for c in range(len(CAMERAS)) if not in_fault(self._faults[r][c], t)]
        poses = [(body_poses[m.body_index] @ m.X_BC).GetAsMatrix34()
                 for m in (self._mounts[r][c] for r, c in working)]
        views = dict(zip(working, tags_in_view_many([(X[:, :3], X[:, 3]) for X in poses], self._K, w, h,
                                                    ids, R_WT, p_WT, sides, occluders, self._params)))
        for k, r in enumerate(self._robots):
            out = []
            counter = int(counters[k])
            for c in range(len(CAMERAS)):
                if (r, c) not in views:
                    out.append(())
                    continue
                seen = views[(r, c)]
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
