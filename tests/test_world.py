"""The factory floor: add_world's SceneGraph geometry, prism_obj meshes, static_obstacles."""

import collections

import numpy as np
import pytest
import yaml
from pydrake.geometry import Role
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.framework import DiagramBuilder

from troca_drake.scenario import (charger_rectangle, load_scenario, locations, shelf_rectangle,
                                  spot_table_rectangle)
from troca_drake.systems import world as w
from troca_drake.systems.tags import tag_geometry_name, tag_id_of_geometry


def _world(scenario, cache_dir):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.01), builder)
    info = w.add_world(plant, scenario, str(cache_dir))
    plant.Finalize()
    return plant, scene_graph, info


def _names_by_role(scene_graph):
    inspector = scene_graph.model_inspector()
    counts = {role: collections.Counter() for role in (Role.kProximity, Role.kIllustration, Role.kPerception)}
    for g in inspector.GetAllGeometryIds():
        for role in counts:
            if inspector.GetProperties(g, role) is not None:
                counts[role][inspector.GetName(g)] += 1
    return inspector, counts


@pytest.fixture(scope="module")
def one_cell_world(one_cell, tmp_path_factory):
    return _world(one_cell, tmp_path_factory.mktemp("world_cache"))


def test_every_object_has_geometry(one_cell, one_cell_world):
    _, scene_graph, _ = one_cell_world
    _, counts = _names_by_role(scene_graph)
    visual, proximity = counts[Role.kIllustration], counts[Role.kProximity]
    # Floor: seen, not collided with.
    assert visual["floor"] == 1 and proximity["floor"] == 0
    for wall in ("wall_south", "wall_north", "wall_west", "wall_east"):
        assert visual[wall] == 1 and proximity[wall] == 1
    for cell in one_cell.cells:
        prisms = [n for n in visual if n.startswith(f"cell_{cell.name}_")]
        assert len(prisms) >= 1 and all(proximity[n] == 1 for n in prisms)
        for spot in cell.spots:
            assert visual[f"spot_{spot.name}"] == 1 and proximity[f"spot_{spot.name}"] == 1
            tag = tag_geometry_name(f"spot_{spot.name}", spot.tag)
            assert visual[tag] == 1 and proximity[tag] == 0
    slots = [loc for loc in locations(one_cell) if loc.kind == "shelf_slot"]
    assert len(slots) == 9
    for loc in slots:
        assert visual[tag_geometry_name(f"slot_{loc.name}", loc.tag)] == 1
    for shelf in one_cell.warehouse.shelves:
        for level in range(len(shelf.levels)):
            assert proximity[f"shelf_{shelf.name}_board{level}"] == 1
            assert proximity[f"shelf_{shelf.name}_lip{level}"] == 1
        posts = [n for n in proximity if n.startswith(f"shelf_{shelf.name}_post")]
        assert len(posts) == 4 and proximity[f"shelf_{shelf.name}_back"] == 1
    for charger in one_cell.chargers:
        assert proximity[f"charger_{charger.name}"] == 1
        assert visual[tag_geometry_name(f"charger_{charger.name}", charger.tag)] == 1
    # Every visual is also visible to cameras; names are unique per role.
    assert set(counts[Role.kPerception]) == set(visual)
    assert max(visual.values()) == 1 and max(proximity.values()) == 1


def test_tag_geometry_names_carry_the_right_tag_ids(one_cell, one_cell_world):
    _, scene_graph, _ = one_cell_world
    _, counts = _names_by_role(scene_graph)
    ids = sorted(i for i in (tag_id_of_geometry(n) for n in counts[Role.kIllustration]) if i is not None)
    # Every spot, shelf slot and charger tag, once each (packages and robots are not world geometry).
    expected = [s.tag for c in one_cell.cells for s in c.spots] + [c.tag for c in one_cell.chargers]
    expected += [loc.tag for loc in locations(one_cell) if loc.kind == "shelf_slot"]
    assert ids == sorted(expected)
    assert tag_id_of_geometry("floor") is None


def test_everything_is_anchored_to_the_world(one_cell_world):
    plant, scene_graph, _ = one_cell_world
    inspector = scene_graph.model_inspector()
    world_frame = plant.GetBodyFrameIdOrThrow(plant.world_body().index())
    ids = inspector.GetAllGeometryIds()
    assert len(ids) > 40
    assert all(inspector.GetFrameId(g) == world_frame for g in ids)
    assert plant.num_positions() == 0


def test_world_info(one_cell, one_cell_world, tmp_path):
    _, _, info = one_cell_world
    assert info.locations == tuple(locations(one_cell))
    assert info.tag_dictionary.startswith("DICT_4X4")
    from troca_drake.scenario import all_tags
    assert max(all_tags(one_cell)) == 201
    assert sorted(all_tags(one_cell)) == sorted(
        [1, 2, 30, 40, 200, 201] + list(range(10, 19)))


def test_geometry_is_placed_where_the_scenario_says(one_cell, one_cell_world):
    _, scene_graph, _ = one_cell_world
    inspector = scene_graph.model_inspector()
    by_name = {inspector.GetName(g): g for g in inspector.GetAllGeometryIds(Role.kProximity)}
    spot = one_cell.cells[0].spots[0]
    X = inspector.GetPoseInFrame(by_name[f"spot_{spot.name}"])
    assert X.translation()[:2] == pytest.approx(spot.pose[:2])
    # The table top is where a package's bottom stands.
    box = inspector.GetShape(by_name[f"spot_{spot.name}"])
    assert X.translation()[2] + box.height() / 2 == pytest.approx(spot.height)
    sx, sy = one_cell.floor.size
    wall = inspector.GetPoseInFrame(by_name["wall_east"]).translation()
    assert wall[0] == pytest.approx(sx + one_cell.floor.wall_thickness / 2)
    assert wall[1] == pytest.approx(sy / 2)


def test_non_convex_cell_and_two_chargers(one_cell_text, tmp_path):
    raw = yaml.safe_load(one_cell_text)
    # An L-shaped cell (its spots still on its edges) and a second charger.
    raw["cells"][0]["polygon"] = [[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [1.0, 3.0], [1.0, 1.0], [0.0, 1.0]]
    raw["chargers"].append({"name": "charger_2", "tag": 31, "pose": [11.0, 2.0, 0.0], "power_w": 320.0})
    scenario = load_scenario(data=yaml.safe_dump(raw))
    _, scene_graph, _ = _world(scenario, tmp_path)
    _, counts = _names_by_role(scene_graph)
    prisms = [n for n in counts[Role.kProximity] if n.startswith("cell_cell_a_")]
    assert len(prisms) == 4           # a hexagon splits into 4 triangles
    assert counts[Role.kProximity]["charger_charger_2"] == 1
    assert counts[Role.kIllustration][tag_geometry_name("charger_charger_2", 31)] == 1


# ---------------------------------------------------------------- prism_obj


def _read_obj(path):
    verts, faces = [], []
    for line in open(path):
        parts = line.split()
        if parts and parts[0] == "v":
            verts.append([float(v) for v in parts[1:4]])
        elif parts and parts[0] == "f":
            faces.append([int(i.split("/")[0]) - 1 for i in parts[1:]])
    return np.array(verts), faces


def test_prism_obj_is_a_closed_outward_mesh(tmp_path):
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])   # counter-clockwise
    path = w.prism_obj(square, 1.5, str(tmp_path))
    verts, faces = _read_obj(path)
    assert len(verts) == 8 and len(faces) == 6
    assert sorted(set(verts[:, 2])) == [0.0, 1.5]
    # Closed and consistently oriented: each directed edge appears once, its reverse once.
    edges = collections.Counter()
    for f in faces:
        for i in range(len(f)):
            edges[(f[i], f[(i + 1) % len(f)])] += 1
    assert all(n == 1 for n in edges.values())
    assert all((b, a) in edges for a, b in edges)
    # Outward normals: the enclosed volume (divergence theorem) is +area*height.
    volume = 0.0
    for f in faces:
        for k in range(1, len(f) - 1):
            a, b, c = verts[f[0]], verts[f[k]], verts[f[k + 1]]
            volume += np.dot(a, np.cross(b, c)) / 6.0
    assert volume == pytest.approx(2.0 * 1.5)
    # Bottom face looks down, top face up.
    normal = lambda f: np.cross(verts[f[1]] - verts[f[0]], verts[f[2]] - verts[f[0]])
    bottom = [f for f in faces if all(verts[i][2] == 0.0 for i in f)][0]
    top = [f for f in faces if all(verts[i][2] == 1.5 for i in f)][0]
    assert normal(bottom)[2] < 0 < normal(top)[2]


def test_prism_obj_is_cached_by_content(tmp_path):
    tri = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
    a = w.prism_obj(tri, 1.0, str(tmp_path))
    b = w.prism_obj(tri, 1.0, str(tmp_path))
    c = w.prism_obj(tri, 2.0, str(tmp_path))
    assert a == b and a != c
    verts, faces = _read_obj(c)
    assert len(verts) == 6 and len(faces) == 5


# ---------------------------------------------------------------- static_obstacles


def test_static_obstacles(one_cell):
    obstacles = w.static_obstacles(one_cell)
    names = [n for n, _ in obstacles]
    assert len(names) == len(set(names))
    # 1 cell + 1 shelf + 2 spot tables + 1 charger.
    assert len(obstacles) == 5
    by_name = dict(obstacles)
    assert by_name["cell_a"] == pytest.approx(np.array(one_cell.cells[0].polygon))
    assert by_name["shelf_1"] == pytest.approx(shelf_rectangle(one_cell.warehouse.shelves[0]))
    for spot in one_cell.cells[0].spots:
        matches = [poly for n, poly in obstacles if spot.name in n and n != "cell_a"]
        assert len(matches) == 1 and matches[0] == pytest.approx(spot_table_rectangle(spot))
    charger = one_cell.chargers[0]
    matches = [poly for n, poly in obstacles if charger.name in n]
    assert len(matches) == 1 and matches[0] == pytest.approx(charger_rectangle(charger))
    # The charger stands ahead of the dock pose, clear of a robot docked there.
    cx, cy, _ = charger.pose
    assert matches[0][:, 0].min() > cx
    for _, poly in obstacles:
        assert poly.shape[1] == 2 and len(poly) >= 3


def test_prism_normals_point_out(tmp_path):
    """VTK needs normals; each side face's normal points away from the prism."""
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])
    path = w.prism_obj(square, 1.5, str(tmp_path))
    lines = open(path).read().split("\n")
    normals = [list(map(float, l.split()[1:])) for l in lines if l.startswith("vn ")]
    verts, faces = _read_obj(path)
    face_normals = [int(l.split()[1].split("//")[1]) - 1 for l in lines if l.startswith("f ")]
    centre = verts.mean(axis=0)
    for f, k in zip(faces, face_normals):
        outward = verts[f].mean(axis=0) - centre
        assert np.dot(outward, normals[k]) > 0
