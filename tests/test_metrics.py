"""FleetMetrics: polygon overlap, contacts, and the LeafSystem counting collision onsets."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from troca_drake import robot_geometry as geo
from troca_drake.scenario import rectangle
from troca_drake.systems import metrics as m

UNIT = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
FLOOR = (12.0, 10.0)


def shifted(poly, dx, dy=0.0):
    return poly + [dx, dy]




@pytest.mark.parametrize("other, expected", [
    (shifted(UNIT, 0.5, 0.5), True),            # corner overlap
    (shifted(UNIT, 0.5, 0.0), True),            # overlap with collinear edges
    (UNIT * 0.5 + 0.25, True),                  # contained
    (UNIT * 3.0 - 1.0, True),                   # containing
    (UNIT.copy(), True),                        # identical
    (shifted(UNIT, 2.0), False),                # disjoint
    (shifted(UNIT, 1.0001), False),
    (shifted(UNIT, 1.0001, 1.0001), False),
    pytest.param(shifted(UNIT, 1.0), False, id="touching-edge-east"),
    pytest.param(shifted(UNIT, -1.0), False, id="touching-edge-west"),
    pytest.param(shifted(UNIT, 1.0, 0.5), False, id="touching-part-of-edge"),
    pytest.param(shifted(UNIT, 1.0, 1.0), False, id="touching-corner"),
])
def test_polygons_overlap(other, expected):
    assert m.polygons_overlap(UNIT, other) is expected
    assert m.polygons_overlap(other, UNIT) is expected


def test_crossing_without_vertices_inside():
    # A plus sign: no vertex of one lies inside the other, but the edges cross.
    wide = rectangle(0.0, 0.0, 0.0, 4.0, 1.0)
    tall = rectangle(0.0, 0.0, 0.0, 1.0, 4.0)
    assert m.polygons_overlap(wide, tall)
    rotated = rectangle(0.0, 0.0, math.pi / 4, 4.0, 0.2)
    assert m.polygons_overlap(wide, rotated)


def test_contacts_robot_obstacle_robot_wall():
    block = ("block", rectangle(5.0, 5.0, 0.0, 1.0, 1.0))
    obstacles = [block]
    free = [(2.0, 2.0, 0.0)]
    assert m.contacts(free, obstacles, FLOOR) == set()
    # Nose into the block: base centre 0.5 + 0.445 - 0.05 from its centre.
    into = [(5.0 - 0.5 - geo.BASE_LENGTH / 2 + 0.05, 5.0, 0.0)]
    assert m.contacts(into, obstacles, FLOOR) == {("0", "block")}
    # Just clear of it.
    clear = [(5.0 - 0.5 - geo.BASE_LENGTH / 2 - 0.01, 5.0, 0.0)]
    assert m.contacts(clear, obstacles, FLOOR) == set()
    # The same place, turned 90 degrees: the short side faces the block, clear.
    assert m.contacts([(5.0 - 0.5 - geo.BASE_WIDTH / 2 - 0.01, 5.0, math.pi / 2)], obstacles, FLOOR) == set()
    # Beyond the floor's edge: a wall contact.
    assert m.contacts([(0.3, 5.0, 0.0)], [], FLOOR) == {("0", "wall")}
    assert m.contacts([(6.0, FLOOR[1] - 0.2, 0.0)], [], FLOOR) == {("0", "wall")}
    assert m.contacts([(0.5, 5.0, 0.0)], [], FLOOR) == set()


def test_contacts_between_robots():
    a, b = (5.0, 5.0, 0.0), (5.0 + geo.BASE_LENGTH - 0.05, 5.0, 0.0)
    assert m.contacts([a, b], [], FLOOR) == {("0", "robot1")}
    side = (5.0, 5.0 + geo.BASE_WIDTH + 0.01, 0.0)
    assert m.contacts([a, side], [], FLOOR) == set()
    crossed = (5.3, 5.3, math.pi / 2)
    found = m.contacts([(2.0, 2.0, 0.0), a, crossed], [], FLOOR)
    assert found == {("1", "robot2")}


# ---------------------------------------------------------------- the LeafSystem


@pytest.fixture()
def fleet():
    obstacles = [("block", rectangle(5.0, 8.0, 0.0, 1.0, 1.0))]
    system = m.FleetMetrics(["r1", "r2"], obstacles, FLOOR, [0.8, 0.9], [(2.0, 2.0, 0.0), (2.0, 5.0, 0.0)],
                            period=0.1)
    ctx = system.CreateDefaultContext()
    state = {"r1": [2.0, 2.0, 0.0], "r2": [2.0, 5.0, 0.0]}
    battery = {"r1": 0.8, "r2": 0.9}
    stop = {"r1": 0.0, "r2": 0.0}

    def fix():
        for name in ("r1", "r2"):
            system.GetInputPort(f"{name}.base_state").FixValue(ctx, np.array([*state[name], 0, 0, 0]))
            system.GetInputPort(f"{name}.battery").FixValue(ctx, [battery[name]])
            if system.HasInputPort(f"{name}.protective_stop"):
                system.GetInputPort(f"{name}.protective_stop").FixValue(ctx, [stop[name]])

    fix()
    return system, ctx, Simulator(system, ctx), state, battery, fix, stop


def test_leaf_distance_and_min_battery(fleet):
    system, ctx, sim, state, battery, fix, stop = fleet
    sim.AdvanceTo(0.01)
    s = system.summary(ctx)
    assert s["robots.r1.distance_m"] == 0.0 and s["robots.r1.min_battery"] == pytest.approx(0.8)
    for k in range(1, 11):
        state["r1"] = [2.0 + 0.3 * k, 2.0, 0.0]
        battery["r1"] = 0.8 - 0.01 * k
        battery["r2"] = 0.9 + 0.005 * k        # charging does not raise the minimum
        fix()
        sim.AdvanceTo(0.1 * k + 0.01)
    s = system.summary(ctx)
    assert s["robots.r1.distance_m"] == pytest.approx(3.0)
    assert s["robots.r2.distance_m"] == 0.0
    assert s["robots.r1.min_battery"] == pytest.approx(0.7)
    assert s["robots.r2.min_battery"] == pytest.approx(0.9)
    assert s["safety.collisions"] == 0 and s["safety.collision_events"] == []


def test_leaf_counts_each_contact_onset_once(fleet):
    system, ctx, sim, state, battery, fix, stop = fleet
    sim.AdvanceTo(0.01)
    # r2 drives into r1's side and stays there for a second: one event.
    state["r2"] = [2.0, 2.0 + geo.BASE_WIDTH - 0.05, 0.0]
    fix()
    sim.AdvanceTo(1.01)
    s = system.summary(ctx)
    assert s["safety.collisions"] == 1
    assert s["safety.collision_events"] == [[0.1, "r1", "r2"]]
    # Apart, then back in: a second onset.
    state["r2"] = [2.0, 5.0, 0.0]
    fix()
    sim.AdvanceTo(1.51)
    assert system.summary(ctx)["safety.collisions"] == 1
    state["r2"] = [2.0, 2.0 + geo.BASE_WIDTH - 0.05, 0.0]
    fix()
    sim.AdvanceTo(2.01)
    # r1 hits the block with r2 pushed up against its back: one new onset per pair.
    state["r1"] = [5.0 - 0.5 - geo.BASE_LENGTH / 2 + 0.05, 8.0, 0.0]
    state["r2"] = [state["r1"][0] - geo.BASE_LENGTH + 0.05, 8.0, 0.0]
    fix()
    sim.AdvanceTo(2.51)
    s = system.summary(ctx)
    assert s["safety.collisions"] == 3
    # r1-r2 stayed in contact (no new onset although both moved); r1-block is new.
    assert [e[1:] for e in s["safety.collision_events"]] == [["r1", "r2"], ["r1", "r2"], ["r1", "block"]]
    state["r2"][1] = FLOOR[1] - 0.1
    fix()
    sim.AdvanceTo(3.01)
    s = system.summary(ctx)
    assert s["safety.collisions"] == 4
    assert s["safety.collision_events"][-1][1:] == ["r2", "wall"]


def test_leaf_keeps_at_most_max_events_but_counts_all(fleet):
    system, ctx, sim, state, battery, fix, stop = fleet
    t = 0.0
    for k in range(m.MAX_EVENTS + 5):
        state["r1"] = [0.2, 2.0, 0.0]   # into the west wall
        fix()
        t += 0.1
        sim.AdvanceTo(t + 0.01)
        state["r1"] = [2.0, 2.0, 0.0]
        fix()
        t += 0.1
        sim.AdvanceTo(t + 0.01)
    s = system.summary(ctx)
    assert s["safety.collisions"] == m.MAX_EVENTS + 5
    assert len(s["safety.collision_events"]) == m.MAX_EVENTS


def test_leaf_counts_protective_stops(fleet):
    system, ctx, sim, state, battery, fix, stop = fleet
    if not system.HasInputPort("r1.protective_stop"):
        pytest.skip("FleetMetrics has no protective_stop inputs")
    sim.AdvanceTo(0.01)
    # Two stops of r1: 0.5 s then 0.3 s.
    for held, k in ((1.0, 5), (0.0, 3), (1.0, 3), (0.0, 2)):
        stop["r1"] = held
        fix()
        sim.AdvanceTo(ctx.get_time() + 0.1 * k)
    s = system.summary(ctx)
    assert s["robots.r1.protective_stops"] == 2
    assert s["robots.r1.protective_stop_s"] == pytest.approx(0.8)
    assert s["robots.r2.protective_stops"] == 0 and s["robots.r2.protective_stop_s"] == 0.0
    assert s["safety.protective_stops"] == 2


def test_tag_metrics_count_detections_and_first_identification_distance():
    from troca_drake.interfaces import TagDetection, TagDetections
    from troca_drake.systems.metrics import TagMetrics
    from pydrake.systems.analysis import Simulator
    system = TagMetrics(["r1", "r2"], period=0.2)
    sim = Simulator(system)
    ctx = sim.get_mutable_context()
    port = system.GetInputPort("r1.tag_detections")
    system.GetInputPort("r2.tag_detections").FixValue(ctx, None)
    seen = TagDetections(0.2, left=(TagDetection(7, (3.0, 0.0, 4.0, 0, 0, 0, 1)),),
                         right=(TagDetection(8, (0.0, 1.0, 0.0, 0, 0, 0, 1)),))
    port.FixValue(ctx, seen)
    # The same frame seen at several updates is counted once; a closer sighting of
    # tag 7 later does not change the distance at which it was first identified.
    sim.AdvanceTo(0.5)
    port.FixValue(ctx, TagDetections(0.6, left=(TagDetection(7, (1.0, 0.0, 0.0, 0, 0, 0, 1)),)))
    sim.AdvanceTo(0.7)
    out = system.summary(ctx)
    assert out["tags.detections"] == 3 and out["tags.identified"] == 2
    assert out["tags.distance_to_identification_m.min"] == 1.0   # tag 8
    assert out["tags.distance_to_identification_m.max"] == 5.0   # tag 7, first seen at 5 m
    assert out["robots.r1.tags_identified"] == 2


def test_inventory_metrics_time_a_moved_package_from_its_take():
    """A moved package is missing from its place from the moment it is taken: a robot's
    'missing' report while the person still carries it is a report (it was not counted, the
    perturbation being stamped at the put-down), and the delay runs from the take."""
    from collections import namedtuple
    from troca_drake.simulation import REPORT_WITHIN, inventory_metrics
    from troca_drake.systems.humans import Perturbation
    report = namedtuple("Report", "time tag")
    moved = Perturbation(160.0, 0, 201, "moved", "shelf_1.L0S0", "shelf_1.L1S2", taken_at=100.0)
    removed = Perturbation(1000.0, 1, 202, "removed", "shelf_1.L0S1")
    late = Perturbation(1400.0, 1, 203, "removed", "shelf_1.L0S2")
    assert moved.start == 100.0 and removed.start == 1000.0
    m = inventory_metrics((moved, removed, late), (report(130.0, 201), report(90.0, 202)), 1700.0)
    assert m["inventory.reported"] == 1 and m["inventory.report_delay_s.max"] == 30.0
    # The report of 202 came before it was taken: not a report of this perturbation.  203 is
    # younger than REPORT_WITHIN at the end: not due yet.
    assert m["inventory.perturbations"] == 3 and m["inventory.due"] == 2
    assert 1700.0 - late.start < REPORT_WITHIN <= 1700.0 - removed.start


def test_a_put_down_a_person_undoes_before_any_report_needs_no_report_of_its_own():
    """Seed 19: person_0 put package 212 (taken from shelf_n1 and reported missing) on
    shelf_s1 at 807.6 s, and person_2 took it from there at 822.6 s and carried it 659 s out
    of every camera's sight.  Nothing lay where the registry did not expect it for more than
    those 15 s: the two perturbations net out.  A package moved and then taken away is a
    package removed from where it was first, since its first take."""
    from collections import namedtuple
    from troca_drake.simulation import inventory_metrics, net_perturbations
    from troca_drake.systems.humans import Perturbation
    report = namedtuple("Report", "time tag")
    removed = Perturbation(186.6, 0, 212, "removed", "shelf_n1.L2S0")
    back = Perturbation(807.6, 0, 212, "returned", "shelf_n1.L2S0", "shelf_s1.L0S2")
    again = Perturbation(822.6, 2, 212, "removed", "shelf_s1.L0S2")
    down = Perturbation(1481.4, 2, 212, "returned", "shelf_s1.L0S2", "shelf_n2.L2S1")
    reports = (report(270.0, 212), report(1492.0, 212))
    net, undone = net_perturbations((removed, back, again, down), reports)
    assert net == [removed, down] and undone == 1
    m = inventory_metrics((removed, back, again, down), reports, 1800.0)
    assert (m["inventory.perturbations"], m["inventory.due"], m["inventory.reported"], m["inventory.undone"]) \
        == (2, 2, 2, 1)
    # Reported while it lay there: the put-down stands, and so does the take that followed.
    seen = reports + (report(815.0, 212),)
    assert net_perturbations((removed, back, again, down), seen) == ([removed, back, again, down], 0)
    # Moved A -> B, then taken from B: removed from A, timed from the first take.
    moved = Perturbation(160.0, 0, 201, "moved", "shelf_1.L0S0", "shelf_1.L1S2", taken_at=100.0)
    gone = Perturbation(300.0, 1, 201, "removed", "shelf_1.L1S2")
    (only,), undone = net_perturbations((moved, gone), ())
    assert undone == 1 and (only.kind, only.source, only.start) == ("removed", "shelf_1.L0S0", 100.0)
    # Taken from somewhere else than where it was put down: both stand.
    other = Perturbation(300.0, 1, 201, "removed", "shelf_1.L2S2")
    assert net_perturbations((moved, other), ()) == ([moved, other], 0)
