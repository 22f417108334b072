"""AvoidCollision's traffic path: intents and negotiation with another robot, the giving-way plan,
the human-care hold above it, and the messages through Communication and the Socket motor.

troca_drake.mind.traffic is imported inside the tests (not at collection): importing it
registers the `intent` and `negotiate` kinds, which changes the GM fuzz test's sample
(see tests/test_mind_traffic.py).
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from troca_drake import factory
from troca_drake import messages as msgs
from troca_drake.messages import BROADCAST, GM, Window
from troca_drake.mind import actions as ac
from troca_drake.mind import motor as mt
from troca_drake.mind import multistep as ms
from troca_drake.mind.memories import Grant, OutgoingMessage, Percept
from troca_drake.mind.memory import MemoryObject
from troca_drake.mind.motivation import drive_memory

ROBOT, PEER = "troca_1", "troca_2"
HOME = dict(x=6.0, y=5.0, theta=0.0)


def traffic():
    from troca_drake.mind import traffic as tr
    return tr


@pytest.fixture(scope="module")
def grid(one_cell):
    return factory.known_map(one_cell)


@pytest.fixture(scope="module")
def params(grid):
    return ms.AvoidParams(ms.SECURITY_DISTANCE, grid, None, ROBOT)


def pmo(**kw):
    kw = {**HOME, **kw}
    kw.setdefault("cargo", (0, 0, 0, 0))
    return MemoryObject("Percept", Percept(**kw))


def run_once(system, inputs: dict, t: float = 0.0, ctx=None):
    ctx = ctx or system.CreateDefaultContext()
    for name, value in inputs.items():
        if value is not None:
            system.GetInputPort(name).FixValue(ctx, value)
    ctx.SetTime(t)
    system.ExecuteForcedEvents(ctx, publish=False)
    return ctx


# My errand drives east along y = 5; the peer comes west along the same line, 3.5 m ahead
# (beyond the winner's hold distance, within the 4 m conflict horizon).
ERRAND = ms.number_plan(2, "ProvideTransportation", [ms.move_step(8.0, 5.0, 0.0, "deliver"),
                                                      ms.move_step(10.0, 5.0, 0.0, "deliver")], 0.7, "go east")


def head_on_peer(t=1.0, request_id=5, moving=True):
    return traffic().make_intent(PEER, (9.5, 5.0, math.pi), ((7.0, 5.0), (5.0, 5.0)), created_at=float(request_id),
                                 request_id=request_id, moving=moving, heard_at=t)


def inputs_with(t=1.0, peers=None, grants=(), negotiations=(), human=math.inf, human_drive=None):
    peers = (head_on_peer(t),) if peers is None else peers
    return {"percept": pmo(time=t, vx=0.3, peers=peers, grants=grants, negotiations=negotiations,
                           closest_human_distance=human),
            "danger_avoidance_drive": None, "human_care_drive": human_drive, "plan_progress": (),
            "global_input": None, "executive_plan": MemoryObject("ExecutivePlan", ERRAND, 0.7)}


def avoid(inputs, params, memory=ms.AvoidCollisionCodelet.memory):
    return ms.avoid_collision_proc(inputs, memory, params)


def kinds(traffic_out):
    return [(kind, recipient) for _, kind, recipient, _ in traffic_out]


def fields_of(traffic_out, kind):
    return [dict(f) for _, k, _, f in traffic_out if k == kind]


# ---- the lower priority gives way -------------------------------------------------------------------


def test_the_peer_is_head_on_on_my_line(params):
    tr = traffic()
    me = ms.my_intent(inputs_with()["percept"].value, ERRAND, ROBOT)
    assert me.waypoints == ((8.0, 5.0), (10.0, 5.0)) and me.moving and me.priority[0] == math.inf
    assert tr.pair_conflict(me, head_on_peer()) == tr.HEAD_ON
    assert not tr.priority_wins(me, head_on_peer())          # no request vs the peer's request 5


def test_lower_priority_sends_intent_and_propose_and_steps_aside(params, grid):
    out, memory = avoid(inputs_with(), params)
    sent = out["traffic"]
    assert isinstance(sent, Window)
    assert kinds(sent) == [("intent", BROADCAST), ("negotiate", PEER)]
    assert [s for s, *_ in sent] == [1, 2]                    # serials, increasing
    intent = fields_of(sent, "intent")[0]
    assert (intent["x"], intent["y"], intent["request_id"], intent["moving"]) == (6.0, 5.0, 0, True)
    assert intent["waypoints"] == ((8.0, 5.0), (10.0, 5.0))
    assert fields_of(sent, "negotiate")[0] == {"action": "propose", "conflict": f"{ROBOT}|{PEER}",
                                               "created_at": 0.0, "request_id": 0}
    mo = out["plan"]
    plan = mo.value
    assert mo.evaluation == pytest.approx(ms.TRAFFIC_ACTIVATION) == plan.activation == 0.95
    assert ms.TRAFFIC_ACTIVATION < 1.0
    assert plan.requester == "AvoidCollision" and plan.purpose == f"step aside for {PEER}"
    *aside, hold = plan.steps
    assert hold.behavior == "MoveToLocation" and hold.param("hold") is True and hold.termination == ("never",)
    assert hold.param("label") == f"giving way to {PEER}"
    target = aside[-1]
    assert all(s.param("label") == "stepping aside" for s in aside)
    assert abs(target.param("y") - 5.0) >= traffic().TrafficParams().side_step - 1e-9     # off the shared line
    assert grid.is_free(grid.cell_of(target.param("x"), target.param("y")))
    assert memory.traffic.decision == "step_aside" and memory.extra[0] == "traffic"
    assert memory.extra[1] == ERRAND                          # the errand it interrupted


def test_lower_priority_yields_to_a_propose_and_keeps_its_plan(params):
    tr = traffic()
    out, memory = avoid(inputs_with(), params)
    plan = out["plan"].value
    propose = tr.negotiate_message(PEER, ROBOT, 7, 1.0, "propose", f"{ROBOT}|{PEER}", 5.0, 5)
    out2, memory2 = avoid(inputs_with(t=1.1, negotiations=((3, propose),)), params, memory)
    new = [(s, k, r, dict(f)) for s, k, r, f in out2["traffic"] if s > 2]
    assert [(k, r, f["action"]) for _, k, r, f in new] == [("negotiate", PEER, "yield")]
    assert new[0][0] == 3
    assert out2["plan"].value == plan                          # the same side step, not replanned
    assert out2["plan"].evaluation == pytest.approx(ms.TRAFFIC_ACTIVATION)
    # the propose heard again (a window read again) is not answered twice
    out3, _ = avoid(inputs_with(t=1.2, negotiations=((3, propose),)), params, memory2)
    assert [k for s, k, _, _ in out3["traffic"] if s > 3] == []


def test_lower_priority_waits_when_blocking(params):
    # the peer stands still on my line ahead: blocking, not head-on: a wait (hold) plan
    tr = traffic()
    peer = tr.make_intent(PEER, (8.5, 5.0, math.pi), (), created_at=5.0, request_id=5, moving=False, heard_at=1.0)
    out, memory = avoid(inputs_with(peers=(peer,)), params)
    plan = out["plan"].value
    assert memory.traffic.decision == "wait"
    assert len(plan.steps) == 1 and plan.steps[0].param("hold") is True
    assert out["plan"].evaluation == pytest.approx(ms.TRAFFIC_ACTIVATION) and plan.purpose == f"wait for {PEER}"


# ---- the higher priority goes ----------------------------------------------------------------------


def test_higher_priority_writes_no_plan_once_the_peer_yields(params):
    tr = traffic()
    grants = (Grant(3, 200, "a_in", "shelf_1.L1S1"),)          # my request 3 is older than the peer's 5
    me = ms.my_intent(inputs_with(grants=grants)["percept"].value, ERRAND, ROBOT)
    assert tr.priority_wins(me, head_on_peer())
    yielded = tr.negotiate_message(PEER, ROBOT, 9, 1.0, "yield", f"{ROBOT}|{PEER}", 5.0, 5)
    out, memory = avoid(inputs_with(grants=grants, negotiations=((4, yielded),)), params)
    assert out["plan"] is None and memory.plan is None and memory.traffic.decision == "go"
    assert kinds(out["traffic"]) == [("intent", BROADCAST), ("negotiate", PEER)]
    intent = fields_of(out["traffic"], "intent")[0]
    assert (intent["request_id"], intent["created_at"]) == (3, 3.0)
    assert fields_of(out["traffic"], "negotiate")[0]["action"] == "propose"
    # a peer standing still (it is not coming) needs no yield either
    out, memory = avoid(inputs_with(grants=grants, peers=(head_on_peer(moving=False),)), params)
    assert out["plan"] is None and memory.traffic.decision == "go"


def test_higher_priority_drives_round_a_peer_that_stays_on_its_way(params):
    """The peer gave way but stands where it stood, on my way to (10, 5): once it has stood
    detour_after s, I route round it to that waypoint (moves only, no hold), and the errand
    goes on from there."""
    tr = traffic()
    grants = (Grant(3, 200, "a_in", "shelf_1.L1S1"),)
    errand = ms.number_plan(2, "ProvideTransportation", [ms.move_step(10.0, 5.0, 0.0, "deliver")], 0.7, "go east")
    peer = tr.make_intent(PEER, (7.6, 5.05, math.pi / 2), ((7.6, 8.0),), created_at=5.0, request_id=5,
                          moving=False, heard_at=0.0)
    memory = ms.AvoidCollisionCodelet.memory
    detour_after = tr.TrafficParams().detour_after
    seen = []
    for k in range(int(detour_after / 0.5) + 2):
        t = 0.5 * k
        ins = {**inputs_with(t=t, grants=grants, peers=(replace(peer, heard_at=t),)),
               "executive_plan": MemoryObject("ExecutivePlan", errand, 0.7)}
        out, memory = avoid(ins, params, memory)
        seen.append(memory.traffic.decision)
    assert seen[-1] == "detour" and "detour" not in seen[:int(detour_after / 0.5)]      # held behind it till then
    plan = out["plan"].value
    assert out["plan"].evaluation == pytest.approx(ms.TRAFFIC_ACTIVATION)
    assert all(s.behavior == "MoveToLocation" and not s.param("hold") for s in plan.steps)
    assert (plan.steps[-1].param("x"), plan.steps[-1].param("y")) == (10.0, 5.0)
    route = [(6.0, 5.0)] + [(s.param("x"), s.param("y")) for s in plan.steps]
    from troca_drake.mind.traffic import _point_seg
    gap = min(_point_seg((7.6, 5.05), a, b)[0] for a, b in zip(route[:-1], route[1:]))
    assert gap >= tr.threshold(0.3) - 0.15                       # round it, not through it


def test_without_a_peer_no_traffic_plan(params):
    out, memory = avoid(inputs_with(peers=()), params)
    assert out["plan"] is None and memory.traffic.decision == "go"
    assert kinds(out["traffic"]) == [("intent", BROADCAST)]    # the intent is still broadcast


# ---- the human-care hold wins -----------------------------------------------------------------------


def test_a_close_human_wins_over_the_negotiation(params):
    # during the negotiation (the side step was under way), a human comes within the security distance
    out, memory = avoid(inputs_with(), params)
    assert out["plan"].evaluation == pytest.approx(ms.TRAFFIC_ACTIVATION)
    out2, memory2 = avoid(inputs_with(t=1.1, human=0.6), params, memory)
    plan = out2["plan"].value
    assert out2["plan"].evaluation == 1.0 and plan.activation == 1.0
    assert len(plan.steps) == 1 and plan.steps[0].param("hold") is True
    assert plan.steps[0].param("label") == "waiting for a human"
    assert memory2.extra[0] == "hold" and memory2.traffic.decision == "step_aside"   # negotiation goes on
    assert "traffic" in out2                                     # and its messages still go out
    # the same from the first cycle, with the HumanCare drive urgent
    out3, memory3 = avoid(inputs_with(human_drive=drive_memory("HumanCare", 1.0, True)), params)
    assert out3["plan"].evaluation == 1.0 and out3["plan"].value.steps[0].param("label") == "waiting for a human"
    assert kinds(out3["traffic"]) == [("intent", BROADCAST), ("negotiate", PEER)]


def test_avoid_collision_codelet_as_a_leaf_system(params):
    c = ms.AvoidCollisionCodelet(ROBOT, params=params)
    ctx = run_once(c, inputs_with(), t=1.0)
    plan_mo = c.GetOutputPort("plan").Eval(ctx)
    assert plan_mo.evaluation == pytest.approx(ms.TRAFFIC_ACTIVATION) and plan_mo.value.steps[-1].param("hold")
    sent = c.GetOutputPort("traffic").Eval(ctx)
    assert kinds(sent) == [("intent", BROADCAST), ("negotiate", PEER)]
    ctx = run_once(c, inputs_with(t=1.1, human=0.5), t=1.1, ctx=ctx)
    assert c.GetOutputPort("plan").Eval(ctx).evaluation == 1.0


# ---- Communication and the Socket motor ---------------------------------------------------------------


def test_communication_queues_each_traffic_serial_once_and_the_socket_sends_valid_messages(params):
    out, memory = avoid(inputs_with(), params)
    sent = out["traffic"]
    percept = pmo(time=1.0)
    c_out, cm = ac.communication_proc({"percept": percept, "traffic": sent}, ac.CommunicationMemory(), None)
    queued = [m for m in c_out["socket"].value if m.key.startswith("traffic..")]
    assert queued == [OutgoingMessage(f"traffic..{s}", k, r, f) for s, k, r, f in sent]
    assert [(m.kind, m.recipient) for m in queued] == [("intent", BROADCAST), ("negotiate", PEER)]
    assert cm.traffic_sent == 2
    # the same window next cycle: nothing queued again
    again, cm2 = ac.communication_proc({"percept": pmo(time=1.1), "traffic": sent}, cm, None)
    assert again == {} and cm2 == cm
    # the next cycle's window holds the old serials and a new one: only the new one is queued
    tr = traffic()
    propose = tr.negotiate_message(PEER, ROBOT, 7, 1.0, "propose", f"{ROBOT}|{PEER}", 5.0, 5)
    out2, _ = avoid(inputs_with(t=1.1, negotiations=((3, propose),)), params, memory)
    c_out2, cm3 = ac.communication_proc({"percept": pmo(time=1.2), "traffic": out2["traffic"]}, cm2, None)
    traffic_keys = [m.key for m in c_out2["socket"].value if m.key.startswith("traffic..")]
    assert traffic_keys == ["traffic..1", "traffic..2", "traffic..3"] and cm3.traffic_sent == 3
    assert [m.kind for m in c_out2["socket"].value].count("negotiate") == 2
    # the socket motor makes each a valid message, each once
    s_out, sm = mt.socket_motor_proc({"command": c_out2["socket"], "time": 1.2}, mt.SocketMotorMemory(), ROBOT)
    outbox = s_out["outbox"]
    assert all(msgs.validate(m) is None for m in outbox), [(m, msgs.validate(m)) for m in outbox]
    by_kind = [(m.kind, m.sender, m.recipient) for m in outbox if m.kind in ("intent", "negotiate")]
    assert by_kind == [("intent", ROBOT, BROADCAST), ("negotiate", ROBOT, PEER), ("negotiate", ROBOT, PEER)]
    negotiate = [m for m in outbox if m.kind == "negotiate"]
    assert [m.get("action") for m in negotiate] == ["propose", "yield"]
    intent = next(m for m in outbox if m.kind == "intent")
    assert tr.intent_from_message(intent) == replace(ms.my_intent(percept.value, ERRAND, ROBOT), heard_at=1.2,
                                                     moving=True, x=6.0, y=5.0)
    assert [m.msg_id for m in outbox] == list(range(1, len(outbox) + 1))
    assert {k for k, _ in sm.sent} >= {"traffic..1", "traffic..2", "traffic..3"}
    # the same queue again: nothing resent
    s_again, _ = mt.socket_motor_proc({"command": c_out2["socket"], "time": 1.3}, sm, ROBOT)
    assert s_again == {}


def test_communication_and_socket_motor_as_leaf_systems(params):
    out, _ = avoid(inputs_with(), params)
    comm = ac.CommunicationCodelet(ROBOT)
    ctx = run_once(comm, {"percept": pmo(time=1.0), "traffic": out["traffic"]}, t=1.0)
    socket = comm.GetOutputPort("socket").Eval(ctx)
    assert [m.key for m in socket.value if m.kind in ("intent", "negotiate")] == ["traffic..1", "traffic..2"]
    motor = mt.SocketMotorCodelet(ROBOT)
    mctx = run_once(motor, {"command": socket}, t=1.0)
    outbox = motor.GetOutputPort("outbox").Eval(mctx)
    assert [(m.kind, m.recipient) for m in outbox if m.kind in ("intent", "negotiate")] == \
        [("intent", BROADCAST), ("negotiate", PEER)]
    assert all(msgs.validate(m) is None for m in outbox) and all(m.sent_at == 1.0 for m in outbox)
    assert {m.recipient for m in outbox if m.kind not in ("intent", "negotiate")} == {GM}


def test_a_straight_back_off_the_negotiation_decided_comes_before_a_danger_correction(params):
    """Seed 23, 971-995 s: troca_3 had decided to back straight off to make room for troca_1
    (a deadlock's break), but its danger correction, away from troca_1 1.15 m off, ran first
    and again: the back-off was driven once in 24 s.  A straight back-off keeps the heading
    (no turn for the protective field to hold) and ends clear of the peer: it goes first,
    over a correction under way and over a new one."""
    from troca_drake.mind.memories import PerceivedObstacle, PlanProgress, RUNNING_PLAN
    from troca_drake.mind.motivation import drive_memory
    tr = traffic()
    back = tr.Decision(tr.STEP_ASIDE, (5.5, 5.0, 0.0), (), (6.0, 5.0), 0, PEER, tr.HEAD_ON,
                       f"deadlock: making room for {PEER}", reverse=True, straight=True)
    state = tr.TrafficState(retreat=back)
    peer = tr.make_intent(PEER, (7.2, 5.0, math.pi), (), moving=False, heard_at=1.0)   # I win: it idles
    near = PerceivedObstacle(6.0 + 0.7, 5.0 + 0.3, 0.2, kind="robot")
    inputs = {**inputs_with(peers=(peer,)),
              "percept": pmo(time=1.0, vx=0.0, peers=(peer,), obstacles=(near,)),
              "danger_avoidance_drive": drive_memory("DangerAvoidance", 0.95, True)}
    # Without the back-off the danger drive corrects.
    out, _ = avoid(inputs, params)
    assert out["plan"].value.purpose == "keeping clear of an obstacle"
    out, memory = avoid(inputs, params, replace(ms.AvoidCollisionCodelet.memory, traffic=state))
    assert memory.traffic.decision == tr.STEP_ASIDE
    plan = out["plan"].value
    assert plan.purpose == f"step aside for {PEER}"
    assert [s.param("label") for s in plan.steps[:-1]] == ["backing off"]
    assert (plan.steps[0].param("x"), plan.steps[0].param("theta")) == (5.5, 0.0)
    # A correction under way gives way to it too.
    correcting, _ = avoid(inputs, params)
    running = (PlanProgress(correcting["plan"].value.plan_id, "AvoidCollision", 0, RUNNING_PLAN, ""),)
    _, mid = avoid(inputs, params)
    out, _ = avoid({**inputs, "plan_progress": running}, params, replace(mid, traffic=state))
    assert out["plan"].value.purpose == f"step aside for {PEER}"


# ---- giving way at a crossing (multistep.crossing_peer) ------------------------------------

def crossing_inputs(t, me_v, other_xy, other_v, other_name=PEER, request_id=5, my_grants=()):
    """I stand at HOME (facing east) moving at me_v; the other robot's seen side is a 0.3 m
    cluster at other_xy moving at other_v, announced by its intent (its priority: request_id)."""
    from troca_drake.mind.memories import PerceivedObstacle
    tr = traffic()
    peer = tr.make_intent(other_name, (*other_xy, math.atan2(other_v[1], other_v[0])), (), created_at=float(request_id),
                          request_id=request_id, moving=True, heard_at=t)
    cluster = PerceivedObstacle(other_xy[0], other_xy[1], 0.3, other_v[0], other_v[1], "robot")
    inputs = inputs_with(t, peers=(peer,), grants=my_grants)
    p = inputs["percept"].value
    inputs["percept"] = MemoryObject("Percept", replace(p, vx=me_v[0], vy=me_v[1], obstacles=(cluster,)))
    return inputs


def test_a_robot_driving_into_my_flank_is_given_way_to_until_it_has_gone_by(params):
    # I drive east at 0.8 m/s; the other comes south at 0.6 m/s, 1.2 m north of my path and
    # 0.9 m ahead: in about 1 s its seen side would reach my outline.  It has the older request.
    inputs = crossing_inputs(1.0, (0.8, 0.0), (HOME["x"] + 0.9, HOME["y"] + 1.2), (0.0, -0.6))
    out, memory = avoid(inputs, params)
    plan = out["plan"].value
    assert plan.purpose == f"giving way to {PEER} at a crossing"
    assert plan.steps[0].param("hold") is True and memory.crossing[0] == PEER
    # Stopped (my speed now 0) the hold stays while, at the speed I stopped from, I would still hit it.
    later = crossing_inputs(1.5, (0.0, 0.0), (HOME["x"] + 0.9, HOME["y"] + 0.9), (0.0, -0.6))
    out, memory = avoid(later, params, memory)
    assert out["plan"].value.purpose == f"giving way to {PEER} at a crossing"
    # It has crossed my path and drives on south, away: the hold ends and the errand goes on.
    gone = crossing_inputs(4.0, (0.0, 0.0), (HOME["x"] + 0.9, HOME["y"] - 2.5), (0.0, -0.6))
    out, memory = avoid(gone, params, memory)
    assert out["plan"] is None and memory.crossing == ()


def test_the_robot_with_the_right_of_way_drives_on_at_a_crossing(params):
    # The same crossing, but my request is older (3 < 5): the other gives way, I do not stop.
    mine = (Grant(3, 201, "a_out", "b_in"),)
    inputs = crossing_inputs(1.0, (0.8, 0.0), (HOME["x"] + 0.9, HOME["y"] + 1.2), (0.0, -0.6), my_grants=mine)
    tr = traffic()
    me = ms.my_intent(inputs["percept"].value, None, ROBOT)
    assert tr.priority_wins(me, inputs["percept"].value.peers[0])
    out, memory = avoid(inputs, params)
    assert (out["plan"] is None or "crossing" not in out["plan"].value.purpose) and memory.crossing == ()


@pytest.mark.parametrize("other_xy, other_v", [
    ((HOME["x"] + 2.5, HOME["y"] + 1.1), (-0.8, 0.0)),   # passing the other way, 1.1 m to the side
    ((HOME["x"] + 1.5, HOME["y"] + 0.9), (0.8, 0.0)),    # driving beside me the same way
    ((HOME["x"] + 0.9, HOME["y"] - 1.2), (0.0, -0.6)),   # driving away from my path
    ((HOME["x"] + 0.9, HOME["y"] + 1.2), (0.0, -0.05)),  # standing (the negotiation's case)
])
def test_passing_side_by_side_or_driving_away_is_no_crossing(params, other_xy, other_v):
    inputs = crossing_inputs(1.0, (0.8, 0.0), other_xy, other_v)
    p = inputs["percept"].value
    assert ms.crossing_peer(p, ROBOT, (p.vx, p.vy)) is None


def test_a_crossing_hold_is_given_up_after_its_longest_wait(params):
    inputs = crossing_inputs(1.0, (0.8, 0.0), (HOME["x"] + 0.9, HOME["y"] + 1.2), (0.0, -0.6))
    _, memory = avoid(inputs, params)
    stuck = crossing_inputs(1.0 + ms.CROSS_MAX_HOLD + 0.1, (0.0, 0.0), (HOME["x"] + 0.9, HOME["y"] + 1.2), (0.0, -0.6))
    out, memory = avoid(stuck, params, memory)
    assert out["plan"] is None or "crossing" not in out["plan"].value.purpose
    # Not taken up again for the same robot while the threat lasts.
    again = replace(stuck["percept"].value, time=stuck["percept"].value.time + 0.2)
    out, memory = avoid({**stuck, "percept": MemoryObject("Percept", again)}, params, memory)
    assert out["plan"] is None or "crossing" not in out["plan"].value.purpose
