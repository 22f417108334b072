"""Scenario loading, overrides, validation and the derived layout (troca_drake/scenario.py)."""

import math
from pathlib import Path

import numpy as np
import pytest

from troca_drake import scenario as sc
from troca_drake.robot_geometry import APPROACH_STANDOFF, BASE_LENGTH, BASE_WIDTH, PACKAGE_SIZE
from troca_drake.scenario import ScenarioError, load_scenario, locations, validate

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
ONE_CELL = SCENARIOS / "one_cell.yaml"
PAPER_FACTORY = SCENARIOS / "paper_factory.yaml"


def one_cell_text() -> str:
    return ONE_CELL.read_text()


def variant(old: str, new: str) -> str:
    """one_cell.yaml with one small change; fails loudly if the anchor text moved."""
    text = one_cell_text()
    assert text.count(old) == 1, f"anchor {old!r} not found exactly once in one_cell.yaml"
    return text.replace(old, new)


# ---- shipped scenarios ------------------------------------------------------------


def test_paper_factory_loads_with_the_issue_counts():
    s = load_scenario(str(PAPER_FACTORY))
    assert s.floor.size == [40.0, 25.0]
    assert len(s.cells) >= 3
    assert all(1 <= len(cell.spots) <= 2 for cell in s.cells)
    assert len(s.warehouse.shelves) >= 4
    for shelf in s.warehouse.shelves:
        assert len(shelf.levels) >= 3 and shelf.slots_per_level >= 3
    assert len(s.chargers) >= 2
    assert len(s.packages) >= 12
    assert len(s.robots) >= 3
    assert s.controller == "troca" and s.duration == 180.0     # the TROCA mind is the default
    tags = sc.all_tags(s)
    assert max(tags) < 250 and min(tags) >= 0


def test_paper_factory_packages_at_spots_and_shelves_with_free_destinations():
    s = load_scenario(str(PAPER_FACTORY))
    kinds = {loc.name: loc.kind for loc in locations(s)}
    held = {p.location for p in s.packages}
    assert {kinds[name] for name in held} == {"spot", "shelf_slot"}
    destinations = [p.destination for p in s.packages]
    assert all(destinations), "every package has a destination"
    assert len(set(destinations)) == len(destinations)
    assert not held & set(destinations), "destinations start free"


def test_paper_factory_open_space_clearances():
    """Approach poses sit >= 0.15 m from every no-go region; shelf faces >= 3 m apart."""
    s = load_scenario(str(PAPER_FACTORY))
    regions = sc.no_go_regions(s)
    for loc in locations(s):
        # A slightly larger footprint (a turning margin of 0.1 m at the sides and back)
        # still touches only the served region.
        grown = sc.rectangle(*loc.approach, BASE_LENGTH, BASE_WIDTH + 0.2)
        for name, polygon in regions:
            if name != loc.owner:
                assert not sc.overlaps(polygon, grown), (loc.name, name)
    faces_y = sorted({round(sc.pose_xy_yaw(sh.pose)[1] + sh.depth / 2 * math.sin(
        sc.pose_xy_yaw(sh.pose)[2]), 3) for sh in s.warehouse.shelves})
    assert faces_y[-1] - faces_y[0] >= 3.0


def _clearance_grid(s, resolution):
    """Distance (m) from every grid point of the floor to the nearest wall or no-go region."""
    xs = np.arange(0.0, s.floor.size[0] + 1e-9, resolution)
    ys = np.arange(0.0, s.floor.size[1] + 1e-9, resolution)
    px, py = np.meshgrid(xs, ys, indexing="ij")
    clearance = np.minimum.reduce([px, py, s.floor.size[0] - px, s.floor.size[1] - py])
    for _, polygon in sc.no_go_regions(s):
        inside = np.zeros(px.shape, dtype=bool)
        for a, b in zip(polygon, np.roll(polygon, -1, axis=0)):
            d = b - a
            t = np.clip(((px - a[0]) * d[0] + (py - a[1]) * d[1]) / (d @ d), 0.0, 1.0)
            clearance = np.minimum(clearance, np.hypot(px - a[0] - t * d[0], py - a[1] - t * d[1]))
            # Even-odd rule for points inside the polygon.
            crosses = (a[1] > py) != (b[1] > py)
            x_cross = a[0] + (py - a[1]) * d[0] / np.where(d[1] == 0, 1.0, d[1])
            inside ^= crosses & (px < x_cross)
        clearance[inside] = 0.0
    return clearance


def test_paper_factory_corridors_are_2_5_m_wide_and_connect_every_pose():
    """The open space at >= 1.25 m from walls and no-go regions (a 2.5 m corridor) is
    one connected network, and it reaches 0.8 m behind every approach and dock
    pose and every robot's start."""
    s = load_scenario(str(PAPER_FACTORY))
    resolution = 0.1
    free = _clearance_grid(s, resolution) >= 1.25 - 1e-6
    seeds = []
    for x, y, yaw in ([loc.approach for loc in locations(s)]
                      + [dock for _, _, dock in sc.charger_docks(s)]):
        seeds.append((x - 0.8 * math.cos(yaw), y - 0.8 * math.sin(yaw)))   # backing out
    seeds += [sc.pose_xy_yaw(r.pose)[:2] for r in s.robots]
    cells = [(int(round(x / resolution)), int(round(y / resolution))) for x, y in seeds]
    for (i, j), point in zip(cells, seeds):
        assert free[i, j], f"{point} is not in a 2.5 m corridor"
    reached = np.zeros_like(free)
    reached[cells[0]] = True
    while True:
        grown = reached.copy()
        grown[1:] |= reached[:-1]
        grown[:-1] |= reached[1:]
        grown[:, 1:] |= reached[:, :-1]
        grown[:, :-1] |= reached[:, 1:]
        grown &= free
        if (grown == reached).all():
            break
        reached = grown
    for (i, j), point in zip(cells, seeds):
        assert reached[i, j], f"{point} is cut off from the corridor network"


def test_one_cell_loads():
    s = load_scenario(str(ONE_CELL))
    assert (len(s.robots), len(s.cells), len(s.warehouse.shelves), len(s.chargers),
            len(s.packages)) == (1, 1, 1, 1, 2)
    assert s.duration == 60.0
    spots = {spot.name for spot in s.cells[0].spots}
    assert any(p.location in spots for p in s.packages)
    assert sc.robot_controller(s, s.robots[0]) == "scripted"


def test_data_and_defaults_load_and_validate():
    s = load_scenario(data="name: empty\n")
    assert s.name == "empty" and s.floor.size == [40.0, 25.0] and locations(s) == []
    validate(s)


# ---- derived layout ---------------------------------------------------------------


def test_spot_location_geometry():
    s = load_scenario(str(ONE_CELL))
    loc = sc.location_by_name(s)["a_in"]          # table at (2, 2.75), yaw 90 deg
    assert loc.kind == "spot" and loc.tag == 1 and loc.owner == "cell_a"
    assert loc.grasp == pytest.approx((2.0, 2.75, 0.5 + PACKAGE_SIZE[2], math.pi / 2))
    assert loc.approach == pytest.approx((2.0, 2.75 + APPROACH_STANDOFF, -math.pi / 2))


def test_approach_poses_face_their_grasp_point_at_the_standoff():
    s = load_scenario(str(PAPER_FACTORY))
    for loc in locations(s):
        x, y, yaw = loc.approach
        ahead = np.array([math.cos(yaw), math.sin(yaw)])
        to_grasp = np.array(loc.grasp[:2]) - [x, y]
        assert np.linalg.norm(to_grasp) == pytest.approx(APPROACH_STANDOFF)
        assert to_grasp @ ahead == pytest.approx(APPROACH_STANDOFF), loc.name
        # The package's front face (grasp yaw) faces the robot.
        assert math.cos(loc.grasp[3] - yaw) == pytest.approx(-1.0)
        p = sc.grasp_in_arm_base(loc)
        assert p[1] == pytest.approx(0.0) and sc.reachable(loc)


def test_shelf_slots_names_tags_and_positions():
    s = load_scenario(str(ONE_CELL))
    shelf = s.warehouse.shelves[0]                # centre (8, 9.75), faces -y, 4 m long
    slots = [loc for loc in locations(s) if loc.owner == "shelf_1"]
    assert [loc.name for loc in slots[:4]] == ["shelf_1.L0S0", "shelf_1.L0S1",
                                               "shelf_1.L0S2", "shelf_1.L1S0"]
    assert [loc.tag for loc in slots] == list(range(10, 19))
    face_y = 9.75 - shelf.depth / 2
    for loc in slots:
        assert loc.kind == "shelf_slot"
        assert loc.grasp[1] == pytest.approx(face_y + sc.SLOT_INSET)
        assert loc.approach[1] == pytest.approx(face_y + sc.SLOT_INSET - APPROACH_STANDOFF)
        assert loc.approach[2] == pytest.approx(math.pi / 2)
    xs = sorted({round(loc.grasp[0], 6) for loc in slots})
    assert xs == pytest.approx([6.0 + 4 / 6, 8.0, 10.0 - 4 / 6])
    heights = sorted({round(loc.grasp[2], 6) for loc in slots})
    assert heights == pytest.approx([h + PACKAGE_SIZE[2] for h in shelf.levels])
    assert sc.package_pose(s, s.packages[1]) == slots[0].grasp


def test_no_go_regions_and_overlap_geometry():
    s = load_scenario(str(ONE_CELL))
    names = [name for name, _ in sc.no_go_regions(s)]
    assert names == ["cell_a", "shelf_1"]
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    assert sc.overlap_area(square, square + [0.5, 0.5]) == pytest.approx(0.25)
    assert not sc.overlaps(square, square + [1.0, 0.0])          # touching only
    l_shape = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)
    assert sc.overlap_area(l_shape, square + [1.2, 1.2]) == pytest.approx(0.0)
    assert sc.overlap_area(l_shape, square + [0.5, 0.5]) == pytest.approx(0.75)
    pieces = sc._triangles(l_shape)
    assert sum(abs(sc._signed_area(t)) for t in pieces) == pytest.approx(3.0)
    assert max(sc.overlap_area(square + [1.2, 1.2], t) for t in pieces) == pytest.approx(0.0)
    fp = sc.robot_footprint(1.0, 2.0, math.pi / 2)
    assert fp[:, 0].max() - fp[:, 0].min() == pytest.approx(BASE_WIDTH)
    assert fp[:, 1].max() - fp[:, 1].min() == pytest.approx(BASE_LENGTH)


# ---- overrides --------------------------------------------------------------------


def test_overrides_top_level_nested_and_list_index():
    s = load_scenario(str(ONE_CELL), overrides=[
        "duration=5", "seed=3", "output.replay_fps=2", "robots[0].battery.initial=0.2",
        "robots.0.pose=[6, 6, 90]", "name=3", "warehouse.shelves[0].levels[2]=0.62"])
    assert s.duration == 5.0 and s.seed == 3 and s.output.replay_fps == 2.0
    assert s.robots[0].battery.initial == 0.2 and s.robots[0].battery.capacity_wh == 960.0
    assert s.robots[0].pose == [6.0, 6.0, 90.0] and s.name == "3"
    assert s.warehouse.shelves[0].levels == [0.12, 0.39, 0.62]
    assert s.cells[0].spots[1].name == "a_out", "the rest of the file is untouched"


def test_override_on_data_and_validation_after_override():
    s = load_scenario(data="duration: 10\n", overrides=["floor.size=[12, 10]"])
    assert s.floor.size == [12.0, 10.0]
    with pytest.raises(ScenarioError, match=r"robots\[0\]\.battery\.initial: .*\[0, 1\].*1\.5"):
        load_scenario(str(ONE_CELL), overrides=["robots[0].battery.initial=1.5"])


@pytest.mark.parametrize("override, expected", [
    ("durration=5", ["one_cell.yaml: ", "durration: unknown key", "did you mean 'duration'"]),
    ("robots[0].batery.initial=1", ["robots[0].batery: unknown key", "did you mean 'battery'"]),
    ("robots[4].pose=[1, 1, 0]", ["robots[4]: no such entry", "robots has 1"]),
    ("duration", ["expected key=value"]),
    ("duration=abc", ["duration: expected a number, got 'abc'"]),
    ("robots.name=x", ["robots is a list"]),
])
def test_bad_overrides_error_clearly(override, expected):
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(ONE_CELL), overrides=[override])
    for text in expected:
        assert text in str(info.value)


# ---- malformed scenarios ----------------------------------------------------------

MALFORMED = {
    "unknown key": (
        "    slots: 4\n", "    slots: 4\n    wheels: 2\n",
        ["robots[0].wheels: unknown key", "valid keys of Robot"]),
    "unknown key, misspelt": (
        "duration: 60.0", "duraton: 60.0",
        ["duraton: unknown key", "did you mean 'duration'"]),
    "wrong type": (
        "duration: 60.0", "duration: sixty",
        ["duration: expected a number, got 'sixty'"]),
    "wrong type, list for a mapping": (
        "    battery: {capacity_wh: 960.0, initial: 0.8, idle_power_w: 60.0, arm_power_w: 150.0}",
        "    battery: [0.8]",
        ["robots[0].battery: expected a mapping of Battery keys"]),
    "duplicate tag": (
        "{name: charger_1, tag: 30,", "{name: charger_1, tag: 201,",
        ["packages[1].tag: duplicate AR-tag id 201", "chargers[0].tag", "charger charger_1"]),
    "duplicate tag with a shelf slot": (
        "{name: a_out, tag: 2,", "{name: a_out, tag: 14,",
        ["warehouse.shelves[0].first_tag: duplicate AR-tag id 14", "shelf_1.L1S1",
         "cells[0].spots[1].tag"]),
    "tag too large": (
        "    tag: 40\n", "    tag: 1200\n",
        ["robots[0].tag: AR-tag id 1200", "DICT_4X4_1000", "0..999"]),
    "duplicate name": (
        "{name: charger_1,", "{name: a_in,",
        ["chargers[0].name: duplicate name 'a_in'", "cells[0].spots[0].name"]),
    "off the floor": (
        "    pose: [6.0, 5.0, 0.0]", "    pose: [11.9, 5.0, 0.0]",
        ["robots[0].pose: the robot footprint leaves the floor", "[0, 12] x [0, 10]"]),
    "cell off the floor": (
        "[4.0, 0.0], [4.0, 3.0]", "[13.0, 0.0], [4.0, 3.0]",
        ["cells[0].polygon: the cell leaves the floor"]),
    "robot in a cell": (
        "    pose: [6.0, 5.0, 0.0]", "    pose: [2.0, 1.5, 0.0]",
        ["robots[0].pose: robot footprint overlaps no-go region 'cell_a'"]),
    "spot approach in a shelf": (
        "pose: [2.0, 2.75, 90.0]", "pose: [8.0, 8.5, 90.0]",
        ["cells[0].spots[0].pose: spot 'a_in'", "approach pose", "no-go region 'shelf_1'"]),
    "charging station through the wall": (
        "pose: [11.0, 5.0, 0.0]", "pose: [11.4, 5.0, 0.0]",
        ["chargers[0].pose: the charging station", "leaves the floor"]),
    "charger dock in a cell": (
        "pose: [11.0, 5.0, 0.0]", "pose: [3.0, 1.0, 0.0]",
        ["chargers[0].pose: the robot footprint at the dock pose overlaps no-go region "
         "'cell_a'"]),
    "package at unknown location": (
        "location: a_in,", "location: a_inn,",
        ["packages[0].location: unknown location 'a_inn'", "did you mean 'a_in'"]),
    "unknown destination": (
        "destination: a_out}", "destination: shelf_1.L3S0}",
        ["packages[1].destination: unknown location 'shelf_1.L3S0'"]),
    "two packages at one location": (
        "location: shelf_1.L0S0,", "location: a_in,",
        ["packages[1].location: location 'a_in' already holds packages[0]"]),
    "slot out of reach": (
        "levels: [0.12, 0.39, 0.66]", "levels: [0.12, 0.39, 1.6]",
        ["warehouse.shelves[0].levels[2]: slot shelf_1.L2S0 is out of the UR5's reach",
         "1.72 m", "reachable"]),
    "slot tags below the floor": (
        "levels: [0.12, 0.39, 0.66]", "levels: [0.10, 0.35, 0.60]",
        ["warehouse.shelves[0].levels[0]: the slot tags sit on a 0.12 m lip", "below the floor",
         "must be >= 0.12 m, got 0.1"]),
    "spot tag below the floor": (
        "role: both, height: 0.5}\n      - {name: a_out", "role: both, height: 0.1}\n      - {name: a_out",
        ["cells[0].spots[0].height: the spot's tag", "below the floor", ">= 0.14 m, got 0.1"]),
    "spot out of reach": (
        "role: both, height: 0.5}\n      - {name: a_out", "role: both, height: 1.4}\n      - {name: a_out",
        ["cells[0].spots[0].height: spot 'a_in' is out of the UR5's reach"]),
    "bad controller": (
        "controller: scripted", "controller: soar",
        ["controller: unknown controller 'soar'", "scripted, baseline, troca"]),
    "bad robot controller": (
        '    controller: ""', "    controller: manual",
        ["robots[0].controller: unknown controller 'manual'"]),
    "battery initial 1.5": (
        "initial: 0.8", "initial: 1.5",
        ["robots[0].battery.initial: state of charge must be in [0, 1], got 1.5"]),
    "negative duration": (
        "duration: 60.0", "duration: -1.0",
        ["duration: must be positive", "-1.0"]),
    "zero time step": (
        "time_step: 0.05", "time_step: 0",
        ["time_step: must be positive"]),
    "bad pose length": (
        "    pose: [6.0, 5.0, 0.0]", "    pose: [6.0, 5.0]",
        ["robots[0].pose: a pose must be [x, y, yaw_deg] (3 numbers), got 2"]),
    "polygon with two points": (
        "polygon: [[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]",
        "polygon: [[0.0, 0.0], [4.0, 0.0]]",
        ["cells[0].polygon: a polygon needs at least 3 points"]),
    "clockwise polygon": (
        "polygon: [[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]",
        "polygon: [[0.0, 3.0], [4.0, 3.0], [4.0, 0.0], [0.0, 0.0]]",
        ["cells[0].polygon: the points run clockwise"]),
    "too many slots": (
        "    slots: 4\n", "    slots: 6\n",
        ["robots[0].slots: must be in 1..4"]),
    "shallow shelf": (
        "      depth: 0.5\n", "      depth: 0.2\n",
        ["warehouse.shelves[0].depth: must be >= 0.3"]),
    "robots overlap": (
        "    controller: \"\"\n",
        "    controller: \"\"\n  - {name: troca_2, tag: 41, pose: [6.5, 5.2, 90.0]}\n",
        ["robots[1].pose: robot 'troca_2' overlaps robot 'troca_1'"]),
    "shelf inside a cell": (
        "      pose: [8.0, 9.75, -90.0]", "      pose: [2.0, 1.5, -90.0]",
        ["warehouse.shelves[0].pose: shelf 'shelf_1' overlaps no-go region 'cell_a'"]),
    "robot in the notch of an L-shaped cell": (
        "polygon: [[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]",
        "polygon: [[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]\n  - name: cell_l\n"
        "    polygon: [[5, 3], [9, 3], [9, 4], [7, 4], [7, 7], [5, 7]]",
        ["robots[0].pose: robot footprint overlaps no-go region 'cell_l'"]),
    "YAML syntax error": (
        "  size: [12.0, 10.0]", "  size: [12.0, 10.0",
        ["YAML syntax error at line"]),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_scenarios_name_the_key_path_and_problem(case):
    old, new, expected = MALFORMED[case]
    with pytest.raises(ScenarioError) as info:
        load_scenario(data=variant(old, new))
    message = str(info.value)
    assert "\n" not in message.strip() or case == "YAML syntax error"
    for text in expected:
        assert text in message, f"{case}: {text!r} not in {message!r}"


def test_file_errors_start_with_the_file_name(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(variant("initial: 0.8", "initial: 1.5"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(bad))
    assert str(info.value).startswith(f"{bad}: robots[0].battery.initial: ")


def test_missing_file():
    with pytest.raises(ScenarioError, match=r"^/no/such/dir/factory\.yaml: cannot read"):
        load_scenario("/no/such/dir/factory.yaml")


def test_not_a_mapping_and_both_sources():
    with pytest.raises(ScenarioError, match="expected a mapping"):
        load_scenario(data="- 1\n- 2\n")
    with pytest.raises(ScenarioError, match="exactly one of filename and data"):
        load_scenario(str(ONE_CELL), data="name: x")


def test_validate_checks_a_scenario_built_in_code():
    s = load_scenario(str(ONE_CELL))
    s.packages[1].location = "shelf_1.L9S9"
    with pytest.raises(ScenarioError, match=r"^packages\[1\]\.location: unknown location"):
        validate(s)
