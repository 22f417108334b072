"""The multistep codelets (paper 4.1.6): GoToEnergySpot, AvoidCollision, ProvideTransportation, Exploration."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pytest

from troca_drake import factory, paths
from troca_drake import robot_geometry as geo
from troca_drake.interfaces import SUCCEEDED, ActionFeedback
from troca_drake.mind import multistep as ms
from troca_drake.navigation import OccupancyGrid
from troca_drake.mind import plans as pl
from troca_drake.mind.memories import (DONE, FAILED_PLAN, RUNNING_PLAN, Grant, OpenRequest, Percept,
                                       PerceivedObstacle, Plan, PlanProgress, PlanStep)
from troca_drake.mind.memory import MemoryObject
from troca_drake.mind.motivation import drive_memory
from troca_drake.mind.perception import FactoryMap

ROBOT = "troca_1"
HOME = dict(x=6.0, y=5.0, theta=0.0)


@pytest.fixture(scope="module")
def fmap(one_cell):
    return FactoryMap.from_scenario(one_cell, ROBOT, factory.static_map(one_cell))


@pytest.fixture(scope="module")
def grid(one_cell):
    return factory.known_map(one_cell)


@pytest.fixture(scope="module")
def transport(fmap, grid):
    """A ProvideTransportation codelet (its params hold the arm-reachable locations)."""
    return ms.ProvideTransportationCodelet(ROBOT, fmap, grid)


def pmo(**kw):
    kw = {**HOME, **kw}
    kw.setdefault("cargo", (0, 0, 0, 0))
    return MemoryObject("Percept", Percept(**kw))


def progress(plan, status, reason="", step=0):
    return (PlanProgress(plan.plan_id, plan.requester, step, status, reason),)


def run_once(system, inputs: dict, t: float = 0.0):
    ctx = system.CreateDefaultContext()
    for name, value in inputs.items():
        system.GetInputPort(name).FixValue(ctx, value)
    ctx.SetTime(t)
    system.ExecuteForcedEvents(ctx, publish=False)
    return ctx


# ---- GoToEnergySpot -------------------------------------------------------------------------


def energy(inputs, memory, fmap, grid):
    return ms.go_to_energy_spot_proc(inputs, memory, (fmap, grid))


def test_go_to_energy_spot_writes_nothing_when_energy_is_not_urgent(fmap, grid):
    out, memory = energy({"percept": pmo(battery=0.5), "energy_drive": drive_memory("Energy", 0.3, False)},
                         ms.GoToEnergySpotCodelet.memory, fmap, grid)
    assert out["plan"] is None and memory.plan is None


def test_go_to_energy_spot_plans_to_the_charger_and_stays_until_charged(fmap, grid):
    inputs = {"percept": pmo(battery=0.15), "energy_drive": drive_memory("Energy", 0.9, True)}
    out, memory = energy(inputs, ms.GoToEnergySpotCodelet.memory, fmap, grid)
    mo = out["plan"]
    plan = mo.value
    assert mo.evaluation >= ms.CHARGING_ACTIVATION and plan.activation >= ms.CHARGING_ACTIVATION
    assert plan.requester == "GoToEnergySpot" and all(s.behavior == "MoveToLocation" for s in plan.steps)
    last = plan.steps[-1]
    name, _, dock = fmap.chargers[0]
    assert (last.param("x"), last.param("y"), last.param("theta")) == pytest.approx(dock)
    assert last.termination[0] == "all" and ("battery_at_least", ms.CHARGED_LEVEL) in last.termination[1:]
    assert ("move_succeeded", last.command_id) in last.termination[1:]
    # the drive falls (the battery charges) but the plan runs on, at the charging activation
    for level in (0.5, 0.85):
        inputs = {"percept": pmo(battery=level, x=dock[0], y=dock[1]), "energy_drive": drive_memory("Energy", 0.1),
                  "plan_progress": progress(plan, RUNNING_PLAN, step=len(plan.steps) - 1)}   # docked: the last step
        out, memory = energy(inputs, memory, fmap, grid)
        assert out["plan"].value.plan_id == plan.plan_id
        assert out["plan"].evaluation >= ms.CHARGING_ACTIVATION
    # charged: the slot is released
    inputs["percept"] = pmo(battery=ms.CHARGED_LEVEL, x=dock[0], y=dock[1])
    out, memory = energy(inputs, memory, fmap, grid)
    assert out["plan"] is None
    # ... and it stays released while the drive is calm
    out, memory = energy({"percept": pmo(battery=0.95), "energy_drive": drive_memory("Energy", 0.05)}, memory, fmap, grid)
    assert out["plan"] is None


def test_go_to_energy_spot_plan_is_done_when_tracking_reaches_the_battery_level(fmap, grid):
    out, _ = energy({"percept": pmo(battery=0.1), "energy_drive": drive_memory("Energy", 0.9, True)},
                    ms.GoToEnergySpotCodelet.memory, fmap, grid)
    plan = out["plan"].value
    last = plan.steps[-1]
    at_dock = Percept(time=5.0, battery=0.5, move_feedback=ActionFeedback("move", last.command_id, SUCCEEDED))
    prog = (PlanProgress(plan.plan_id, plan.requester, len(plan.steps) - 1, RUNNING_PLAN, "", 0.0),)
    executive, prog = pl.track(plan, at_dock, prog)
    assert executive is not None and prog[-1].status == RUNNING_PLAN       # docked, still charging
    executive, prog = pl.track(plan, replace(at_dock, battery=0.9), prog)
    assert executive is None and prog[-1].status == DONE


def test_go_to_energy_spot_codelet_as_a_leaf_system(fmap, grid):
    c = ms.GoToEnergySpotCodelet(ROBOT, fmap, grid)
    ctx = run_once(c, {"percept": pmo(battery=0.1), "energy_drive": drive_memory("Energy", 0.95, True)}, t=0.1)
    mo = c.GetOutputPort("plan").Eval(ctx)
    assert mo.value.purpose == "charge at charger_1" and mo.evaluation >= ms.CHARGING_ACTIVATION
    assert c.GetOutputPort("plan_request").Eval(ctx) is None


# ---- AvoidCollision -------------------------------------------------------------------------


def avoid(inputs, memory=ms.AvoidCollisionCodelet.memory):
    return ms.avoid_collision_proc(inputs, memory, ms.SECURITY_DISTANCE)


CALM = {"danger_avoidance_drive": drive_memory("DangerAvoidance", 0.1), "human_care_drive": drive_memory("HumanCare", 0.2)}


def test_avoid_collision_holds_while_a_human_is_close_and_releases_once_clear():
    near = {**CALM, "human_care_drive": drive_memory("HumanCare", 1.0, True),
            "percept": pmo(closest_human_distance=0.7)}
    out, memory = avoid(near)
    mo = out["plan"]
    assert mo.evaluation == 1.0
    (step,) = mo.value.steps
    assert step.behavior == "MoveToLocation" and step.param("hold") is True
    plan = mo.value
    # the human stays within the security distance: the same hold plan
    out, memory = avoid({**near, "plan_progress": progress(plan, RUNNING_PLAN)}, memory)
    assert out["plan"].value.plan_id == plan.plan_id and out["plan"].evaluation == 1.0
    # the human steps away: ActivityTracking completes the hold once the base reports and the human is clear
    far = Percept(time=3.0, closest_human_distance=ms.SECURITY_DISTANCE + ms.CLEAR_MARGIN + 0.1,
                  move_feedback=ActionFeedback("move", step.command_id, SUCCEEDED))
    executive, prog = pl.track(plan, far, progress(plan, RUNNING_PLAN))
    assert executive is None and prog[-1].status == DONE
    out, memory = avoid({**CALM, "percept": MemoryObject("Percept", far), "plan_progress": prog}, memory)
    assert out["plan"] is None


def test_avoid_collision_does_not_release_while_the_human_is_just_outside():
    """Hysteresis: a human at 1.1 m (beyond the 1.0 m security distance, within the clear margin) keeps the hold."""
    out, memory = avoid({**CALM, "percept": pmo(closest_human_distance=0.5)})
    plan = out["plan"].value
    step = plan.steps[0]
    p = Percept(time=1.0, closest_human_distance=ms.SECURITY_DISTANCE + 0.1,
                move_feedback=ActionFeedback("move", step.command_id, SUCCEEDED))
    executive, prog = pl.track(plan, p, progress(plan, RUNNING_PLAN))
    assert executive is not None
    out, memory = avoid({**CALM, "percept": MemoryObject("Percept", p), "plan_progress": prog}, memory)
    assert out["plan"].value.plan_id == plan.plan_id


def test_a_turn_in_place_towards_a_person_stops_the_robot():
    """A turn swings the outline's corners out with no closing speed: paper_factory at 1511 s,
    troca_1 turned in place 21 -> 45 deg beside a person standing, 1.10 -> 0.99 m.  A person
    1.05 m beside the left side is clear of a robot at rest, too close for one turning
    towards them at 0.8 rad/s (the front-left corner swings 0.1 m nearer in 0.5 s)."""
    person = PerceivedObstacle(x=0.3, y=geo.BASE_WIDTH / 2 + 1.05 + 0.25, radius=0.25, kind="human")
    still = Percept(obstacles=(person,), closest_human_distance=1.05)
    assert not ms.human_too_close(still, ms.SECURITY_DISTANCE)
    assert ms.human_too_close(replace(still, omega=0.8), ms.SECURITY_DISTANCE)
    assert not ms.human_too_close(replace(still, omega=0.02), ms.SECURITY_DISTANCE)   # below TURNING_RATE
    far = replace(still, obstacles=(replace(person, y=person.y + 0.3),), closest_human_distance=1.35)
    assert not ms.human_too_close(replace(far, omega=0.8), ms.SECURITY_DISTANCE)     # the swing stays clear
    out, _ = avoid({**CALM, "percept": MemoryObject("Percept", replace(still, omega=0.8))})
    assert out["plan"].value.steps[0].param("hold") is True


def test_a_leg_the_robot_was_moved_off_is_dropped_when_its_straight_way_crosses_the_map():
    """MoveToLocation is blind: resuming a leg from off its line drives a straight way no
    route checked (paper_factory seed 13: a detour cut short by a person left troca_1 1.8 m off
    its leg, and the resumed 14 m line ran through two shelves)."""
    occupied = np.zeros((100, 200), dtype=bool)                  # 20 x 10 m at 0.1 m
    occupied[30:45, 60:140] = True                               # a shelf from x 6 to 14, y 3 to 4.5
    grid = OccupancyGrid((0.0, 0.0), 0.1, occupied)
    plan = Plan(3, "Exploration", (ms.move_step(2.0, 6.0, 0.0, "leg 1"), ms.move_step(18.0, 6.0, 0.0, "leg 2")),
                activation=0.5, origin=(2.0, 2.0))
    memory = replace(ms.MultistepMemory(), plan=plan)
    plain = progress(plan, RUNNING_PLAN, step=1)
    detour = PlanProgress(99, "AvoidCollision", 0, RUNNING_PLAN, "", plain[0].step_since + 1.0)
    running = plain + (detour,)          # a detour began after the leg did

    def kept(x, y, record=running):
        inputs = {"percept": pmo(x=x, y=y, theta=0.0), "plan_progress": record}
        return ms.drop_outdated(inputs, memory, grid).plan is not None
    assert kept(9.0, 6.1)                  # on the leg from (2, 6) to (18, 6)
    assert not kept(5.0, 2.0)              # moved off it, below the shelf: the way to (18, 6) crosses it
    assert kept(5.0, 7.5)                  # moved off it, but the straight way on is clear
    assert ms.drop_outdated({"percept": pmo(x=5.0, y=2.0, theta=0.0), "plan_progress": running},
                            memory).plan is not None       # without a map nothing is checked
    # The first leg starts at the plan's origin.
    first = progress(plan, RUNNING_PLAN, step=0) + (detour,)
    assert kept(2.0, 4.0, first) and kept(8.0, 1.0, first)       # on it; off it with a clear way
    # With no detour since the leg began, a pose off the leg is SLAM's error: the leg is kept
    # (seed 19, 1043 s: 0.32 m off at c_in's approach, the last leg in dropped for 800 s).
    assert kept(5.0, 2.0, plain)
    earlier = replace(detour, step_since=plain[0].step_since - 1.0)
    assert kept(5.0, 2.0, plain + (earlier,))


def test_a_turn_about_to_swing_the_outline_near_a_person_is_not_started():
    """The stop's look-ahead uses the measured yaw rate, which a turn only has once begun, and
    a turn starts slowly: troca_2 (paper_factory, seed 11, 199-200 s) turned 44 degrees beside
    a person standing 1.19 m away and its corner reached 0.98 m.  The errand's next move is
    checked before it starts: the base's first turn, swept in 5 degree steps."""
    # Standing facing +y (as troca_2 did), a person 1.19 m off its front-right corner's side;
    # the move's goal lies behind-left, so the base turns ~107 degrees counter-clockwise.
    pose = (18.67, 23.25, math.pi / 2)
    person = PerceivedObstacle(x=20.39, y=22.89, radius=0.25, kind="human")
    gap = float(geo.outline_distance(((person.x, person.y),), pose)[0]) - person.radius
    assert 1.1 < gap < 1.25
    standing = Percept(x=pose[0], y=pose[1], theta=pose[2], obstacles=(person,), closest_human_distance=gap)
    assert not ms.human_too_close(standing, ms.SECURITY_DISTANCE)            # at rest it is clear
    errand = Plan(7, "ProvideTransportation", (ms.move_step(4.55, 18.85, -2.84, "to d_in"),), activation=0.7)
    assert ms.move_goal(errand, ()) == (4.55, 18.85, -2.84)
    assert ms.turn_sweeps_near_human(standing, (4.55, 18.85, -2.84), ms.SECURITY_DISTANCE)
    inputs = {**CALM, "percept": MemoryObject("Percept", standing),
              "executive_plan": MemoryObject("Plan", errand, 0.7)}
    out, memory = avoid(inputs)
    assert out["plan"].value.steps[0].param("hold") is True and memory.note == "human"
    # A big turn beside a person brings some corner nearer, whichever way it turns (the
    # corners reach the circumscribed circle); 0.3 m farther, beyond the swing, it is clear.
    assert ms.turn_sweeps_near_human(standing, (27.0, 18.0, 0.0), ms.SECURITY_DISTANCE)
    farther = replace(standing, obstacles=(replace(person, x=person.x + 0.3),), closest_human_distance=gap + 0.3)
    assert not ms.turn_sweeps_near_human(farther, (4.55, 18.85, -2.84), ms.SECURITY_DISTANCE)
    out, _ = avoid({**inputs, "percept": MemoryObject("Percept", farther)})
    assert out["plan"] is None                                   # no plan of its own: the errand goes on
    # A goal straight ahead, or 15 degrees off, needs no turn that reaches them.
    assert not ms.turn_sweeps_near_human(standing, (18.67, 27.0, math.pi / 2), ms.SECURITY_DISTANCE)
    assert not ms.turn_sweeps_near_human(standing, (19.5, 27.0, 1.3), ms.SECURITY_DISTANCE)
    # A hold step drives nowhere.
    hold = Plan(8, "AvoidCollision", (PlanStep("MoveToLocation", (("hold", True),)),))
    assert ms.move_goal(hold, ()) is None


def test_making_way_for_a_waiting_person_drives_straight_back_without_a_turn(grid):
    """A person standing beside the front half waits for the robot: after RETREAT_AFTER s of the
    stop it backs straight off along its heading (a sideways retreat began with a turn whose
    corners swung nearer the person, paper_factory 1214 s), to more room than it had."""
    person = PerceivedObstacle(x=6.3, y=5.0 + geo.BASE_WIDTH / 2 + 0.9 + 0.25, radius=0.25, kind="human")
    p = Percept(time=0.0, x=6.0, y=5.0, theta=0.0, obstacles=(person,), closest_human_distance=0.9)
    target = ms.retreat_from_humans(p, (person,), grid)
    from troca_drake.interfaces import MoveToPosition
    from troca_drake.systems.base_driver import plan_move
    assert target[0] < 6.0 and target[1] == pytest.approx(5.0)                # straight back
    plan = plan_move(MoveToPosition(1, *target, 0.0), (6.0, 5.0, 0.0), 0.0)
    assert plan.reverse and plan.turn1 == 0.0 and plan.turn2 == 0.0            # backwards, no turn
    # The driver plans from where the base truly is, a few cm off the SLAM pose: a goal 1 m
    # behind by SLAM can be beyond its reverse reach, and is then driven forwards with a 180
    # degree turn there and back (troca_1, paper_factory 465 s).  The retreat stays short of it.
    off = plan_move(MoveToPosition(1, *target, 0.0), (6.03, 5.0, 0.0), 0.0)
    assert off.reverse and off.turn1 == 0.0
    params = ms.AvoidParams(ms.SECURITY_DISTANCE, grid, None, "")
    out, memory = ms.avoid_collision_proc({**CALM, "percept": MemoryObject("Percept", p)},
                                          ms.AvoidCollisionCodelet.memory, params)
    assert out["plan"].value.purpose == "waiting for a human to pass"
    later = replace(p, time=ms.RETREAT_AFTER)
    out, memory = ms.avoid_collision_proc({**CALM, "percept": MemoryObject("Percept", later)}, memory, params)
    plan = out["plan"].value
    assert plan.purpose == "making way for a human"
    move = plan.steps[0]
    assert (move.param("x"), move.param("y"), move.param("theta")) == pytest.approx((target[0], 5.0, 0.0))
    # The person stays where she waits, within the security distance: the retreat drives on
    # (seed 19, 1134-1800 s: each was broken off in the next cycle, and the robot never moved).
    moving = {**CALM, "executive_plan": MemoryObject("Plan", plan, 1.0)}
    for dt, dx, seen in ((0.2, 0.0, 0.0), (0.4, -0.05, 0.03), (0.6, -0.15, -0.04)):
        going = replace(later, time=ms.RETREAT_AFTER + dt, x=6.0 + dx, vx=-0.25 * (dt > 0.2),
                        obstacles=(replace(person, y=person.y + seen),), closest_human_distance=0.9 + seen)
        out_on, memory_on = ms.avoid_collision_proc({**moving, "percept": MemoryObject("Percept", going)}, memory, params)
        assert out_on["plan"].value.plan_id == plan.plan_id and memory_on.note == "retreated"
    # A retreat whose move stands RETREAT_HELD s (held by a protective field) is given up: the
    # plain stop while the person is near, nothing of its own once she has gone.
    stuck = replace(later, time=ms.RETREAT_AFTER + ms.RETREAT_HELD)
    out_held, memory_held = ms.avoid_collision_proc({**moving, "percept": MemoryObject("Percept", stuck)}, memory, params)
    assert out_held["plan"].value.purpose == "waiting for a human to pass" and memory_held.note == "human"
    assert memory_held.hold_since == memory.hold_since              # the same stop, its clock running on
    gone = replace(stuck, obstacles=(), closest_human_distance=float("inf"))
    out_gone, memory_gone = ms.avoid_collision_proc({**moving, "percept": MemoryObject("Percept", gone)}, memory, params)
    assert memory_gone.plan is None and memory_gone.note == "" and out_gone.get("plan") is None
    # A person coming up while the retreat drives stops it: the plain stop again (paper_factory
    # seed 13, 716 s: the retreat's turn swung a corner to 0.98 m of a person who had come up).
    up = replace(later, time=ms.RETREAT_AFTER + 0.5, obstacles=(replace(person, y=person.y - 0.3),),
                 closest_human_distance=0.6)
    out_up, memory_up = ms.avoid_collision_proc({**CALM, "percept": MemoryObject("Percept", up),
                                                 "executive_plan": MemoryObject("Plan", plan, 1.0)}, memory, params)
    assert out_up["plan"].value.purpose == "waiting for a human to pass" and memory_up.note == "human"
    # Backed off, the person still waits: after RETREAT_AFTER more, back off again (not before).
    there = replace(later, x=target[0], closest_human_distance=1.1)
    out, memory = ms.avoid_collision_proc({**CALM, "percept": MemoryObject("Percept", replace(there, time=ms.RETREAT_AFTER + 1))},
                                          memory, params)
    assert out["plan"].value.plan_id == plan.plan_id
    again = replace(there, time=2 * ms.RETREAT_AFTER)
    out, memory = ms.avoid_collision_proc({**CALM, "percept": MemoryObject("Percept", again)}, memory, params)
    assert out["plan"].value.plan_id != plan.plan_id and out["plan"].value.purpose == "making way for a human"
    assert out["plan"].value.steps[0].param("x") == pytest.approx(2 * target[0] - 6.0)
    # A person beside the rear half: backing off would pass them, so the robot drives on.
    behind = replace(person, x=5.6)
    target = ms.retreat_from_humans(replace(p, obstacles=(behind,)), (behind,), grid)
    assert target[0] > 6.0 and target[1] == pytest.approx(5.0)
    # Walled in along the heading (both ways within reach occupied): no retreat, the stop holds.
    occ = np.array(grid.occupied)
    r, c = grid.cell_of(6.0, 5.0)
    occ[r, :] = True
    occ[r, c] = False
    assert ms.retreat_from_humans(p, (person,), OccupancyGrid(grid.origin_xy, grid.resolution, occ)) is None


def test_with_no_room_along_its_heading_the_robot_turns_to_make_way_where_the_turn_keeps_clear():
    """Seed 13, 815-1120 s: a person stood in the mouth of the shelf aisle, about 2 m from
    troca_3 and troca_1, each with shelf_s1 behind it and the person ahead, and all three
    waited for each other 300 s: neither robot had room to back straight off.  Now it turns
    first, to a direction whose turn keeps the security distance from the person, and backs
    off 1 m that way, to more room than it had."""
    from troca_drake.scenario import load_scenario
    scenario = load_scenario(str(paths.scenario("paper_factory")))
    grid, static = factory.known_map(scenario), factory.static_map(scenario)
    for (x, y, th), (hx, hy) in (((17.46, 20.58, 75.0), (19.04, 21.43)), ((21.09, 20.83, 141.0), (19.41, 21.44))):
        person = PerceivedObstacle(x=hx, y=hy, radius=0.25, kind="human")
        p = Percept(time=0.0, x=x, y=y, theta=math.radians(th), obstacles=(person,), closest_human_distance=1.0)

        def gap(pose):
            return float(geo.outline_distance(((hx, hy),), pose)[0]) - person.radius
        target = ms.retreat_from_humans(p, (person,), grid, static)
        assert target is not None and abs(math.remainder(target[2] - p.theta, 2 * math.pi)) > 0.1   # a turn
        assert gap(target) > gap(p.pose) + 0.5
        assert not ms.turn_sweeps_near_human(p, target, ms.SECURITY_DISTANCE)
        assert grid.is_free(grid.cell_of(*target[:2])) and ms.keeps_off_structure(static, (x, y), target[:2])


def test_a_person_who_keeps_blocking_is_reported_to_an_operator_through_the_retreats(grid):
    """A stop broken by retreats is one stop: after ASK_AFTER s of it the robot asks an operator
    to clear the way (paper 'communication with human operators').  Each retreat the person's
    coming up broke off restarted the clock, so on seed 13 no operator was asked in 1200 s."""
    person = PerceivedObstacle(x=6.3, y=5.0 + geo.BASE_WIDTH / 2 + 0.9 + 0.25, radius=0.25, kind="human")
    params = ms.AvoidParams(ms.SECURITY_DISTANCE, grid, None, ROBOT)
    memory, plan, retreats, asked = ms.AvoidCollisionCodelet.memory, None, 0, []
    t = 0.0
    while t <= ms.ASK_AFTER + 1.0 and not asked:
        p = Percept(time=t, x=6.0, y=5.0, theta=0.0, obstacles=(person,), closest_human_distance=0.9)
        inputs = {**CALM, "percept": MemoryObject("Percept", p)}
        if plan is not None:
            inputs["executive_plan"] = MemoryObject("Plan", plan, 1.0)
        out, memory = ms.avoid_collision_proc(inputs, memory, params)
        plan = out["plan"].value if out.get("plan") is not None else plan
        retreats += plan.purpose == "making way for a human" and memory.note == "retreated"
        asked = [m for m in memory.outgoing if m[1] == "help_request"]
        t = round(t + 0.5, 6)
    assert retreats >= 3                             # it backed off, and the person came up again, each time
    assert asked and t - 0.5 >= ms.ASK_AFTER         # asked once the stop had lasted ASK_AFTER s, not before
    fields = dict(asked[0][3])
    assert asked[0][2] == "gm" and fields["situation"] == "passage_blocked"
    assert fields["options"] == ("wait", "ask_person")


def test_a_person_closing_in_fast_stops_the_robot_before_the_security_distance():
    """The stop anticipates HUMAN_LOOKAHEAD s of closing: a person 1.6 m from the outline
    is far enough for a robot at rest, too close for one driving at them at 1.5 m/s."""
    person = PerceivedObstacle(x=0.445 + 0.25 + 1.6, y=0.0, radius=0.25, kind="human")
    still = Percept(obstacles=(person,), closest_human_distance=1.6)
    assert not ms.human_too_close(still, ms.SECURITY_DISTANCE)
    towards = replace(still, vx=1.5)                              # gap 1.6 - 1.5 * 0.5 = 0.85
    assert ms.human_too_close(towards, ms.SECURITY_DISTANCE)
    away = replace(still, vx=-1.5)
    assert not ms.human_too_close(away, ms.SECURITY_DISTANCE)
    walking_at_us = replace(still, obstacles=(replace(person, vx=-1.2),))   # 1.6 - 0.6 = 1.0
    assert ms.human_too_close(walking_at_us, ms.SECURITY_DISTANCE)
    crossing = replace(still, obstacles=(replace(person, vy=1.2),))         # no closing speed
    assert not ms.human_too_close(crossing, ms.SECURITY_DISTANCE)
    out, _ = avoid({**CALM, "percept": MemoryObject("Percept", towards)})
    assert out["plan"].value.steps[0].param("hold") is True


def test_avoid_collision_writes_nothing_when_calm():
    out, memory = avoid({**CALM, "percept": pmo()})
    assert out["plan"] is None and memory.plan is None
    assert avoid({**CALM, "percept": None}) == ({}, ms.AvoidCollisionCodelet.memory)


def rim(o: PerceivedObstacle, n: int) -> np.ndarray:
    a = np.arange(n) * 2 * math.pi / n
    return np.stack([o.x + o.radius * np.cos(a), o.y + o.radius * np.sin(a)], axis=1)


@pytest.mark.parametrize("theta", [0.0, 0.7])
def test_qp_correction_keeping_the_clearance(theta):
    """An obstacle 0.3 m from the side of the footprint: the correction restores CLEARANCE to every rim point."""
    x, y = 6.0, 5.0
    r = 0.1
    side = np.array([-math.sin(theta), math.cos(theta)])           # the robot's left
    ahead = np.array([math.cos(theta), math.sin(theta)])
    c1 = np.array([x, y]) + side * (geo.BASE_WIDTH / 2 + 0.3 + r)
    c2 = np.array([x, y]) + ahead * 0.2 + side * (geo.BASE_WIDTH / 2 + 0.35 + r)
    obstacles = (PerceivedObstacle(*c1, r), PerceivedObstacle(*c2, r))
    before = min(np.hypot(*(rim(o, 64) - [x, y]).T).min() for o in obstacles)
    assert before < ms.CLEARANCE                                   # the situation does call for a correction
    inputs = {"danger_avoidance_drive": drive_memory("DangerAvoidance", 0.95, True),
              "human_care_drive": drive_memory("HumanCare", 0.0),
              "percept": pmo(x=x, y=y, theta=theta, obstacles=obstacles)}
    out, memory = avoid(inputs)
    mo = out["plan"]
    assert mo is not None and mo.evaluation == 1.0
    (step,) = mo.value.steps
    assert step.behavior == "MoveToLocation" and not step.param("hold")
    target = np.array([step.param("x"), step.param("y")])
    assert step.param("theta") == theta
    for o in obstacles:
        d = np.hypot(*(ms.obstacle_points(Percept(obstacles=(o,))) - target).T)
        assert d.min() >= ms.CLEARANCE - 1e-6
        # the whole rim, not only the 8 points the QP constrains: off by at most the chord sag r(1 - cos(pi/8))
        dense = np.hypot(*(rim(o, 720) - target).T)
        assert dense.min() >= ms.CLEARANCE - o.radius * (1 - math.cos(math.pi / 8)) - 1e-9
    # a small move, away from the obstacles (to the right)
    shift = target - [x, y]
    assert np.linalg.norm(shift) <= 0.5 * math.sqrt(2) + 1e-9
    assert float(shift @ side) < 0
    assert np.linalg.norm(shift) <= ms.CLEARANCE - before + 0.05
    # while the correction runs, it is kept at activation 1
    out, memory = avoid({**inputs, "plan_progress": progress(mo.value, RUNNING_PLAN)}, memory)
    assert out["plan"].value.plan_id == mo.value.plan_id and out["plan"].evaluation == 1.0


def test_a_correction_that_would_push_the_robot_into_a_shelf_is_refused():
    """The QP sees only obstacles the map does not explain; a shelf 0.45 m to the robot's right
    (static structure) with a box closing in on its left: the step to the right is refused."""
    from troca_drake.navigation import OccupancyGrid
    x, y = 6.0, 5.0
    occupied = np.zeros((100, 120), dtype=bool)
    occupied[:int((y - 0.45) / 0.1), :] = True                      # structure everywhere below y = 4.55
    static = OccupancyGrid((0.0, 0.0), 0.1, occupied)
    box = PerceivedObstacle(x, y + geo.BASE_WIDTH / 2 + 0.2 + 0.1, 0.1)
    inputs = {"danger_avoidance_drive": drive_memory("DangerAvoidance", 0.95, True),
              "human_care_drive": drive_memory("HumanCare", 0.0),
              "percept": pmo(x=x, y=y, theta=0.0, obstacles=(box,))}
    free, _ = avoid(inputs)                                         # no map: the correction steps right
    assert free["plan"] is not None and free["plan"].value.steps[0].param("y") < y
    blind_target = (free["plan"].value.steps[0].param("x"), free["plan"].value.steps[0].param("y"))
    assert not ms.keeps_off_structure(static, (x, y), blind_target)
    assert ms.keeps_off_structure(static, (x, y), (x, y + 0.2))     # away from the shelf is fine
    out, _ = ms.avoid_collision_proc(inputs, ms.AvoidCollisionCodelet.memory,
                                     ms.AvoidParams(ms.SECURITY_DISTANCE, static=static))
    assert out["plan"] is None


def test_the_base_stands_while_the_arm_works():
    """Seed 7 at 110.8 s: troca_3 backed off for troca_2 0.6 s into a pick, which failed 38.6 cm
    from the package.  With a Pick or a Place current, AvoidCollision moves the base nowhere;
    once the arm is done, the correction comes back.  The human-care stop still holds."""
    x, y = 6.0, 5.0
    box = PerceivedObstacle(x, y + geo.BASE_WIDTH / 2 + 0.2 + 0.1, 0.1)
    pick = ms.number_plan(12, "ProvideTransportation",
                          [ms.move_step(x, y, 0.0, "approach"),
                           PlanStep("Pick", (("tag", 201), ("slot", 0), ("location", "a_out"), ("retry", False)),
                                    termination=("arm_succeeded", "?"))], 0.7, "transport 201")
    danger = {"danger_avoidance_drive": drive_memory("DangerAvoidance", 0.95, True),
              "human_care_drive": drive_memory("HumanCare", 0.0),
              "percept": pmo(x=x, y=y, theta=0.0, obstacles=(box,)),
              "executive_plan": MemoryObject("Plans", pick, 0.7)}
    assert ms.arm_working(pick, progress(pick, RUNNING_PLAN, step=1))
    assert not ms.arm_working(pick, progress(pick, RUNNING_PLAN, step=0))
    picking, _ = avoid({**danger, "plan_progress": progress(pick, RUNNING_PLAN, step=1)})
    assert picking["plan"] is None
    driving, _ = avoid({**danger, "plan_progress": progress(pick, RUNNING_PLAN, step=0)})
    assert driving["plan"].value.purpose == "keeping clear of an obstacle"
    person = {**danger, "human_care_drive": drive_memory("HumanCare", 0.95, True),
              "plan_progress": progress(pick, RUNNING_PLAN, step=1)}
    out, _ = avoid(person)
    assert out["plan"].value.purpose == "waiting for a human to pass"


def test_a_correction_held_where_it_stands_is_given_up_and_not_tried_again_from_there():
    """Seed 23, 960-1030 s: troca_3's correction away from troca_1, 1.15 m off, needed a turn
    its protective field held; each stood 30 s (the driver's blocked timeout) and the next
    began at once, so nothing else the robot decided was ever driven.  Held CORRECTION_HELD s
    without moving, the correction is given up; from the same spot no new one begins, and
    once the robot has moved, one does again."""
    x, y = 6.0, 5.0
    box = PerceivedObstacle(x, y + geo.BASE_WIDTH / 2 + 0.2 + 0.1, 0.1)
    danger = {"danger_avoidance_drive": drive_memory("DangerAvoidance", 0.95, True),
              "human_care_drive": drive_memory("HumanCare", 0.0)}

    def at(t, **kw):
        return {**danger, "percept": pmo(time=t, theta=0.0, obstacles=(box,), **{"x": x, "y": y, **kw})}
    out, memory = avoid(at(10.0))
    correction = out["plan"].value
    assert correction.purpose == "keeping clear of an obstacle" and memory.correct_since == 10.0
    running = progress(correction, RUNNING_PLAN)
    out, memory = avoid({**at(12.5), "plan_progress": running}, memory)          # still turning, held
    assert out["plan"].value.plan_id == correction.plan_id
    out, memory = avoid({**at(13.0, x=x + 0.01), "plan_progress": running}, memory)
    assert out["plan"] is None and memory.held_at == (x, y)                     # given up
    out, memory = avoid(at(13.1, x=x + 0.01), memory)
    assert out["plan"] is None                                                  # not again from here
    out, memory = avoid(at(20.0, x=x + 0.01), memory)
    assert out["plan"] is None and memory.held_at == (x, y)
    # A correction that moves the robot goes on, however long it takes.
    out, moving = avoid(at(10.0))
    out, moving = avoid({**at(15.0, y=y - 0.1), "plan_progress": running}, moving)
    assert out["plan"].value.plan_id == correction.plan_id
    # Moved off the spot, the robot corrects again.
    out, memory = avoid(at(21.0, x=x + 0.2), memory)
    assert out["plan"] is not None and out["plan"].value.purpose == "keeping clear of an obstacle"
    assert memory.held_at == ()


def test_avoid_collision_codelet_as_a_leaf_system():
    c = ms.AvoidCollisionCodelet(ROBOT)
    ctx = run_once(c, {"percept": pmo(closest_human_distance=0.4),
                       "human_care_drive": drive_memory("HumanCare", 1.0, True)}, t=0.2)
    mo = c.GetOutputPort("plan").Eval(ctx)
    assert mo.evaluation == 1.0 and mo.value.steps[0].param("hold") is True


# ---- ProvideTransportation ----------------------------------------------------------------------


REQUESTS = (OpenRequest(7, 200, "a_in", "shelf_1.L1S1", 5.0),
            OpenRequest(8, 201, "shelf_1.L0S0", "a_out", 1.0),      # the oldest reachable one
            OpenRequest(9, 202, "nowhere", "a_out", 0.5))           # older, but not a reachable location


def serve(transport, inputs, memory):
    return ms.provide_transportation_proc(inputs, memory, transport.params)


def test_provide_transportation_claims_the_oldest_reachable_request(transport):
    drive = drive_memory("Transportation", 0.8, True)
    out, memory = serve(transport, {"percept": pmo(open_requests=REQUESTS, open_count=3),
                                    "transportation_drive": drive}, ms.ProvideTransportationCodelet.memory)
    plan = out["plan"].value
    (step,) = plan.steps
    assert step.behavior == "Communication"
    assert step.param("kind") == "claim" and step.param("request_id") == 8
    assert step.termination == ("claim_granted", 8)
    assert out["plan"].evaluation == pytest.approx(0.8)


def test_provide_transportation_serves_a_granted_request(transport, fmap):
    drive = drive_memory("Transportation", 0.8, True)
    out, memory = serve(transport, {"percept": pmo(open_requests=REQUESTS, open_count=3),
                                    "transportation_drive": drive}, ms.ProvideTransportationCodelet.memory)
    claim = out["plan"].value
    grant = Grant(8, 201, "shelf_1.L0S0", "a_out")
    # granted: the claim plan is done; the open count fell, so the drive is weak now
    weak = drive_memory("Transportation", 0.1)
    p = pmo(grants=(grant,), open_requests=REQUESTS[:1] + REQUESTS[2:], open_count=2)
    out, memory = serve(transport, {"percept": p, "transportation_drive": weak,
                                    "plan_progress": progress(claim, DONE)}, memory)
    plan = out["plan"].value
    assert plan.plan_id != claim.plan_id
    assert out["plan"].evaluation >= ms.COMMITTED_ACTIVATION
    behaviors = " ".join("M" if s.behavior == "MoveToLocation" else s.behavior for s in plan.steps)
    assert re.fullmatch(r"(M )+Pick Communication (M )+Place Communication", behaviors), behaviors
    pick_i = [s.behavior for s in plan.steps].index("Pick")
    place_i = [s.behavior for s in plan.steps].index("Place")
    pick, picked, place, delivered = (plan.steps[pick_i], plan.steps[pick_i + 1], plan.steps[place_i],
                                      plan.steps[place_i + 1])
    pickup, dest = fmap.locations["shelf_1.L0S0"], fmap.locations["a_out"]
    before_pick = plan.steps[pick_i - 1]
    assert (before_pick.param("x"), before_pick.param("y"), before_pick.param("theta")) == pytest.approx(pickup.approach)
    before_place = plan.steps[place_i - 1]
    assert (before_place.param("x"), before_place.param("y"), before_place.param("theta")) == pytest.approx(dest.approach)
    assert dict(pick.params) == {"tag": 201, "slot": 0, "location": "shelf_1.L0S0", "retry": False}
    assert pick.precondition == ("slot_empty", 0) and pick.termination == ("arm_succeeded", pick.command_id)
    assert picked.param("kind") == "picked" and picked.termination == (
        "message_sent", ms.message_key("picked", 8, picked.command_id))
    assert place.precondition == ("slot_holds", 0, 201) and place.termination == ("arm_succeeded", place.command_id)
    assert delivered.param("kind") == "delivered" and delivered.termination == (
        "message_sent", ms.message_key("delivered", 8, delivered.command_id))
    assert len({s.command_id for s in plan.steps}) == len(plan.steps)
    # while serving, the activation stays committed whatever the drive says
    for t in (1.0, 2.0):
        out, memory = serve(transport, {"percept": pmo(time=t, grants=(grant,)), "transportation_drive": weak,
                                        "plan_progress": progress(plan, RUNNING_PLAN, step=3)}, memory)
        assert out["plan"].value.plan_id == plan.plan_id and out["plan"].evaluation >= ms.COMMITTED_ACTIVATION


def test_provide_transportation_gives_up_after_repeated_failures(transport):
    grant = Grant(8, 201, "shelf_1.L0S0", "a_out")
    memory = replace(ms.ProvideTransportationCodelet.memory, extra=("claim", 8))
    weak = drive_memory("Transportation", 0.1)
    out, memory = serve(transport, {"percept": pmo(grants=(grant,)), "transportation_drive": weak}, memory)
    ids = [out["plan"].value.plan_id]
    for attempt in range(ms.MAX_MOVE_RETRIES):
        out, memory = serve(transport, {"percept": pmo(time=attempt + 1.0, grants=(grant,)), "transportation_drive": weak,
                                        "plan_progress": progress(memory.plan, FAILED_PLAN, "move 99 failed: blocked")},
                            memory)
        plan = out["plan"].value
        assert "Pick" in [s.behavior for s in plan.steps]          # tried again
        ids.append(plan.plan_id)
    assert len(set(ids)) == len(ids)
    out, memory = serve(transport, {"percept": pmo(time=9.0, grants=(grant,)), "transportation_drive": weak,
                                    "plan_progress": progress(memory.plan, FAILED_PLAN, "move 99 failed: blocked")},
                        memory)
    (step,) = out["plan"].value.steps
    assert step.behavior == "Communication" and step.param("kind") == "failed"
    assert step.param("request_id") == 8 and "blocked" in step.param("reason")
    assert step.termination == ("message_sent", ms.message_key("failed", 8, step.command_id))
    assert out["plan"].evaluation >= ms.COMMITTED_ACTIVATION


def test_provide_transportation_asks_a_person_after_two_failed_picks(transport):
    grant = Grant(8, 201, "shelf_1.L0S0", "a_out")
    memory = replace(ms.ProvideTransportationCodelet.memory, extra=("claim", 8))
    weak = drive_memory("Transportation", 0.1)
    out, memory = serve(transport, {"percept": pmo(grants=(grant,)), "transportation_drive": weak}, memory)
    kinds = []
    for attempt in range(ms.MAX_PICK_RETRIES + 1):
        out, memory = serve(transport, {"percept": pmo(time=attempt + 1.0, grants=(grant,)), "transportation_drive": weak,
                                        "plan_progress": progress(memory.plan, FAILED_PLAN, "pick 70 failed: gripper slipped")},
                            memory)
        kinds.append(out["plan"].value.steps[-1].param("kind"))
    # The first failure is retried; after the second the robot asks an operator (paper: asking people).
    assert kinds == ["delivered"] * ms.MAX_PICK_RETRIES + ["help_request"]
    ask = out["plan"].value
    assert ask.steps[0].param("situation") == "pick_failed" and ask.steps[0].param("options") == ("retry", "skip")
    assert ask.steps[0].termination == ("help_answered", 8, "pick_failed")
    asked = memory
    # "skip": the request goes back to the GM.
    out, _ = serve(transport, {"percept": pmo(time=5.0, grants=(grant,), help_answers=((8, "pick_failed", "skip"),)),
                               "transportation_drive": weak, "plan_progress": progress(ask, DONE)}, asked)
    assert out["plan"].value.steps[-1].param("kind") == "failed"
    # "retry": one more attempt at the pick.
    out, _ = serve(transport, {"percept": pmo(time=5.0, grants=(grant,), help_answers=((8, "pick_failed", "retry"),)),
                               "transportation_drive": weak, "plan_progress": progress(ask, DONE)}, asked)
    assert [s.behavior for s in out["plan"].value.steps].count("Pick") == 1


def test_a_pick_that_finds_no_package_reports_it_missing_and_asks(transport):
    grant = Grant(8, 201, "shelf_1.L0S0", "a_out")
    memory = replace(ms.ProvideTransportationCodelet.memory, extra=("claim", 8))
    weak = drive_memory("Transportation", 0.1)
    out, memory = serve(transport, {"percept": pmo(grants=(grant,)), "transportation_drive": weak}, memory)
    nothing = "pick 70 failed: no package within 3 cm"
    # The first miss is tried again, at the map's grasp point.
    out, memory = serve(transport, {"percept": pmo(time=1.0, grants=(grant,)), "transportation_drive": weak,
                                    "plan_progress": progress(memory.plan, FAILED_PLAN, nothing)}, memory)
    retry = next(s for s in out["plan"].value.steps if s.behavior == "Pick")
    assert retry.param("retry") is True
    out, memory = serve(transport, {"percept": pmo(time=2.0, grants=(grant,)), "transportation_drive": weak,
                                    "plan_progress": progress(memory.plan, FAILED_PLAN, nothing)}, memory)
    steps = out["plan"].value.steps
    assert [s.param("kind") for s in steps] == ["inventory_report", "help_request", "failed"]
    assert steps[0].param("checked") == ("shelf_1.L0S0",) and steps[0].param("seen") == ()
    assert steps[1].param("situation") == "package_missing"


def test_a_blocked_move_makes_no_pick_a_retry_nor_a_first_miss_a_missing_package(transport):
    """Moves and picks are counted apart: one move failure on the way had made the first pick a
    retry (at the side sighting's pose, 11 cm off) and its miss a 'missing' report (seed 23,
    138 s: the package stood on its slot)."""
    grant = Grant(8, 201, "shelf_1.L0S0", "a_out")
    memory = replace(ms.ProvideTransportationCodelet.memory, extra=("claim", 8))
    weak = drive_memory("Transportation", 0.1)
    out, memory = serve(transport, {"percept": pmo(grants=(grant,)), "transportation_drive": weak}, memory)
    out, memory = serve(transport, {"percept": pmo(time=1.0, grants=(grant,)), "transportation_drive": weak,
                                    "plan_progress": progress(memory.plan, FAILED_PLAN,
                                                              "move 99 failed: blocked: protective field violated")},
                        memory)
    first = next(s for s in out["plan"].value.steps if s.behavior == "Pick")
    assert first.param("retry") is False                   # at the map's grasp point
    out, memory = serve(transport, {"percept": pmo(time=2.0, grants=(grant,)), "transportation_drive": weak,
                                    "plan_progress": progress(memory.plan, FAILED_PLAN,
                                                              "pick 70 failed: no package within 3 cm")}, memory)
    steps = out["plan"].value.steps
    assert "inventory_report" not in [s.param("kind") for s in steps]
    assert next(s for s in steps if s.behavior == "Pick").param("retry") is True
    assert (memory.retries, memory.misses) == (1, 1)


def test_provide_transportation_does_not_reclaim_a_rejected_request(transport):
    out, memory = serve(transport, {"percept": pmo(open_requests=REQUESTS), "transportation_drive":
                                    drive_memory("Transportation", 0.8, True)}, ms.ProvideTransportationCodelet.memory)
    claim = out["plan"].value
    out, memory = serve(transport, {"percept": pmo(time=1.0, open_requests=REQUESTS, rejected_claims=((8, "taken"),)),
                                    "transportation_drive": drive_memory("Transportation", 0.8, True),
                                    "plan_progress": progress(claim, FAILED_PLAN, "claim 8 rejected: taken")}, memory)
    assert out["plan"].value.steps[0].param("request_id") == 7


def test_provide_transportation_holds_its_slot_while_system2_plans(transport, fmap, grid):
    """While System 2 plans, the slot keeps one hold (nothing weaker takes the robot); the answer replaces it."""
    codelet = ms.ProvideTransportationCodelet(ROBOT, fmap, grid,
                                              memory=replace(ms.ProvideTransportationCodelet.memory, system2=True))
    grant = Grant(8, 201, "shelf_1.L0S0", "a_out")
    memory = replace(codelet.memory, extra=("claim", 8))
    weak = drive_memory("Transportation", 0.1)
    holds = []
    for t in (1.0, 1.1, 1.2):
        out, memory = ms.provide_transportation_proc({"percept": pmo(time=t, grants=(grant,)),
                                                      "transportation_drive": weak}, memory, codelet.params)
        assert out["plan_request"].value.goal == "transport"
        holds.append(out["plan"].value)
    assert len({h.plan_id for h in holds}) == 1                  # one hold for the whole wait
    (step,) = holds[0].steps
    assert step.behavior == "MoveToLocation" and step.param("hold") and step.termination == ("never",)
    assert out["plan"].evaluation >= ms.COMMITTED_ACTIVATION and memory.plan is None
    request = out["plan_request"].value
    answer = Plan(9 * 8 + 4 + 2, "ProvideTransportation", (ms.move_step(4.0, 5.0, 0.0, "pick spot"),), 0, 0.9,
                  "transport (System 2)", request.serial)
    out, memory = ms.provide_transportation_proc({"percept": pmo(time=1.3, grants=(grant,)), "transportation_drive": weak,
                                                  "global_input": MemoryObject("GlobalWorkspace", answer, 0.9)},
                                                 memory, codelet.params)
    assert out["plan"].value.plan_id == answer.plan_id and out["plan_request"] is None
    assert memory.waiting == ()


def test_provide_transportation_holds_while_the_gm_closes_a_served_request(transport):
    grant = Grant(8, 201, "shelf_1.L0S0", "a_out")
    memory = replace(ms.ProvideTransportationCodelet.memory, extra=("serve", 8))
    memory = replace(memory, plan=Plan(16 + 2, "ProvideTransportation", (ms.move_step(4.0, 5.0, 0.0),), 0, 0.9, "x"))
    drive = drive_memory("Transportation", 0.8, True)
    # Delivered: the plan is done, but the GM still lists the grant for a moment.
    out, memory = serve(transport, {"percept": pmo(time=10.0, grants=(grant,), open_requests=REQUESTS),
                                    "transportation_drive": drive, "plan_progress": progress(memory.plan, DONE)},
                        memory)
    hold = out["plan"].value
    assert hold.steps[0].param("hold") and "close 8" in hold.purpose
    out, memory = serve(transport, {"percept": pmo(time=10.5, grants=(grant,), open_requests=REQUESTS),
                                    "transportation_drive": drive}, memory)
    assert out["plan"].value.plan_id == hold.plan_id
    held = memory
    # The GM closed it: the next claim.
    out, memory = serve(transport, {"percept": pmo(time=11.0, open_requests=REQUESTS),
                                    "transportation_drive": drive}, memory)
    assert out["plan"].value.steps[0].param("kind") == "claim"
    # A grant the GM never closes is not waited for longer than GM_CLOSE_WAIT.
    out, _ = serve(transport, {"percept": pmo(time=10.0 + ms.GM_CLOSE_WAIT + 0.1, grants=(grant,),
                                              open_requests=REQUESTS), "transportation_drive": drive}, held)
    assert out["plan"] is None


def test_provide_transportation_codelet_as_a_leaf_system(transport):
    ctx = run_once(transport, {"percept": pmo(open_requests=REQUESTS, open_count=3),
                               "transportation_drive": drive_memory("Transportation", 0.8, True)}, t=0.1)
    mo = transport.GetOutputPort("plan").Eval(ctx)
    assert mo.value.steps[0].param("kind") == "claim" and mo.value.steps[0].param("request_id") == 8


# ---- Exploration ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def explorer(fmap, grid):
    return ms.ExplorationCodelet(ROBOT, fmap, grid)


def test_exploration_targets_frontiers_first(explorer):
    inputs = {"percept": pmo(unknown_fraction=0.6, frontiers=((7.5, 5.5), (3.0, 6.0)), stale_region=(1.5, 8.5)),
              "curiosity_drive": drive_memory("Curiosity", 0.6), "consistency_drive": drive_memory("Consistency", 0.2)}
    out, memory = ms.exploration_proc(inputs, ms.ExplorationCodelet.memory, explorer.params)
    plan = out["plan"].value
    last = plan.steps[-1]
    assert (last.param("x"), last.param("y")) == pytest.approx((7.5, 5.5))
    assert "frontier" in plan.purpose and out["plan"].evaluation == pytest.approx(0.4)
    # the floor is known: a shelf pass for inventory instead
    inputs["percept"] = pmo(unknown_fraction=0.01, frontiers=((7.5, 5.5),), stale_region=(1.5, 8.5))
    out, _ = ms.exploration_proc(inputs, ms.ExplorationCodelet.memory, explorer.params)
    assert "pass shelf_1" in out["plan"].value.purpose
    # no drive: nothing to explore for
    inputs = {**inputs, "curiosity_drive": drive_memory("Curiosity", 0.0), "consistency_drive": None}
    out, _ = ms.exploration_proc(inputs, ms.ExplorationCodelet.memory, explorer.params)
    assert out["plan"] is None


def test_exploration_codelet_as_a_leaf_system(explorer):
    ctx = run_once(explorer, {"percept": pmo(unknown_fraction=0.9, frontiers=((4.5, 6.5),)),
                              "curiosity_drive": drive_memory("Curiosity", 0.8)}, t=0.1)
    plan = explorer.GetOutputPort("plan").Eval(ctx).value
    assert (plan.steps[-1].param("x"), plan.steps[-1].param("y")) == pytest.approx((4.5, 6.5))


def test_the_human_care_stop_looks_one_mind_period_farther_at_a_slower_rate():
    """A person unseen for one period more is one period's closing nearer: at 1.0 m/s
    towards a person 1.55 m off, 10 Hz looks 0.5 s ahead (1.05 m: drive on), 5 Hz 0.6 s (0.95 m: stop)."""
    person = PerceivedObstacle(x=0.445 + 0.25 + 1.55, y=0.0, radius=0.25, kind="human")
    towards = Percept(obstacles=(person,), closest_human_distance=1.55, vx=1.0)
    assert ms.human_lookahead(0.1) == pytest.approx(0.5) and ms.human_lookahead(0.2) == pytest.approx(0.6)
    assert not ms.human_too_close(towards, ms.SECURITY_DISTANCE, ms.human_lookahead(0.1))
    assert ms.human_too_close(towards, ms.SECURITY_DISTANCE, ms.human_lookahead(0.2))
    for period, stops in ((0.1, False), (0.2, True)):
        params = ms.AvoidParams(ms.SECURITY_DISTANCE, period=period)
        out, _ = ms.avoid_collision_proc({**CALM, "percept": MemoryObject("Percept", towards)},
                                         ms.AvoidCollisionCodelet.memory, params)
        held = out["plan"] is not None and out["plan"].value.steps[0].param("hold") is True
        assert held == stops


def test_the_human_care_stop_looks_one_plant_step_farther():
    """The lasers read the poses of the plant's last step: at 0.8 m/s towards a person
    1.51 m off, 5 Hz on a 0.01 s step looks 0.61 s ahead (1.022 m: drive on), on a 0.05 s
    step 0.65 s (0.99 m: stop)."""
    assert ms.human_lookahead(0.2, 0.05) == pytest.approx(0.65)
    person = PerceivedObstacle(x=0.445 + 0.25 + 1.51, y=0.0, radius=0.25, kind="human")
    towards = Percept(obstacles=(person,), closest_human_distance=1.51, vx=0.8)
    for step, stops in ((0.01, False), (0.05, True)):
        params = ms.AvoidParams(ms.SECURITY_DISTANCE, period=0.2, plant_step=step)
        out, _ = ms.avoid_collision_proc({**CALM, "percept": MemoryObject("Percept", towards)},
                                         ms.AvoidCollisionCodelet.memory, params)
        held = out["plan"] is not None and out["plan"].value.steps[0].param("hold") is True
        assert held == stops
