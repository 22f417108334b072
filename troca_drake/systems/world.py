"""The factory floor as anchored geometry (paper section 3, Fig. 1; 5.1).

Floor, walls, processing cells (no-go blocks with pickup/delivery spot tables
in front), warehouse shelves with levels, and charging stations, each marked
with its AR tag.  Everything is registered on the plant's world body, so it
never moves and SceneGraph (renderers, ray casters, Meshcat) sees it.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.geometry import (Box, Convex, GeometryInstance, IllustrationProperties,
                              MakePhongIllustrationProperties, Mesh, PerceptionProperties,
                              ProximityProperties, Rgba, SceneGraph)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant

from troca_drake import robot_geometry as geo
from troca_drake.scenario import (CHARGER_GAP, CHARGER_SIZE, SHELF_LIP, SPOT_TABLE_SIZE, SPOT_TAG_DROP,
                                  TAG_SIDE_LOCATION, Location, Scenario,
                                  _triangles, all_tags, charger_rectangle, locations, no_go_regions,
                                  spot_table_rectangle)
from troca_drake.systems import tags

FLOOR_COLOR = [0.70, 0.71, 0.72, 1.0]
WALL_COLOR = [0.55, 0.57, 0.60, 1.0]
CELL_COLORS = ([0.80, 0.52, 0.30, 0.9], [0.36, 0.58, 0.42, 0.9], [0.52, 0.45, 0.68, 0.9],
               [0.72, 0.40, 0.42, 0.9], [0.36, 0.50, 0.70, 0.9])
SPOT_COLOR = [0.25, 0.6, 0.3, 1.0]
SHELF_FRAME_COLOR = [0.15, 0.3, 0.65, 1.0]
SHELF_BOARD_COLOR = [0.75, 0.6, 0.4, 1.0]
CHARGER_COLOR = [0.95, 0.8, 0.1, 1.0]

SPOT_TABLE = SPOT_TABLE_SIZE[0]  # m, square spot table
SHELF_BOARD = 0.03         # m, board thickness


@dataclass(frozen=True)
class WorldInfo:
    """What later build steps need from the world."""

    locations: tuple[Location, ...]
    tag_dictionary: str
    cache_dir: str


def _X(x: float, y: float, z: float, yaw: float = 0.0) -> RigidTransform:
    return RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, z])


def prism_obj(polygon: np.ndarray, height: float, cache_dir: str) -> str:
    """Write a closed prism OBJ (with face normals, which VTK needs) of a convex
    CCW 2D polygon extruded from 0 to height."""
    pts = np.asarray(polygon, dtype=float)
    n = len(pts)
    lines = ["# troca-drake prism"]
    lines += [f"v {x:.6f} {y:.6f} 0" for x, y in pts]
    lines += [f"v {x:.6f} {y:.6f} {height:.6f}" for x, y in pts]
    lines += ["vn 0 0 -1", "vn 0 0 1"]
    for i in range(n):
        (x1, y1), (x2, y2) = pts[i], pts[(i + 1) % n]
        length = math.hypot(x2 - x1, y2 - y1) or 1.0
        lines.append(f"vn {(y2 - y1) / length:.6f} {-(x2 - x1) / length:.6f} 0")
    lines.append("f " + " ".join(f"{i + 1}//1" for i in reversed(range(n))))
    lines.append("f " + " ".join(f"{n + i + 1}//2" for i in range(n)))
    for i in range(n):
        j = (i + 1) % n
        k = 3 + i
        lines.append(f"f {i + 1}//{k} {j + 1}//{k} {n + j + 1}//{k} {n + i + 1}//{k}")
    text = "\n".join(lines) + "\n"
    digest = hashlib.sha1(text.encode()).hexdigest()[:16]
    path = Path(cache_dir) / "meshes" / f"prism_{digest}.obj"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return str(path)


class _Registrar:
    """Registers anchored visual + proximity geometry with unique names.

    Visuals go on the plant's world body.  Proximity geometry (what the laser
    ray caster sees) is registered under a SceneGraph source of its own: the
    plant then owns no collision geometry and never evaluates the contact query
    at its steps, which nothing in the factory needs (see docs/architecture.md).
    """

    def __init__(self, plant: MultibodyPlant, scene_graph: SceneGraph | None, dictionary: str, cache_dir: str):
        self.plant = plant
        self.scene_graph = scene_graph
        self.source_id = scene_graph.RegisterSource("world_proximity") if scene_graph is not None else None
        self.body = plant.world_body()
        self.dictionary = dictionary
        self.cache_dir = cache_dir

    def proximity(self, name: str, X: RigidTransform, shape) -> None:
        if self.scene_graph is None:  # no SceneGraph given: plant collision geometry
            self.plant.RegisterCollisionGeometry(self.body, X, shape, name, CoulombFriction(0.5, 0.5))
            return
        instance = GeometryInstance(X, shape, name)
        instance.set_proximity_properties(ProximityProperties())
        self.scene_graph.RegisterAnchoredGeometry(self.source_id, instance)

    def solid(self, name: str, X: RigidTransform, shape, color, collide: bool = True) -> None:
        self.plant.RegisterVisualGeometry(self.body, X, shape, name, np.array(color))
        if collide:
            self.proximity(name, X, shape)

    def box(self, name: str, X: RigidTransform, size, color, collide: bool = True) -> None:
        self.solid(name, X, Box(*size), color, collide)

    def tag(self, name: str, tag_id: int, X: RigidTransform, side: float) -> None:
        """A tag quad; its mesh faces its local +z."""
        path = tags.tag_mesh(tag_id, self.dictionary, side, self.cache_dir)
        instance = GeometryInstance(X, Mesh(path), tags.tag_geometry_name(name, tag_id))
        # The mesh's own material (its MTL and texture) only: no extra properties.
        instance.set_illustration_properties(IllustrationProperties())
        instance.set_perception_properties(PerceptionProperties())
        self.plant.RegisterVisualGeometry(self.body, instance)


def solid_instance(X: RigidTransform, shape, name: str, color) -> GeometryInstance:
    """A geometry every sensor sees: illustration, perception (coloured) and proximity roles."""
    instance = GeometryInstance(X, shape, name)
    instance.set_illustration_properties(MakePhongIllustrationProperties(color))
    instance.set_proximity_properties(ProximityProperties())
    perception = PerceptionProperties()
    perception.AddProperty("phong", "diffuse", Rgba(*color))
    instance.set_perception_properties(perception)
    return instance


def shelf_boxes(shelf) -> list[tuple[str, tuple[float, float, float, float], tuple[float, float, float]]]:
    """The boxes a shelf is built of: (name, centre (x, y, z, yaw), size along the shelf's
    depth, length and height).  Each level is a board with a lip on the face side that
    carries the slot tags; four posts and a back panel frame them."""
    x, y, yaw_deg = shelf.pose
    yaw = math.radians(yaw_deg)
    top = max(shelf.levels) + 0.45
    c, s = math.cos(yaw), math.sin(yaw)
    boxes = []
    for level, z in enumerate(shelf.levels):
        boxes.append((f"shelf_{shelf.name}_board{level}", (x, y, z - SHELF_BOARD / 2, yaw),
                      (shelf.depth, shelf.length, SHELF_BOARD)))
        fx, fy = x + c * (shelf.depth / 2 - 0.01), y + s * (shelf.depth / 2 - 0.01)
        boxes.append((f"shelf_{shelf.name}_lip{level}", (fx, fy, z - SHELF_LIP / 2, yaw),
                      (0.02, shelf.length, SHELF_LIP)))
    for k, offset in enumerate((-shelf.length / 2, shelf.length / 2)):
        for j, depth in enumerate((-shelf.depth / 2, shelf.depth / 2)):
            boxes.append((f"shelf_{shelf.name}_post{k}{j}", (x + c * depth - s * offset, y + s * depth + c * offset,
                                                              top / 2, yaw), (0.05, 0.05, top)))
    boxes.append((f"shelf_{shelf.name}_back", (x - c * (shelf.depth / 2), y - s * (shelf.depth / 2), top / 2, yaw),
                  (0.02, shelf.length, top)))
    return boxes


def location_tag_point(loc) -> tuple[float, float, float, float]:
    """(x, y, z, facing yaw) of a location's own tag: on the side of a spot's table, or on
    the board lip in front of a shelf slot.  A location's yaw points from it to the robot
    that serves it, and its tag faces that way."""
    gx, gy, gz, yaw = loc.grasp
    top = gz - geo.PACKAGE_SIZE[2]
    d, z = (SPOT_TABLE / 2 + 0.002, top - SPOT_TAG_DROP) if loc.kind == "spot" else (0.15 + 0.002, top - SHELF_LIP / 2)
    return gx + math.cos(yaw) * d, gy + math.sin(yaw) * d, z, yaw


def facing_tag_pose(x: float, y: float, z: float, yaw: float) -> RigidTransform:
    """A tag standing upright at (x, y, z) whose face looks along yaw."""
    # Quad +z -> horizontal direction yaw; quad +y -> world up (so it reads upright).
    R = RotationMatrix.MakeZRotation(yaw) @ RotationMatrix.MakeYRotation(math.pi / 2) \
        @ RotationMatrix.MakeZRotation(math.pi / 2)
    return RigidTransform(R, [x, y, z])


def add_world(plant: MultibodyPlant, scenario: Scenario, cache_dir: str | None = None, *,
              scene_graph: SceneGraph | None = None) -> WorldInfo:
    """Register the whole static factory on the plant's world body."""
    cache_dir = cache_dir or tags.default_cache_dir()
    _, dictionary = tags.dictionary_for(max(all_tags(scenario), default=0))
    reg = _Registrar(plant, scene_graph, dictionary, cache_dir)
    sx, sy = scenario.floor.size
    t, h = scenario.floor.wall_thickness, scenario.floor.wall_height

    reg.box("floor", _X(sx / 2, sy / 2, -0.05), (sx + 2 * t, sy + 2 * t, 0.1), FLOOR_COLOR, collide=False)
    for name, x, y, w, d in (("wall_south", sx / 2, -t / 2, sx + 2 * t, t),
                             ("wall_north", sx / 2, sy + t / 2, sx + 2 * t, t),
                             ("wall_west", -t / 2, sy / 2, t, sy),
                             ("wall_east", sx + t / 2, sy / 2, t, sy)):
        reg.box(name, _X(x, y, h / 2), (w, d, h), WALL_COLOR)

    for i, cell in enumerate(scenario.cells):
        # A cell may be non-convex: one convex prism per triangle of its polygon.
        for k, triangle in enumerate(_triangles(np.array(cell.polygon, dtype=float))):
            mesh = prism_obj(np.asarray(triangle), cell.height, cache_dir)
            name = f"cell_{cell.name}_{k}"
            reg.plant.RegisterVisualGeometry(reg.body, RigidTransform(), Mesh(mesh), name,
                                             np.array(CELL_COLORS[i % len(CELL_COLORS)]))
            reg.proximity(name, RigidTransform(), Convex(mesh))

    locs = locations(scenario)
    for loc in locs:
        gx, gy, gz, gyaw = loc.grasp
        top = gz - geo.PACKAGE_SIZE[2]
        if loc.kind == "spot":
            reg.box(f"spot_{loc.name}", _X(gx, gy, top / 2, gyaw), (SPOT_TABLE, SPOT_TABLE, top), SPOT_COLOR)
        owner = "spot" if loc.kind == "spot" else "slot"
        reg.tag(f"{owner}_{loc.name}", loc.tag, facing_tag_pose(*location_tag_point(loc)), TAG_SIDE_LOCATION)

    for shelf in scenario.warehouse.shelves:
        for name, (x, y, z, yaw), size in shelf_boxes(shelf):
            color = SHELF_BOARD_COLOR if "_board" in name or "_lip" in name else SHELF_FRAME_COLOR
            reg.box(name, _X(x, y, z, yaw), size, color)

    for charger in scenario.chargers:
        x, y, yaw_deg = charger.pose
        yaw = math.radians(yaw_deg)
        c, s = math.cos(yaw), math.sin(yaw)
        # The station stands just ahead of the docked robot's front.
        d = CHARGER_GAP + CHARGER_SIZE[0] / 2
        cx, cy = x + c * d, y + s * d
        reg.box(f"charger_{charger.name}", _X(cx, cy, CHARGER_SIZE[2] / 2, yaw), CHARGER_SIZE, CHARGER_COLOR)
        f = d - CHARGER_SIZE[0] / 2 - 0.002
        reg.tag(f"charger_{charger.name}", charger.tag,
                facing_tag_pose(x + c * f, y + s * f, 0.32, yaw + math.pi), 0.16)

    return WorldInfo(locations=tuple(locs), tag_dictionary=dictionary, cache_dir=cache_dir)


def static_obstacles(scenario: Scenario) -> list[tuple[str, np.ndarray]]:
    """Footprints (name, Nx2 polygon) of everything anchored that a robot must not touch."""
    out = list(no_go_regions(scenario))
    out += [(f"spot {spot.name}", spot_table_rectangle(spot)) for cell in scenario.cells for spot in cell.spots]
    out += [(charger.name, charger_rectangle(charger)) for charger in scenario.chargers]
    return out
