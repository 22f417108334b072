"""System 2's codelets (troca_drake/mind/system2/codelets.py): pure procs and LeafSystems.

PlanRequestAttention -> Goal, SaliencyAttention -> CurrentPerception, MapUpdater ->
VisuoSpatialMemory, Planning (Soar + A*) -> Plan, Consciousness -> the broadcast that
only the requesting multistep codelet adopts (multistep.ask_system2).
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from troca_drake import factory
from troca_drake.mind import multistep as ms
from troca_drake.mind.memories import (CurrentPerception, Goal, Grant, PerceivedObstacle, PerceivedTag, Percept,
                                       Plan, PlanRequest, VisuoSpatialMemory)
from troca_drake.mind.memory import MemoryObject
from troca_drake.mind.motivation import drive_memory
from troca_drake.mind.perception import FactoryMap
from troca_drake.mind.system2 import codelets as s2
from troca_drake.navigation import line_of_sight

ROBOT = "troca_1"
HOME = dict(x=6.0, y=5.0, theta=0.0)


# ---- fixtures and helpers (patterns of test_mind_multistep / test_mind_actions) -----------------


@pytest.fixture(scope="module")
def static_grid(one_cell):
    return factory.static_map(one_cell)


@pytest.fixture(scope="module")
def fmap(one_cell, static_grid):
    return FactoryMap.from_scenario(one_cell, ROBOT, static_grid)


@pytest.fixture(scope="module")
def grid(one_cell):
    return factory.known_map(one_cell)


@pytest.fixture(scope="module")
def per_m(one_cell):
    b = one_cell.robots[0].battery
    return s2.energy_per_metre(b.idle_power_w, s2.DRIVE_POWER_W, b.capacity_wh)


@pytest.fixture(scope="module")
def planning(fmap, grid, per_m):
    """One PlanningCodelet (one Soar agent) for the module; its params serve the pure tests too."""
    codelet = s2.PlanningCodelet(ROBOT, fmap, grid, per_m)
    yield codelet
    codelet.planner.close()


def pmo(**kw):
    kw = {**HOME, **kw}
    kw.setdefault("cargo", (0, 0, 0, 0))
    return MemoryObject("Percept", Percept(**kw))


def mo(name, value, evaluation=1.0):
    return MemoryObject(name, value, evaluation)


def run_once(system, inputs: dict, t: float = 0.0, ctx=None):
    ctx = ctx or system.CreateDefaultContext()
    for name, value in inputs.items():
        if value is not None:
            system.GetInputPort(name).FixValue(ctx, value)
    ctx.SetTime(t)
    system.ExecuteForcedEvents(ctx, publish=False)
    return ctx


def plan_inputs(goal: Goal, cp: CurrentPerception, vsm: VisuoSpatialMemory | None = None) -> dict:
    return {"goal": mo("Goal", goal, goal.activation), "current_perception": mo("CurrentPerception", cp),
            "visuo_spatial": None if vsm is None else mo("VisuoSpatialMemory", vsm)}


def moves(plan: Plan):
    return [s for s in plan.steps if s.behavior == "MoveToLocation"]


def legs(plan: Plan):
    """Consecutive MoveToLocation steps of one label (one route each), split by the other steps."""
    out, current = [], []
    for s in plan.steps:
        if s.behavior == "MoveToLocation" and not s.param("hold"):
            if current and current[-1].param("label") != s.param("label"):
                out.append(current)
                current = []
            current.append(s)
        elif current:
            out.append(current)
            current = []
    if current:
        out.append(current)
    return out


def xy(step):
    return (step.param("x"), step.param("y"))


def assert_routes_keep_clearance(plan: Plan, grid, start_xy, static_grid, service_end=True):
    """Every route keeps clearance on `grid`: its waypoints (but the service pose it ends at,
    which lies next to a table or the charger, inside the inflated map by design) are free
    cells, the straight segments between them see only free cells, and the end is reached by
    the straight FINAL_APPROACH along the pose's heading through free static floor."""
    here = tuple(start_xy)
    for leg in legs(plan):
        points = [xy(s) for s in leg]
        route = points[:-1] if service_end else points
        for p in route:
            assert grid.is_free(grid.cell_of(*p)), f"waypoint {p} of {leg[-1].param('label')!r} is not free"
        if grid.is_free(grid.cell_of(*here)):
            chain = [here] + route
        else:
            # leaving a service pose: plan_route snaps the start to the nearest free cell first
            assert math.dist(here, route[0]) <= 0.5 + grid.resolution
            chain = route
        for a, b in zip(chain[:-1], chain[1:]):
            assert line_of_sight(grid, a, b), f"segment {a} -> {b} crosses an occupied cell"
            # the same by sampling every 2 cm
            n = max(2, int(math.dist(a, b) / 0.02))
            for k in range(n + 1):
                q = (a[0] + (b[0] - a[0]) * k / n, a[1] + (b[1] - a[1]) * k / n)
                assert grid.is_free(grid.cell_of(*q)), f"{q} on {a} -> {b} is occupied"
        if service_end:
            end, pre = leg[-1], points[-2]
            gyaw = end.param("theta")
            assert math.dist(pre, xy(end)) == pytest.approx(ms.FINAL_APPROACH, abs=1e-6)
            assert math.atan2(end.param("y") - pre[1], end.param("x") - pre[0]) == pytest.approx(gyaw, abs=1e-6)
            assert line_of_sight(static_grid, pre, xy(end))
        here = points[-1]


# ---- PlanRequestAttention -----------------------------------------------------------------------------


def test_plan_request_attention_turns_the_winner_into_the_goal():
    request = PlanRequest("Exploration", "explore", (("targets", ()),), 0.6, 7)
    out, memory = s2.plan_request_attention_proc({"plan_request": mo("R_Exploration", request, 0.6)}, None, None)
    goal = out["goal"]
    assert goal.value == Goal("Exploration", "explore", (("targets", ()),), 0.6, 7)
    assert goal.evaluation == pytest.approx(0.6) and memory is None
    # no winner (the container released) or not a PlanRequest: no goal
    assert s2.plan_request_attention_proc({"plan_request": None}, None, None)[0] == {"goal": None}
    assert s2.plan_request_attention_proc({"plan_request": mo("X", "junk")}, None, None)[0] == {"goal": None}


def test_plan_request_attention_as_a_leaf_system():
    c = s2.PlanRequestAttentionCodelet(ROBOT)
    assert c.get_name() == f"{ROBOT}.PlanRequestAttentionCodelet" and c.period == s2.SYSTEM2_PERIOD
    request = PlanRequest("GoToEnergySpot", "charge", (), 0.9, 3)
    ctx = run_once(c, {"plan_request": mo("R_GoToEnergySpot", request, 0.9)}, t=1.0)
    assert c.GetOutputPort("goal").Eval(ctx).value == Goal("GoToEnergySpot", "charge", (), 0.9, 3)
    ctx = run_once(c, {}, t=1.0)                     # nothing on the port
    assert c.GetOutputPort("goal").Eval(ctx) is None


# ---- SaliencyAttention ----------------------------------------------------------------------------------


def test_saliency_attention_copies_what_planning_needs():
    grants = (Grant(5, 200, "a_in", "shelf_1.L1S1"),)
    p = pmo(time=12.5, x=3.0, y=4.0, theta=0.7, battery=0.42, cargo=(0, 201, 0, 0),
            slots_occupied=(False, True, True, False), grants=grants, frontiers=((4.5, 6.5), (2.0, 1.0)),
            stale_region=(9.0, 2.0), oldest_visit_age=80.0, unknown_fraction=0.3)
    out, _ = s2.saliency_attention_proc({"percept": p}, None, None)
    cp = out["current_perception"].value
    assert cp == CurrentPerception(12.5, 3.0, 4.0, 0.7, 0.42, (0, 201, 0, 0), (0, 3), grants,
                                   ((4.5, 6.5), (2.0, 1.0)), (9.0, 2.0), 80.0, 0.3)
    assert cp.free_slots == p.value.free_slots() == (0, 3)    # slot 2 is sensed occupied, slot 1 holds 201
    assert s2.saliency_attention_proc({"percept": None}, None, None)[0] == {}


def test_saliency_attention_as_a_leaf_system():
    c = s2.SaliencyAttentionCodelet(ROBOT)
    ctx = run_once(c, {"percept": pmo(time=2.0, battery=0.6, cargo=(200, 0, 0, 0))}, t=2.0)
    cp = c.GetOutputPort("current_perception").Eval(ctx).value
    assert (cp.time, cp.x, cp.y, cp.battery, cp.cargo, cp.free_slots) == (2.0, 6.0, 5.0, 0.6, (200, 0, 0, 0),
                                                                          (1, 2, 3))


# ---- MapUpdater ---------------------------------------------------------------------------------------------

BOX = PerceivedObstacle(5.6, 3.2, 0.3, kind="object")
HUMAN = PerceivedObstacle(3.0, 6.0, 0.3, kind="human")


def test_map_updater_puts_static_objects_on_its_grid_not_humans(grid, static_grid):
    params = (grid, static_grid)
    assert grid.is_free(grid.cell_of(BOX.x, BOX.y)) and grid.is_free(grid.cell_of(HUMAN.x, HUMAN.y))
    out, memory = s2.map_updater_proc({"percept": pmo(time=1.0, obstacles=(BOX, HUMAN))}, s2.MapUpdaterMemory(),
                                      params)
    vsm = out["visuo_spatial"].value
    assert vsm.version == 1 == memory.version
    assert not vsm.grid.is_free(vsm.grid.cell_of(BOX.x, BOX.y))
    near = (BOX.x + BOX.radius + 0.4, BOX.y)               # inside the box inflated by the route clearance
    assert grid.is_free(grid.cell_of(*near)) and not vsm.grid.is_free(vsm.grid.cell_of(*near))
    assert vsm.grid.is_free(vsm.grid.cell_of(HUMAN.x, HUMAN.y))     # a human is not put on the map
    assert grid.is_free(grid.cell_of(BOX.x, BOX.y))                  # the route grid itself is untouched
    # only the disk was added
    assert ((vsm.grid.occupied & ~grid.occupied).sum() > 0 and not (grid.occupied & ~vsm.grid.occupied).any())
    # a human (or a moving object) alone changes nothing: no new version
    moving = PerceivedObstacle(9.0, 3.0, 0.3, vx=0.5, kind="object")
    out, memory0 = s2.map_updater_proc({"percept": pmo(time=1.0, obstacles=(HUMAN, moving))},
                                       s2.MapUpdaterMemory(), params)
    assert out == {} and memory0.version == 0


def test_map_updater_bumps_the_version_only_on_change(grid, static_grid):
    params = (grid, static_grid)
    out, m1 = s2.map_updater_proc({"percept": pmo(time=1.0, obstacles=(BOX,))}, s2.MapUpdaterMemory(), params)
    assert out["visuo_spatial"].value.version == 1
    # the same box seen again, a little off (the same 0.1 m cell after rounding): no change
    again = replace(BOX, x=BOX.x + 0.02)
    out, m2 = s2.map_updater_proc({"percept": pmo(time=2.0, obstacles=(again,))}, m1, params)
    assert out == {} and m2.version == 1
    # a new object elsewhere: version 2, both on the map
    other = PerceivedObstacle(8.5, 3.0, 0.25)
    out, m3 = s2.map_updater_proc({"percept": pmo(time=3.0, obstacles=(other,))}, m2, params)
    vsm = out["visuo_spatial"].value
    assert vsm.version == 2 == m3.version
    assert not vsm.grid.is_free(vsm.grid.cell_of(BOX.x, BOX.y)) and not vsm.grid.is_free(vsm.grid.cell_of(8.5, 3.0))
    # a newly known tag changes the objects: a new version
    tag = PerceivedTag(200, 2.0, 2.75, 0.62, 1.57, 3.5, 1.0, "package")
    out, m4 = s2.map_updater_proc({"percept": pmo(time=4.0, known_tags=(tag,))}, m3, params)
    assert out["visuo_spatial"].value.version == 3 and out["visuo_spatial"].value.objects == \
        (("package", "200", 2.0, 2.75),)
    out, m5 = s2.map_updater_proc({"percept": pmo(time=5.0, known_tags=(tag,))}, m4, params)
    assert out == {} and m5.version == 3
    # not seen for OBSTACLE_MEMORY s: the objects leave the map (a change)
    later = 3.0 + s2.OBSTACLE_MEMORY + 1.0
    out, m6 = s2.map_updater_proc({"percept": pmo(time=later, known_tags=(tag,))}, m5, params)
    vsm = out["visuo_spatial"].value
    assert vsm.version == 4 and (vsm.grid.occupied == grid.occupied).all()


def test_map_updater_as_a_leaf_system(grid, static_grid):
    c = s2.MapUpdaterCodelet(ROBOT, grid, static_grid)
    ctx = run_once(c, {"percept": pmo(time=1.0, obstacles=(BOX, HUMAN))}, t=1.0)
    vsm = c.GetOutputPort("visuo_spatial").Eval(ctx).value
    assert isinstance(vsm, VisuoSpatialMemory) and vsm.version == 1
    assert not vsm.grid.is_free(vsm.grid.cell_of(BOX.x, BOX.y)) and vsm.grid.is_free(vsm.grid.cell_of(3.0, 6.0))
    ctx = run_once(c, {"percept": pmo(time=2.0, obstacles=(BOX, HUMAN))}, t=2.0, ctx=ctx)
    assert c.GetOutputPort("visuo_spatial").Eval(ctx).value is vsm        # unchanged: not rewritten
    assert c.memory_value(ctx).version == 1


# ---- Planning ----------------------------------------------------------------------------------------------

GRANTS = (Grant(11, 200, "a_in", "shelf_1.L1S1"), Grant(12, 201, "shelf_1.L0S0", "a_out"))


def on_board(grants=GRANTS, **kw):
    kw = {**dict(time=0.0, x=6.0, y=5.0, theta=0.0, battery=0.8, cargo=(200, 201, 0, 0), free_slots=(2, 3),
                 grants=grants), **kw}
    return CurrentPerception(**kw)


def transport_goal(serial=3, activation=0.8):
    return Goal("ProvideTransportation", "transport", (("requests", (11, 12)),), activation, serial)


def places(plan):
    return [(s.param("location"), s.param("tag"), s.param("slot")) for s in plan.steps if s.behavior == "Place"]


def tour(fmap, start, names):
    pts = [start] + [fmap.locations[n].approach[:2] for n in names]
    return sum(math.dist(a, b) for a, b in zip(pts[:-1], pts[1:]))


def test_planning_places_two_packages_on_board_in_the_cheaper_order(planning, fmap, grid, static_grid):
    cp = on_board()
    goal = transport_goal()
    out, memory = s2.planning_proc(plan_inputs(goal, cp), s2.PlanningMemory(), planning.params)
    plan = out["plan"].value
    done = places(plan)
    assert sorted(done) == [("a_out", 201, 1), ("shelf_1.L1S1", 200, 0)]     # each from its own slot
    order = [d[0] for d in done]
    assert tour(fmap, (6.0, 5.0), order) < tour(fmap, (6.0, 5.0), order[::-1])
    assert order == ["a_out", "shelf_1.L1S1"]
    # every Place is preceded by the route to its location and followed by the delivered message
    for i, s in enumerate(plan.steps):
        if s.behavior == "Place":
            prev, nxt = plan.steps[i - 1], plan.steps[i + 1]
            assert prev.behavior == "MoveToLocation" and prev.param("label") == f"deliver {s.param('location')}"
            assert xy(prev) == pytest.approx(fmap.locations[s.param("location")].approach[:2])
            assert s.precondition == ("slot_holds", s.param("slot"), s.param("tag"))
            assert nxt.behavior == "Communication" and nxt.param("kind") == "delivered"
    assert_routes_keep_clearance(plan, grid, (6.0, 5.0), static_grid)
    assert plan.requester == "ProvideTransportation" and plan.request_serial == goal.serial == 3
    assert plan.plan_id % 8 == 4 + ms.CODELET_INDEX["ProvideTransportation"]
    assert out["plan"].evaluation == pytest.approx(0.8) and plan.activation == pytest.approx(0.8)
    assert len({s.command_id for s in plan.steps}) == len(plan.steps)
    # swapped destinations: the same places in the same order, the packages swapped
    swapped = tuple(replace(g, destination=o.destination) for g, o in zip(GRANTS, GRANTS[::-1]))
    out2, _ = s2.planning_proc(plan_inputs(replace(goal, serial=4), on_board(grants=swapped)), memory,
                               planning.params)
    assert places(out2["plan"].value) == [("a_out", 200, 0), ("shelf_1.L1S1", 201, 1)]


def test_planning_a_second_cycle_with_the_same_goal_does_not_replan(planning):
    goal = transport_goal(serial=5)
    out, memory = s2.planning_proc(plan_inputs(goal, on_board()), s2.PlanningMemory(), planning.params)
    assert out["plan"].value.request_serial == 5 and memory.serial == 1
    assert ("ProvideTransportation", 5) in memory.answered
    # the robot moved meanwhile, the goal is the same request: nothing new
    out2, memory2 = s2.planning_proc(plan_inputs(goal, on_board(time=1.0, x=6.2)), memory, planning.params)
    assert out2 == {} and memory2 == memory
    # a new serial is a new request
    out3, memory3 = s2.planning_proc(plan_inputs(replace(goal, serial=6), on_board(time=2.0)), memory2,
                                     planning.params)
    assert out3["plan"].value.request_serial == 6 and out3["plan"].value.plan_id != out["plan"].value.plan_id
    assert memory3.serial == 2
    # a goal of a codelet System 2 does not know, or no perception yet: nothing
    stranger = replace(goal, requester="Nobody", serial=9)
    assert s2.planning_proc(plan_inputs(stranger, on_board()), memory3, planning.params) == ({}, memory3)
    assert s2.planning_proc({"goal": mo("Goal", goal), "current_perception": None, "visuo_spatial": None},
                            memory3, planning.params) == ({}, memory3)


def test_planning_charges_first_when_the_battery_would_not_last(planning, fmap, grid, static_grid):
    fm, planner, per_m = planning.params
    name, _, dock = fmap.chargers[0]
    for params, battery in (((fm, planner, per_m), 0.05), ((fm, planner, 0.02), 0.3)):
        out, _ = s2.planning_proc(plan_inputs(transport_goal(serial=1), on_board(battery=battery)),
                                  s2.PlanningMemory(), params)
        plan = out["plan"].value
        leg = legs(plan)[0]
        assert all(s.param("label") == f"charger {name}" for s in leg)
        last = leg[-1]
        assert xy(last) == pytest.approx(dock[:2]) and last.param("theta") == pytest.approx(dock[2])
        assert last.termination == ("all", ("move_succeeded", last.command_id), ("battery_at_least", ms.CHARGED_LEVEL))
        assert plan.purpose.startswith("transport (System 2): charge charger_1")
        assert sorted(p[0] for p in places(plan)) == ["a_out", "shelf_1.L1S1"]      # the deliveries after
        assert_routes_keep_clearance(plan, grid, (6.0, 5.0), static_grid)
    # the battery lasts: no charger in the plan
    for params, battery in (((fm, planner, per_m), 0.8), ((fm, planner, 0.02), 0.9)):
        out, _ = s2.planning_proc(plan_inputs(transport_goal(serial=2), on_board(battery=battery)),
                                  s2.PlanningMemory(), params)
        plan = out["plan"].value
        assert not any(s.param("label", "").startswith("charger") for s in moves(plan))
        assert not any("battery_at_least" in repr(s.termination) for s in plan.steps)


def test_planning_a_charge_goal_routes_to_the_charger(planning, fmap, grid, static_grid):
    goal = Goal("GoToEnergySpot", "charge", (), 0.9, 1)
    out, _ = s2.planning_proc(plan_inputs(goal, on_board(cargo=(0, 0, 0, 0), grants=(), battery=0.15)),
                              s2.PlanningMemory(), planning.params)
    plan = out["plan"].value
    assert plan.requester == "GoToEnergySpot" and plan.request_serial == 1
    assert all(s.behavior == "MoveToLocation" for s in plan.steps)
    assert ("battery_at_least", ms.CHARGED_LEVEL) in plan.steps[-1].termination
    assert xy(plan.steps[-1]) == pytest.approx(fmap.chargers[0][2][:2])
    assert_routes_keep_clearance(plan, grid, (6.0, 5.0), static_grid)


def test_planning_routes_around_a_perceived_object_on_the_visuo_spatial_grid(planning, grid, static_grid):
    out, _ = s2.map_updater_proc({"percept": pmo(time=0.0, obstacles=(BOX,))}, s2.MapUpdaterMemory(),
                                 (grid, static_grid))
    vsm = out["visuo_spatial"].value
    goal = transport_goal(serial=1)
    plain = s2.planning_proc(plan_inputs(goal, on_board()), s2.PlanningMemory(), planning.params)[0]["plan"].value
    first = xy(legs(plain)[0][0])
    assert line_of_sight(grid, (6.0, 5.0), first) and not line_of_sight(vsm.grid, (6.0, 5.0), first)
    out, _ = s2.planning_proc(plan_inputs(goal, on_board(), vsm), s2.PlanningMemory(), planning.params)
    plan = out["plan"].value
    assert [p[0] for p in places(plan)] == ["a_out", "shelf_1.L1S1"]
    assert_routes_keep_clearance(plan, vsm.grid, (6.0, 5.0), static_grid)
    assert moves(plan) != moves(plain)


def test_planning_explore_picks_the_most_unknown_target(planning, grid, static_grid):
    targets = (("frontier 2.0,6.0", 2.0, 6.0, 0.3, 0.0, None), ("frontier 9.0,3.0", 9.0, 3.0, 0.7, 0.0, None),
               ("region 3.0,7.0", 3.0, 7.0, 0.1, 600.0, None))
    goal = Goal("Exploration", "explore", (("targets", targets),), 0.5, 2)
    out, _ = s2.planning_proc(plan_inputs(goal, on_board(cargo=(0, 0, 0, 0), grants=())), s2.PlanningMemory(),
                              planning.params)
    plan = out["plan"].value
    assert plan.requester == "Exploration" and plan.request_serial == 2
    assert {s.param("label") for s in plan.steps} == {"frontier 9.0,3.0"}
    assert xy(plan.steps[-1]) == pytest.approx((9.0, 3.0))
    assert "visit frontier 9.0,3.0" in plan.purpose
    assert_routes_keep_clearance(plan, grid, (6.0, 5.0), static_grid, service_end=False)
    # the same unknown: the oldest wins
    tied = tuple(replace_unknown(t, 0.5) for t in targets)
    out, _ = s2.planning_proc(plan_inputs(replace(goal, params=(("targets", tied),), serial=3),
                                          on_board(cargo=(0, 0, 0, 0), grants=())), s2.PlanningMemory(),
                              planning.params)
    assert xy(out["plan"].value.steps[-1]) == pytest.approx((3.0, 7.0))


def replace_unknown(target, unknown):
    return target[:3] + (unknown,) + target[4:]


def test_planning_codelet_as_a_leaf_system(planning, grid, static_grid):
    goal = transport_goal(serial=8)
    ctx = run_once(planning, plan_inputs(goal, on_board()), t=1.0)
    mo_plan = planning.GetOutputPort("plan").Eval(ctx)
    plan = mo_plan.value
    assert plan.request_serial == 8 and plan.requester == "ProvideTransportation"
    assert mo_plan.timestamp == 1.0 and mo_plan.evaluation == pytest.approx(0.8)
    assert_routes_keep_clearance(plan, grid, (6.0, 5.0), static_grid)
    # next cycle, the perception moved on and the goal did not: the same plan stays
    ctx = run_once(planning, plan_inputs(goal, on_board(time=1.0, x=6.3)), t=2.0, ctx=ctx)
    assert planning.GetOutputPort("plan").Eval(ctx).value is plan
    assert planning.memory_value(ctx).serial == 1


# ---- Consciousness and the handshake with System 1 ---------------------------------------------------


@pytest.fixture(scope="module")
def explorer(fmap, grid):
    return ms.ExplorationCodelet(ROBOT, fmap, grid, memory=replace(ms.ExplorationCodelet.memory, system2=True))


@pytest.fixture(scope="module")
def charger(fmap, grid):
    return ms.GoToEnergySpotCodelet(ROBOT, fmap, grid, memory=replace(ms.GoToEnergySpotCodelet.memory, system2=True))


def explorer_inputs(t, frontiers=((4.5, 6.5),), broadcast=None):
    return {"percept": pmo(time=t, battery=0.15, unknown_fraction=0.9, frontiers=frontiers),
            "curiosity_drive": drive_memory("Curiosity", 0.8), "global_input": broadcast}


def charger_inputs(t, broadcast=None):
    return {"percept": pmo(time=t, battery=0.15, unknown_fraction=0.9, frontiers=((4.5, 6.5),)),
            "energy_drive": drive_memory("Energy", 0.9, True), "global_input": broadcast}


def test_consciousness_broadcasts_the_plan():
    plan = Plan(12, "Exploration", (ms.move_step(1.0, 2.0, 0.0),), 0, 0.5, "x", 2)
    out, _ = s2.consciousness_proc({"plan": mo("Plans", plan, 0.5)}, None, None)
    assert out["broadcast"] == MemoryObject("GlobalWorkspace", plan, 0.5)
    assert s2.consciousness_proc({"plan": None}, None, None) == ({}, None)
    c = s2.ConsciousnessCodelet(ROBOT)
    ctx = run_once(c, {"plan": mo("Plans", plan, 0.5)}, t=1.0)
    assert c.GetOutputPort("broadcast").Eval(ctx).value == plan


def test_the_broadcast_reaches_only_the_requesters_plan_slot(explorer, charger, planning):
    # cycle 1: both multistep codelets ask System 2 and wait
    ex_ctx = run_once(explorer, explorer_inputs(0.0), t=0.0)
    ch_ctx = run_once(charger, charger_inputs(0.0), t=0.0)
    ex_req = explorer.GetOutputPort("plan_request").Eval(ex_ctx)
    ch_req = charger.GetOutputPort("plan_request").Eval(ch_ctx)
    assert explorer.GetOutputPort("plan").Eval(ex_ctx) is None
    # The charger keeps its slot with a hold while it waits (nothing weaker takes the robot meanwhile).
    hold = charger.GetOutputPort("plan").Eval(ch_ctx)
    assert hold.value.requester == "GoToEnergySpot" and len(hold.value.steps) == 1
    assert hold.value.steps[0].param("hold") and hold.value.steps[0].termination == ("never",)
    assert ex_req.value.requester == "Exploration" and ex_req.value.goal == "explore" and ex_req.value.serial == 1
    assert ch_req.value.requester == "GoToEnergySpot" and ch_req.value.goal == "charge" and ch_req.value.serial == 1
    # System 2 answers Exploration's request: attention -> goal, saliency -> perception, planning, consciousness
    goal = s2.plan_request_attention_proc({"plan_request": ex_req}, None, None)[0]["goal"]
    cp = s2.saliency_attention_proc({"percept": explorer_inputs(0.0)["percept"]}, None, None)[0]["current_perception"]
    answer = s2.planning_proc({"goal": goal, "current_perception": cp, "visuo_spatial": None}, s2.PlanningMemory(),
                              planning.params)[0]["plan"]
    assert answer.value.requester == "Exploration" and answer.value.request_serial == 1
    c = s2.ConsciousnessCodelet(ROBOT)
    broadcast = c.GetOutputPort("broadcast").Eval(run_once(c, {"plan": answer}, t=1.0))
    # cycle 2: the same broadcast to both; both requests carry serial 1, only the requester adopts it
    ex_ctx = run_once(explorer, explorer_inputs(1.0, broadcast=broadcast), t=1.0, ctx=ex_ctx)
    ch_ctx = run_once(charger, charger_inputs(1.0, broadcast=broadcast), t=1.0, ctx=ch_ctx)
    adopted = explorer.GetOutputPort("plan").Eval(ex_ctx)
    assert adopted is not None and adopted.value.plan_id == answer.value.plan_id
    assert adopted.value.steps == answer.value.steps and adopted.value.request_serial == 1
    assert explorer.GetOutputPort("plan_request").Eval(ex_ctx) is None          # the request is closed
    assert explorer.memory_value(ex_ctx).plan.plan_id == answer.value.plan_id
    assert charger.GetOutputPort("plan").Eval(ch_ctx).value.plan_id == hold.value.plan_id   # not its plan: ignored
    assert charger.GetOutputPort("plan_request").Eval(ch_ctx).value == ch_req.value   # still waiting
    assert charger.memory_value(ch_ctx).plan is None


def test_a_plan_answering_an_old_serial_is_ignored(explorer):
    ctx = run_once(explorer, explorer_inputs(0.0), t=0.0)
    first = explorer.GetOutputPort("plan_request").Eval(ctx).value
    # the frontiers changed: the open request stays (renewing it would restart the wait)
    ctx = run_once(explorer, explorer_inputs(0.5, frontiers=((9.0, 3.0),)), t=0.5, ctx=ctx)
    second = explorer.GetOutputPort("plan_request").Eval(ctx).value
    assert first.serial == second.serial == 1 and second == first
    old = Plan(4 * 8 + 7, "Exploration", (ms.move_step(4.5, 6.5, 0.0, "frontier 4.5,6.5"),), 0, 0.8, "old", 0)
    ctx = run_once(explorer, explorer_inputs(1.0, frontiers=((9.0, 3.0),), broadcast=mo("GlobalWorkspace", old, 0.8)),
                   t=1.0, ctx=ctx)
    assert explorer.GetOutputPort("plan").Eval(ctx) is None
    assert explorer.GetOutputPort("plan_request").Eval(ctx).value == first
    # the answer to serial 1 is taken
    new = replace(old, plan_id=5 * 8 + 7, request_serial=1, purpose="new")
    ctx = run_once(explorer, explorer_inputs(1.5, frontiers=((9.0, 3.0),), broadcast=mo("GlobalWorkspace", new, 0.8)),
                   t=1.5, ctx=ctx)
    assert explorer.GetOutputPort("plan").Eval(ctx).value.plan_id == new.plan_id


def test_without_an_answer_the_static_plan_after_the_timeout(explorer, charger):
    ex_ctx = run_once(explorer, explorer_inputs(0.0), t=0.0)
    ch_ctx = run_once(charger, charger_inputs(0.0), t=0.0)
    t = ms.SYSTEM2_TIMEOUT - 0.1
    ex_ctx = run_once(explorer, explorer_inputs(t), t=t, ctx=ex_ctx)
    ch_ctx = run_once(charger, charger_inputs(t), t=t, ctx=ch_ctx)
    assert explorer.GetOutputPort("plan").Eval(ex_ctx) is None
    # The charger keeps its slot with a hold while it waits (nothing weaker takes the robot meanwhile).
    hold = charger.GetOutputPort("plan").Eval(ch_ctx)
    assert hold.value.requester == "GoToEnergySpot" and len(hold.value.steps) == 1
    assert hold.value.steps[0].param("hold") and hold.value.steps[0].termination == ("never",)
    assert explorer.GetOutputPort("plan_request").Eval(ex_ctx).value.serial == 1
    t = ms.SYSTEM2_TIMEOUT + 0.1
    ex_ctx = run_once(explorer, explorer_inputs(t), t=t, ctx=ex_ctx)
    ch_ctx = run_once(charger, charger_inputs(t), t=t, ctx=ch_ctx)
    for codelet, ctx, name in ((explorer, ex_ctx, "Exploration"), (charger, ch_ctx, "GoToEnergySpot")):
        plan = codelet.GetOutputPort("plan").Eval(ctx).value
        assert plan.requester == name and plan.request_serial == -1                 # a static plan
        assert plan.plan_id % 8 == ms.CODELET_INDEX[name]
        assert codelet.GetOutputPort("plan_request").Eval(ctx) is None
    assert explorer.GetOutputPort("plan").Eval(ex_ctx).value.steps[-1].param("label") == "frontier 4.5,6.5"
    last = charger.GetOutputPort("plan").Eval(ch_ctx).value.steps[-1]
    assert ("battery_at_least", ms.CHARGED_LEVEL) in last.termination
