"""The baseline controller: allocation, claims, charging, traffic, message handling, and a short run."""

import math
from dataclasses import replace

import pytest

from troca_drake import messages as msgs
from troca_drake import robot_geometry as geo
from troca_drake.factory import known_map
from troca_drake.interfaces import FAILED, SUCCEEDED, ActionFeedback, MoveToPosition, PickCommand, PlaceCommand
from troca_drake.scenario import location_by_name
from troca_drake.systems import baseline as bl

NAME = "troca_1"


@pytest.fixture(scope="module")
def cfg(one_cell):
    return bl.Config(NAME, one_cell, known_map(one_cell))


def _inputs(pose=(6.0, 5.0, 0.0), battery=0.8, inbox=(), move_fb=None, arm_fb=None, slots=(0.0,) * 4):
    return bl.Inputs(move_fb or ActionFeedback("move"), arm_fb or ActionFeedback("pick"), battery, slots,
                     pose, inbox)


def _record(rid, pickup, destination, created=0.0, tag=None):
    return (rid, tag if tag is not None else 100 + rid, pickup, destination, created)


def _peer(name, x, y, available=True, moving=False, tx=None, ty=None, heard=0.0):
    return bl.Peer(name, x, y, x if tx is None else tx, y if ty is None else ty, x, y, moving, available, heard)


def _sent(state, kind):
    return [m for m in state.outbox if m.kind == kind]


# ---- allocation ----------------------------------------------------------------------

def test_allocation_claims_the_cheapest(cfg):
    near = _record(1, "a_out", "shelf_1.L0S1")     # a_out is at (3.75, 1.5), shelf at the north wall
    far = _record(2, "a_in", "shelf_1.L0S1")
    here = (4.8, 1.5)
    assert bl.request_cost(cfg, here, near) < bl.request_cost(cfg, here, far)
    assert bl.assign(cfg, NAME, here, (), (far, near), 0.0) == near
    # Unknown locations cost infinity and are never chosen.
    assert math.isinf(bl.request_cost(cfg, here, _record(3, "nowhere", "a_in")))
    assert bl.assign(cfg, NAME, here, (), (_record(3, "nowhere", "a_in"),), 100.0) is None


def test_joint_assignment_leaves_a_request_to_a_closer_available_peer(cfg):
    only = _record(1, "a_out", "shelf_1.L0S1", created=0.0)
    peer = _peer("troca_0", 4.8, 1.5, heard=1.0)
    assert bl.assign(cfg, NAME, (11.0, 8.0), (peer,), (only,), 2.0) is None
    # ... unless the peer is busy, or the request waited DEFER_S for it.
    assert bl.assign(cfg, NAME, (11.0, 8.0), (replace(peer, available=False),), (only,), 2.0) == only
    assert bl.assign(cfg, NAME, (11.0, 8.0), (replace(peer, heard=bl.DEFER_S),), (only,), bl.DEFER_S + 0.1) == only
    # With two requests the farther robot takes the other one.
    other = _record(2, "a_in", "a_out")
    assert bl.assign(cfg, NAME, (11.0, 8.0), (peer,), (only, other), 2.0) == other


def test_claim_then_rejected_claims_the_next(cfg):
    near, far = _record(1, "a_out", "shelf_1.L0S1"), _record(2, "a_in", "shelf_1.L0S1")
    gm_list = msgs.requests("gm", "*", 1, 0.5, (far, near))
    s = bl.step(cfg, bl.BaseState(), _inputs(pose=(4.8, 1.5, 0.0), inbox=((1, gm_list),)), 1.0)
    assert s.mode == bl.CLAIMING and s.pending_claim == 1
    assert [m.get("request_id") for m in _sent(s, "claim")] == [1]
    reject = msgs.claim_rejected("gm", NAME, 2, 1.1, 1, "claimed by troca_2")
    s = bl.step(cfg, s, _inputs(pose=(4.8, 1.5, 0.0), inbox=((1, gm_list), (2, reject))), 1.2)
    assert s.rejected == (1,) and s.pending_claim == 2
    assert [m.get("request_id") for m in _sent(s, "claim")] == [1, 2]
    ids = [m.msg_id for m in s.outbox]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)


def test_grant_starts_the_pickup_and_a_stale_grant_is_handed_back(cfg):
    s = replace(bl.BaseState(), mode=bl.CLAIMING, pending_claim=1, claim_at=1.0)
    grant = msgs.claim_granted("gm", NAME, 3, 1.1, 1, 200, "a_in", "shelf_1.L1S1")
    s = bl.handle_inbox(cfg, s, ((5, grant),), 1.2)
    assert s.mode == bl.DRIVE and s.purpose == "pickup" and s.task.request_id == 1 and s.last_seq == 5
    # The same entry again is not handled twice; a grant while busy is given back.
    assert bl.handle_inbox(cfg, s, ((5, grant),), 1.3) == s
    other = msgs.claim_granted("gm", NAME, 4, 1.4, 7, 201, "a_out", "shelf_1.L1S1")
    s2 = bl.handle_inbox(cfg, s, ((5, grant), (6, other)), 1.5)
    assert s2.task.request_id == 1 and _sent(s2, "failed")[-1].get("request_id") == 7


def test_idle_robot_queries_and_reports_status(cfg):
    s = bl.step(cfg, bl.BaseState(), _inputs(), 0.0)
    kinds = [m.kind for m in s.outbox]
    assert kinds[:2] == ["status", "requests_query"] and bl.TRAFFIC in kinds
    assert all(msgs.validate(m) is None for m in s.outbox)
    traffic = _sent(s, bl.TRAFFIC)[0]
    assert traffic.recipient == msgs.BROADCAST and traffic.get("available") is True


# ---- charging ------------------------------------------------------------------------

def test_charging_decision(cfg):
    assert bl.needs_charge(0.29, ()) and not bl.needs_charge(0.31, ())
    assert not bl.needs_charge(0.1, ((0, 200),))            # finish the delivery first
    assert bl.charged(0.95) and not bl.charged(0.9)
    s = bl.step(cfg, replace(bl.BaseState(), open_requests=(_record(1, "a_in", "a_out"),)),
                _inputs(battery=0.2), 0.0)
    assert s.mode == bl.DRIVE and s.purpose == "charge" and s.must_charge and not _sent(s, "claim")
    assert s.goal[:2] == (11.0, 5.0)
    docked = replace(s, mode=bl.CHARGING)
    assert bl.step(cfg, docked, _inputs(battery=0.9), 1.0).mode == bl.CHARGING
    assert bl.step(cfg, docked, _inputs(battery=0.96), 1.0).mode == bl.IDLE


def test_choose_dock_skips_one_a_peer_uses(one_cell):
    two = replace(one_cell, chargers=[one_cell.chargers[0], replace(one_cell.chargers[0], name="c2",
                                                                    pose=[1.0, 5.0, 180.0])])
    c = bl.Config(NAME, two, known_map(one_cell))
    assert bl.choose_dock(c, (9.0, 5.0), (), 0.0)[:2] == (11.0, 5.0)
    assert bl.choose_dock(c, (9.0, 5.0), (_peer("troca_2", 11.0, 5.0),), 0.0)[:2] == (1.0, 5.0)


# ---- traffic -------------------------------------------------------------------------

def test_leg_waits_for_a_robot_at_its_end_and_for_higher_priority_reservations():
    start, target = (0.0, 0.0), (5.0, 0.0)
    assert bl.leg_blocker(NAME, start, target, (), 0.0) is None
    assert bl.leg_blocker(NAME, start, target, (_peer("troca_2", 5.5, 0.5),), 0.0) == "troca_2"
    assert bl.leg_blocker(NAME, start, target, (_peer("troca_2", 5.5, 0.5, heard=-10.0),), 0.0) is None  # stale
    # A reservation (the end of a leg being driven) near my target: only a higher priority one holds me.
    lower = _peer("troca_2", 9.0, 3.0, moving=True, tx=5.2, ty=0.0)
    higher = replace(lower, name="troca_0")
    assert bl.leg_blocker(NAME, start, target, (lower,), 0.0) is None
    assert bl.leg_blocker(NAME, start, target, (higher,), 0.0) == "troca_0"
    # Head-on along the same corridor.
    oncoming = _peer("troca_0", 8.0, 0.3, moving=True, tx=2.0, ty=0.3)
    assert bl.head_on(start, target, (8.0, 0.3), (2.0, 0.3))
    assert not bl.head_on(start, target, (8.0, 3.0), (2.0, 3.0))
    assert bl.leg_blocker(NAME, start, target, (oncoming,), 0.0) == "troca_0"


def test_drive_waits_then_goes(cfg):
    s = replace(bl.BaseState(), mode=bl.DRIVE, purpose="charge", goal=(11.0, 5.0, 0.0),
                peers=(_peer("troca_2", 10.4, 5.0, heard=0.0),))
    s = bl.step(cfg, s, _inputs(pose=(9.0, 5.0, 0.0)), 0.0)
    assert s.legs and not s.leg_out and s.note.startswith("waiting")
    gone = replace(s, peers=())
    s2 = bl.step(cfg, gone, _inputs(pose=(9.0, 5.0, 0.0)), 0.2)
    assert s2.leg_out and isinstance(s2.move, MoveToPosition)
    still = replace(s, peers=(replace(s.peers[0], heard=bl.WAIT_GIVE_UP),))
    s3 = bl.step(cfg, still, _inputs(pose=(9.0, 5.0, 0.0)), bl.WAIT_GIVE_UP + 0.1)
    assert s3.replanned_wait and not s3.leg_out            # first it plans around the peer...
    s4 = bl.step(cfg, s3, _inputs(pose=(9.0, 5.0, 0.0)), bl.WAIT_GIVE_UP + 0.3)
    assert s4.leg_out                                      # ...then, waited long enough, goes anyway


# ---- task execution with fake feedback -----------------------------------------------

def test_pick_and_place_send_picked_and_delivered(cfg, one_cell):
    locs = location_by_name(one_cell)
    task = bl.Task(1, 200, "a_in", "shelf_1.L1S1")
    goal = locs["a_in"].approach
    s = replace(bl.BaseState(), mode=bl.DRIVE, purpose="pickup", task=task, goal=tuple(goal),
                legs=(tuple(goal),), leg_out=True, move=MoveToPosition(3, *goal), next_cmd=4)
    s = bl.step(cfg, s, _inputs(move_fb=ActionFeedback("move", 3, SUCCEEDED)), 10.0)
    assert s.mode == bl.PICK and isinstance(s.arm, PickCommand) and s.arm.slot == 0
    assert s.arm.pose7_in_robot[:3] == pytest.approx((geo.APPROACH_STANDOFF, 0.0, locs["a_in"].grasp[2]), abs=1e-9)
    s = bl.step(cfg, s, _inputs(arm_fb=ActionFeedback("pick", 4, SUCCEEDED), slots=(1.0, 0, 0, 0)), 20.0)
    assert s.mode == bl.DRIVE and s.purpose == "deliver" and s.cargo == ((0, 200),)
    assert _sent(s, "picked")[-1].get("request_id") == 1
    assert bl.display(cfg, s).lines[1:3] == ("destination: shelf_1.L1S1", "packages: 200")
    dest = locs["shelf_1.L1S1"].approach
    s = replace(s, legs=(tuple(dest),), leg_out=True, move=MoveToPosition(9, *dest), next_cmd=10)
    s = bl.step(cfg, s, _inputs(move_fb=ActionFeedback("move", 9, SUCCEEDED), slots=(1.0, 0, 0, 0)), 40.0)
    assert s.mode == bl.PLACE and isinstance(s.arm, PlaceCommand) and s.arm.slot == 0
    s = bl.step(cfg, s, _inputs(arm_fb=ActionFeedback("place", 10, SUCCEEDED)), 50.0)
    assert s.mode == bl.IDLE and s.cargo == () and s.delivered == 1
    assert _sent(s, "delivered")[-1].get("location") == "shelf_1.L1S1"


def test_failed_pick_reports_failed_and_avoids_the_request(cfg):
    s = replace(bl.BaseState(), mode=bl.PICK, task=bl.Task(1, 200, "a_in", "a_out", slot=0),
                arm=PickCommand(4, (0.55, 0, 0.5, 0, 0, 0, 1), 0))
    s = bl.step(cfg, s, _inputs(arm_fb=ActionFeedback("pick", 4, FAILED, "no package within 3 cm")), 5.0)
    assert s.mode == bl.IDLE and s.task is None
    assert "no package" in _sent(s, "failed")[-1].get("reason")
    s = replace(s, open_requests=(_record(1, "a_in", "a_out"),))
    assert bl.candidates(s, 6.0) == () and len(bl.candidates(s, 5.0 + bl.AVOID_AFTER_FAIL + 1)) == 1


def test_blocked_move_replans(cfg):
    goal = (11.0, 5.0, 0.0)
    s = replace(bl.BaseState(), mode=bl.DRIVE, purpose="charge", goal=goal, legs=(goal,), leg_out=True,
                move=MoveToPosition(2, *goal), next_cmd=3)
    s = bl.step(cfg, s, _inputs(pose=(8.0, 5.0, 0.0), move_fb=ActionFeedback("move", 2, FAILED, "blocked")), 40.0)
    assert s.move_retries == 1 and s.legs and not s.leg_out and s.failed == 1


# ---- integration -----------------------------------------------------------------------

def test_one_cell_run_delivers(one_cell_path):
    from troca_drake.simulation import load, run
    scenario = load(one_cell_path, overrides=[
        "controller=baseline", "duration=150", "operators=[{user: ana, cell: cell_a}]",
        "packages=[{tag: 200, contents: gearbox, location: a_in, destination: shelf_1.L1S1}]",
        "demand.pattern=scripted", "demand.requests=[{time: 5, spot: a_out, destination: shelf_1.L2S2}]"])
    result = run(scenario, progress=False, replay=False)
    m = result.metrics
    assert m["requests"]["created"] >= 2
    assert m["requests"]["delivered"] >= 1
    assert m["packages"]["unaccounted"] == 0
    assert m["safety"]["collisions"] == 0


def test_unreachable_locations_are_never_claimed(cfg):
    assert "a_in" in cfg.reachable and "shelf_1.L0S0" in cfg.reachable
    c, saved = cfg, cfg.reachable
    try:
        c.reachable = saved - {"a_out"}
        assert math.isinf(bl.request_cost(c, (4.8, 1.5), _record(1, "a_out", "a_in")))
        assert bl.assign(c, NAME, (4.8, 1.5), (), (_record(1, "a_out", "a_in"),), 100.0) is None
    finally:
        c.reachable = saved


def test_held_by_the_protective_field_it_detours(cfg):
    goal = (11.0, 5.0, 0.0)
    s = replace(bl.BaseState(), mode=bl.DRIVE, purpose="charge", goal=goal, leg_out=True,
                move=MoveToPosition(2, 6.0, 8.5, 0.0), next_cmd=3)
    running = ActionFeedback("move", 2, "running")
    far = replace(s, legs=((6.0, 8.5, 0.0), goal))
    held = bl.Inputs(running, ActionFeedback("pick"), 0.8, (0.0,) * 4, (2.0, 8.5, 0.0), (), True)
    s1 = bl.step(cfg, far, held, 10.0)
    assert s1.stop_since == 10.0 and s1.leg_out
    s2 = bl.step(cfg, s1, held, 10.0 + bl.STOP_DETOUR_S)
    assert s2.detours == 1 and s2.note.startswith("detour") and s2.legs[-1] == goal
