"""Plan conditions and ActivityTracking (paper 4.1.6): MECA behaviour tests on plain values and as a LeafSystem."""

from __future__ import annotations

from dataclasses import replace

import pytest

from troca_drake.interfaces import FAILED, RUNNING, SUCCEEDED, ActionFeedback
from troca_drake.mind import plans as pl
from troca_drake.mind.memories import (DONE, FAILED_PLAN, RUNNING_PLAN, Grant, Percept, Plan, PlanProgress, PlanStep)
from troca_drake.mind.memory import MemoryObject

MOVE, PICK, MSG = 11, 12, "picked.5.13"


def transport_plan(plan_id=2, requester="ProvideTransportation"):
    return Plan(plan_id, requester, (
        PlanStep("MoveToLocation", (("x", 1.0), ("y", 2.0), ("theta", 0.0)), termination=("move_succeeded", MOVE),
                 command_id=MOVE),
        PlanStep("Pick", (("tag", 200), ("slot", 0)), precondition=("slot_empty", 0),
                 termination=("arm_succeeded", PICK), command_id=PICK),
        PlanStep("Communication", (("kind", "picked"), ("request_id", 5)), termination=("message_sent", MSG),
                 command_id=13)), 0, 0.7, "deliver 200")


def percept(t=1.0, move=ActionFeedback("move"), arm=ActionFeedback("pick"), **kw):
    return Percept(time=t, move_feedback=move, arm_feedback=arm, cargo=kw.pop("cargo", (0, 0, 0, 0)), **kw)


MOVE_OK = ActionFeedback("move", MOVE, SUCCEEDED)


# ---- advancing ---------------------------------------------------------------------------


def test_advances_when_the_termination_and_the_next_precondition_hold():
    plan = transport_plan()
    executive, progress = pl.track(plan, percept(move=MOVE_OK), ())
    assert executive == replace(plan, current_step=1)
    assert progress == (PlanProgress(plan.plan_id, plan.requester, 1, RUNNING_PLAN, "", 1.0),)


@pytest.mark.parametrize("move", [ActionFeedback("move", MOVE - 1, SUCCEEDED),   # feedback of another request
                                  ActionFeedback("move", MOVE, RUNNING),          # still running
                                  ActionFeedback("move")])                        # no feedback yet
def test_no_advance_while_the_termination_does_not_hold(move):
    plan = transport_plan()
    executive, progress = pl.track(plan, percept(move=move), ())
    assert executive.current_step == 0
    assert progress[-1].status == RUNNING_PLAN and progress[-1].current_step == 0


def test_no_advance_while_the_next_precondition_is_pending():
    plan = transport_plan()
    executive, progress = pl.track(plan, percept(move=MOVE_OK, cargo=(201, 0, 0, 0)), ())   # slot 0 is taken
    assert executive.current_step == 0 and progress[-1].status == RUNNING_PLAN
    # the slot frees: the plan moves on
    executive, progress = pl.track(plan, percept(t=2.0, move=MOVE_OK), progress)
    assert executive.current_step == 1 and progress[-1].step_since == 2.0


def test_a_failed_move_breaks_the_plan_with_its_reason():
    plan = transport_plan()
    executive, progress = pl.track(plan, percept(move=ActionFeedback("move", MOVE, FAILED, "path blocked")), ())
    assert executive is None
    record = progress[-1]
    assert record.status == FAILED_PLAN and record.current_step == 0
    assert "path blocked" in record.reason and str(MOVE) in record.reason
    # a failed plan stays failed (it is not restarted by later feedback)
    executive, progress = pl.track(plan, percept(t=2.0, move=MOVE_OK), progress)
    assert executive is None and progress[-1].status == FAILED_PLAN


def test_the_last_step_completing_gives_done_and_no_executive_plan():
    plan = transport_plan()
    p = percept(move=MOVE_OK)
    executive, progress = pl.track(plan, p, ())
    assert executive.current_step == 1
    p = replace(p, time=2.0, arm_feedback=ActionFeedback("pick", PICK, SUCCEEDED), cargo=(200, 0, 0, 0))
    executive, progress = pl.track(plan, p, progress)
    assert executive.current_step == 2
    executive, progress = pl.track(plan, replace(p, time=3.0, sent=(MSG,)), progress)
    assert executive is None
    assert progress[-1] == PlanProgress(plan.plan_id, plan.requester, 2, DONE, "", 2.0)


def test_steps_already_terminated_pass_in_one_cycle():
    plan = transport_plan()
    p = percept(move=MOVE_OK, arm=ActionFeedback("pick", PICK, SUCCEEDED), sent=(MSG,))
    executive, progress = pl.track(plan, p, ())
    assert executive is None and progress[-1].status == DONE


def test_a_preempted_plan_resumes_at_its_step():
    a, b = transport_plan(plan_id=2), transport_plan(plan_id=9, requester="Exploration")
    b = replace(b, steps=(replace(b.steps[0], termination=("move_succeeded", 99), command_id=99),) + b.steps[1:])
    _, progress = pl.track(a, percept(move=MOVE_OK), ())
    # B wins for a while: its own move runs; A's move feedback is gone from the percept
    other = ActionFeedback("move", 99, RUNNING)
    for t in (2.0, 3.0):
        executive, progress = pl.track(b, percept(t=t, move=other), progress)
        assert executive.plan_id == 9 and executive.current_step == 0
    # A wins again: it resumes at step 1, although its step 0's termination no longer holds
    executive, progress = pl.track(a, percept(t=4.0, move=other), progress)
    assert executive.plan_id == 2 and executive.current_step == 1
    assert {r.plan_id: r.current_step for r in progress} == {2: 1, 9: 0}


def test_progress_is_kept_for_a_bounded_number_of_plans():
    progress = ()
    for k in range(pl.PROGRESS_MEMORY + 5):
        _, progress = pl.track(transport_plan(plan_id=k), percept(), progress)
    assert len(progress) == pl.PROGRESS_MEMORY
    assert progress[-1].plan_id == pl.PROGRESS_MEMORY + 4 and pl.find_progress(progress, 0) is None


def test_a_broken_first_precondition_fails_the_plan_at_once():
    plan = Plan(3, "ProvideTransportation", (PlanStep("Communication", precondition=("claim_granted", 5)),))
    executive, progress = pl.track(plan, percept(rejected_claims=((5, "taken"),)), ())
    assert executive is None and progress[-1].status == FAILED_PLAN and "taken" in progress[-1].reason


def test_elapsed_counts_from_when_the_step_became_current():
    plan = Plan(4, "GoToEnergySpot", (
        PlanStep("MoveToLocation", termination=("move_succeeded", MOVE), command_id=MOVE),
        PlanStep("MoveToLocation", termination=("elapsed", 2.0), command_id=MOVE + 1)))
    _, progress = pl.track(plan, percept(t=10.0, move=MOVE_OK), ())
    assert progress[-1].current_step == 1 and progress[-1].step_since == 10.0
    executive, progress = pl.track(plan, percept(t=11.5, move=MOVE_OK), progress)
    assert executive.current_step == 1
    executive, progress = pl.track(plan, percept(t=12.0, move=MOVE_OK), progress)
    assert executive is None and progress[-1].status == DONE


def test_nothing_to_track():
    assert pl.track(None, percept(), ((),)) == (None, ((),))
    assert pl.track(transport_plan(), None, ()) == (None, ())
    assert pl.track(Plan(1, "X", ()), percept(), ()) == (None, ())


# ---- every condition kind --------------------------------------------------------------------

HOLDS, PENDING, BROKEN = pl.HOLDS, pl.PENDING, pl.BROKEN


def status_of(condition, p, since=0.0):
    return pl.condition_status(condition, p, since)[0]


def test_always_and_empty():
    assert status_of(("always",), Percept()) == HOLDS
    assert status_of((), Percept()) == HOLDS


@pytest.mark.parametrize("kind,field,action", [("move_succeeded", "move_feedback", "move"),
                                               ("arm_succeeded", "arm_feedback", "pick")])
def test_feedback_conditions(kind, field, action):
    p = lambda fb: Percept(**{field: fb})
    assert status_of((kind, 7), p(ActionFeedback(action, 7, SUCCEEDED))) == HOLDS
    assert status_of((kind, 7), p(ActionFeedback(action, 7, RUNNING))) == PENDING
    assert status_of((kind, 7), p(ActionFeedback(action, 6, SUCCEEDED))) == PENDING
    status, reason = pl.condition_status((kind, 7), p(ActionFeedback(action, 7, FAILED, "no package")))
    assert status == BROKEN and "no package" in reason
    # the other feedback does not count
    other = "arm_feedback" if field == "move_feedback" else "move_feedback"
    assert status_of((kind, 7), Percept(**{other: ActionFeedback(action, 7, SUCCEEDED)})) == PENDING


def test_message_conditions():
    assert status_of(("message_sent", "k.1.2"), Percept(sent=("a", "k.1.2"))) == HOLDS
    assert status_of(("message_sent", "k.1.2"), Percept(sent=("k.1.3",))) == PENDING
    assert status_of(("message_accepted", "k"), Percept(acked=(("k", "accepted", ""),))) == HOLDS
    status, reason = pl.condition_status(("message_accepted", "k"), Percept(acked=(("k", "rejected", "bad"),)))
    assert status == BROKEN and "bad" in reason
    assert status_of(("message_accepted", "k"), Percept(acked=(("j", "accepted", ""),))) == PENDING


def test_claim_granted():
    g = Grant(5, 200, "a_in", "a_out")
    assert status_of(("claim_granted", 5), Percept(grants=(g,))) == HOLDS
    assert status_of(("claim_granted", 5), Percept(rejected_claims=((5, "taken"),))) == BROKEN
    assert status_of(("claim_granted", 5), Percept(rejected_claims=((4, "taken"),))) == PENDING


def test_slot_conditions():
    p = Percept(cargo=(0, 200, 0), slots_occupied=(False, True, True))
    assert status_of(("slot_holds", 1, 200), p) == HOLDS
    assert status_of(("slot_holds", 1, 201), p) == PENDING
    assert status_of(("slot_holds", 5, 200), p) == PENDING          # no such slot
    assert status_of(("slot_empty", 0), p) == HOLDS
    assert status_of(("slot_empty", 1), p) == PENDING
    assert status_of(("slot_empty", 2), p) == PENDING                # the sensor reads something there


def test_battery_human_and_elapsed():
    assert status_of(("battery_at_least", 0.9), Percept(battery=0.9)) == HOLDS
    assert status_of(("battery_at_least", 0.9), Percept(battery=0.89)) == PENDING
    assert status_of(("human_clear", 1.3), Percept(closest_human_distance=1.31)) == HOLDS
    assert status_of(("human_clear", 1.3), Percept(closest_human_distance=1.3)) == PENDING
    assert status_of(("human_clear", 1.3), Percept()) == HOLDS                       # nobody around
    assert status_of(("elapsed", 2.0), Percept(time=12.0), since=10.0) == HOLDS
    assert status_of(("elapsed", 2.0), Percept(time=11.9), since=10.0) == PENDING


def test_all():
    p = Percept(battery=0.95, move_feedback=ActionFeedback("move", 3, SUCCEEDED))
    assert status_of(("all", ("move_succeeded", 3), ("battery_at_least", 0.9)), p) == HOLDS
    assert status_of(("all", ("move_succeeded", 3), ("battery_at_least", 0.99)), p) == PENDING
    broken = replace(p, move_feedback=ActionFeedback("move", 3, FAILED, "stuck"))
    status, reason = pl.condition_status(("all", ("battery_at_least", 0.99), ("move_succeeded", 3)), broken)
    assert status == BROKEN and "stuck" in reason


def test_unknown_condition_raises():
    with pytest.raises(ValueError):
        pl.condition_status(("teleported",), Percept())


# ---- the codelet --------------------------------------------------------------------------------


def test_activity_tracking_proc_wraps_the_executive_plan():
    plan = transport_plan()
    out, memory = pl.activity_tracking_proc(
        {"plan": MemoryObject("ProvideTransportation", plan, 0.7),
         "percept": MemoryObject("Percept", percept(move=MOVE_OK))}, (), None)
    assert out["executive_plan"] == MemoryObject("ExecutivePlan", replace(plan, current_step=1), 0.7)
    assert out["plan_progress"] == memory and memory[-1].current_step == 1
    out, _ = pl.activity_tracking_proc({"plan": None, "percept": MemoryObject("Percept", percept())}, memory, None)
    assert out["executive_plan"] is None and out["plan_progress"] == memory


def test_activity_tracking_codelet_as_a_leaf_system():
    c = pl.ActivityTrackingCodelet("troca_1")
    assert c.period == pl.SYSTEM1_PERIOD
    plan = transport_plan()
    ctx = c.CreateDefaultContext()
    c.GetInputPort("plan").FixValue(ctx, MemoryObject("ProvideTransportation", plan, 0.7))
    c.GetInputPort("percept").FixValue(ctx, MemoryObject("Percept", percept(move=MOVE_OK)))
    ctx.SetTime(0.2)
    c.ExecuteForcedEvents(ctx, publish=False)
    out = c.GetOutputPort("executive_plan").Eval(ctx)
    assert out.value == replace(plan, current_step=1) and out.evaluation == 0.7
    assert out.timestamp == pytest.approx(0.2)
    assert c.GetOutputPort("plan_progress").Eval(ctx)[-1].current_step == 1
    # a failed move: the executive plan goes
    c.GetInputPort("percept").FixValue(ctx, MemoryObject("Percept", percept(t=1.0, move=MOVE_OK,
                                                                            arm=ActionFeedback("pick", PICK, FAILED, "x"))))
    ctx.SetTime(0.3)
    c.ExecuteForcedEvents(ctx, publish=False)
    assert c.GetOutputPort("executive_plan").Eval(ctx) is None
    assert c.GetOutputPort("plan_progress").Eval(ctx)[-1].status == FAILED_PLAN
