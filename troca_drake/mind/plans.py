"""Plan execution (paper 4.1.6, Figs. 11-12): step conditions as data, and the
Activity Tracking codelet.

A plan step's precondition and termination are tuples evaluated on the
Percept by ``condition_status``; each returns HOLDS, PENDING or BROKEN (the
step can no longer succeed, e.g. its move failed).  Conditions:

=====================================  =================================================
condition                              holds when
=====================================  =================================================
("always",)                            always
("never",)                             never (a hold that its codelet ends by withdrawing the plan)
("move_succeeded", command_id)         the move with that request id concluded, succeeded
("arm_succeeded", command_id)          the pick / place with that id concluded, succeeded
("message_sent", key)                  the socket motor sent the message `key`
("message_accepted", key)              the GM answered `accepted` to it (broken: rejected)
("claim_granted", request_id)          the GM granted the claim (broken: claim_rejected)
("slot_holds", slot, tag)              the robot carries `tag` in deck slot `slot`
("slot_empty", slot)                   deck slot `slot` is free
("battery_at_least", level)            state of charge >= level
("human_clear", distance)              no perceived human within `distance` m
("help_answered", request_id, situation)  the GM relayed a person's answer to our help request
("elapsed", seconds)                   the step has been current this long
("all", cond, ...)                     every cond holds (broken if any is broken)
=====================================  =================================================

ActivityTracking (MECA's ActivityTrackingCodelet, activation 0, made
deterministic): it reads the Plan container's winner and the Percept, keeps a
``PlanProgress`` per recent plan, and advances the winner's ``current_step``
when the current step's termination holds *and* the next step's precondition
holds.  A broken termination fails the plan (with the reason); passing the
last step completes it.  A plan pre-empted by a stronger one keeps its
progress and resumes where it was.  Unlike MECA's ActionSequencePlan, plans
do not wrap round to step 0: a finished plan is done, and its multistep
codelet writes the next one.

Ports (``ActivityTrackingCodelet(robot)``):
  inputs   plan (the Plan container's winner MemoryObject), percept (MemoryObject of Percept)
  outputs  executive_plan (MemoryObject of the running Plan with current_step set, or None),
           plan_progress (tuple of PlanProgress, newest last)
"""

from __future__ import annotations

from troca_drake.interfaces import FAILED, SUCCEEDED, replace
from troca_drake.mind.codelet import Codelet
from troca_drake.mind.memories import (DONE, FAILED_PLAN, RUNNING_PLAN, Percept, Plan, PlanProgress)
from troca_drake.messages import Window
from troca_drake.mind.memory import MemoryObject

HOLDS, PENDING, BROKEN = "holds", "pending", "broken"
PROGRESS_MEMORY = 32      # plans remembered (their multistep codelets read how they ended)
# s: sensory and System 1 codelets at 5 Hz (DESIGN.md suggests 10 Hz, CST's default is 300 ms;
# docs/architecture.md says why 5 Hz).
SYSTEM1_PERIOD = 0.2


def condition_status(condition: tuple, percept: Percept, step_since: float = 0.0) -> tuple[str, str]:
    """(HOLDS | PENDING | BROKEN, reason) of a condition on the Percept (see the table above)."""
    if not condition:
        return HOLDS, ""
    kind, args = condition[0], condition[1:]
    if kind == "always":
        return HOLDS, ""
    if kind == "never":
        return PENDING, ""
    if kind in ("move_succeeded", "arm_succeeded"):
        fb = percept.move_feedback if kind == "move_succeeded" else percept.arm_feedback
        if fb.request_id != args[0] or not fb.concluded:
            return PENDING, ""
        if fb.status == SUCCEEDED:
            return HOLDS, ""
        return BROKEN, f"{fb.action} {args[0]} failed: {fb.reason}" if fb.status == FAILED else fb.status
    if kind == "message_sent":
        return (HOLDS, "") if args[0] in percept.sent else (PENDING, "")
    if kind == "message_accepted":
        for key, answer, reason in percept.acked:
            if key == args[0]:
                return (HOLDS, "") if answer == "accepted" else (BROKEN, f"GM rejected {key}: {reason}")
        return PENDING, ""
    if kind == "claim_granted":
        if any(g.request_id == args[0] for g in percept.grants):
            return HOLDS, ""
        for rid, reason in percept.rejected_claims:
            if rid == args[0]:
                return BROKEN, f"claim {rid} rejected: {reason}"
        return PENDING, ""
    if kind == "slot_holds":
        slot, tag = args
        return (HOLDS, "") if slot < len(percept.cargo) and percept.cargo[slot] == tag else (PENDING, "")
    if kind == "slot_empty":
        slot = args[0]
        return (HOLDS, "") if slot in percept.free_slots() else (PENDING, "")
    if kind == "battery_at_least":
        return (HOLDS, "") if percept.battery >= args[0] else (PENDING, "")
    if kind == "human_clear":
        return (HOLDS, "") if percept.closest_human_distance > args[0] else (PENDING, "")
    if kind == "help_answered":
        return (HOLDS, "") if any(a[0] == args[0] and a[1] == args[1] for a in percept.help_answers) \
            else (PENDING, "")
    if kind == "elapsed":
        return (HOLDS, "") if percept.time - step_since >= args[0] else (PENDING, "")
    if kind == "all":
        statuses = [condition_status(c, percept, step_since) for c in args]
        for status, reason in statuses:
            if status == BROKEN:
                return BROKEN, reason
        return (HOLDS, "") if all(s == HOLDS for s, _ in statuses) else (PENDING, "")
    raise ValueError(f"unknown plan condition {condition!r}")


def find_progress(progress: tuple[PlanProgress, ...], plan_id: int) -> PlanProgress | None:
    for p in progress:
        if p.plan_id == plan_id:
            return p
    return None


def _store(progress: tuple[PlanProgress, ...], record: PlanProgress) -> tuple[PlanProgress, ...]:
    kept = tuple(p for p in progress if p.plan_id != record.plan_id)
    return Window((kept + (record,))[-PROGRESS_MEMORY:])   # shared, not deep-copied, by Drake


def track(plan: Plan | None, percept: Percept | None,
          progress: tuple[PlanProgress, ...]) -> tuple[Plan | None, tuple[PlanProgress, ...]]:
    """One ActivityTracking cycle: (the executive plan or None, the progress records)."""
    if plan is None or percept is None or not plan.steps:
        return None, progress
    record = find_progress(progress, plan.plan_id)
    if record is None:
        record = PlanProgress(plan.plan_id, plan.requester, 0, RUNNING_PLAN, "", percept.time)
        start, why = condition_status(plan.steps[0].precondition, percept, percept.time)
        if start == BROKEN:
            record = replace(record, status=FAILED_PLAN, reason=why)
    # Advance as far as conditions allow in one cycle (a step whose termination
    # already holds, e.g. a message sent earlier, does not cost a period).
    while record.status == RUNNING_PLAN:
        step = plan.steps[record.current_step]
        status, why = condition_status(step.termination, percept, record.step_since)
        if status == BROKEN:
            record = replace(record, status=FAILED_PLAN, reason=why)
            break
        if status == PENDING:
            break
        nxt = record.current_step + 1
        if nxt >= len(plan.steps):
            record = replace(record, current_step=len(plan.steps) - 1, status=DONE)
            break
        pre, why = condition_status(plan.steps[nxt].precondition, percept, percept.time)
        if pre == BROKEN:
            record = replace(record, status=FAILED_PLAN, reason=why)
            break
        if pre == PENDING:
            break
        record = replace(record, current_step=nxt, step_since=percept.time)
    progress = _store(progress, record)
    if record.status != RUNNING_PLAN:
        return None, progress
    return replace(plan, current_step=record.current_step), progress


def activity_tracking_proc(inputs: dict, memory, params):
    winner, percept_mo = inputs.get("plan"), inputs.get("percept")
    plan = winner.value if isinstance(winner, MemoryObject) and isinstance(winner.value, Plan) else None
    percept = percept_mo.value if isinstance(percept_mo, MemoryObject) else None
    executive, progress = track(plan, percept, memory)
    out = None if executive is None else MemoryObject("ExecutivePlan", executive, winner.evaluation)
    return {"executive_plan": out, "plan_progress": progress}, progress


class ActivityTrackingCodelet(Codelet):
    """Paper 4.1.6, Fig. 11: the Activity Tracking codelet (see module doc)."""

    inputs = {"plan": MemoryObject, "percept": MemoryObject}
    outputs = {"executive_plan": None, "plan_progress": ()}
    memory = ()
    period = SYSTEM1_PERIOD
    proc = staticmethod(activity_tracking_proc)
