"""The Perception codelet (paper 4.1.2): Sensory Memory -> the Percept.

It unifies the sensory codelets' outputs into one ``Percept`` and the eight
drive inputs the motivational codelets read.  What it derives:

* pose and velocity: the SLAM pose, and its rate over the last cycle;
* obstacles: laser points the factory map does not explain, clustered and
  tracked; humans are told from other obstacles by cluster size and motion;
* tags: camera detections moved into the world frame with the SLAM pose and
  the cameras' mounting, resolved through the map (locations, chargers,
  robots) and the GM's answers (``tag_info``); the rest are "unresolved" and
  the Communication codelet asks the GM about them;
* cargo: what each deck slot holds, from arm feedback tied to the arm
  command that caused it (and cleared when the slot reads empty);
* the GM's open requests, the grants and rejections of this robot's claims,
  the GM's accepted / rejected answers to this robot's messages (by key);
* inventory: package tags seen at locations, set against what the GM said
  of them: the paper's three discrepancies (missing, wrong, unexpected);
* exploration: the fraction of the open floor the lasers have not yet swept,
  and the age of the least recently visited region;
* performance: requests delivered and the mean time from claim to delivery.

The a-priori knowledge is ``FactoryMap``: the map, locations and chargers the
General Manager holds (paper 3), handed to the agent when it is built.

Ports: inputs camera, laser, socket, battery_level, slam, feedback (the
sensory MemoryObjects); outputs percept (MemoryObject of Percept) and the
drive inputs humans, obstacle, battery, transport_requests, messages,
inventory, exploration, performance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from troca_drake import robot_geometry as geo
from troca_drake.interfaces import ActionFeedback, SUCCEEDED, value_type, replace
from troca_drake.messages import Message
from troca_drake.mind import geometry as mg
from troca_drake.mind.codelet import Codelet
from troca_drake.mind.memories import (Discrepancy, Grant, OpenRequest, Percept, PerceivedObstacle,
                                       PerceivedTag, SelfStats)
from troca_drake.mind.memory import MemoryObject
from troca_drake.mind.motivation import (CommunicationInput, ConsistencyInput, CuriosityInput, DangerInput,
                                         EnergyInput, HumanCareInput, SelfCriticismInput,
                                         TransportationInput)
from troca_drake.mind.plans import SYSTEM1_PERIOD
from troca_drake.navigation import OccupancyGrid
from troca_drake.systems.camera import IMAGE_HEIGHT, IMAGE_WIDTH, camera_info, intrinsic_matrix
from troca_drake.systems.packages import PACKAGE_TAG_SIDE, front_tag_point
from troca_drake.systems.robot import wrap_angle
from troca_drake.systems.tags import tag_marker_side
from troca_drake.systems.world import location_tag_point, shelf_boxes

MAP_MARGIN = 0.15          # m, laser points this close to mapped structure are "explained"...
FAR_MARGIN = 0.30          # m, ... beyond FAR_RANGE, where a small heading error moves points more
FAR_RANGE = 2.5            # m
CLUSTER_GAP = 0.2          # m
MAX_OBSTACLE_RANGE = 5.0   # m, farther clusters are not tracked
ALIGN_STRIDE = 4           # every 4th beam fits the scan to the map (as well as all: 3 mm, 6 times cheaper)
COVERAGE_CELL = 0.5        # m, cells of the exploration coverage grid
COVERAGE_RANGE = 6.0       # m, a beam sweeps the floor up to this range
COVERAGE_EVERY = 5         # cycles between coverage updates (1 Hz at 5 Hz)
SWEEP_STRIDE = 4           # beams used by the coverage sweep
REGION = 3.0               # m, side of a visiting region
VISIT_RADIUS = 1.5         # m, the robot visits the regions within this distance
AT_LOCATION = 0.12         # m, a package tag this close to a location's grasp point stands there
# A location is "checked" when the cameras had it in close view in CHECK_VIEWS frames within
# CHECK_WINDOW: its own tag detected, and a package standing there would have shown its
# front tag within CHECK_RANGE, turned at most CHECK_INCIDENCE from the camera, inside the
# image (`_in_frame`), its marker CHECK_WIDTH_PX wide, in clear view past the shelf's boards
# and lips.  What the cameras did not see there is missing.
CHECK_RANGE = 3.5          # m
CHECK_WIDTH_PX = 14.0      # px, the package marker's narrow side (the cameras decode from 13: MIN_MARKER_SIDE_PX)
CHECK_INCIDENCE = math.radians(50.0)
CHECK_MARGIN_PX = 40.0     # px, the least room from the predicted centre to the image's edge
CHECK_EDGE_PX = 16.0       # px, the least room from the marker, turned any way, to the edge
CHECK_VIEWS = 3
BODY_MARGIN = 0.10         # m, a line of sight this near a person's or robot's outline is blocked
# A package tag stands at the location when it lies on the camera's line of sight to where the
# map puts one: within CHECK_MATCH across that line and CHECK_MATCH_DEPTH along it.  The
# detections' error is mostly along the line (6-9 cm each at 3-4 m, against a few mm
# across), and the next level's package is 0.25 m across it.  A package tag within twice
# those of the point, but not on it, makes the frame inconclusive: neither seen nor empty.
CHECK_MATCH = 0.08         # m, across the line of sight
CHECK_MATCH_DEPTH = 0.4    # m, along it
CHECK_WINDOW = 3.0         # s
RECENT = 24                # answers / rejections / sightings kept
TAG_FRESH = 0.5            # s, a tag seen this recently is "visible"
FRONTIERS = 6              # unswept cells offered to Exploration
PEER_TIMEOUT = 3.0         # s, a robot not heard from this long is forgotten
PEER_MATCH = 0.9           # m, a laser cluster this close to a robot's announced position is that robot


# ---- what the robot knows a priori ---------------------------------------------------


@dataclass(frozen=True, eq=False)
class FactoryMap:
    """The General Manager's map (paper 3): the floor grid, the locations, chargers and tags it knows."""

    robot: str
    grid: OccupancyGrid                                  # static structure (not inflated)
    locations: dict = field(default_factory=dict)        # name -> scenario.Location
    chargers: tuple = ()                                 # (name, tag, (x, y, yaw))
    tag_kinds: dict = field(default_factory=dict)        # tag -> (kind, name)
    open_mask: np.ndarray = None                         # bool, free coverage cells of the floor
    open_regions: np.ndarray = None                      # bool, visiting regions with open floor
    open_cells: int = 0
    slots: int = geo.DEFAULT_SLOTS
    structure: dict = field(default_factory=dict)        # shelf name -> its boxes (world.shelf_boxes)

    @staticmethod
    def from_scenario(scenario, robot: str, grid: OccupancyGrid) -> "FactoryMap":
        from troca_drake.scenario import charger_docks, locations
        locs = {loc.name: loc for loc in locations(scenario)}
        kinds = {loc.tag: (loc.kind, loc.name) for loc in locs.values()}
        chargers = tuple(charger_docks(scenario))
        kinds.update({tag: ("charger", name) for name, tag, _ in chargers})
        kinds.update({r.tag: ("robot", r.name) for r in scenario.robots})
        slots = next(r.slots for r in scenario.robots if r.name == robot)
        mask = _open_mask(grid)
        mask.flags.writeable = False
        structure = {shelf.name: tuple((centre, size) for _, centre, size in shelf_boxes(shelf))
                     for shelf in scenario.warehouse.shelves}
        return FactoryMap(robot, grid, locs, chargers, kinds, mask, _open_regions(grid, mask), int(mask.sum()),
                          slots, structure)


def _coverage_shape(grid: OccupancyGrid) -> tuple[int, int]:
    sx, sy = grid.shape[1] * grid.resolution, grid.shape[0] * grid.resolution
    return (int(math.ceil(sy / COVERAGE_CELL)), int(math.ceil(sx / COVERAGE_CELL)))


_CENTRES: dict[int, tuple[OccupancyGrid, np.ndarray]] = {}


def _coverage_centres(grid: OccupancyGrid) -> np.ndarray:
    """The coverage cells' centres (rows * cols, 2), row by row; kept per grid (read-only)."""
    def build():
        rows, cols = _coverage_shape(grid)
        jj, ii = np.meshgrid(np.arange(cols), np.arange(rows))
        centres = np.stack([grid.origin_xy[0] + (jj.ravel() + 0.5) * COVERAGE_CELL,
                            grid.origin_xy[1] + (ii.ravel() + 0.5) * COVERAGE_CELL], axis=1)
        centres.setflags(write=False)
        return centres
    return mg.kept_for(_CENTRES, grid, id(grid), build)


def _open_mask(grid: OccupancyGrid) -> np.ndarray:
    return ~grid.occupied_at(_coverage_centres(grid)).reshape(_coverage_shape(grid))


# ---- the codelet's own memory ---------------------------------------------------------


@value_type(eq=False)
class PerceptionMemory:
    cycle: int = 0
    last_seq: int = 0
    last_time: float = -1.0
    last_pose: tuple = ()
    obstacles: tuple = ()                 # geometry.TrackedObstacle
    map_correction: tuple | None = None   # the scan-to-map fit of the last cycle that had one
    known_tags: tuple = ()                # PerceivedTag by id
    tag_info: tuple = ()                  # (tag, kind, name, location) from the GM
    queried: tuple = ()                   # unresolved tags already listed once
    cargo: tuple = ()
    applied_arm: int = 0                  # the last arm request id whose success was applied
    open_requests: tuple = ()
    open_count: int = 0
    grants: tuple = ()
    grant_times: tuple = ()               # (request_id, granted at)
    rejected: tuple = ()
    acked: tuple = ()
    attended: int = 0
    attend_total: float = 0.0
    attend_min: float = math.inf
    attend_max: float = 0.0
    distance: float = 0.0
    energy_used: float = 0.0
    last_battery: float = -1.0
    identified: tuple = (0, 0.0, math.inf, 0.0)   # tags first identified: count, sum, min, max of distance
    coverage: np.ndarray = None           # bool, swept cells of the coverage grid
    visits: np.ndarray = None             # float, last visit time per region (-inf never)
    sightings: tuple = ()                 # (location, tag, time) recent, unreported
    checked: tuple = ()                   # (location, time) recent, the latest check of each
    views: tuple = ()                     # (location, time) close views within CHECK_WINDOW
    camera_stamp: float = -1.0            # stamp of the last camera frame counted
    reported: tuple = ()                  # keys of inventory reports already accepted
    frontiers: tuple = ()                 # as of the last coverage update
    peers: tuple = ()                     # traffic.PeerIntent by name
    operator_messages: tuple = ()         # (ref, user, text) received, newest last
    help_answers: tuple = ()              # (request_id, situation, choice), newest last


def initial_memory(fmap: FactoryMap) -> PerceptionMemory:
    rows, cols = _coverage_shape(fmap.grid)
    regions = _region_shape(fmap.grid)
    return PerceptionMemory(cargo=(0,) * fmap.slots, coverage=np.zeros((rows, cols), bool),
                            visits=np.full(regions, -np.inf))


def _open_regions(grid: OccupancyGrid, open_mask: np.ndarray) -> np.ndarray:
    """Regions holding at least a quarter of their area in open coverage cells."""
    vr, vc = _region_shape(grid)
    rows, cols = open_mask.shape
    ii = np.minimum((np.arange(rows) * vr) // rows, vr - 1)
    jj = np.minimum((np.arange(cols) * vc) // cols, vc - 1)
    count = np.zeros((vr, vc))
    total = np.zeros((vr, vc))
    np.add.at(count, (ii[:, None], jj[None, :]), open_mask)
    np.add.at(total, (ii[:, None], jj[None, :]), 1.0)
    out = count >= 0.25 * total
    out.flags.writeable = False
    return out


def _region_shape(grid: OccupancyGrid) -> tuple[int, int]:
    sx, sy = grid.shape[1] * grid.resolution, grid.shape[0] * grid.resolution
    return (max(1, int(round(sy / REGION))), max(1, int(round(sx / REGION))))


# ---- the pieces ---------------------------------------------------------------------------


def _camera_rotation(side: int) -> np.ndarray:
    """R_BC of camera `side` (0 left, 1 right): its yaw, tilted down, in Drake's camera convention."""
    yaw = (geo.CAMERA_LEFT, geo.CAMERA_RIGHT)[side][3]
    c, s = math.cos(yaw), math.sin(yaw)
    ct, st = math.cos(geo.CAMERA_TILT), math.sin(geo.CAMERA_TILT)
    forward = np.array([c * ct, s * ct, -st])       # the optical axis (camera +z)
    right = np.array([s, -c, 0.0])                  # camera +x: image right
    down = np.cross(forward, right)                 # camera +y: image down
    return np.stack([right, down, forward], axis=1)


CAMERA_R_BC = (_camera_rotation(0), _camera_rotation(1))
CAMERA_P_BC = tuple(np.array(m[:3]) for m in (geo.CAMERA_LEFT, geo.CAMERA_RIGHT))


def _quat_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def tag_in_base(side: int, pose7) -> tuple[np.ndarray, np.ndarray]:
    """(position, rotation) in the base frame of a tag the camera `side` saw at `pose7` (camera frame)."""
    R, p = CAMERA_R_BC[side], CAMERA_P_BC[side]
    return R @ np.asarray(pose7[:3], float) + p, R @ _quat_matrix(pose7[3:])


def package_grasp_in_base(p_BT: np.ndarray, R_BT: np.ndarray) -> tuple[np.ndarray, float]:
    """A package's grasp point (top-face centre) and yaw from one of its tags, base frame.

    The top tag's normal points up and sits at the grasp point; the front tag's
    normal is the package's +x, half a package in front of and below the grasp point.
    """
    normal = R_BT[:, 2]
    if normal[2] > 0.7:
        x_axis = R_BT[:, 0]
        return p_BT.copy(), math.atan2(x_axis[1], x_axis[0])
    n = np.array([normal[0], normal[1], 0.0])
    n /= max(np.linalg.norm(n), 1e-9)
    w, _, h = geo.PACKAGE_SIZE
    return p_BT - n * (w / 2) + np.array([0.0, 0.0, h / 2]), math.atan2(n[1], n[0])


_K = intrinsic_matrix(camera_info())
_IMAGE = (IMAGE_WIDTH, IMAGE_HEIGHT)
_MARKER = tag_marker_side(PACKAGE_TAG_SIDE)


def locations_viewed(camera, pose, fmap: FactoryMap, bodies: tuple = ()) -> tuple[tuple[str, int], ...]:
    """(location, package tag or 0) for each location this camera frame had in close view
    (see CHECK_RANGE), with the package tag seen standing there, 0 for none.  `bodies`
    are the people and robots about, (x, y, radius) in the world frame: one standing in
    a line of sight keeps the slot from counting as checked.

    Where a package there would show its tags comes from the map (the location's
    tag, a package's front tag and its top tag stand at known offsets), placed
    relative to the location tag as detected in the same frame, so a SLAM pose
    error moves neither the prediction nor the match; the robot's heading turns
    the offsets into the camera frame."""
    if camera is None:
        return ()
    c, s = math.cos(pose[2]), math.sin(pose[2])
    R_WB = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = {}
    for side, dets in enumerate((camera.left, camera.right)):
        R_CW = (R_WB @ CAMERA_R_BC[side]).T
        # The camera in the SLAM frame the bodies were sensed in.
        cam = (pose[0] + c * CAMERA_P_BC[side][0] - s * CAMERA_P_BC[side][1],
               pose[1] + s * CAMERA_P_BC[side][0] + c * CAMERA_P_BC[side][1])
        packages = [d for d in dets if d.id not in fmap.tag_kinds]     # the map's tags are all known
        for d in dets:
            kind, name = fmap.tag_kinds.get(d.id, ("", ""))
            loc = fmap.locations.get(name) if kind in ("spot", "shelf_slot") else None
            if loc is None:
                continue
            tx, ty, tz, _ = location_tag_point(loc)
            p_CL = np.asarray(d.pose[:3], float)
            px, py, pz, yaw = front_tag_point(loc.grasp)
            p_CP = p_CL + R_CW @ np.array([px - tx, py - ty, pz - tz])
            p_CG = p_CL + R_CW @ np.array([loc.grasp[0] - tx, loc.grasp[1] - ty, loc.grasp[2] - tz])
            near = [(q.id, min(_sight_offset(q.pose, p_CP), _sight_offset(q.pose, p_CG))) for q in packages]
            here = [tag for tag, off in near if off <= 1.0]
            if here:
                out[name] = min(here)
                continue
            if any(off <= 2.0 for _, off in near):
                continue
            if loc.kind != "shelf_slot":
                # Only the warehouse's slots are checked empty: spot tables stand inside the
                # cells' see-through volumes, whose dimming this does not model (a package
                # just brought onto b_out was reported missing), and the cells' own flow of
                # arrivals and departures moves their packages.
                continue
            dist = float(np.linalg.norm(p_CP))
            if p_CP[2] < 0.3 or dist > CHECK_RANGE:
                continue
            facing = R_CW @ np.array([math.cos(yaw), math.sin(yaw), 0.0])
            cos_incidence = float(-facing @ p_CP) / dist
            if cos_incidence < math.cos(CHECK_INCIDENCE) or \
                    _K[0, 0] * _MARKER / dist * cos_incidence < CHECK_WIDTH_PX:
                continue
            if not _in_frame(p_CP):
                continue
            # The tag and its white border in clear view of the camera past the shelf's boards
            # and lips (the lip of the level above hides it from close by).
            p_WC = np.array([tx, ty, tz]) - R_CW.T @ p_CL
            if _structure_hides(p_WC, (px, py, pz, yaw), fmap.structure.get(loc.owner, ())):
                continue
            # Past the people and robots about: the tag where the detection puts it from the camera.
            if _bodies_hide(cam, (cam[0] + px - p_WC[0], cam[1] + py - p_WC[1]), bodies):
                continue
            out.setdefault(name, 0)
    return tuple(sorted(out.items()))


def _in_frame(p_C: np.ndarray) -> bool:
    """Would a package marker centred at p_C (camera frame) lie wholly inside the image, with
    room for the prediction's error?  The cameras read a marker only with all its corners in
    the image.  Close by, the marker's half-diagonal outgrows CHECK_MARGIN_PX (45 px at 0.64 m):
    seed 11, 1452.6 s, troca_1 counted shelf_s1.L1S0 empty with its package's centre 43-48 px
    from the edge and the marker's corner off it, and filed the package it had just placed as
    missing."""
    u, v, _ = _K @ (p_C / p_C[2])
    reach = max(CHECK_MARGIN_PX, _K[0, 0] * _MARKER / math.sqrt(2.0) / p_C[2] + CHECK_EDGE_PX)
    return min(u, v, _IMAGE[0] - u, _IMAGE[1] - v) >= reach


def _sight_offset(q_pose, p_C: np.ndarray) -> float:
    """How far the detected point q lies from p_C, in units of the match tolerances: across
    the camera's line of sight to p_C over CHECK_MATCH, along it over CHECK_MATCH_DEPTH."""
    q = np.asarray(q_pose[:3], float)
    ray = p_C / np.linalg.norm(p_C)
    along = float(q @ ray) - float(np.linalg.norm(p_C))
    across = float(np.linalg.norm(q - (q @ ray) * ray))
    return max(across / CHECK_MATCH, abs(along) / CHECK_MATCH_DEPTH)


_TAG_SAMPLES = np.array([(u, v) for u in (-1.0, 0.0, 1.0) for v in (-1.0, 0.0, 1.0)])


def _structure_hides(p_WC: np.ndarray, tag, boxes) -> bool:
    """Does a box of `boxes` cross a line of sight from the camera at p_WC to the centre,
    corners or edge midpoints of the black marker of the upright tag at (x, y, z, facing
    yaw)?  The marker's, as the cameras' own occlusion test (systems/camera.py): a lip
    that hides only the white border above it does not keep the tag from being read."""
    if not boxes:
        return False
    x, y, z, yaw = tag
    half = _MARKER / 2
    across = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    points = np.array([x, y, z]) + half * (_TAG_SAMPLES[:, :1] * across + _TAG_SAMPLES[:, 1:] * (0.0, 0.0, 1.0))
    # Stop 5 mm short: the tag stands proud of the package face, and the lip of its own
    # level is just below it.
    ends = points + 0.005 * (p_WC - points) / np.linalg.norm(p_WC - points, axis=1, keepdims=True)
    starts = np.broadcast_to(p_WC, ends.shape)
    return bool(mg.segments_hit_boxes(starts, ends, [c for c, _ in boxes], [z for _, z in boxes]).any())


def _bodies_hide(cam, target, bodies, margin: float = BODY_MARGIN) -> bool:
    """Does a body (x, y, radius) stand across the floor-plan line of sight from `cam` to
    `target`, short of the target?  People and robots are taller than the shelves' slots:
    seed 19, 778 s, a package on its slot behind a passing robot was reported missing."""
    dx, dy = target[0] - cam[0], target[1] - cam[1]
    length = math.hypot(dx, dy)
    if length < 1e-9:
        return False
    for x, y, r in bodies:
        along = ((x - cam[0]) * dx + (y - cam[1]) * dy) / length
        if 0.0 < along < length - 0.05 and abs((y - cam[1]) * dx - (x - cam[0]) * dy) / length < r + margin:
            return True
    return False


def _own_packages(mem: PerceptionMemory, cargo: tuple) -> set[int]:
    """Tags on board or granted to this robot: its own errand, not inventory."""
    return set(cargo) | {g.tag for g in mem.grants}


def _look(mem: PerceptionMemory, camera, pose, fmap: FactoryMap, t: float, tracked: tuple = (),
          peers: tuple = ()) -> PerceptionMemory:
    """A new camera frame's close views: a package seen standing at a location is a sighting
    there; a location in close view without one CHECK_VIEWS times is checked (empty) now."""
    if camera is None or camera.stamp == mem.camera_stamp:
        return mem
    # What may stand in a camera's way: the laser's people, robots and things (not the big
    # clusters: structure), and the robots that say where they are.
    bodies = tuple((o.x, o.y, o.radius) for o in tracked if o.radius <= mg.ROBOT_MAX_RADIUS) + \
        tuple((q.x, q.y, geo.FOOTPRINT_RADIUS) for q in peers)
    viewed = locations_viewed(camera, pose, fmap, bodies)
    mine = _own_packages(mem, mem.cargo)
    sightings = mem.sightings
    for name, tag in viewed:
        if tag and tag not in mine:
            sightings = tuple(x for x in sightings if x[1] != tag) + ((name, tag, t),)
    empty = tuple(name for name, tag in viewed if not tag)
    views = tuple(v for v in mem.views if t - v[1] <= CHECK_WINDOW) + tuple((name, t) for name in empty)
    checked = mem.checked
    for name in empty:
        if sum(1 for v in views if v[0] == name) >= CHECK_VIEWS:
            checked = tuple(x for x in checked if x[0] != name) + ((name, t),)
    return replace(mem, views=views, checked=checked, sightings=sightings[-RECENT:], camera_stamp=camera.stamp)


def _base_to_world(pose, p_B: np.ndarray, yaw_B: float = 0.0) -> tuple[float, float, float, float]:
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    return (x + c * p_B[0] - s * p_B[1], y + s * p_B[0] + c * p_B[1], float(p_B[2]), wrap_angle(th + yaw_B))


def perceive_tags(camera, pose, t: float, fmap: FactoryMap, tag_info: tuple,
                  known: tuple[PerceivedTag, ...]) -> tuple[tuple[PerceivedTag, ...], tuple[PerceivedTag, ...]]:
    """(tags seen now, every tag seen so far with its latest estimate), world frame."""
    info = {tag: (kind, name) for tag, kind, name, _ in tag_info}
    seen = {}
    for side, dets in enumerate((camera.left, camera.right) if camera is not None else ()):
        for d in dets:
            p_BT, R_BT = tag_in_base(side, d.pose)
            distance = float(np.linalg.norm(d.pose[:3]))
            kind, name = fmap.tag_kinds.get(d.id) or info.get(d.id) or ("unknown", "")
            if kind in ("package", "unknown"):   # the map's tags are all known: the rest are packages
                p_B, yaw_B = package_grasp_in_base(p_BT, R_BT)
            else:
                p_B, yaw_B = p_BT, math.atan2(R_BT[1, 2], R_BT[0, 2])
            x, y, z, yaw = _base_to_world(pose, p_B, yaw_B)
            tag = PerceivedTag(d.id, x, y, z, yaw, t, distance, kind, name)
            if d.id not in seen or distance < seen[d.id].distance:
                seen[d.id] = tag
    visible = tuple(seen[k] for k in sorted(seen))
    merged = {t_.id: t_ for t_ in known}
    for tag in visible:
        merged[tag.id] = tag
    # A tag resolved later (tag_info) gets its kind on the stored estimate too.
    for k, tag in merged.items():
        if tag.kind == "unknown" and k in info:
            merged[k] = replace(tag, kind=info[k][0], name=info[k][1])
    return visible, tuple(merged[k] for k in sorted(merged))


def perceive_obstacles(laser, pose, previous: tuple, dt: float, fmap: FactoryMap, correction=None):
    """(tracked obstacles, points of them in the world frame, the scan-to-map correction or
    None) from the laser points; `correction` is the last cycle's, to start the fit from."""
    if laser is None or laser.points is None or len(laser.points) == 0:
        return (), np.zeros((0, 2)), correction
    pts_w = mg.to_world(laser.points, pose)
    r = np.hypot(pts_w[:, 0] - pose[0], pts_w[:, 1] - pose[1])
    near = r <= FAR_RANGE
    far = ~near & (r <= MAX_OBSTACLE_RANGE)

    free = mg.unexplained_near_far(pts_w, fmap.grid, near, MAP_MARGIN, far, FAR_MARGIN)
    if free.any() and _fit_can_explain(pts_w, free, near, far, fmap.grid):
        # Judged against the map with the scan laid onto it: the SLAM pose may be a few cm off,
        # and structure seen beside itself is no obstacle.  The points keep the SLAM frame,
        # the robot's own, so the obstacles' distances to it stay as sensed.
        correction = mg.align_to_map(pts_w[::ALIGN_STRIDE], pose[:2], fmap.grid, correction or (0.0, 0.0, 0.0))
        if correction is not None:
            # Only the points still unexplained can change: the test is point by point.
            idx = np.flatnonzero(free)
            free[idx] = mg.unexplained_near_far(mg.move_points(pts_w[idx], pose[:2], correction), fmap.grid,
                                                near[idx], MAP_MARGIN, far[idx], FAR_MARGIN)
    clusters = mg.cluster_points(pts_w[free], CLUSTER_GAP)
    tracked = mg.track(previous, clusters, dt if dt > 0 else SYSTEM1_PERIOD)
    return tracked, pts_w[free], correction


def _fit_can_explain(pts_w: np.ndarray, free: np.ndarray, near: np.ndarray, far: np.ndarray,
                     grid: OccupancyGrid) -> bool:
    """Could some scan-to-map correction explain one of the `free` points?

    The fit's correction moves a point at range r by at most ALIGN_MAX_SHIFT + 2 r sin(ALIGN_MAX_TURN / 2),
    and its cell's centre by a cell's diagonal more.  A point still unexplained with its
    margin grown by that much stays unexplained after any correction: when every free point
    is such a one (people and robots in open floor), the fit would change nothing, and its
    cost (a third of this codelet's) is saved.  The last correction is kept as the next start."""
    idx = np.flatnonzero(free)
    slack = grid.resolution * math.sqrt(2.0)
    def reach(r):
        return mg.ALIGN_MAX_SHIFT + 2.0 * r * math.sin(mg.ALIGN_MAX_TURN / 2) + slack
    return not mg.unexplained_near_far(pts_w[idx], grid, near[idx], MAP_MARGIN + reach(FAR_RANGE),
                                       far[idx], FAR_MARGIN + reach(MAX_OBSTACLE_RANGE)).all()


def nearest_edge(points: np.ndarray, centre, radius: float, pose) -> float:
    """Distance from the robot's outline to the nearest laser point of the obstacle at `centre`.

    The scanners see only a body's near side, so the cluster's centroid lies in
    front of its centre: the nearest point measures the body's edge directly.
    Measured from the footprint, not the base centre, as a protective field is:
    a person beside the robot is as close as one ahead at the same gap."""
    if len(points) == 0:
        return math.inf
    mine = np.hypot(points[:, 0] - centre[0], points[:, 1] - centre[1]) <= radius + 0.05
    if not mine.any():
        return math.inf
    return float(np.min(geo.outline_distance(points[mine], pose)))


def _apply_messages(memory: PerceptionMemory, socket, sent: dict, t: float) -> PerceptionMemory:
    """Fold the new messages (by seq) into the memory: requests, grants, answers, tag info."""
    if socket is None:
        return memory
    m_ = memory
    for seq, m in socket.messages:
        if seq <= m_.last_seq:
            continue
        m_ = replace(m_, last_seq=seq)
        m_ = _apply_message(m_, m, sent, t)
    return m_


def _apply_message(mem: PerceptionMemory, m: Message, sent: dict, t: float) -> PerceptionMemory:
    k = m.kind
    if k == "requests":
        reqs = tuple(OpenRequest(int(r[0]), int(r[1]), str(r[2]), str(r[3]), float(r[4]))
                     for r in m.get("requests", ()))
        return replace(mem, open_requests=reqs, open_count=int(m.get("open_count", len(reqs))))
    if k == "claim_granted":
        g = Grant(int(m.get("request_id")), int(m.get("tag")), m.get("pickup"), m.get("destination"))
        grants = tuple(x for x in mem.grants if x.request_id != g.request_id) + (g,)
        times = tuple(x for x in mem.grant_times if x[0] != g.request_id) + ((g.request_id, t),)
        info = tuple(x for x in mem.tag_info if x[0] != g.tag) + ((g.tag, "package", str(g.tag), g.pickup),)
        return replace(mem, grants=grants, grant_times=times, tag_info=info)
    if k == "claim_rejected":
        return replace(mem, rejected=(mem.rejected + ((int(m.get("request_id")), str(m.get("reason"))),))[-RECENT:])
    if k in ("accepted", "rejected"):
        key = sent.get(int(m.get("ref_msg_id", -1)))
        if key is None:
            return mem
        answer = (key, k, str(m.get("reason", "")))
        mem = replace(mem, acked=(mem.acked + (answer,))[-RECENT:])
        kind, _, rest = key.partition(".")
        rid = int(rest.split(".")[0]) if rest.split(".")[0].isdigit() else 0
        grant = next((g for g in mem.grants if g.request_id == rid), None)
        if k == "accepted" and grant is not None and kind in ("picked", "delivered"):
            # The GM now has the package on board / at its destination: so does our expectation.
            where = grant.destination if kind == "delivered" else ""
            mem = replace(mem, tag_info=tuple(x for x in mem.tag_info if x[0] != grant.tag)
                          + ((grant.tag, "package", str(grant.tag), where),))
        if k == "accepted" and kind in ("delivered", "failed"):
            grants = tuple(g for g in mem.grants if g.request_id != rid)
            if kind == "delivered":
                since = dict(mem.grant_times).get(rid)
                if since is not None:
                    took = t - since
                    mem = replace(mem, attended=mem.attended + 1, attend_total=mem.attend_total + took,
                                  attend_min=min(mem.attend_min, took), attend_max=max(mem.attend_max, took))
            mem = replace(mem, grants=grants, grant_times=tuple(x for x in mem.grant_times if x[0] != rid))
        if kind == "inventory":
            mem = replace(mem, reported=(mem.reported + (key,))[-RECENT:])
        return mem
    if k == "operator_message":
        entry = (int(m.get("ref", 0)), str(m.get("user", "")), str(m.get("text", "")))
        return replace(mem, operator_messages=(mem.operator_messages + (entry,))[-RECENT:])
    if k == "help_answer":
        entry = (int(m.get("request_id", 0)), str(m.get("situation", "")), str(m.get("choice", "")))
        return replace(mem, help_answers=(mem.help_answers + (entry,))[-RECENT:])
    if k == "tag_info" and m.get("known"):
        tag = int(m.get("tag"))
        info = tuple(x for x in mem.tag_info if x[0] != tag) + \
            ((tag, str(m.get("object_kind")), str(m.get("name")), str(m.get("location"))),)
        return replace(mem, tag_info=info)
    return mem


def _apply_feedback(mem: PerceptionMemory, feedback) -> PerceptionMemory:
    """Cargo from the arm's success tied to the command that caused it; empty slots clear."""
    if feedback is None:
        return mem
    cargo = list(mem.cargo)
    arm = feedback.arm
    applied = mem.applied_arm
    if arm.status == SUCCEEDED and arm.request_id and arm.request_id != mem.applied_arm:
        for issued in feedback.arm_issued:
            if issued.request_id == arm.request_id and 0 <= issued.slot < len(cargo):
                cargo[issued.slot] = issued.tag if issued.action == "pick" else 0
        applied = arm.request_id
    for i, occupied in enumerate(feedback.slots[:len(cargo)]):
        if not occupied and cargo[i] and not (arm.status == "running"):
            cargo[i] = 0       # the slot reads empty: whatever we thought was there is gone
    return replace(mem, cargo=tuple(cargo), applied_arm=applied)


# Where along a beam, as fractions of its swept length, the coverage cells are marked.
_SWEEP_FRACTIONS = np.linspace(0.0, 1.0, int(COVERAGE_RANGE / (COVERAGE_CELL / 2)) + 1)
_SWEEP_FRACTIONS.setflags(write=False)


def _sweep(mem: PerceptionMemory, laser, pose, fmap: FactoryMap, t: float) -> PerceptionMemory:
    """Mark the coverage cells the beams crossed, and the regions visited."""
    coverage, visits = mem.coverage.copy(), mem.visits.copy()
    rows, cols = coverage.shape
    if laser is not None and laser.points is not None and len(laser.points):
        # Every 4th beam (2 degrees apart) sweeps the 0.5 m cells as well out to COVERAGE_RANGE.
        pts = mg.to_world(laser.points[::SWEEP_STRIDE], pose)
        d = pts - np.array(pose[:2])
        r = np.hypot(d[:, 0], d[:, 1])
        scale = np.minimum(1.0, COVERAGE_RANGE / np.maximum(r, 1e-9))
        samples = np.array(pose[:2]) + (d * scale[:, None])[:, None, :] * _SWEEP_FRACTIONS[None, :, None]
        ij = np.floor((samples.reshape(-1, 2) - np.array(fmap.grid.origin_xy)) / COVERAGE_CELL).astype(int)
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < cols) & (ij[:, 1] >= 0) & (ij[:, 1] < rows)
        coverage[ij[ok, 1], ij[ok, 0]] = True
    vr, vc = visits.shape
    cy = (np.arange(vr) + 0.5) * (rows * COVERAGE_CELL / vr) + fmap.grid.origin_xy[1]
    cx = (np.arange(vc) + 0.5) * (cols * COVERAGE_CELL / vc) + fmap.grid.origin_xy[0]
    half = REGION / 2 + VISIT_RADIUS
    near = (np.abs(cy[:, None] - pose[1]) <= half) & (np.abs(cx[None, :] - pose[0]) <= half)
    visits[near] = t
    coverage.flags.writeable = False
    visits.flags.writeable = False
    return replace(mem, coverage=coverage, visits=visits)


# The open cells swept, by coverage array: a new array is made only when the sweep runs
# (every COVERAGE_EVERY cycles), and the count is asked every cycle.
# Coverage arrays are read-only once swept into (`_sweep`), so the count stays right.
_SEEN: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, int]] = {}


def _open_cells_seen(coverage: np.ndarray, open_mask: np.ndarray) -> int:
    key = (id(coverage), id(open_mask))
    hit = _SEEN.get(key)
    if hit is not None and hit[0] is coverage and hit[1] is open_mask and not coverage.flags.writeable:
        return hit[2]
    seen = int((coverage & open_mask).sum())
    if len(_SEEN) >= 8:
        _SEEN.pop(next(iter(_SEEN)))
    _SEEN[key] = (coverage, open_mask, seen)
    return seen


def _exploration(mem: PerceptionMemory, fmap: FactoryMap, t: float):
    seen = _open_cells_seen(mem.coverage, fmap.open_mask)
    unknown = 1.0 - seen / max(1, fmap.open_cells)
    visits = np.where(fmap.open_regions, mem.visits, np.inf)   # only regions with open floor
    k = int(np.argmin(visits))        # the first among the oldest (ties by index)
    i, j = divmod(k, visits.shape[1])
    rows, cols = mem.coverage.shape
    centre = (fmap.grid.origin_xy[0] + (j + 0.5) * cols * COVERAGE_CELL / visits.shape[1],
              fmap.grid.origin_xy[1] + (i + 0.5) * rows * COVERAGE_CELL / visits.shape[0])
    age = t - float(visits[i, j]) if math.isfinite(visits[i, j]) else t
    return unknown, age, centre


def frontiers(mem: PerceptionMemory, fmap: FactoryMap, pose, count: int = FRONTIERS) -> tuple:
    """Centres of the nearest open coverage cells not yet swept (ties by cell index)."""
    unseen = (fmap.open_mask & ~mem.coverage).ravel()
    if not unseen.any():
        return ()
    centres = _coverage_centres(fmap.grid)[unseen]
    d = np.hypot(centres[:, 0] - pose[0], centres[:, 1] - pose[1])
    order = np.lexsort((np.arange(len(d)), d))[:count]
    return tuple((round(float(centres[k, 0]), 3), round(float(centres[k, 1]), 3)) for k in order)


def _inventory(mem: PerceptionMemory, visible: tuple[PerceivedTag, ...], cargo: tuple, fmap: FactoryMap,
               t: float) -> tuple[PerceptionMemory, tuple[Discrepancy, ...]]:
    """Sightings of packages at locations, checked locations, and the three discrepancies.

    Packages on board or granted to this robot are its own errand, not inventory."""
    sightings = [s for s in mem.sightings if t - s[2] <= 60.0]
    # The GM takes a location checked and its package not seen as missing: a check needs a
    # close view (_look), and a pick that finds nothing reports it too (ProvideTransportation).
    checked = [c for c in mem.checked if t - c[1] <= 60.0]
    mine = _own_packages(mem, cargo)
    for tag in visible:
        if tag.kind in ("package", "unknown") and tag.id not in mine:
            # Every tag that is not the map's is a package's (one the GM may not have told us of).
            loc = _nearest_location(fmap, tag)
            if loc is not None:
                sightings = [s for s in sightings if s[1] != tag.id] + [(loc, tag.id, t)]
    expected = {}
    for tag, kind, _, location in mem.tag_info:
        if kind == "package" and location in fmap.locations and tag not in cargo:
            expected[location] = tag
    found = []
    for loc, tag, when in sightings:
        gm_loc = next((x[3] for x in mem.tag_info if x[0] == tag), None)
        if gm_loc is None or gm_loc == loc or gm_loc not in fmap.locations:
            # Registered on board a robot: it is in transit, and one just placed is seen before
            # its "delivered" has reached the GM (or our copy of the registry).
            continue
        want = expected.get(loc, 0)
        found.append(Discrepancy("wrong" if want else "unexpected", loc, want, tag, when))
    for loc, when in checked:
        want = expected.get(loc)
        # Checked just now (in view a while, see CHECK_VIEWS) and its package not seen there meanwhile.
        if want and when == t and not any(s[0] == loc and s[1] == want and when - s[2] <= CHECK_WINDOW
                                          for s in sightings):
            found.append(Discrepancy("missing", loc, want, 0, when))
    found.sort(key=lambda d: (d.location, d.kind, d.seen))
    return replace(mem, sightings=tuple(sightings)[-RECENT:], checked=tuple(checked)[-RECENT:]), tuple(found)


def _nearest_location(fmap: FactoryMap, tag: PerceivedTag) -> str | None:
    best, best_d = None, AT_LOCATION
    for name, loc in fmap.locations.items():
        gx, gy, gz, _ = loc.grasp
        d = math.sqrt((gx - tag.x) ** 2 + (gy - tag.y) ** 2 + (gz - tag.z) ** 2)
        if d < best_d:
            best, best_d = name, d
    return best


def reply_key(ref: int) -> str:
    """The message key of this robot's answer to operator message `ref`."""
    return f"operator_reply.{ref}"


def self_stats(mem: PerceptionMemory) -> SelfStats:
    n, total, low, high = mem.identified
    return SelfStats(mem.attended, mem.attend_min if mem.attended else 0.0,
                     mem.attend_total / mem.attended if mem.attended else 0.0, mem.attend_max,
                     round(mem.distance, 3), round(mem.energy_used, 5), n,
                     low if n else 0.0, total / n if n else 0.0, high)


# ---- the proc ---------------------------------------------------------------------------


def perception_proc(inputs: dict, memory: PerceptionMemory, fmap: FactoryMap):
    def value(key):
        mo = inputs.get(key)
        return mo.value if isinstance(mo, MemoryObject) else None

    t = float(inputs.get("time", 0.0))
    slam, battery, feedback = value("slam"), value("battery_level"), value("feedback")
    camera, laser, socket = value("camera"), value("laser"), value("socket")
    if slam is None:
        return {}, memory
    pose = (slam.x, slam.y, slam.theta)
    dt = t - memory.last_time if memory.last_time >= 0 else 0.0
    vx = vy = omega = 0.0
    if memory.last_pose and dt > 0:
        vx, vy = (pose[0] - memory.last_pose[0]) / dt, (pose[1] - memory.last_pose[1]) / dt
        omega = wrap_angle(pose[2] - memory.last_pose[2]) / dt

    sent_log = feedback.sent if feedback else ()
    sent = {mid: key for key, mid in sent_log}
    mem = _apply_messages(memory, socket, sent, t)
    mem = _apply_feedback(mem, feedback)
    tracked, obstacle_points, correction = perceive_obstacles(laser, pose, memory.obstacles, dt, fmap,
                                                              memory.map_correction)
    peers, negotiations = (), ()
    if socket is not None:
        from troca_drake.mind import traffic
        # The peers already hold what earlier cycles heard: only the messages new since then count.
        fresh = tuple(e for e in socket.messages if e[0] > memory.last_seq)
        peers = traffic.peers_from_messages(mem.peers, fresh, t, PEER_TIMEOUT, me=fmap.robot)
        negotiations = tuple(e for e in socket.messages if e[1].kind == traffic.NEGOTIATE)
        mem = replace(mem, peers=peers)
        # A robot that says where it is is a robot, whatever its outline looks like edge-on.
        tracked = tuple(replace(o, kind="robot") if any(math.hypot(o.x - q.x, o.y - q.y) <= PEER_MATCH
                                                        for q in peers) else o for o in tracked)
    before = {k.id for k in mem.known_tags}
    visible, known = perceive_tags(camera, pose, t, fmap, mem.tag_info, mem.known_tags)
    mem = _look(mem, camera, pose, fmap, t, tracked, peers)
    n, total, low, high = mem.identified
    for tag in visible:
        if tag.id not in before:      # first identified now: the paper's distance-to-identification
            n, total, low, high = n + 1, total + tag.distance, min(low, tag.distance), max(high, tag.distance)
    level = battery.level if battery else 1.0
    spent = max(0.0, mem.last_battery - level) if mem.last_battery >= 0 else 0.0
    step = math.hypot(pose[0] - memory.last_pose[0], pose[1] - memory.last_pose[1]) if memory.last_pose else 0.0
    mem = replace(mem, identified=(n, total, low, high), energy_used=mem.energy_used + spent, last_battery=level,
                  distance=mem.distance + step)
    visible = tuple(v for v in visible if t - v.seen_at <= TAG_FRESH)
    if mem.cycle % COVERAGE_EVERY == 0:
        mem = _sweep(mem, laser, pose, fmap, t)
    mem, discrepancies = _inventory(mem, visible, mem.cargo, fmap, t)
    unknown, age, stale = _exploration(mem, fmap, t)
    if mem.cycle % COVERAGE_EVERY == 0:     # the coverage changes only then
        mem = replace(mem, frontiers=frontiers(mem, fmap, pose) if unknown > 0.0 else ())
    frontier = mem.frontiers

    obstacles = tuple(PerceivedObstacle(o.x, o.y, o.radius, o.vx, o.vy, o.kind) for o in tracked)
    humans = [nearest_edge(obstacle_points, (o.x, o.y), o.radius, pose) for o in obstacles if o.kind == "human"]
    closest_human = max(0.0, min(humans)) if humans else math.inf
    speed = math.hypot(vx, vy)
    if laser is not None and laser.points is not None and speed > 0.05:
        heading = wrap_angle(math.atan2(vy, vx) - pose[2])
        free = mg.free_distance(laser.points, heading, geo.BASE_WIDTH / 2 + 0.1) - geo.BASE_LENGTH / 2
        free = max(0.0, free)
    else:
        free = math.inf
    unresolved = tuple(tag.id for tag in known if tag.kind == "unknown")
    sent_keys = tuple([key for key, _ in sent_log])
    percept = Percept(
        time=t, x=pose[0], y=pose[1], theta=pose[2], slam_degraded=slam.degraded, vx=vx, vy=vy, omega=omega,
        battery=battery.level if battery else 1.0, obstacles=obstacles,
        closest_human_distance=closest_human, free_distance=free,
        visible_tags=visible, known_tags=known, cargo=mem.cargo,
        slots_occupied=feedback.slots if feedback else (), open_requests=mem.open_requests,
        open_count=mem.open_count, grants=mem.grants, rejected_claims=mem.rejected, acked=mem.acked,
        sent=sent_keys, help_answers=mem.help_answers,
        pending_replies=tuple(o for o in mem.operator_messages if reply_key(o[0]) not in sent_keys),
        move_feedback=feedback.move if feedback else ActionFeedback("move"),
        arm_feedback=feedback.arm if feedback else ActionFeedback("pick"),
        discrepancies=discrepancies,
        checked=tuple(mem.checked), sightings=tuple(mem.sightings),
        unresolved_tags=unresolved, peers=peers, negotiations=negotiations,
        unknown_fraction=unknown, oldest_visit_age=age, stale_region=stale, frontiers=frontier, attended=mem.attended,
        mean_attend_time=mem.attend_total / mem.attended if mem.attended else 0.0,
        self_stats=self_stats(mem))
    mem = replace(mem, cycle=mem.cycle + 1, last_time=t, last_pose=pose, obstacles=tracked, known_tags=known,
                  map_correction=correction)
    counts = {"missing": 0, "wrong": 0, "unexpected": 0}
    for d in discrepancies:
        counts[d.kind] += 1
    outputs = {
        "percept": MemoryObject("Percept", percept),
        "humans": HumanCareInput(closest_human),
        "obstacle": DangerInput(free),
        "battery": EnergyInput(percept.battery),
        "transport_requests": TransportationInput(percept.open_count),
        "messages": CommunicationInput(len(percept.pending_replies)),
        "inventory": ConsistencyInput(counts["missing"], counts["wrong"], counts["unexpected"]),
        "exploration": CuriosityInput(unknown, age),
        "performance": SelfCriticismInput(percept.mean_attend_time, percept.attended),
    }
    return outputs, mem


class PerceptionCodelet(Codelet):
    """Paper 4.1.2: the Perception codelet (see module doc)."""

    inputs = {"camera": MemoryObject, "laser": MemoryObject, "socket": MemoryObject,
              "battery_level": MemoryObject, "slam": MemoryObject, "feedback": MemoryObject}
    outputs = {"percept": None, "humans": None, "obstacle": None, "battery": None,
               "transport_requests": None, "messages": None, "inventory": None, "exploration": None,
               "performance": None}
    clock = True
    skip_unchanged = False       # the laser points are arrays; every cycle is new
    period = SYSTEM1_PERIOD
    proc = staticmethod(perception_proc)

    def __init__(self, robot: str, fmap: FactoryMap, **kwargs):
        super().__init__(robot, params=fmap, memory=initial_memory(fmap), **kwargs)
