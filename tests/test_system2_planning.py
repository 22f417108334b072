"""System 2's Soar planning core: order of transport steps, charge first, exploration, determinism, errors."""

import itertools
import math
from dataclasses import replace
import os
import subprocess
import sys

import pytest

from troca_drake.mind.system2.planning import (Delivery, Pickup, Place, PlanningProblem, SoarPlan, SoarPlanner,
                                               SymbolicStep, Target, leg_lengths, soar_plan, validate)

A, B = Place("shelf_A", 6.0, 0.0), Place("shelf_B", -2.0, 0.0)
CHARGER = Place("charger_1", 0.0, 4.0)


@pytest.fixture(scope="module")
def planner():
    with SoarPlanner() as p:
        yield p


def two_packages(a=A, b=B, **kw):
    kw.setdefault("chargers", (CHARGER,))
    return PlanningProblem("transport", 0.0, 0.0, battery=1.0, energy_per_m=0.001,
                           deliveries=(Delivery(11, 111, 0, a), Delivery(12, 112, 1, b)), **kw)


def order(plan: SoarPlan):
    return [(s.action, s.request_id) for s in plan.steps]


def travel_of(problem, steps):
    legs = leg_lengths(problem, validate(problem))
    names = ["robot"] + [s.place.name for s in steps]
    return sum(legs[(a, b)] for a, b in zip(names[:-1], names[1:]))


# ---- transport order -------------------------------------------------------------------------


def test_two_packages_in_two_slots_go_the_cheaper_way(planner):
    problem = two_packages()
    plan = planner.plan(problem)
    assert order(plan) == [("place", 12), ("place", 11)]        # B (2 m away) first: 2 + 8 < 6 + 8
    assert [s.slot for s in plan.steps] == [1, 0]
    assert plan.steps[0].place == B and plan.steps[0].tag == 112
    best = min(travel_of(problem, p) for p in itertools.permutations(plan.steps))
    assert plan.travel == pytest.approx(best) == pytest.approx(10.0)
    # swapping the destinations swaps the order
    swapped = planner.plan(two_packages(a=B, b=A))
    assert order(swapped) == [("place", 11), ("place", 12)]


def test_route_costs_replace_straight_lines(planner):
    # B is nearer in a straight line, but the route to it goes round a shelf row
    costs = (("robot", "shelf_B", 30.0), ("shelf_A", "shelf_B", 9.0))
    plan = planner.plan(two_packages(costs=costs))
    assert order(plan) == [("place", 11), ("place", 12)]
    assert plan.travel == pytest.approx(6.0 + 9.0)


def test_a_pickup_comes_before_its_delivery_and_needs_a_free_slot(planner):
    near_dest, far_pick = Place("drop_near", 0.5, 0.0), Place("pick_far", 10.0, 0.0)
    problem = PlanningProblem("transport", 0.0, 0.0, free_slots=(2,), chargers=(CHARGER,),
                              pickups=(Pickup(21, 221, far_pick, near_dest),))
    plan = planner.plan(problem)
    assert order(plan) == [("pick", 21), ("place", 21)]
    assert [s.slot for s in plan.steps] == [2, 2]
    # no slot free: the package on board is placed first, then its slot takes the pickup
    full = PlanningProblem("transport", 0.0, 0.0, free_slots=(), chargers=(CHARGER,),
                           deliveries=(Delivery(5, 105, 3, Place("far_shelf", 20.0, 0.0)),),
                           pickups=(Pickup(21, 221, Place("pick_near", 1.0, 0.0), near_dest),))
    plan = planner.plan(full)
    assert order(plan) == [("place", 5), ("pick", 21), ("place", 21)]
    assert [s.slot for s in plan.steps] == [3, 3, 3]
    # nothing will ever free a slot: the pickup is left out, and the reason says so
    stuck = PlanningProblem("transport", 0.0, 0.0, pickups=(Pickup(21, 221, far_pick, near_dest),))
    plan = planner.plan(stuck)
    assert plan.steps == () and "requests [21]" in plan.reason


def test_picks_fill_the_lowest_free_slot_and_every_place_follows_its_pick(planner):
    stations = [Place(f"st{i}", 2.0 * i, 1.0) for i in range(4)]
    problem = PlanningProblem("transport", 0.0, 0.0, free_slots=(3, 1), chargers=(CHARGER,),
                              deliveries=(Delivery(1, 101, 0, Place("d1", 3.0, -1.0)),),
                              pickups=tuple(Pickup(10 + i, 200 + i, stations[i], stations[(i + 2) % 4])
                                            for i in range(3)))
    plan = planner.plan(problem)
    seen, held = [], {}
    for s in plan.steps:
        if s.action == "pick":
            assert s.slot not in held.values()
            held[s.request_id] = s.slot
        elif s.request_id != 1:
            assert s.request_id in held and held.pop(s.request_id) == s.slot
        seen.append((s.action, s.request_id))
    assert sorted(seen) == sorted([("place", 1)] + [(a, 10 + i) for i in range(3) for a in ("pick", "place")])
    assert plan.steps[0].action == "pick" and plan.steps[0].slot == 1   # lowest free slot first
    assert plan.travel == pytest.approx(travel_of(problem, plan.steps), abs=1e-3 * len(plan.steps))   # whole mm per leg


# ---- charge first ----------------------------------------------------------------------------


def test_charge_comes_first_only_when_the_battery_would_not_last(planner):
    # plan: 2 + 8 = 10 m, then 7.21 m from shelf_A to the charger: 17.21 m in all
    need = (10.0 + math.hypot(6.0, 4.0)) * 0.01
    lasts = planner.plan(replace(two_packages(), energy_per_m=0.01, battery=0.05 + need + 0.005))
    assert [s.action for s in lasts.steps] == ["place", "place"]
    assert "battery lasts" in lasts.reason
    short = replace(two_packages(), energy_per_m=0.01, battery=0.05 + need - 0.005)
    plan = planner.plan(short)
    assert plan.steps[0] == SymbolicStep("charge", CHARGER)
    assert order(plan)[1:] == [("place", 12), ("place", 11)]    # from the charger B is still nearer
    assert plan.reason.startswith(f"charge first: {need:.2f} needed, {need - 0.005:.2f} left")
    assert plan.travel == pytest.approx(travel_of(short, plan.steps), abs=1e-3 * len(plan.steps))


def test_charge_first_picks_the_charger_nearest_to_the_robot(planner):
    far = Place("charger_far", 30.0, 0.0)
    problem = replace(two_packages(), chargers=(far, CHARGER), battery=0.06, energy_per_m=0.01)
    assert planner.plan(problem).steps[0].place == CHARGER


def test_charge_goal_goes_to_the_nearest_charger(planner):
    plan = planner.plan(PlanningProblem("charge", 1.0, 1.0, chargers=(Place("c_far", 9.0, 9.0), CHARGER)))
    assert plan.steps == (SymbolicStep("charge", CHARGER),)
    assert planner.plan(PlanningProblem("charge", 1.0, 1.0)).steps == ()


# ---- explore ---------------------------------------------------------------------------------


def test_exploration_prefers_unknown_floor_then_the_oldest_then_the_name(planner):
    def visit(*targets):
        plan = planner.plan(PlanningProblem("explore", 0.0, 0.0, chargers=(CHARGER,), targets=targets))
        assert len(plan.steps) == 1 and plan.steps[0].action == "visit"
        return plan.steps[0].place.name

    near_old = Target("near_old", 1.0, 0.0, age=500.0, unknown=0.1)
    far_unknown = Target("far_unknown", 25.0, 5.0, age=10.0, unknown=0.6)
    assert visit(near_old, far_unknown) == "far_unknown"
    older = Target("older", 20.0, 0.0, age=90.0, unknown=0.6)
    assert visit(near_old, far_unknown, older) == "older"
    twin = Target("a_twin", 3.0, 3.0, age=90.0, unknown=0.6)
    assert visit(older, twin, far_unknown) == "a_twin"


@pytest.mark.parametrize("battery", [1.0, 0.05])      # 0.05: the visit needs a charge first
def test_an_exploration_plan_is_the_same_without_the_legs_between_targets(planner, battery, monkeypatch):
    from troca_drake.mind.system2 import planning
    chargers = (CHARGER, Place("charger_2", 30.0, 4.0))
    targets = tuple(Target(f"t{i}", 3.0 * i, (-1) ** i * 2.0, age=10.0 * (i % 3), unknown=0.1 * (i % 4))
                    for i in range(9))
    problem = PlanningProblem("explore", 0.0, 0.0, battery=battery, energy_per_m=0.01,
                              chargers=chargers, targets=targets)
    legs = leg_lengths(problem, validate(problem))
    kept = planning.drivable_legs(problem, legs)
    assert len(kept) < len(legs) / 2 and ("t1", "t2") not in kept and ("t1", "charger_2") in kept
    pruned = planner.plan(problem)
    monkeypatch.setattr(planning, "drivable_legs", lambda problem, legs: legs)
    assert planner.plan(problem) == pruned
    assert (pruned.steps[0].action == "charge") == (battery < 1.0)


# ---- determinism and robustness ------------------------------------------------------------


DETERMINISM_PROBLEM = PlanningProblem(
    "transport", 1.0, 2.0, battery=0.3, energy_per_m=0.01, free_slots=(0, 2), chargers=(CHARGER, Place("c2", 9, 9)),
    deliveries=(Delivery(3, 33, 1, Place("p", 4.0, 4.0)),),
    pickups=(Pickup(4, 44, Place("q", 4.0, 0.0), Place("r", 0.0, 4.0)),
             Pickup(5, 55, Place("s", 4.0, 0.0), Place("p", 4.0, 4.0))))   # q/s tie, p shared


def test_same_problem_same_plan_across_planners_and_calls(planner):
    first = planner.plan(DETERMINISM_PROBLEM)
    with SoarPlanner() as other:
        plans = [other.plan(DETERMINISM_PROBLEM), planner.plan(two_packages()), planner.plan(DETERMINISM_PROBLEM),
                 other.plan(DETERMINISM_PROBLEM), soar_plan(DETERMINISM_PROBLEM)]
    assert plans[0] == first and plans[2:] == [first] * 3
    assert first.decisions > 0 and len(first.steps) == 5                          # 1 place + 2 (pick, place)


def test_same_plan_in_another_process(planner):
    code = ("from troca_drake.mind.system2.planning import soar_plan\n"
            "import tests.test_system2_planning as t\n"
            "print(repr(soar_plan(t.DETERMINISM_PROBLEM)))\n")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == repr(planner.plan(DETERMINISM_PROBLEM))


@pytest.mark.parametrize("change, field", [
    ({"x": math.nan}, "x"),
    ({"goal": "dance"}, "goal"),
    ({"free_slots": (-1,)}, "free_slots[0]"),
    ({"free_slots": (1,)}, "deliveries[1].slot"),
    ({"deliveries": (Delivery(1, 1, -2, A),)}, "deliveries[0].slot"),
    ({"battery": 1.5}, "battery"),
    ({"energy_per_m": math.inf}, "energy_per_m"),
    ({"chargers": (Place("c", math.nan, 0.0),)}, "chargers[0].x"),
    ({"chargers": (Place("shelf_A", 1.0, 0.0),)}, "chargers[0]: place 'shelf_A'"),
    ({"costs": (("robot", "shelf_A", -1.0),)}, "costs[0]"),
    ({"pickups": (Pickup(11, 1, A, B),)}, "pickups[0].request_id"),
])
def test_malformed_problems_raise_value_error_naming_the_field(planner, change, field):
    problem = replace(two_packages(), **change)
    with pytest.raises(ValueError, match=field.replace("[", r"\[").replace("]", r"\]")):
        planner.plan(problem)
    with pytest.raises(ValueError):
        soar_plan(problem)


def test_soar_running_out_of_decisions_raises_runtime_error():
    with SoarPlanner(max_decisions=5) as tight:        # two deliveries take 6 decisions
        with pytest.raises(RuntimeError, match="no plan within 5 decision cycles"):
            tight.plan(two_packages())
        # and the planner still answers a problem that fits the limit (4 decisions)
        assert tight.plan(PlanningProblem("charge", 0.0, 0.0)).steps == ()
