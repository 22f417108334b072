"""The action codelets (paper 4.1.7): the executive plan -> Motor Memory."""

from __future__ import annotations

from dataclasses import replace

import pytest

from troca_drake import factory
from troca_drake.interfaces import DisplayText, MoveToPosition, PickCommand, PlaceCommand
from troca_drake.messages import GM
from troca_drake.mind import actions as ac
from troca_drake.mind.memories import Grant, OutgoingMessage, Percept, PerceivedTag, Plan, PlanStep
from troca_drake.mind.memory import MemoryObject
from troca_drake.mind.motivation import Drive, drive_memory
from troca_drake.mind.multistep import message_key, move_step
from troca_drake.mind.perception import FactoryMap
from troca_drake.systems.scripted import pose_in_robot

ROBOT = "troca_1"


@pytest.fixture(scope="module")
def fmap(one_cell):
    return FactoryMap.from_scenario(one_cell, ROBOT, factory.static_map(one_cell))


def exe(plan, evaluation=0.8):
    return MemoryObject("ExecutivePlan", plan, evaluation)


def pmo(**kw):
    kw.setdefault("cargo", (0, 0, 0, 0))
    return MemoryObject("Percept", Percept(**kw))


def run_once(system, inputs: dict, t: float = 0.0, ctx=None):
    ctx = ctx or system.CreateDefaultContext()
    for name, value in inputs.items():
        system.GetInputPort(name).FixValue(ctx, value)
    ctx.SetTime(t)
    system.ExecuteForcedEvents(ctx, publish=False)
    return ctx


# ---- MoveToLocation -----------------------------------------------------------------------------


def numbered(*steps, plan_id=3, current=0, purpose="test"):
    steps = tuple(replace(s, command_id=plan_id * 64 + i + 1) for i, s in enumerate(steps))
    return Plan(plan_id, "ProvideTransportation", steps, current, 0.8, purpose)


def test_move_to_location_sends_the_step_with_its_command_id():
    plan = numbered(move_step(2.0, 3.5, 1.2), move_step(4.0, 3.5, 0.0), current=1)
    out, _ = ac.move_to_location_proc({"executive_plan": exe(plan, 0.65)}, None, None)
    assert out["mir100"] == MemoryObject("MoveToLocation", MoveToPosition(3 * 64 + 2, 4.0, 3.5, 0.0), 0.65)


def test_move_to_location_hold_and_release():
    hold = numbered(PlanStep("MoveToLocation", (("hold", True), ("label", "waiting"))))
    out, _ = ac.move_to_location_proc({"executive_plan": exe(hold, 1.0)}, None, None)
    cmd = out["mir100"].value
    assert cmd.hold is True and cmd.request_id == hold.steps[0].command_id
    other = numbered(PlanStep("Pick", (("tag", 200), ("slot", 0), ("location", "a_in"))))
    assert ac.move_to_location_proc({"executive_plan": exe(other)}, None, None)[0] == {"mir100": None}
    assert ac.move_to_location_proc({"executive_plan": None}, None, None)[0] == {"mir100": None}


def test_move_to_location_codelet_as_a_leaf_system():
    c = ac.MoveToLocationCodelet(ROBOT)
    plan = numbered(move_step(1.0, 2.0, 0.5))
    ctx = run_once(c, {"executive_plan": exe(plan, 0.7)}, t=0.1)
    mo = c.GetOutputPort("mir100").Eval(ctx)
    assert mo.value == MoveToPosition(plan.steps[0].command_id, 1.0, 2.0, 0.5) and mo.evaluation == 0.7


# ---- Pick and Place ---------------------------------------------------------------------------------


def pick_plan(fmap, loc="a_in", tag=200, slot=1, retry=False):
    approach = fmap.locations[loc].approach
    return numbered(move_step(5.0, 5.0, 0.0), move_step(*approach),
                    PlanStep("Pick", (("tag", tag), ("slot", slot), ("location", loc), ("retry", retry)),
                             precondition=("slot_empty", slot), termination=("arm_succeeded", "?")),
                    current=2)


def test_pick_pose_from_the_map_without_a_fresh_sighting(fmap):
    plan = pick_plan(fmap)
    loc = fmap.locations["a_in"]
    # SLAM says the robot is a little off the approach pose: the map pose is relative to the move's target
    p = pmo(time=100.0, x=loc.approach[0] + 0.01, y=loc.approach[1] - 0.02, theta=loc.approach[2] + 0.01)
    pick = ac.arm_proc("Pick")
    out, memory = pick({"executive_plan": exe(plan), "percept": p}, (), fmap)
    request = out["ur5"].value
    assert request == ac.ArmRequest(PickCommand(plan.steps[2].command_id, pose_in_robot(loc.approach, loc.grasp), 1),
                                    200)
    # a sighting too old (> TAG_FRESH_FOR_PICK) or away from the location does not count
    stale = PerceivedTag(200, loc.grasp[0], loc.grasp[1], 0.63, 0.0, 100.0 - ac.TAG_FRESH_FOR_PICK - 1, 1.0, "package")
    away = replace(stale, x=loc.grasp[0] + 0.5, seen_at=99.0)
    for seen in (stale, away):
        p2 = pmo(time=100.0, x=loc.approach[0], y=loc.approach[1], theta=loc.approach[2], known_tags=(seen,))
        out, _ = pick({"executive_plan": exe(plan), "percept": p2}, (), fmap)
        assert out["ur5"].value.command.pose7_in_robot == pose_in_robot(loc.approach, loc.grasp)


def test_pick_pose_from_a_fresh_tag_sighting_and_fixed_per_step(fmap):
    # First at the map's grasp point, even with a sighting: a retry picks where the tag was seen.
    plan = pick_plan(fmap, retry=True)
    loc = fmap.locations["a_in"]
    pose = (loc.approach[0] + 0.03, loc.approach[1] + 0.01, loc.approach[2] - 0.02)
    seen = PerceivedTag(200, loc.grasp[0] + 0.04, loc.grasp[1] - 0.02, 0.625, 0.3, 99.0, 1.1, "package")
    p = pmo(time=100.0, x=pose[0], y=pose[1], theta=pose[2], known_tags=(seen,))
    pick = ac.arm_proc("Pick")
    first, _ = pick({"executive_plan": exe(pick_plan(fmap)), "percept": p}, (), fmap)
    assert first["ur5"].value.command.pose7_in_robot == pytest.approx(pose_in_robot(loc.approach, loc.grasp))
    out, memory = pick({"executive_plan": exe(plan), "percept": p}, (), fmap)
    expected = pose_in_robot(pose, (seen.x, seen.y, seen.z, loc.grasp[3]))
    cmd = out["ur5"].value.command
    assert cmd.pose7_in_robot == pytest.approx(expected) and cmd.slot == 1
    assert cmd.pose7_in_robot != pytest.approx(pose_in_robot(loc.approach, loc.grasp))
    # later cycles: the percept changes (new pose, new sighting), the step's command does not
    p2 = pmo(time=100.5, x=pose[0] + 0.1, y=pose[1], theta=pose[2],
             known_tags=(replace(seen, x=seen.x - 0.05, seen_at=100.4),))
    out2, memory = pick({"executive_plan": exe(plan, 0.9), "percept": p2}, memory, fmap)
    assert out2["ur5"].value == out["ur5"].value and out2["ur5"].evaluation == 0.9


def test_place_pose_is_the_destination_grasp_from_the_previous_move(fmap):
    dest = fmap.locations["shelf_1.L1S1"]
    plan = numbered(move_step(*dest.approach),
                    PlanStep("Place", (("tag", 200), ("slot", 1), ("location", dest.name)),
                             precondition=("slot_holds", 1, 200)), current=1)
    out, _ = ac.arm_proc("Place")({"executive_plan": exe(plan), "percept": pmo(x=1.0, y=1.0)}, (), fmap)
    assert out["ur5"].value == ac.ArmRequest(
        PlaceCommand(plan.steps[1].command_id, 1, pose_in_robot(dest.approach, dest.grasp)), 200)
    # Pick does not act on a Place step, nor Place on a Pick step
    assert ac.arm_proc("Pick")({"executive_plan": exe(plan), "percept": pmo()}, (), fmap)[0] == {"ur5": None}
    assert ac.arm_proc("Place")({"executive_plan": exe(pick_plan(fmap)), "percept": pmo()}, (), fmap)[0] == \
        {"ur5": None}


def test_pick_and_place_codelets_as_leaf_systems(fmap):
    pick = ac.PickCodelet(ROBOT, fmap)
    plan = pick_plan(fmap)
    loc = fmap.locations["a_in"]
    ctx = run_once(pick, {"executive_plan": exe(plan), "percept": pmo(x=5.0, y=5.0)}, t=0.1)
    mo = pick.GetOutputPort("ur5").Eval(ctx)
    assert mo.value.command == PickCommand(plan.steps[2].command_id, pose_in_robot(loc.approach, loc.grasp), 1)
    place = ac.PlaceCodelet(ROBOT, fmap)
    ctx = run_once(place, {"executive_plan": exe(plan), "percept": pmo()}, t=0.1)
    assert place.GetOutputPort("ur5").Eval(ctx) is None                  # a Pick step is not Place's
    dest = fmap.locations["a_out"]
    placing = numbered(move_step(*dest.approach), PlanStep("Place", (("tag", 200), ("slot", 3), ("location", "a_out"))),
                       current=1)
    ctx = run_once(place, {"executive_plan": exe(placing, 0.75), "percept": pmo()}, t=0.2, ctx=ctx)
    mo = place.GetOutputPort("ur5").Eval(ctx)
    assert mo.value == ac.ArmRequest(PlaceCommand(placing.steps[1].command_id, 3,
                                                  pose_in_robot(dest.approach, dest.grasp)), 200)
    assert mo.evaluation == 0.75


# ---- Communication -----------------------------------------------------------------------------------


def comm(inputs, memory=ac.CommunicationMemory()):
    return ac.communication_proc(inputs, memory, None)


def test_status_every_status_period_and_a_requests_query():
    p = lambda t: pmo(time=t, x=1.23456, y=2.0, theta=0.5, battery=0.73, grants=(Grant(5, 200, "a_in", "a_out"),))
    out, memory = comm({"percept": p(0.0)})
    msgs = out["socket"].value
    kinds = [m.kind for m in msgs]
    assert kinds == ["status", "requests_query"]
    assert all(m.recipient == GM for m in msgs)
    assert dict(msgs[0].fields) == {"x": 1.235, "y": 2.0, "theta": 0.5, "battery": 0.73, "task": 5}
    out, memory = comm({"percept": p(ac.STATUS_PERIOD / 2)}, memory)
    assert out == {}                                         # nothing new to say
    out, memory = comm({"percept": p(ac.STATUS_PERIOD)}, memory)
    assert [m.kind for m in out["socket"].value] == ["status", "requests_query", "status"]
    keys = [m.key for m in out["socket"].value]
    assert len(set(keys)) == len(keys)
    out, memory = comm({"percept": p(ac.QUERY_PERIOD)}, memory)
    assert [m.kind for m in out["socket"].value][-2:] == ["status", "requests_query"]


def test_a_tag_query_per_unresolved_tag_once():
    out, memory = comm({"percept": pmo(time=0.0, unresolved_tags=(777, 778))})
    queries = [m for m in out["socket"].value if m.kind == "tag_query"]
    assert [dict(m.fields) for m in queries] == [{"tag": 777}, {"tag": 778}]
    out, memory = comm({"percept": pmo(time=0.5, unresolved_tags=(777, 778))}, memory)
    assert out == {}
    out, memory = comm({"percept": pmo(time=0.6, unresolved_tags=(777, 778, 779))}, memory)
    assert [dict(m.fields) for m in out["socket"].value if m.kind == "tag_query"] == \
        [{"tag": 777}, {"tag": 778}, {"tag": 779}]


def test_the_plan_steps_message_with_its_key():
    step = PlanStep("Communication", (("kind", "picked"), ("request_id", 5), ("tag", 200)),
                    termination=("message_sent", "?"), command_id=321)
    plan = Plan(5, "ProvideTransportation", (step,), 0, 0.7)
    out, memory = comm({"executive_plan": exe(plan, 0.7), "percept": pmo(time=0.0)})
    (msg,) = [m for m in out["socket"].value if m.kind == "picked"]
    assert msg == OutgoingMessage(message_key("picked", 5, 321), "picked", GM, (("request_id", 5), ("tag", 200)))
    assert out["socket"].evaluation == pytest.approx(0.7)
    # the same step next cycle: queued once
    out, memory = comm({"executive_plan": exe(plan, 0.7), "percept": pmo(time=0.1)}, memory)
    assert out == {}
    assert [m.kind for m in memory.outgoing].count("picked") == 1


def test_communication_codelet_as_a_leaf_system():
    c = ac.CommunicationCodelet(ROBOT)
    step = PlanStep("Communication", (("kind", "claim"), ("request_id", 8)), command_id=130)
    ctx = run_once(c, {"executive_plan": exe(Plan(2, "ProvideTransportation", (step,)), 0.6),
                       "percept": pmo(time=0.0)}, t=0.0)
    mo = c.GetOutputPort("socket").Eval(ctx)
    assert [m.kind for m in mo.value] == ["claim", "status", "requests_query"]
    assert mo.value[0].key == message_key("claim", 8, 130) and mo.evaluation == pytest.approx(0.6)


# ---- DisplayWriting ------------------------------------------------------------------------------------


def test_display_lists_destination_schedule_cargo_motivation_and_name(fmap):
    steps = (move_step(5.0, 5.0, 0.0, "pickup a_in"), move_step(2.0, 3.55, -1.57, "pickup a_in"),
             PlanStep("Pick", (("tag", 200), ("slot", 0), ("location", "a_in"))),
             move_step(8.0, 8.85, 1.57, "deliver shelf_1.L1S1"), PlanStep("Place"),
             move_step(11.0, 5.0, 0.0, "charger charger_1"))
    plan = Plan(4, "ProvideTransportation", steps, 0, 0.8, "deliver 200 from a_in to shelf_1.L1S1")
    motivation = MemoryObject("TransportationDrive", Drive("Transportation", 0.8, True), 0.8)
    out, _ = ac.display_writing_proc({"executive_plan": exe(plan), "percept": pmo(cargo=(0, 201, 0, 0), battery=0.66),
                                      "motivation": motivation, "self_criticism_drive": None}, None, ROBOT)
    lines = out["display"].value.lines
    assert lines[0] == f"robot {ROBOT}"
    assert "doing: deliver 200 from a_in to shelf_1.L1S1" in lines
    assert "destination: pickup a_in" in lines
    assert "scheduled: deliver shelf_1.L1S1, charger charger_1" in lines
    assert "on board: 201" in lines
    assert "motivation: Transportation 0.80" in lines
    assert "battery: 66 %" in lines
    # further along the plan the destination moves on; idle shows dashes
    out, _ = ac.display_writing_proc({"executive_plan": exe(replace(plan, current_step=3)), "percept": pmo(),
                                      "motivation": None, "self_criticism_drive": None}, None, ROBOT)
    assert "destination: deliver shelf_1.L1S1" in out["display"].value.lines
    out, _ = ac.display_writing_proc({"executive_plan": None, "percept": pmo(), "motivation": None,
                                      "self_criticism_drive": None}, None, ROBOT)
    assert out["display"].value.lines[:5] == (f"robot {ROBOT}", "doing: idle", "destination: -", "scheduled: -",
                                              "on board: -")


def test_display_writing_codelet_as_a_leaf_system():
    c = ac.DisplayWritingCodelet(ROBOT)
    from troca_drake.mind.memories import SelfStats
    stats = SelfStats(deliveries=3, attend_min=60.0, attend_mean=95.0, attend_max=130.0, distance_m=412.0,
                      energy_used=0.034, tags_identified=12, identification_min=0.9, identification_mean=2.1,
                      identification_max=3.4)
    ctx = run_once(c, {"percept": pmo(attended=3, mean_attend_time=95.0, self_stats=stats),
                       "self_criticism_drive": drive_memory("SelfCriticism", 0.3)}, t=0.0)
    mo = c.GetOutputPort("display").Eval(ctx)
    assert isinstance(mo.value, DisplayText)
    lines = mo.value.lines
    assert lines[0] == f"robot {ROBOT}" and "delivered 3; attend min/mean/max 60/95/130 s" in lines
    assert "driven 412 m; energy 3.4 %; tags 12 first seen at 0.9/2.1/3.4 m" in lines
    assert "self-criticism: slower than my target" in lines
