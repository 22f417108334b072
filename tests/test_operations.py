"""People, phones, demand and custody's arrivals and departures, as pure logic and in a run."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from troca_drake import simulation
from troca_drake.scenario import load_scenario, locations
from troca_drake.systems import demand as dm
from troca_drake.systems import humans as hu
from troca_drake.systems import packages as pk
from troca_drake.systems.arm_driver import GripperStatus
from troca_drake.systems.general_manager import operator_password


def _custody(one_cell, extra_offstage=()):
    packages = tuple(pk.Custody("location", p.location) for p in one_cell.packages)
    packages += tuple(pk.Custody("offstage", "") for _ in extra_offstage)
    info = tuple(pk.PackageInfo(p.tag, p.destination) for p in one_cell.packages)
    info += tuple(pk.PackageInfo(tag, "") for tag in extra_offstage)
    state = pk.CustodyState(packages, (GripperStatus(),),
                            destinations=tuple(i.destination for i in info))
    return state, info


# ---- custody: people and the demand ---------------------------------------------------


def test_a_person_takes_and_puts_a_package(one_cell):
    locs = {loc.name: loc for loc in locations(one_cell)}
    state, info = _custody(one_cell)
    took = pk.apply_human_event(state, hu.HumanEvent(1, 0, "take", "shelf_1.L0S0"), locs, info)
    assert took.human_status == hu.HumanStatus(1, True, "")
    assert took.packages[1] == pk.Custody("carrier", "person_0", origin="shelf_1.L0S0")
    assert pk.unaccounted(took, locs, ["troca_1"], {"troca_1": 4}, people=1) == 0
    # A second take while carrying is refused, and so is a put at an occupied slot.
    again = pk.apply_human_event(took, hu.HumanEvent(2, 0, "take", "a_in"), locs, info)
    assert not again.human_status.success and "already carries" in again.human_status.reason
    occupied = pk.apply_human_event(took, hu.HumanEvent(3, 0, "put", "a_in"), locs, info)
    assert not occupied.human_status.success and "occupied" in occupied.human_status.reason
    put = pk.apply_human_event(took, hu.HumanEvent(4, 0, "put", "shelf_1.L2S2"), locs, info)
    assert put.packages[1] == pk.Custody("location", "shelf_1.L2S2")


def test_a_carrier_that_does_not_exist_is_unaccounted(one_cell):
    locs = {loc.name: loc for loc in locations(one_cell)}
    state, info = _custody(one_cell)
    took = pk.apply_human_event(state, hu.HumanEvent(1, 0, "take", "shelf_1.L0S0"), locs, info)
    assert pk.unaccounted(took, locs, ["troca_1"], {"troca_1": 4}, people=0) == 1


def test_packages_appear_at_free_spots_and_depart_from_where_they_stand(one_cell):
    locs = {loc.name: loc for loc in locations(one_cell)}
    state, info = _custody(one_cell, extra_offstage=(300,))
    busy = pk.apply_demand_event(state, pk.DemandEvent(1, "appear", 300, "a_in", "a_out"), locs, info)
    assert not busy.demand_status.success and "occupied" in busy.demand_status.reason
    came = pk.apply_demand_event(state, pk.DemandEvent(2, "appear", 300, "a_out", "shelf_1.L1S1"), locs, info)
    assert came.demand_status.success and came.packages[2] == pk.Custody("location", "a_out")
    assert came.destinations[2] == "shelf_1.L1S1" and came.arrivals == 1
    twice = pk.apply_demand_event(came, pk.DemandEvent(3, "appear", 300, "a_out"), locs, info)
    assert not twice.demand_status.success
    wrong = pk.apply_demand_event(came, pk.DemandEvent(4, "depart", 300, "a_in"), locs, info)
    assert not wrong.demand_status.success
    gone = pk.apply_demand_event(came, pk.DemandEvent(5, "depart", 300, "a_out"), locs, info)
    assert gone.packages[2].kind == "offstage" and gone.departures == 1
    assert pk.unaccounted(gone, locs, ["troca_1"], {"troca_1": 4}) == 0
    unknown = pk.apply_demand_event(came, pk.DemandEvent(6, "appear", 999, "a_out"), locs, info)
    assert "unknown package" in unknown.demand_status.reason


# ---- people ---------------------------------------------------------------------------


def test_the_demand_pool_packages_are_seen_and_handled_like_the_others(one_cell_text):
    """The pool's packages (brought in by the demand) carry tags the cameras know and that
    people can take: both lists used to hold the scenario's packages only, so a pool package
    on a shelf was invisible (reported missing from a close view) and a person who took one
    left no perturbation on record."""
    from troca_drake import factory
    from troca_drake.scenario import all_packages
    from troca_drake.systems.camera import tag_sizes
    from troca_drake.systems.packages import PACKAGE_TAG_SIDE
    scenario = load_scenario(data=one_cell_text, overrides=[
        "humans.count=1", "demand.pattern=poisson", "demand.rate_per_hour=30", "demand.pool=3",
        "demand.first_tag=300"])
    tags = tuple(p.tag for p in all_packages(scenario))
    assert tags[-3:] == (300, 301, 302) and len(tags) == len(scenario.packages) + 3
    sizes = tag_sizes(scenario)
    assert all(sizes[t] == PACKAGE_TAG_SIDE for t in tags)
    built = factory.build(scenario, controller="scripted")
    assert built.humans.package_tags == tags


def test_perturbation_times_are_seeded_poisson():
    a = hu.perturbation_times(60.0, 3600.0, seed=3)
    assert a == hu.perturbation_times(60.0, 3600.0, seed=3)
    assert a != hu.perturbation_times(60.0, 3600.0, seed=4)
    assert 35 <= len(a) <= 90 and list(a) == sorted(a)
    assert hu.perturbation_times(0.0, 3600.0, seed=3) == ()


def test_a_person_walks_at_their_speed_and_yields_to_a_robot_ahead():
    p = hu.Person(0.0, 0.0, 0.0, route=((10.0, 0.0),), mode="walking")
    moved = hu.walk(p, 1.2, 0.5, np.zeros((0, 3)))
    assert math.isclose(moved.x, 0.6) and moved.y == 0.0
    # A robot side-on 2.6 m ahead: its outline is 2.31 m from the person's centre, 2.06 m
    # from their body's edge, and 1.46 m after the 0.6 m step, beyond KEEP_CLEAR: a step.
    assert math.isclose(hu.walk(p, 1.2, 0.5, np.array([[2.6, 0.0, math.pi / 2]])).x, 0.6)
    # End-on 2.4 m ahead: 1.705 m from the edge now, but the step would end 1.105 m away.
    assert hu.walk(p, 1.2, 0.5, np.array([[2.4, 0.0, 0.0]])).x == 0.0
    blocked = hu.walk(p, 1.2, 0.5, np.array([[1.8, 0.0, 0.0]]))     # end-on, 1.105 m from the edge
    assert (blocked.x, blocked.y) == (0.0, 0.0)
    beside = hu.walk(p, 1.2, 0.5, np.array([[0.2, 1.0, 0.0]]))      # abeam, 0.46 m away: still ahead
    assert (beside.x, beside.y) == (0.0, 0.0)
    behind = hu.walk(p, 1.2, 0.5, np.array([[-1.0, 0.0, 0.0]]))
    assert math.isclose(behind.x, 0.6)
    arrived = hu.walk(hu.Person(9.9, 0.0, 0.0, route=((10.0, 0.0),)), 1.2, 0.5, np.zeros((0, 3)))
    assert (arrived.x, arrived.route) == (10.0, ())


def test_a_person_takes_no_step_towards_a_robot_within_keep_clear():
    """Not only ahead: a robot at rest behind and to the side is not approached closer than
    KEEP_CLEAR (at 964 s of a run a person walked up beside a standing robot to 0.97 m)."""
    robot = np.array([[0.0, -1.6, 0.0]])      # side-on below the path, beyond YIELD_HALF_ANGLE
    p = hu.Person(-3.0, 0.0, 0.0, route=((0.0, -0.2),), mode="walking")
    gaps = []
    for _ in range(60):
        p = hu.walk(p, 1.2, 0.1, robot)
        gaps.append(float(hu.geo.outline_distance(((p.x, p.y),), robot[0])[0]) - hu.HUMAN_RADIUS)
    assert min(gaps) >= hu.KEEP_CLEAR - 1e-9
    assert p.route and p.blocked_for > 0           # it stands short of its goal, waiting
    # Stepping away from a robot already too close is allowed.
    close = hu.Person(0.0, -0.6, 0.0, route=((0.0, 3.0),), mode="walking")
    away = hu.walk(close, 1.2, 0.5, robot)
    assert away.y > close.y and away.blocked_for == 0.0


# ---- demand ---------------------------------------------------------------------------


def test_demand_schedules(one_cell_text):
    poisson = load_scenario(data=one_cell_text, overrides=[
        "demand.pattern=poisson", "demand.rate_per_hour=120", "demand.first_tag=300", "duration=1800"])
    times = [t for t, *_ in dm.schedule(poisson)]
    assert 35 <= len(times) <= 90 and times == sorted(times) and times[-1] < 1800
    bursts = load_scenario(data=one_cell_text, overrides=[
        "demand.pattern=bursts", "demand.rate_per_hour=120", "demand.first_tag=300", "duration=1800",
        "demand.burst_period_s=600", "demand.burst_fraction=0.25"])
    for t, *_ in dm.schedule(bursts):
        assert t % 600 < 150   # every arrival falls inside its period's burst
    scripted = load_scenario(data=one_cell_text, overrides=[
        "demand.pattern=scripted", "demand.first_tag=300",
        "demand.requests=[{time: 9, spot: a_out, destination: shelf_1.L2S0}, {time: 3, spot: a_out}]"])
    assert [e[:3] for e in dm.schedule(scripted)] == [(3.0, "a_out", ""), (9.0, "a_out", "shelf_1.L2S0")]


def test_operator_passwords_are_seeded_and_secret():
    assert operator_password(1, "ana") == operator_password(1, "ana")
    assert operator_password(1, "ana") != operator_password(2, "ana") != operator_password(1, "bo")


# ---- the whole loop in a run ----------------------------------------------------------


@pytest.fixture(scope="module")
def operations_run(one_cell_path, tmp_path_factory):
    """one_cell with two people, two operators and scripted demand, 90 s."""
    scenario = load_scenario(str(one_cell_path), overrides=[
        "duration=90", "humans.count=2", "humans.perturbations_per_hour=200",
        "operators=[{user: ana, cell: cell_a}, {user: bo, role: supervisor}]",
        "demand.pattern=scripted", "demand.pool=3", "demand.first_tag=300",
        "demand.requests=[{time: 8, spot: a_out, destination: shelf_1.L2S2}]"])
    out = tmp_path_factory.mktemp("operations")
    return simulation.run(scenario, out_dir=out, replay=False, progress=False)


def test_people_phones_and_demand_reach_the_general_manager(operations_run):
    m = operations_run.metrics
    assert m["gm"]["logins"] == 2
    assert m["demand"]["arrived"] == 1 and m["packages"]["arrivals"] == 1
    # The scenario's two packages (both have destinations), and the one that arrived.
    assert m["requests"]["created"] == 3
    assert m["packages"]["unaccounted"] == 0 and m["safety"]["collisions"] == 0
    assert m["packages"]["total"] == 2 + 3
    assert m["messages"]["malformed"] == 0 and m["messages"]["delivered"] > 10
    assert "min_human_distance_m" in m["safety"]


def test_perturbations_are_recorded(operations_run):
    # At 200 an hour over 90 s some person takes or moves a package off the shelf.
    assert operations_run.metrics["inventory"]["perturbations"] >= 1


def test_a_package_carried_away_is_put_back_after_keep_s(one_cell_path):
    """A person who keeps a package puts it on a free shelf slot after humans.keep_s, and
    so is free to make the next perturbation (they used to keep it to the end)."""
    from pydrake.systems.analysis import Simulator
    scenario = load_scenario(str(one_cell_path), overrides=[
        "duration=240", "humans.count=1", "humans.perturbations_per_hour=300", "humans.keep_s=20"])
    factory = simulation.build(scenario, controller="scripted")
    simulator = Simulator(factory.diagram)
    simulator.AdvanceTo(scenario.duration)
    humans = factory.humans
    records = humans.GetOutputPort("humans").Eval(humans.GetMyContextFromRoot(simulator.get_context())).perturbations
    returned = [r for r in records if r.kind == "returned"]
    assert returned and any(r.kind == "removed" for r in records)
    for r in returned:
        taken = [q for q in records if q.kind == "removed" and q.package == r.package and q.time < r.time][-1]
        assert r.time - taken.time >= 20.0 and r.source == taken.source != r.target
    # After putting a package back the person went on to perturb the inventory again.
    assert any(q.time > returned[0].time for q in records)


def test_a_person_kept_waiting_counts_the_time():
    p = hu.Person(0.0, 0.0, 0.0, route=((10.0, 0.0),), mode="walking")
    robot_ahead = np.array([[1.0, 0.0, 0.0]])
    for _ in range(5):
        p = hu.walk(p, 1.2, 1.0, robot_ahead)
    assert p.blocked_for == 5.0 > hu.YIELD_PATIENCE and p.x == 0.0
    assert hu.walk(p, 1.2, 1.0, np.zeros((0, 3))).blocked_for == 0.0


def test_nobody_starts_beside_a_robot():
    """Seed 11 of the paper factory put person_0 0.4 m from troca_3's dock at t = 0."""
    from troca_drake import paths
    scenario = load_scenario(str(paths.SCENARIOS / "paper_factory.yaml"), overrides=["seed=11"])
    built = simulation.build(scenario, controller="scripted")
    people = built.humans.GetOutputPort("humans").Eval(
        built.humans.GetMyContextFromRoot(built.diagram.CreateDefaultContext())).people
    assert len(people) == scenario.humans.count
    for robot in scenario.robots:
        for person in people:
            assert math.hypot(person.x - robot.pose[0], person.y - robot.pose[1]) >= hu.ROUND_ROBOT


def test_people_handle_a_shelf_slot_from_its_aisle_side():
    """Seed 7 put person_2 behind shelf_s2's back panel to take a package from a slot that faces
    the other way (the stand point was on the grasp's far side): 0.91 m from a robot in the
    aisle, through the shelf, and unseen by it.  A person now stands where the robots serve the
    slot from, on free floor, so the robots' lasers see them."""
    from troca_drake import paths
    from troca_drake.systems.world import static_obstacles
    scenario = load_scenario(str(paths.SCENARIOS / "paper_factory.yaml"))
    grid = hu.walking_grid(scenario.floor.size, [p for _, p in static_obstacles(scenario)])
    slots = [loc for loc in locations(scenario) if loc.kind == "shelf_slot"]
    assert slots
    for loc in slots:
        x, y = hu.stand_point(loc)
        gx, gy = loc.grasp[:2]
        ax, ay = loc.approach[:2]
        assert (x - gx) * (ax - gx) + (y - gy) * (ay - gy) > 0, loc.name
        assert grid.is_free(grid.cell_of(x, y)), loc.name


def test_a_person_kept_waiting_walks_round_the_robot_to_their_goal():
    """A robot standing end-on in the way: after YIELD_PATIENCE the person walks round it, on
    the same errand, and never comes within KEEP_CLEAR of its outline (before, they gave the
    errand up and picked a new goal, often past the same robot)."""
    grid = hu.walking_grid((20.0, 12.0), [])
    robot = np.array([[8.0, 6.0, 0.0]])
    p = hu.Person(2.0, 6.0, 0.0, route=((15.0, 6.0),), mode="walking", errand=("take", "shelf_x.L0S0"))
    gaps, rerouted, t = [], 0, 0.0
    while p.route and t < 60.0:
        p = hu.walk(p, 1.2, 0.1, robot)
        if p.blocked_for > hu.YIELD_PATIENCE:
            way = hu.route_round_robots(grid, p, robot)
            assert way and way[-1] == (15.0, 6.0)
            p = dataclasses.replace(p, route=way, blocked_for=0.0)
            rerouted += 1
        gaps.append(float(hu.geo.outline_distance(((p.x, p.y),), robot[0])[0]) - hu.HUMAN_RADIUS)
        t += 0.1
    assert (p.x, p.y) == (15.0, 6.0) and p.errand == ("take", "shelf_x.L0S0")
    assert rerouted == 1 and min(gaps) >= hu.KEEP_CLEAR - 1e-9
    # A goal beside a robot has no way round: the person goes somewhere else, as before.
    beside = hu.Person(2.0, 6.0, 0.0, route=((9.0, 6.5),), mode="walking")
    assert hu.route_round_robots(grid, beside, robot) == ()


# ---- operators' phones: help questions and operator messages ---------------------------

from troca_drake import messages as M  # noqa: E402
from troca_drake.systems import phones as ph  # noqa: E402

TWO_OPERATORS = ["operators=[{user: ana, cell: cell_a}, {user: bo, role: supervisor}]"]


def _phones(one_cell_path, rate=0.0, extra=()):
    scenario = load_scenario(str(one_cell_path), overrides=TWO_OPERATORS + list(extra))
    return scenario, ph.OperatorPhones(scenario, operator_messages_per_hour=rate)


def test_help_answers_are_seeded_delayed_and_mostly_the_first_option():
    plans = [ph.help_answer_plan(1, "ana", aid, ("retry", "skip", "cancel")) for aid in range(1, 401)]
    assert plans == [ph.help_answer_plan(1, "ana", aid, ("retry", "skip", "cancel")) for aid in range(1, 401)]
    assert plans != [ph.help_answer_plan(2, "ana", aid, ("retry", "skip", "cancel")) for aid in range(1, 401)]
    delays = [d for d, _ in plans]
    assert all(10.0 <= d <= 40.0 for d in delays) and max(delays) - min(delays) > 20.0
    choices = [c for _, c in plans]
    assert 0.7 < choices.count("retry") / len(choices) < 0.9
    assert choices.count("skip") > 10 and choices.count("cancel") > 10


def test_absences_are_seeded_and_a_shorter_run_sees_a_prefix_of_them():
    long = ph.absence_schedule(5, "ana", 36000.0)
    assert long == ph.absence_schedule(5, "ana", 36000.0) and long != ph.absence_schedule(6, "ana", 36000.0)
    assert long != ph.absence_schedule(5, "ben", 36000.0)
    for cut in (180.0, 700.0, 1800.0):
        assert ph.absence_schedule(5, "ana", cut) == tuple(a for a in long if a[0] < cut)
    # About BREAKS_PER_HOUR breaks an hour of presence, each within ABSENCE, never overlapping.
    assert 0.5 * 10 * ph.BREAKS_PER_HOUR < len(long) < 1.6 * 10 * ph.BREAKS_PER_HOUR
    assert all(ph.ABSENCE[0] <= length <= ph.ABSENCE[1] for _, length in long)
    assert all(a[0] + a[1] < b[0] for a, b in zip(long, long[1:]))


def test_a_phone_registers_an_arrival_with_the_time_it_was_seen(one_cell_path):
    scenario, phones = _phones(one_cell_path)
    k = next(i for i, op in enumerate(scenario.operators) if op.cell)
    cell = scenario.operators[k].cell
    arrival = dm.Arrival(1, 12.5, 300, "bolts", "a_out", "shelf_1.L2S2", cell)
    phone = ph.Phone(scenario.operators[k].user, logged_in=True, last_ping=13.0)
    phone, out = phones.phone_step(k, phone, 13.0, (), (arrival,))
    reg = [m for m in out if m.kind == "register_package"]
    assert len(reg) == 1 and reg[0].get("seen_at") == 12.5 and validate_ok(reg[0])
    # The GM knows better (a stale or repeated registration): package_info ends the retries.
    info = M.make("package_info", "gm", "phone." + phone.user, 1, 13.5, tag=300)
    phone, out = phones.phone_step(k, phone, 14.0, ((1, info),), (arrival,))
    assert phone.pending == () and not [m for m in out if m.kind == "register_package"]


def test_a_phone_answers_a_help_question_after_its_delay(one_cell_path):
    scenario, phones = _phones(one_cell_path)
    k = 0
    ana = ph.Phone("ana", logged_in=True, last_ping=6.0)
    t = 6.0
    assert phones.present(k, t)
    ask = M.advice_request("gm", "phone.ana", 5, t, 3, 2, "troca_1 asks (pick_failed, request 2): ?",
                           ("retry", "skip"), robot="troca_1")
    own = M.advice_request("gm", "phone.ana", 6, t, 4, 1, "retry or cancel?", ("retry", "cancel"))
    ana, out = phones.phone_step(k, ana, t, ((1, ask), (2, own)), ())
    # The GM's own question is answered at once, the robot's later.
    assert [(m.kind, m.get("advice_id"), m.get("choice")) for m in out] == [("advice", 4, "retry")]
    delay, choice = ph.help_answer_plan(scenario.seed, "ana", 3, ("retry", "skip"))
    assert ana.answers == ((t + delay, 3, choice),)
    sent = []
    while t < 6.0 + delay + 1.0:
        t += 0.5
        ana, out = phones.phone_step(k, ana, t, ((1, ask), (2, own)), ())
        sent += [(t, m.get("advice_id"), m.get("choice")) for m in out if m.kind == "advice"]
    assert sent == [(6.0 + math.ceil(delay / 0.5) * 0.5, 3, choice)]
    assert all(validate_ok(m) for m in out) and ana.answers == ()


def validate_ok(m):
    return M.validate(m) is None


def test_phones_write_to_robots_at_a_seeded_rate(one_cell_path):
    scenario, phones = _phones(one_cell_path, rate=360.0, extra=["duration=600"])
    schedule = ph.operator_message_schedule(scenario.seed, "ana", 360.0, 600.0, ("troca_1",), (200, 201))
    assert schedule == ph.operator_message_schedule(scenario.seed, "ana", 360.0, 600.0, ("troca_1",), (200, 201))
    assert 30 <= len(schedule) <= 95 and [s[0] for s in schedule] == sorted(s[0] for s in schedule)
    texts = {text for _, _, text in schedule}
    assert "status?" in texts and texts <= {"status?", "where is package 200?", "where is package 201?"}
    assert ph.operator_message_schedule(scenario.seed, "ana", 0.0, 600.0, ("troca_1",), (200,)) == ()
    # Defaults leave the phones silent.
    assert all(not chats for chats in _phones(one_cell_path)[1]._chats)
    # A logged-in phone sends them at their times; a reply is counted.
    first = phones._chats[0][0]
    ana = ph.Phone("ana", logged_in=True, last_ping=first[0])
    ana, out = phones.phone_step(0, ana, first[0], (), ())
    assert [(m.kind, m.get("robot"), m.get("text")) for m in out] == [("operator_message", first[1], first[2])]
    assert ana.operator_messages == 1 and all(validate_ok(m) for m in out)
    reply = M.operator_reply("gm", "phone.ana", 9, first[0] + 1, 1, "idle", robot="troca_1")
    ana, _ = phones.phone_step(0, ana, first[0] + 1.0, ((1, reply),), ())
    assert ana.operator_replies == 1


def _help_run(one_cell_path):
    """GM, network and phones, with a scripted robot that asks for help and answers operator messages."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from troca_drake.systems import general_manager as gmm
    from troca_drake.systems.network import Network, ScriptedAgent, network_agents
    scenario = load_scenario(str(one_cell_path), overrides=TWO_OPERATORS + ["duration=80"])
    builder = DiagramBuilder()
    net = builder.AddSystem(Network(network_agents(scenario), 0.05, 0.0, scenario.seed, broadcast=["troca_1"]))
    gm = gmm.add_general_manager(builder, scenario, net)
    phones = builder.AddSystem(ph.OperatorPhones(scenario, operator_messages_per_hour=240.0))
    for agent in phones.agents:
        builder.Connect(phones.GetOutputPort(f"{agent}.outbox"), net.GetInputPort(f"{agent}.outbox"))
        builder.Connect(net.GetOutputPort(f"{agent}.inbox"), phones.GetInputPort(f"{agent}.inbox"))

    def react(m, t):
        if m.kind == "operator_message":
            return [M.operator_reply("troca_1", "gm", 0, t, m.get("ref"), f"troca_1 idle, asked by {m.get('user')}")]
        return []

    script = [(float(t), M.status("troca_1", "gm", 0, 0.0, 6.0, 5.0, 0.0, 0.8, 0)) for t in range(80)]
    script += [(12.0, M.help_request("troca_1", "gm", 0, 0.0, 2, "pick_failed", "grasp slipped; retry?",
                                     ("retry", "skip")))]
    robot = builder.AddSystem(ScriptedAgent("troca_1", script, react=react))
    builder.Connect(robot.GetOutputPort("outbox"), net.GetInputPort("troca_1.outbox"))
    builder.Connect(net.GetOutputPort("troca_1.inbox"), robot.GetInputPort("inbox"))
    sim = Simulator(builder.Build())
    sim.AdvanceTo(80.0)
    ctx = sim.get_context()
    state = gm.registry(gm.GetMyContextFromRoot(ctx))
    received = robot.received(robot.GetMyContextFromRoot(ctx))
    phone_state = phones.GetMyContextFromRoot(ctx).get_abstract_state(0).get_value()
    return state, received, phone_state


@pytest.fixture(scope="module")
def help_run(one_cell_path):
    return _help_run(one_cell_path)


def test_a_robot_gets_an_operators_answer_and_operators_get_replies(help_run):
    from troca_drake.systems.general_manager import check_invariants, gm_metrics
    state, received, phone_state = help_run
    answers = [m for m in received if m.kind == "help_answer"]
    assert len(answers) == 1
    # ana works at cell_a, which owns request 2's destination a_out.
    assert (answers[0].get("answered_by"), answers[0].get("request_id")) == ("ana", 2)
    assert answers[0].get("choice") in ("retry", "skip")
    m = gm_metrics(state)
    assert (m["help.requested"], m["help.answered"], m["help.timed_out"]) == (1, 1, 0)
    assert 10.0 <= m["help.answer_time_s.max"] <= 42.0
    forwarded = [x for x in received if x.kind == "operator_message"]
    assert forwarded and m["operator_messages.sent"] == len(forwarded) == m["operator_messages.answered"]
    assert sum(p.operator_replies for p in phone_state.phones) == len(forwarded)
    assert check_invariants(state) == [] and state.counter("rejected") == 0


def test_help_and_operator_messages_repeat_exactly(help_run, one_cell_path):
    state, received, phone_state = help_run
    again = _help_run(one_cell_path)
    assert again[0] == state and again[1] == received and again[2] == phone_state
