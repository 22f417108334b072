"""The scenario: typed dataclasses loaded with `yaml_load_typed`, then validated.

Paper section 3: the factory floor is split into processing cells (no-go
regions with pickup/delivery spots on their edges), a warehouse of shelves
(also no-go, their slots served from the corridors) and open space, where the
transportation robots run.  This module loads that description, applies
command-line overrides as a YAML overlay, checks it, and derives the layout
the rest of the code needs: every package location with its grasp point and
the base pose a robot takes to serve it, and the no-go regions.

Poses in YAML are lists ``[x, y, yaw_deg]`` in metres and degrees, world frame,
origin at the floor's lower-left corner.  Everything derived here (`Location`,
`no_go_regions`, `pose_xy_yaw`) is in metres and radians.

This module deliberately does not use ``from __future__ import annotations``,
and its schema uses ``list[...]``, not ``typing.List[...]``: ``yaml_load_typed``
reads ``dataclasses.fields(...).type`` and needs real types (not strings) that
it can instantiate (``typing.List()`` raises).
"""

import dataclasses as dc
import difflib
import math
import os
import re
import typing
from typing import Dict, List, Optional, Tuple

import numpy as np
import yaml
from pydrake.common.yaml import yaml_dump, yaml_load_data, yaml_load_typed

from troca_drake.robot_geometry import (FOOTPRINT_RADIUS, APPROACH_HEIGHT, 
    APPROACH_STANDOFF,
    ARM_MOUNT,
    BASE_LENGTH,
    BASE_WIDTH,
    PACKAGE_SIZE,
    SLOT_POSITIONS,
)


@dc.dataclass
class Floor:
    size: list[float] = dc.field(default_factory=lambda: [40.0, 25.0])  # [x, y] extent, m
    wall_height: float = 2.0      # m
    wall_thickness: float = 0.2   # m, walls stand outside [0, size]


@dc.dataclass
class Spot:
    name: str = ""
    tag: int = -1                 # AR-tag id on the spot table
    # Table centre [x, y, yaw_deg]; yaw points from the table to where the robot stands.
    pose: list[float] = dc.field(default_factory=list)
    role: str = "both"            # "pickup", "delivery" or "both"
    height: float = 0.5           # m, table top above the floor


@dc.dataclass
class Cell:
    name: str = ""
    # Closed polygon of the cell's no-go region, [[x, y], ...], counter-clockwise.
    polygon: list[list[float]] = dc.field(default_factory=list)
    height: float = 1.5           # m, visual height of the cell block
    spots: list[Spot] = dc.field(default_factory=list)


@dc.dataclass
class Shelf:
    name: str = ""
    # Centre [x, y, yaw_deg]; yaw points out of the shelf's open face, to the corridor.
    pose: list[float] = dc.field(default_factory=list)
    length: float = 2.0           # m, along the face
    depth: float = 0.5            # m
    levels: list[float] = dc.field(default_factory=lambda: [0.12, 0.39, 0.66])  # slot surface heights, m
    slots_per_level: int = 3
    first_tag: int = -1           # slot tags: first_tag + level * slots_per_level + index


@dc.dataclass
class Warehouse:
    shelves: list[Shelf] = dc.field(default_factory=list)


@dc.dataclass
class Charger:
    name: str = ""
    tag: int = -1
    pose: list[float] = dc.field(default_factory=list)  # the robot's dock pose [x, y, yaw_deg]
    power_w: float = 320.0        # charging power, W


@dc.dataclass
class Package:
    tag: int = -1
    contents: str = ""
    location: str = ""            # a spot name or a shelf slot name ("<shelf>.L<level>S<index>")
    destination: str = ""         # optional location name


@dc.dataclass
class Battery:
    capacity_wh: float = 960.0    # MiR100: 24 V, 40 Ah
    initial: float = 1.0          # state of charge at t=0, 0..1
    idle_power_w: float = 60.0    # computer, sensors, display
    arm_power_w: float = 150.0    # extra while the UR5 moves


@dc.dataclass
class Robot:
    name: str = ""
    tag: int = -1
    pose: list[float] = dc.field(default_factory=list)  # [x, y, yaw_deg]
    slots: int = 4
    battery: Battery = dc.field(default_factory=Battery)
    controller: str = ""          # "scripted", "baseline" or "troca"; "" = scenario default


@dc.dataclass
class Operator:
    user: str = ""                # login name, unique
    role: str = "operator"        # "operator" or "supervisor"
    contact: str = ""             # phone number or e-mail, for the registry
    cell: str = ""                # the processing cell they work at ("" for none)
    # No password here: the simulation derives each operator's password from the
    # seed and the GM stores only its salted scrypt hash.


@dc.dataclass
class ScriptedRequest:
    time: float = 0.0             # s, when the package appears
    spot: str = ""                # the cell spot it appears at
    destination: str = ""         # a location name; "" = a free shelf slot chosen then
    contents: str = ""


@dc.dataclass
class Demand:
    pattern: str = "none"         # "none", "scripted", "poisson" or "bursts"
    rate_per_hour: float = 0.0    # new packages per hour (poisson, bursts: the mean over a period)
    requests: list[ScriptedRequest] = dc.field(default_factory=list)  # for "scripted"
    burst_period_s: float = 1800.0  # bursts: the shift period, s
    burst_fraction: float = 0.25  # bursts: the part of each period in which all its demand falls
    to_shelf_fraction: float = 0.5  # share of new packages bound for the warehouse rather than a cell
    pool: int = 30                # packages waiting off the floor to be brought in
    first_tag: int = 300          # AR tags of the pool packages: first_tag .. first_tag + pool - 1


@dc.dataclass
class Humans:
    count: int = 0                # people walking the open space
    speed: float = 1.2            # walking speed, m/s
    perturbations_per_hour: float = 0.0  # packages taken off or moved between shelf slots, fleet-wide
    pause_s: float = 5.0          # how long a person lingers at each destination, s
    keep_s: float = 600.0         # how long a person keeps a package they carried away, s


@dc.dataclass
class Network:
    latency_s: float = 0.05       # one-way delivery latency, s
    loss: float = 0.0             # probability that a message is lost, 0..1 (seeded)


@dc.dataclass
class Fault:
    robot: str = ""               # robot name
    sensor: str = ""              # one of SENSORS: a laser or camera, or "lasers" / "cameras" for both
    start: float = 0.0            # s, the fault begins
    end: float = 0.0              # s, the sensor works again


@dc.dataclass
class Sensing:
    camera: str = "geometric"     # "rendered" (VTK images + cv2.aruco) or "geometric" (no pixels)
    camera_rate_hz: float = 5.0   # ARUCO detections per second
    laser_rate_hz: float = 12.5   # S300 scans per second
    laser_noise_m: float = 0.01   # std of the Gaussian range noise, m
    faults: list[Fault] = dc.field(default_factory=list)


@dc.dataclass
class DriveConfig:
    priority: float = 0.0          # MECA's priority (> 0): 0.5 + priority when urgent; 0 = the codelet's default
    urgency_threshold: float = 0.0 # simple activation at which the drive turns urgent; 0 = default, > 1 never


@dc.dataclass
class Mind:
    period: float = 0.2            # s, System 1 codelets (sensory to motor)
    slow_period: float = 0.5       # s, the slowly changing needs (energy, curiosity...) and errands (charge, explore)
    security_distance: float = 1.0 # m, HumanCare: the robot stops while a person is this close
    system2: bool = True           # System 2 (Soar planning) makes the multistep codelets' plans
    drives: dict[str, DriveConfig] = dc.field(default_factory=dict)  # by drive name, e.g. Energy


@dc.dataclass
class Output:
    replay_fps: float = 4.0       # Meshcat recording frames per simulated second
    log_rate_hz: float = 5.0      # MCAP pose/battery topics
    metrics_rate_hz: float = 10.0 # collision and distance checks


@dc.dataclass
class Scenario:
    name: str = "unnamed"
    seed: int = 0
    duration: float = 60.0        # simulated seconds
    time_step: float = 0.05       # plant step, s
    controller: str = "troca"     # default controller of every robot: the TROCA mind
    floor: Floor = dc.field(default_factory=Floor)
    cells: list[Cell] = dc.field(default_factory=list)
    warehouse: Warehouse = dc.field(default_factory=Warehouse)
    chargers: list[Charger] = dc.field(default_factory=list)
    packages: list[Package] = dc.field(default_factory=list)
    robots: list[Robot] = dc.field(default_factory=list)
    demand: Demand = dc.field(default_factory=Demand)
    operators: list[Operator] = dc.field(default_factory=list)
    humans: Humans = dc.field(default_factory=Humans)
    network: Network = dc.field(default_factory=Network)
    sensing: Sensing = dc.field(default_factory=Sensing)
    mind: Mind = dc.field(default_factory=Mind)
    output: Output = dc.field(default_factory=Output)


# ---- layout constants ---------------------------------------------------------------

CONTROLLERS = ("scripted", "baseline", "troca")
CAMERA_MODES = ("rendered", "geometric")
OPERATOR_ROLES = ("operator", "supervisor")
DEMAND_PATTERNS = ("none", "scripted", "poisson", "bursts")
SENSORS = ("laser_front", "laser_back", "camera_left", "camera_right", "lasers", "cameras")
SPOT_ROLES = ("pickup", "delivery", "both")
# A spot's table: [along the spot's yaw, across] in m.  Its half-depth must stay
# below APPROACH_STANDOFF - BASE_LENGTH / 2 (0.355 m) so the serving robot's
# front clears it.
SPOT_TABLE_SIZE = (0.4, 0.4)   # matches systems/world.py SPOT_TABLE
# A charging station: [depth, width, height] in m, standing ahead of the dock
# pose with its face CHARGER_GAP from the docked robot's centre, so the robot
# can still turn in place there (FOOTPRINT_RADIUS + 5 cm).
CHARGER_SIZE = (0.30, 0.60, 0.50)
CHARGER_GAP = FOOTPRINT_RADIUS + 0.05
# A shelf slot's centre sits this far inside the shelf's open face.
SLOT_INSET = 0.15
MIN_SHELF_DEPTH = 2 * SLOT_INSET
# Levels must leave room for a package and the gripper fingers above it.
MIN_LEVEL_GAP = 0.2
# Location tags (systems/world.py builds them): a slot's tag is centred on the board
# lip below the slot, a spot's this far below its table top.  Both must stand clear
# of the floor, or its edge hides the marker's border from every camera.
TAG_SIDE_LOCATION = 0.10   # m, tags on spot tables, shelf lips and chargers
SHELF_LIP = 0.12           # m, height of the board edge that carries the slot tag
SPOT_TAG_DROP = 0.08       # m, a spot tag's centre below its table top
MIN_TAG_HEIGHT = TAG_SIDE_LOCATION / 2 + 0.01   # m, lowest centre of an upright location tag
# Each slot must be wider than a package, with room for the fingers.
MIN_SLOT_WIDTH = PACKAGE_SIZE[0] + 0.04
# AR tags: every id must fit one 4x4 ArUco dictionary.
TAG_DICTIONARY = "DICT_4X4_1000"
MAX_TAG_ID = 999
# Areas below this count as touching, not overlapping (m^2).
OVERLAP_AREA_TOLERANCE = 1e-6
# Points this close outside the floor still count as on it (m).
FLOOR_TOLERANCE = 1e-9

# Fallback reach envelope, used only if troca_drake.systems.ur5_kinematics is
# missing: the UR5's shoulder sits this high above its base, and a top-down
# grasp point must lie between these distances from the shoulder.
_FALLBACK_SHOULDER_HEIGHT = 0.089159
_FALLBACK_REACH = (0.20, 0.80)


# ---- derived layout ---------------------------------------------------------------


@dc.dataclass(frozen=True)
class Location:
    """A place a package can be: a cell spot or a shelf slot.

    `grasp` is (x, y, z, yaw) of a package's grasp point (top-face centre) when it
    stands there; `approach` is (x, y, yaw) of the base pose a robot takes to
    serve it, facing it, the grasp point APPROACH_STANDOFF ahead of the base.
    The grasp yaw points from the location towards the serving robot, so a
    package's front face (+x, with its AR tag) faces the robot.
    """

    name: str
    kind: str                     # "spot" or "shelf_slot"
    tag: int
    grasp: tuple[float, float, float, float]
    approach: tuple[float, float, float]
    owner: str                    # the cell or shelf it belongs to


class ScenarioError(ValueError):
    """A scenario is malformed; the message names the key path and the problem."""


def wrap_angle(angle: float) -> float:
    """`angle` in (-pi, pi]."""
    wrapped = math.remainder(angle, 2 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def pose_xy_yaw(pose: list[float]) -> tuple[float, float, float]:
    """A YAML pose [x, y, yaw_deg] as (x, y, yaw) in metres and radians."""
    x, y, yaw_deg = pose
    return (float(x), float(y), math.radians(yaw_deg))


def rectangle(x: float, y: float, yaw: float, length: float, width: float) -> np.ndarray:
    """Corners (4x2, counter-clockwise) of a `length` (along yaw) x `width` rectangle."""
    c, s = math.cos(yaw), math.sin(yaw)
    half = np.array([[1, -1], [1, 1], [-1, 1], [-1, -1]]) * [length / 2, width / 2]
    rotation = np.array([[c, -s], [s, c]])
    return half @ rotation.T + [x, y]


def robot_footprint(x: float, y: float, yaw: float) -> np.ndarray:
    """The MiR100 footprint's corners (4x2, counter-clockwise) at base pose (x, y, yaw)."""
    return rectangle(x, y, yaw, BASE_LENGTH, BASE_WIDTH)


def shelf_rectangle(shelf: Shelf) -> np.ndarray:
    """The shelf's footprint corners (4x2, counter-clockwise): depth along its yaw."""
    x, y, yaw = pose_xy_yaw(shelf.pose)
    return rectangle(x, y, yaw, shelf.depth, shelf.length)


def spot_table_rectangle(spot: Spot) -> np.ndarray:
    """The spot table's footprint corners (4x2, counter-clockwise), SPOT_TABLE_SIZE."""
    x, y, yaw = pose_xy_yaw(spot.pose)
    return rectangle(x, y, yaw, *SPOT_TABLE_SIZE)


def charger_rectangle(charger: Charger) -> np.ndarray:
    """The charging station's footprint corners (4x2, counter-clockwise)."""
    x, y, yaw = pose_xy_yaw(charger.pose)
    d = CHARGER_GAP + CHARGER_SIZE[0] / 2
    return rectangle(x + math.cos(yaw) * d, y + math.sin(yaw) * d, yaw, CHARGER_SIZE[0], CHARGER_SIZE[1])


def no_go_regions(scenario: Scenario) -> list[Tuple[str, np.ndarray]]:
    """(name, polygon Nx2) of every region robots must not enter: cells, then shelves."""
    regions = [(cell.name, np.asarray(cell.polygon, dtype=float)) for cell in scenario.cells]
    regions += [(shelf.name, shelf_rectangle(shelf)) for shelf in scenario.warehouse.shelves]
    return regions


def slot_name(shelf_name: str, level: int, index: int) -> str:
    """The location name of slot `index` on level `level` of a shelf (both 0-based)."""
    return f"{shelf_name}.L{level}S{index}"


def slot_tag(shelf: Shelf, level: int, index: int) -> int:
    return shelf.first_tag + level * shelf.slots_per_level + index


def _facing_location(name, kind, tag, owner, x, y, z, out_yaw) -> Location:
    """A location whose grasp point is at (x, y, z), served from direction `out_yaw`."""
    approach = (x + APPROACH_STANDOFF * math.cos(out_yaw),
                y + APPROACH_STANDOFF * math.sin(out_yaw),
                wrap_angle(out_yaw + math.pi))
    return Location(name=name, kind=kind, tag=tag, grasp=(x, y, z, wrap_angle(out_yaw)),
                    approach=approach, owner=owner)


def spot_location(cell: Cell, spot: Spot) -> Location:
    x, y, yaw = pose_xy_yaw(spot.pose)
    return _facing_location(spot.name, "spot", spot.tag, cell.name,
                            x, y, spot.height + PACKAGE_SIZE[2], yaw)


def shelf_locations(shelf: Shelf) -> list[Location]:
    """The shelf's slots, level by level; index 0 is at the left end seen by the serving robot."""
    x, y, yaw = pose_xy_yaw(shelf.pose)
    out = np.array([math.cos(yaw), math.sin(yaw)])
    along = np.array([-math.sin(yaw), math.cos(yaw)])
    width = shelf.length / shelf.slots_per_level
    result = []
    for level, height in enumerate(shelf.levels):
        for index in range(shelf.slots_per_level):
            offset = (index + 0.5) * width - shelf.length / 2
            px, py = np.array([x, y]) + (shelf.depth / 2 - SLOT_INSET) * out + offset * along
            result.append(_facing_location(
                slot_name(shelf.name, level, index), "shelf_slot", slot_tag(shelf, level, index),
                shelf.name, float(px), float(py), height + PACKAGE_SIZE[2], yaw))
    return result


def locations(scenario: Scenario) -> list[Location]:
    """Every spot and shelf slot, in scenario order (cells' spots, then shelves level by level)."""
    result = [spot_location(cell, spot) for cell in scenario.cells for spot in cell.spots]
    for shelf in scenario.warehouse.shelves:
        result += shelf_locations(shelf)
    return result


def location_by_name(scenario: Scenario) -> Dict[str, Location]:
    return {location.name: location for location in locations(scenario)}


def package_pose(scenario: Scenario, package: Package) -> tuple[float, float, float, float]:
    """(x, y, z, yaw) of the package's grasp point (top-face centre) at its initial location."""
    return location_by_name(scenario)[package.location].grasp


def pool_packages(scenario: Scenario) -> list[Package]:
    """The packages waiting off the floor for the transport demand to bring them in."""
    d = scenario.demand
    if d.pattern == "none":
        return []
    return [Package(tag=d.first_tag + k, contents="", location="", destination="") for k in range(d.pool)]


def all_packages(scenario: Scenario) -> list[Package]:
    """Every package a run can have: the scenario's, then the demand's pool (custody's order)."""
    return list(scenario.packages) + pool_packages(scenario)


def charger_docks(scenario: Scenario) -> list[Tuple[str, int, tuple[float, float, float]]]:
    """(name, tag, dock pose (x, y, yaw rad)) of every charger."""
    return [(c.name, c.tag, pose_xy_yaw(c.pose)) for c in scenario.chargers]


def robot_controller(scenario: Scenario, robot: Robot) -> str:
    """The controller that drives `robot`: its own, or the scenario default."""
    return robot.controller or scenario.controller


def all_tags(scenario: Scenario) -> Dict[int, str]:
    """Every AR-tag id and what it marks, e.g. {7: "spot a_in", 200: "package 200"}."""
    return {tag: what for tag, (_, what) in _tag_owners(scenario).items()}


def grasp_in_arm_base(location: Location) -> np.ndarray:
    """The location's grasp point in the UR5 base frame, the robot at its approach pose."""
    x, y, yaw = location.approach
    dx, dy = location.grasp[0] - x, location.grasp[1] - y
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * dx + s * dy - ARM_MOUNT[0], -s * dx + c * dy - ARM_MOUNT[1],
                     location.grasp[2] - ARM_MOUNT[2]])


def _fallback_reachable(p) -> bool:
    r = math.hypot(p[0], p[1])
    distance = math.hypot(r, p[2] - _FALLBACK_SHOULDER_HEIGHT)
    return r >= 0.15 and _FALLBACK_REACH[0] <= distance <= _FALLBACK_REACH[1]


def _reach_check():
    """tcp_reachable from ur5_kinematics; a geometric envelope only if that module is absent."""
    try:
        from troca_drake.systems.ur5_kinematics import tcp_reachable
    except ModuleNotFoundError as error:
        if error.name not in ("troca_drake.systems.ur5_kinematics", "troca_drake.systems"):
            raise
        return _fallback_reachable
    return tcp_reachable


def _reach_with_descent(reach, p) -> bool:
    """The grasp point and the start of the vertical descent onto it are both reachable."""
    return bool(reach(p)) and bool(reach((p[0], p[1], p[2] + APPROACH_HEIGHT)))


def reachable(location: Location) -> bool:
    """Whether the UR5 can grasp a package at `location` from its approach pose, descending onto it."""
    return _reach_with_descent(_reach_check(), grasp_in_arm_base(location))


# ---- 2D geometry ------------------------------------------------------------------


def _signed_area(polygon) -> float:
    p = np.asarray(polygon, dtype=float)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _clip(subject, convex) -> list:
    """Sutherland-Hodgman: `subject` (any simple polygon) clipped by a CCW convex polygon."""
    output = [tuple(p) for p in subject]
    convex = [tuple(p) for p in convex]
    for i in range(len(convex)):
        if not output:
            break
        (ax, ay), (bx, by) = convex[i], convex[(i + 1) % len(convex)]

        def side(p):
            return (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax)

        points, output = output, []
        for j, current in enumerate(points):
            previous = points[j - 1]
            s_cur, s_prev = side(current), side(previous)
            if s_cur >= 0:
                if s_prev < 0:
                    t = s_prev / (s_prev - s_cur)
                    output.append((previous[0] + t * (current[0] - previous[0]),
                                   previous[1] + t * (current[1] - previous[1])))
                output.append(current)
            elif s_prev >= 0:
                t = s_prev / (s_prev - s_cur)
                output.append((previous[0] + t * (current[0] - previous[0]),
                               previous[1] + t * (current[1] - previous[1])))
    return output


def overlap_area(polygon, convex) -> float:
    """Area (m^2) shared by a simple polygon and a convex polygon; 0 when they only touch."""
    convex = np.asarray(convex, dtype=float)
    if _signed_area(convex) < 0:
        convex = convex[::-1]
    clipped = _clip(np.asarray(polygon, dtype=float), convex)
    return abs(_signed_area(clipped)) if len(clipped) >= 3 else 0.0


def _cross(o, a, b) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _triangles(polygon) -> list:
    """Ear-clipping triangulation of a simple counter-clockwise polygon (convex pieces)."""
    points = [tuple(map(float, p)) for p in polygon]
    triangles = []
    while len(points) > 3:
        for i in range(len(points)):
            a, b, c = points[i - 1], points[i], points[(i + 1) % len(points)]
            if _cross(a, b, c) <= 0:
                continue  # a reflex or flat corner is not an ear
            if any(_cross(a, b, p) >= 0 and _cross(b, c, p) >= 0 and _cross(c, a, p) >= 0
                   for p in points if p not in (a, b, c)):
                continue
            triangles.append(np.array([a, b, c]))
            del points[i]
            break
        else:
            break  # not simple; keep the rest as one piece
    triangles.append(np.array(points))
    return triangles


def overlaps(polygon, convex) -> bool:
    return overlap_area(polygon, convex) > OVERLAP_AREA_TOLERANCE


# ---- loading ----------------------------------------------------------------------


def _fmt(path: str, key) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else str(key)


def _type_words(schema) -> str:
    return {float: "a number", int: "an integer", str: "a string", bool: "true or false"}.get(
        schema, getattr(schema, "__name__", str(schema)))


def _shape_error(value, schema, path: str) -> Optional[str]:
    """The first place `value` (raw YAML) does not fit `schema`, as 'path: problem', or None.

    This mirrors yaml_load_typed's rules; it runs only to name the key path of
    an error yaml_load_typed reported without one.
    """
    where = path or "scenario"
    if dc.is_dataclass(schema):
        if not isinstance(value, dict):
            return f"{where}: expected a mapping of {schema.__name__} keys, got {value!r}"
        fields = [f.name for f in dc.fields(schema)]
        types = typing.get_type_hints(schema)
        for key, sub in value.items():
            if key not in fields:
                hint = difflib.get_close_matches(str(key), fields, n=1)
                guess = f"did you mean '{hint[0]}'? " if hint else ""
                return (f"{_fmt(path, key)}: unknown key; {guess}"
                        f"valid keys of {schema.__name__}: {', '.join(fields)}")
            problem = _shape_error(sub, types[key], _fmt(path, key))
            if problem:
                return problem
        return None
    if typing.get_origin(schema) in (list, List):
        (item,) = typing.get_args(schema)
        if not isinstance(value, list):
            return f"{where}: expected a list, got {value!r}"
        for i, sub in enumerate(value):
            problem = _shape_error(sub, item, _fmt(path, i))
            if problem:
                return problem
        return None
    if schema in (float, int, str, bool):
        if isinstance(value, (list, dict)) or value is None or _convert_scalar(value, schema) is None:
            return f"{where}: expected {_type_words(schema)}, got {value!r}"
        return None
    return None


def _convert_scalar(value, schema):
    """yaml_load_typed's scalar conversions; None if it would reject the value."""
    if type(value) is schema:
        return value
    if type(value) is int and schema is float:
        return float(value)
    if type(value) is float and schema is int and value.is_integer():
        return int(value)
    if type(value) is str and schema in (float, int):
        try:
            return schema(value)
        except ValueError:
            return None
    return None


_OVERRIDE_TOKEN = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def _override_path(key: str) -> list:
    """`robots[0].battery.initial` or `robots.0.battery.initial` -> ["robots", 0, "battery", "initial"]."""
    tokens = []
    for part in key.split("."):
        if not part:
            return []
        matched = 0
        for match in _OVERRIDE_TOKEN.finditer(part):
            if match.start() != matched:
                return []
            matched = match.end()
            name, index = match.groups()
            tokens.append(int(index) if index is not None else
                          int(name) if name.isdigit() else name)
        if matched != len(part):
            return []
    return tokens


def _apply_override(raw: dict, override: str) -> None:
    """Set one `key=value` into the raw YAML tree, checking the key path against the schema."""
    key, equals, text = override.partition("=")
    key = key.strip()
    tokens = _override_path(key)
    if not equals or not tokens or not isinstance(tokens[0], str):
        raise ScenarioError(f"override '{override}': expected key=value with a dotted key "
                            "path, e.g. duration=30 or robots[0].battery.initial=0.2")
    try:
        value = yaml_load_data(text) if text.strip() else None
    except yaml.YAMLError as error:
        raise ScenarioError(f"override '{override}': the value is not valid YAML: "
                            f"{_yaml_problem(error)}") from None
    schema, node, path = Scenario, raw, ""
    for depth, token in enumerate(tokens):
        last = depth == len(tokens) - 1
        if dc.is_dataclass(schema):
            fields = typing.get_type_hints(schema)
            if not isinstance(token, str) or token not in fields:
                valid = [f.name for f in dc.fields(schema)]
                hint = difflib.get_close_matches(str(token), valid, n=1)
                guess = f"did you mean '{hint[0]}'? " if hint else ""
                raise ScenarioError(f"override '{override}': {_fmt(path, token)}: unknown key; "
                                    f"{guess}valid keys of {schema.__name__}: {', '.join(valid)}")
            schema = fields[token]
            if schema is str and value is not None and not isinstance(value, (list, dict)):
                value = text.strip()  # `name=3` means the string "3"
            if last:
                node[token] = value
            else:
                if node.get(token) is None:
                    node[token] = [] if typing.get_origin(schema) in (list, List) else {}
                node = node[token]
        elif typing.get_origin(schema) in (list, List):
            if not isinstance(token, int):
                raise ScenarioError(f"override '{override}': {path} is a list; "
                                    f"index it as {path}[0] or {path}.0")
            if not isinstance(node, list) or token >= len(node):
                count = len(node) if isinstance(node, list) else 0
                raise ScenarioError(f"override '{override}': {_fmt(path, token)}: no such entry, "
                                    f"{path} has {count} (indices 0..{count - 1})")
            (schema,) = typing.get_args(schema)
            if last:
                node[token] = value
            else:
                if node[token] is None:
                    node[token] = {}
                node = node[token]
        else:
            raise ScenarioError(f"override '{override}': {path} is a value, it has no key "
                                f"'{token}'")
        path = _fmt(path, token)


def _yaml_problem(error: yaml.YAMLError) -> str:
    mark = getattr(error, "problem_mark", None)
    problem = getattr(error, "problem", None) or str(error)
    if mark is not None:
        return f"line {mark.line + 1}, column {mark.column + 1}: {problem}"
    return problem


def load_scenario(filename: Optional[str] = None, *, data: Optional[str] = None,
                  overrides: Optional[List[str]] = None) -> Scenario:
    """Load, apply `key=value` overrides (a YAML overlay), validate; raise ScenarioError.

    Exactly one of `filename` and `data` (a YAML string).  Every message of a
    file's error starts with the file name.
    """
    if (filename is None) == (data is None):
        raise ScenarioError("load_scenario: give exactly one of filename and data")
    prefix = f"{filename}: " if filename is not None else ""
    try:
        if filename is not None:
            filename = os.fspath(filename)
            try:
                with open(filename, encoding="utf-8") as f:
                    data = f.read()
            except OSError as error:
                raise ScenarioError(f"cannot read the scenario file: {error.strerror}") from None
        try:
            raw = yaml_load_data(data)
        except yaml.YAMLError as error:
            raise ScenarioError(f"YAML syntax error at {_yaml_problem(error)}") from None
        if raw is None:
            raw = {}
        if not isinstance(raw, dict):
            raise ScenarioError(f"scenario: expected a mapping of Scenario keys, got {raw!r}")
        text = data
        if overrides:
            for override in overrides:
                _apply_override(raw, override)
            text = yaml_dump(raw)
        try:
            scenario = yaml_load_typed(schema=Scenario, data=text)
        except Exception as error:  # RuntimeError, or TypeError/AssertionError on odd shapes
            problem = _shape_error(raw, Scenario, "")
            raise ScenarioError(problem or f"scenario: {error}") from None
        validate(scenario)
        return scenario
    except ScenarioError as error:
        raise ScenarioError(prefix + str(error)) from None


# ---- validation -------------------------------------------------------------------


def _fail(path: str, problem: str):
    raise ScenarioError(f"{path}: {problem}")


def _number(value) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def _check_pose(pose, path: str) -> None:
    if len(pose) != 3:
        _fail(path, f"a pose must be [x, y, yaw_deg] (3 numbers), got {len(pose)}: {pose}")
    if not all(_number(v) for v in pose):
        _fail(path, f"pose values must be finite numbers, got {pose}")


def _check_positive(value: float, path: str, what: str = "") -> None:
    if not (_number(value) and value > 0):
        _fail(path, f"must be positive{what}, got {value}")


def _check_on_floor(points, floor: Floor, path: str, what: str) -> None:
    sx, sy = floor.size
    for x, y in np.asarray(points, dtype=float):
        if not (-FLOOR_TOLERANCE <= x <= sx + FLOOR_TOLERANCE
                and -FLOOR_TOLERANCE <= y <= sy + FLOOR_TOLERANCE):
            _fail(path, f"{what} leaves the floor: point ({x:.3f}, {y:.3f}) is outside "
                        f"[0, {sx:g}] x [0, {sy:g}]")


def _check_clear(footprint, regions, path: str, what: str) -> None:
    for name, polygon in regions:
        area = overlap_area(polygon, footprint)
        if area > OVERLAP_AREA_TOLERANCE:
            _fail(path, f"{what} overlaps no-go region '{name}' ({area:.3f} m^2); "
                        "it must stay in open space (touching the edge is allowed)")


def _tag_owners(scenario: Scenario) -> Dict[int, Tuple[str, str]]:
    """tag -> (key path, what it marks); raises on a bad or repeated id."""
    owners: Dict[int, Tuple[str, str]] = {}

    def claim(tag: int, path: str, what: str) -> None:
        if tag < 0:
            _fail(path, f"AR-tag id {tag} must be >= 0 (every {what.split()[0]} needs its own tag)")
        if tag > MAX_TAG_ID:
            _fail(path, f"AR-tag id {tag} does not fit the {TAG_DICTIONARY} ArUco dictionary; "
                        f"use ids 0..{MAX_TAG_ID}")
        if tag in owners:
            other_path, other_what = owners[tag]
            _fail(path, f"duplicate AR-tag id {tag}: {what} and {other_what} "
                        f"({other_path}) both use it")
        owners[tag] = (path, what)

    for i, cell in enumerate(scenario.cells):
        for j, spot in enumerate(cell.spots):
            claim(spot.tag, f"cells[{i}].spots[{j}].tag", f"spot {spot.name}")
    for i, shelf in enumerate(scenario.warehouse.shelves):
        for level in range(len(shelf.levels)):
            for index in range(shelf.slots_per_level):
                name = slot_name(shelf.name, level, index)
                claim(slot_tag(shelf, level, index), f"warehouse.shelves[{i}].first_tag",
                      f"shelf slot {name}")
    for i, charger in enumerate(scenario.chargers):
        claim(charger.tag, f"chargers[{i}].tag", f"charger {charger.name}")
    for i, package in enumerate(scenario.packages):
        claim(package.tag, f"packages[{i}].tag", f"package {package.tag}")
    for i, robot in enumerate(scenario.robots):
        claim(robot.tag, f"robots[{i}].tag", f"robot {robot.name}")
    if scenario.demand.pattern != "none":
        for k in range(scenario.demand.pool):
            claim(scenario.demand.first_tag + k, "demand.first_tag", f"pool package {k}")
    return owners


def _check_top_level(s: Scenario) -> None:
    if s.seed < 0:
        _fail("seed", f"must be >= 0, got {s.seed}")
    _check_positive(s.duration, "duration", " (simulated seconds)")
    _check_positive(s.time_step, "time_step", " (plant step, s)")
    if s.time_step > s.duration:
        _fail("time_step", f"{s.time_step} s is longer than the duration {s.duration} s")
    if s.controller not in CONTROLLERS:
        _fail("controller", f"unknown controller '{s.controller}'; use one of "
                            f"{', '.join(CONTROLLERS)}")
    for field in dc.fields(Output):
        _check_positive(getattr(s.output, field.name), f"output.{field.name}", " (Hz)")
    if len(s.floor.size) != 2:
        _fail("floor.size", f"must be [x, y] (2 numbers), got {s.floor.size}")
    for k, v in enumerate(s.floor.size):
        _check_positive(v, f"floor.size[{k}]", " (m)")
    _check_positive(s.floor.wall_height, "floor.wall_height", " (m)")
    if not (_number(s.floor.wall_thickness) and s.floor.wall_thickness >= 0):
        _fail("floor.wall_thickness", f"must be >= 0 m, got {s.floor.wall_thickness}")


DRIVE_NAMES = ("HumanCare", "DangerAvoidance", "Energy", "Transportation", "Communication", "Consistency",
               "Curiosity", "SelfCriticism")


def _check_mind(s: Scenario) -> None:
    _check_positive(s.mind.period, "mind.period", " (s)")
    _check_positive(s.mind.slow_period, "mind.slow_period", " (s)")
    _check_positive(s.mind.security_distance, "mind.security_distance", " (m)")
    for name, drive in s.mind.drives.items():
        path = f"mind.drives.{name}"
        if name not in DRIVE_NAMES:
            _fail(path, f"unknown drive '{name}'; drives are {', '.join(DRIVE_NAMES)}")
        if not (_number(drive.priority) and drive.priority >= 0):
            _fail(f"{path}.priority", f"must be > 0 (or 0 for the default), got {drive.priority}")
        if not (_number(drive.urgency_threshold) and drive.urgency_threshold >= 0):
            _fail(f"{path}.urgency_threshold", f"must be > 0 (or 0 for the default), got {drive.urgency_threshold}")


def _check_sensing(s: Scenario) -> None:
    sensing = s.sensing
    if sensing.camera not in CAMERA_MODES:
        _fail("sensing.camera", f"unknown camera mode '{sensing.camera}'; use one of {', '.join(CAMERA_MODES)}")
    _check_positive(sensing.camera_rate_hz, "sensing.camera_rate_hz", " (Hz)")
    _check_positive(sensing.laser_rate_hz, "sensing.laser_rate_hz", " (Hz)")
    if not (_number(sensing.laser_noise_m) and sensing.laser_noise_m >= 0):
        _fail("sensing.laser_noise_m", f"must be >= 0 m, got {sensing.laser_noise_m}")
    robots = {r.name for r in s.robots}
    for i, fault in enumerate(sensing.faults):
        path = f"sensing.faults[{i}]"
        if fault.robot not in robots:
            _fail(f"{path}.robot", f"unknown robot '{fault.robot}'; robots are {', '.join(sorted(robots))}")
        if fault.sensor not in SENSORS:
            _fail(f"{path}.sensor", f"unknown sensor '{fault.sensor}'; use one of {', '.join(SENSORS)}")
        if not (_number(fault.start) and _number(fault.end) and 0 <= fault.start < fault.end):
            _fail(f"{path}.end", f"a fault needs 0 <= start < end, got start {fault.start}, end {fault.end}")


def _check_demand(s: Scenario) -> None:
    d = s.demand
    if d.pattern not in DEMAND_PATTERNS:
        _fail("demand.pattern", f"unknown pattern '{d.pattern}'; use one of {', '.join(DEMAND_PATTERNS)}")
    if not (_number(d.rate_per_hour) and d.rate_per_hour >= 0):
        _fail("demand.rate_per_hour", f"must be >= 0, got {d.rate_per_hour}")
    if d.pattern in ("poisson", "bursts") and d.rate_per_hour <= 0:
        _fail("demand.rate_per_hour", f"pattern '{d.pattern}' needs a positive rate, got {d.rate_per_hour}")
    _check_positive(d.burst_period_s, "demand.burst_period_s", " (s)")
    if not (_number(d.burst_fraction) and 0 < d.burst_fraction <= 1):
        _fail("demand.burst_fraction", f"must be in (0, 1], got {d.burst_fraction}")
    if not (_number(d.to_shelf_fraction) and 0 <= d.to_shelf_fraction <= 1):
        _fail("demand.to_shelf_fraction", f"must be in [0, 1], got {d.to_shelf_fraction}")
    if not (isinstance(d.pool, int) and 0 <= d.pool <= 500):
        _fail("demand.pool", f"must be a whole number from 0 to 500, got {d.pool}")
    if d.pattern != "none" and d.pool == 0:
        _fail("demand.pool", "demand needs packages in the pool (pool > 0)")
    spots = {sp.name for c in s.cells for sp in c.spots}
    names = spots | {loc.name for loc in locations(s)}
    for i, r in enumerate(d.requests):
        path = f"demand.requests[{i}]"
        if not (_number(r.time) and 0 <= r.time):
            _fail(f"{path}.time", f"must be >= 0 s, got {r.time}")
        if r.spot not in spots:
            _fail(f"{path}.spot", f"unknown cell spot '{r.spot}'; spots are {', '.join(sorted(spots))}")
        if r.destination and r.destination not in names:
            _fail(f"{path}.destination", f"unknown location '{r.destination}'")
        if r.destination == r.spot:
            _fail(f"{path}.destination", f"is the spot '{r.spot}' the package appears at")


def _check_people_and_network(s: Scenario) -> None:
    cells = {c.name for c in s.cells}
    users: dict[str, int] = {}
    for i, op in enumerate(s.operators):
        path = f"operators[{i}]"
        if not op.user or not re.fullmatch(r"[A-Za-z0-9_.-]+", op.user):
            _fail(f"{path}.user", f"must be a non-empty login name of letters, digits, '_', '.', '-', got '{op.user}'")
        if op.user in users:
            _fail(f"{path}.user", f"duplicate user '{op.user}' (also operators[{users[op.user]}])")
        users[op.user] = i
        if op.role not in OPERATOR_ROLES:
            _fail(f"{path}.role", f"unknown role '{op.role}'; use one of {', '.join(OPERATOR_ROLES)}")
        if op.cell and op.cell not in cells:
            _fail(f"{path}.cell", f"unknown cell '{op.cell}'; cells are {', '.join(sorted(cells)) or 'none'}")
    if not (isinstance(s.humans.count, int) and 0 <= s.humans.count <= 50):
        _fail("humans.count", f"must be a whole number from 0 to 50, got {s.humans.count}")
    if not (_number(s.humans.speed) and 0.2 <= s.humans.speed <= 2.5):
        _fail("humans.speed", f"must be a walking speed from 0.2 to 2.5 m/s, got {s.humans.speed}")
    if not (_number(s.humans.perturbations_per_hour) and s.humans.perturbations_per_hour >= 0):
        _fail("humans.perturbations_per_hour", f"must be >= 0, got {s.humans.perturbations_per_hour}")
    if not (_number(s.humans.pause_s) and s.humans.pause_s >= 0):
        _fail("humans.pause_s", f"must be >= 0 s, got {s.humans.pause_s}")
    if not (_number(s.humans.keep_s) and s.humans.keep_s >= 0):
        _fail("humans.keep_s", f"must be >= 0 s, got {s.humans.keep_s}")
    if not (_number(s.network.latency_s) and s.network.latency_s >= 0):
        _fail("network.latency_s", f"must be >= 0 s, got {s.network.latency_s}")
    if not (_number(s.network.loss) and 0 <= s.network.loss < 1):
        _fail("network.loss", f"must be in [0, 1), got {s.network.loss}")


def _check_shapes(s: Scenario) -> None:
    """Per-object numbers: pose lengths, polygons, sizes, enumerations."""
    for i, cell in enumerate(s.cells):
        path = f"cells[{i}]"
        if len(cell.polygon) < 3:
            _fail(f"{path}.polygon", f"a polygon needs at least 3 points [x, y], "
                                     f"got {len(cell.polygon)}")
        for k, point in enumerate(cell.polygon):
            if len(point) != 2 or not all(_number(v) for v in point):
                _fail(f"{path}.polygon[{k}]", f"a point must be [x, y], got {point}")
        area = _signed_area(cell.polygon)
        if abs(area) <= OVERLAP_AREA_TOLERANCE:
            _fail(f"{path}.polygon", "the polygon has no area")
        if area < 0:
            _fail(f"{path}.polygon", "the points run clockwise; list them counter-clockwise")
        _check_positive(cell.height, f"{path}.height", " (m)")
        for j, spot in enumerate(cell.spots):
            sp = f"{path}.spots[{j}]"
            _check_pose(spot.pose, f"{sp}.pose")
            _check_positive(spot.height, f"{sp}.height", " (m)")
            if spot.height - SPOT_TAG_DROP < MIN_TAG_HEIGHT - 1e-9:
                _fail(f"{sp}.height", f"the spot's tag hangs {SPOT_TAG_DROP} m below its table top and "
                      f"would reach below the floor: the height must be >= "
                      f"{SPOT_TAG_DROP + MIN_TAG_HEIGHT:.2f} m, got {spot.height}")
            if spot.role not in SPOT_ROLES:
                _fail(f"{sp}.role", f"unknown role '{spot.role}'; use one of "
                                    f"{', '.join(SPOT_ROLES)}")
    for i, shelf in enumerate(s.warehouse.shelves):
        path = f"warehouse.shelves[{i}]"
        _check_pose(shelf.pose, f"{path}.pose")
        _check_positive(shelf.length, f"{path}.length", " (m)")
        if not (_number(shelf.depth) and shelf.depth >= MIN_SHELF_DEPTH):
            _fail(f"{path}.depth", f"must be >= {MIN_SHELF_DEPTH} m (slot centres sit "
                                   f"{SLOT_INSET} m inside the face), got {shelf.depth}")
        if shelf.slots_per_level < 1:
            _fail(f"{path}.slots_per_level", f"must be >= 1, got {shelf.slots_per_level}")
        width = shelf.length / shelf.slots_per_level
        if width < MIN_SLOT_WIDTH:
            _fail(f"{path}.slots_per_level", f"{shelf.slots_per_level} slots on a "
                  f"{shelf.length} m shelf are {width:.3f} m wide; each needs >= "
                  f"{MIN_SLOT_WIDTH:.2f} m (at most {int(shelf.length // MIN_SLOT_WIDTH)} slots)")
        if not shelf.levels:
            _fail(f"{path}.levels", "a shelf needs at least one level")
        for k, height in enumerate(shelf.levels):
            if not (_number(height) and height >= 0):
                _fail(f"{path}.levels[{k}]", f"must be a height >= 0 m, got {height}")
            if height - SHELF_LIP / 2 < MIN_TAG_HEIGHT - 1e-9:
                _fail(f"{path}.levels[{k}]", f"the slot tags sit on a {SHELF_LIP} m lip below the level and "
                      f"would reach below the floor, where no camera reads them: a level must be >= "
                      f"{SHELF_LIP / 2 + MIN_TAG_HEIGHT:.2f} m, got {height}")
            if k and height - shelf.levels[k - 1] < MIN_LEVEL_GAP:
                _fail(f"{path}.levels[{k}]", f"levels must rise by at least {MIN_LEVEL_GAP} m, "
                      f"got {shelf.levels[k - 1]} then {height}")
    for i, charger in enumerate(s.chargers):
        _check_pose(charger.pose, f"chargers[{i}].pose")
        _check_positive(charger.power_w, f"chargers[{i}].power_w", " (W)")
    for i, robot in enumerate(s.robots):
        path = f"robots[{i}]"
        _check_pose(robot.pose, f"{path}.pose")
        if not 1 <= robot.slots <= len(SLOT_POSITIONS):
            _fail(f"{path}.slots", f"must be in 1..{len(SLOT_POSITIONS)} (the deck has "
                                   f"{len(SLOT_POSITIONS)} slots), got {robot.slots}")
        b = robot.battery
        if not (_number(b.initial) and 0 <= b.initial <= 1):
            _fail(f"{path}.battery.initial", f"state of charge must be in [0, 1], got {b.initial}")
        _check_positive(b.capacity_wh, f"{path}.battery.capacity_wh", " (Wh)")
        for name in ("idle_power_w", "arm_power_w"):
            if not (_number(getattr(b, name)) and getattr(b, name) >= 0):
                _fail(f"{path}.battery.{name}", f"must be >= 0 W, got {getattr(b, name)}")
        if robot.controller not in ("",) + CONTROLLERS:
            _fail(f"{path}.controller", f"unknown controller '{robot.controller}'; use one of "
                  f"{', '.join(CONTROLLERS)}, or leave it empty for the scenario default")


def _check_names(s: Scenario) -> None:
    seen: Dict[str, str] = {}

    def claim(name: str, path: str) -> None:
        if not name:
            _fail(path, "must not be empty")
        if name in seen:
            _fail(path, f"duplicate name '{name}' (also {seen[name]})")
        seen[name] = path

    for i, cell in enumerate(s.cells):
        claim(cell.name, f"cells[{i}].name")
        for j, spot in enumerate(cell.spots):
            claim(spot.name, f"cells[{i}].spots[{j}].name")
    for i, shelf in enumerate(s.warehouse.shelves):
        claim(shelf.name, f"warehouse.shelves[{i}].name")
        if "." in shelf.name:
            _fail(f"warehouse.shelves[{i}].name", "must not contain '.' (slot names are "
                                                  "<shelf>.L<level>S<index>)")
        for level in range(len(shelf.levels)):
            for index in range(shelf.slots_per_level):
                claim(slot_name(shelf.name, level, index), f"warehouse.shelves[{i}].name")
    for i, charger in enumerate(s.chargers):
        claim(charger.name, f"chargers[{i}].name")
    for i, robot in enumerate(s.robots):
        claim(robot.name, f"robots[{i}].name")


def _check_layout(s: Scenario) -> None:
    """Everything on the floor; robots, approach and dock poses in open space; reach."""
    floor = s.floor
    regions = no_go_regions(s)
    for i, cell in enumerate(s.cells):
        _check_on_floor(cell.polygon, floor, f"cells[{i}].polygon", "the cell")
    for i, shelf in enumerate(s.warehouse.shelves):
        _check_on_floor(shelf_rectangle(shelf), floor, f"warehouse.shelves[{i}].pose", "the shelf")
    # No-go regions must not overlap each other (a shelf hidden inside a cell, say).
    region_paths = ([f"cells[{i}].polygon" for i in range(len(s.cells))]
                    + [f"warehouse.shelves[{i}].pose" for i in range(len(s.warehouse.shelves))])
    for b in range(len(regions)):
        for a in range(b):
            (name_a, poly_a), (name_b, poly_b) = regions[a], regions[b]
            if b < len(s.cells):  # cell against cell: a polygon may be non-convex
                shared = max((overlap_area(poly_a, t) for t in _triangles(poly_b)), default=0.0)
            else:
                shared = overlap_area(poly_a, poly_b)
            if shared > OVERLAP_AREA_TOLERANCE:
                kind = "cell" if b < len(s.cells) else "shelf"
                _fail(region_paths[b], f"{kind} '{name_b}' overlaps no-go region '{name_a}'")
    reach = _reach_check()
    for i, cell in enumerate(s.cells):
        for j, spot in enumerate(cell.spots):
            path = f"cells[{i}].spots[{j}].pose"
            _check_on_floor(spot_table_rectangle(spot), floor, path, f"spot '{spot.name}' table")
            location = spot_location(cell, spot)
            _check_approach(location, floor, regions, path, reach, f"spot '{spot.name}'",
                            f"cells[{i}].spots[{j}].height")
    for i, shelf in enumerate(s.warehouse.shelves):
        for location in shelf_locations(shelf):
            level = int(location.name.rsplit(".L", 1)[1].split("S")[0])
            _check_approach(location, floor, regions, f"warehouse.shelves[{i}].pose", reach,
                            f"slot {location.name}", f"warehouse.shelves[{i}].levels[{level}]")
    for i, charger in enumerate(s.chargers):
        footprint = robot_footprint(*pose_xy_yaw(charger.pose))
        path = f"chargers[{i}].pose"
        _check_on_floor(footprint, floor, path, "the robot footprint at the dock pose")
        _check_clear(footprint, regions, path, "the robot footprint at the dock pose")
        station = charger_rectangle(charger)
        _check_on_floor(station, floor, path, f"the charging station ({CHARGER_GAP:.2f} m ahead of the dock pose)")
        _check_clear(station, regions, path, "the charging station ahead of the dock pose")
    footprints = []
    for i, robot in enumerate(s.robots):
        footprint = robot_footprint(*pose_xy_yaw(robot.pose))
        path = f"robots[{i}].pose"
        _check_on_floor(footprint, floor, path, "the robot footprint")
        _check_clear(footprint, regions, path, "robot footprint")
        for k, other in enumerate(footprints):
            if overlaps(other, footprint):
                _fail(path, f"robot '{robot.name}' overlaps robot '{s.robots[k].name}' "
                            f"(robots[{k}]) at the start")
        footprints.append(footprint)


def _check_approach(location: Location, floor, regions, path, reach, what, height_path) -> None:
    footprint = robot_footprint(*location.approach)
    ax, ay, ayaw = location.approach
    pose = f"approach pose ({ax:.2f}, {ay:.2f}, {math.degrees(ayaw):.0f} deg)"
    _check_on_floor(footprint, floor, path, f"{what}: the robot footprint at its {pose}")
    _check_clear(footprint, regions, path, f"{what}: the robot footprint at its {pose}")
    p = grasp_in_arm_base(location)
    if not _reach_with_descent(reach, p):
        heights = [z / 100 for z in range(0, 251)
                   if _reach_with_descent(reach, (p[0], p[1], z / 100 - ARM_MOUNT[2]))]
        span = (f"grasp points between {heights[0]:.2f} and {heights[-1]:.2f} m are reachable"
                if heights else "no height is reachable")
        _fail(height_path, f"{what} is out of the UR5's reach: its grasp point at "
                           f"{location.grasp[2]:.2f} m, or the start of the descent "
                           f"{APPROACH_HEIGHT} m above it, seen from the approach pose, fails "
                           f"tcp_reachable ({span}; a package adds {PACKAGE_SIZE[2]} m to "
                           "the surface height)")


def _check_packages(s: Scenario) -> None:
    names = location_by_name(s)
    held: Dict[str, int] = {}
    known = "a spot name or a shelf slot name like <shelf>.L0S0"
    for i, package in enumerate(s.packages):
        path = f"packages[{i}]"
        if package.location not in names:
            close = difflib.get_close_matches(package.location, list(names), n=1)
            guess = f" (did you mean '{close[0]}'?)" if close else ""
            _fail(f"{path}.location", f"unknown location '{package.location}'{guess}; "
                                      f"use {known}")
        if package.location in held:
            _fail(f"{path}.location", f"location '{package.location}' already holds "
                                      f"packages[{held[package.location]}]; one package per location")
        held[package.location] = i
        if package.destination:
            if package.destination not in names:
                close = difflib.get_close_matches(package.destination, list(names), n=1)
                guess = f" (did you mean '{close[0]}'?)" if close else ""
                _fail(f"{path}.destination", f"unknown location '{package.destination}'"
                                             f"{guess}; use {known}, or leave it empty")
            if package.destination == package.location:
                _fail(f"{path}.destination", f"is the package's own location "
                                             f"'{package.location}'")


def validate(scenario: Scenario) -> None:
    """Raise ScenarioError naming the first problem found, or return."""
    _check_top_level(scenario)
    _check_sensing(scenario)
    _check_mind(scenario)
    _check_people_and_network(scenario)
    _check_shapes(scenario)
    _check_names(scenario)
    _tag_owners(scenario)
    _check_layout(scenario)
    _check_packages(scenario)
    _check_demand(scenario)
