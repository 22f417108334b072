"""The action Behavioral codelets (paper 4.1.7, Fig. 13): the executive plan -> Motor Memory.

Each reads the executive plan (ActivityTracking's output: the winning Plan
with its current step) and acts when the current step's behaviour name is its
own, writing a command into its slot of a Motor Memory container with the
plan's activation as evaluation; otherwise it writes None (releases its
slot).  MoveToLocation, Pick and Place read no drives (as in the paper);
Communication also reads the Consistency and Communication drives, and
DisplayWriting the Self-Criticism drive and the Drives memory's winner.

=================  =========================  =============================================
codelet            motor memory (slot)        command
=================  =========================  =============================================
MoveToLocation     MIR100                     MoveToPosition (hold=True: stop and stay)
Pick               UR5                        ArmRequest(PickCommand, tag)
Place              UR5                        ArmRequest(PlaceCommand, tag)
Communication      Socket                     tuple of OutgoingMessage (plan steps, status,
                                              requests queries, tag queries, inventory)
DisplayWriting     Display                    DisplayText (paper 4.1.3's list)
=================  =========================  =============================================

Pick pose (robot frame).  The map's grasp point relative to the pose the
plan's previous move put the robot at (moveToPosition reached it).  A retry
after a miss picks where the package's AR tag was last seen (its world
estimate moved into the robot frame with the current SLAM pose, so SLAM's
drift cancels): a package standing off its place.
Place pose: the destination's grasp point relative to that pose.
"""

from __future__ import annotations

import math

from troca_drake.interfaces import DisplayText, MoveToPosition, PickCommand, PlaceCommand, value_type, replace
from troca_drake.messages import GM
from troca_drake.mind.codelet import Codelet
from troca_drake.mind.memories import OutgoingMessage, Percept, Plan, PlanStep
from troca_drake.mind.memory import MemoryObject
from troca_drake.mind.multistep import message_key
from troca_drake.mind.perception import FactoryMap, reply_key
from troca_drake.mind.plans import SYSTEM1_PERIOD
from troca_drake.systems.scripted import pose_in_robot

TAG_FRESH_FOR_PICK = 60.0     # s, a sighting this recent can place the pick
TAG_AT_LOCATION = 0.15        # m, ... if it lies this close to the location's grasp point
STATUS_PERIOD = 2.0           # s, the GM reopens a silent robot's requests after 10 s
QUERY_PERIOD = 15.0           # s, requests_query (the GM also broadcasts every change)
INVENTORY_PERIOD = 10.0       # s, at most one inventory report this often
DISCREPANCY_PERIOD = 2.0      # s, ... and this often while a discrepancy is seen
OUTGOING_WINDOW = 16          # messages the Communication slot holds (the socket motor sends each once)


@value_type
class ArmRequest:
    """A UR5 command and the package it concerns (so feedback tells what a slot holds)."""

    command: PickCommand | PlaceCommand
    tag: int


def executive(inputs: dict) -> tuple[Plan | None, PlanStep | None, float]:
    mo = inputs.get("executive_plan")
    if not isinstance(mo, MemoryObject) or not isinstance(mo.value, Plan):
        return None, None, 0.0
    return mo.value, mo.value.step, float(mo.evaluation)


def percept_of(inputs: dict) -> Percept | None:
    mo = inputs.get("percept")
    return mo.value if isinstance(mo, MemoryObject) else None


def previous_move(plan: Plan) -> tuple[float, float, float] | None:
    """The target of the last MoveToLocation step before the current one."""
    for s in reversed(plan.steps[:plan.current_step]):
        if s.behavior == "MoveToLocation" and not s.param("hold"):
            return (s.param("x"), s.param("y"), s.param("theta"))
    return None


# ---- MoveToLocation -------------------------------------------------------------------------


def move_to_location_proc(inputs: dict, memory, params):
    """A MoveToLocation step -> moveToPosition.  Memory: the plan id of the last move sent."""
    plan, step, evaluation = executive(inputs)
    if step is None:
        return {"mir100": None}, memory
    if step.behavior != "MoveToLocation":
        if memory is not None and memory != plan.plan_id:
            # Another plan took over while this one's move may still be driving: stop it
            # (a non-motion step, such as a claim, must not leave the base turning).
            cmd = MoveToPosition(step.command_id, 0.0, 0.0, 0.0, hold=True)
            return {"mir100": MemoryObject("MoveToLocation", cmd, evaluation)}, plan.plan_id
        return {"mir100": None}, memory
    if step.param("hold"):
        cmd = MoveToPosition(step.command_id, 0.0, 0.0, 0.0, hold=True)
    else:
        cmd = MoveToPosition(step.command_id, step.param("x"), step.param("y"), step.param("theta"))
    return {"mir100": MemoryObject("MoveToLocation", cmd, evaluation)}, plan.plan_id


class MoveToLocationCodelet(Codelet):
    """Paper 4.1.7: a MoveToLocation step -> moveToPosition(x, y, theta) for the MIR100 motor."""

    inputs = {"executive_plan": MemoryObject}
    outputs = {"mir100": None}
    period = SYSTEM1_PERIOD
    proc = staticmethod(move_to_location_proc)


# ---- Pick and Place -------------------------------------------------------------------------------


def pick_pose(p: Percept, plan: Plan, step: PlanStep, fmap: FactoryMap) -> tuple[tuple, str]:
    """(Pose7 in the robot frame, source: "tag" or "map") of the package to pick."""
    tag, loc = step.param("tag"), fmap.locations.get(step.param("location"))
    grasp = loc.grasp if loc is not None else None
    seen = p.known_tag(tag)
    if step.param("retry") and seen is not None and p.time - seen.seen_at <= TAG_FRESH_FOR_PICK \
            and grasp is not None and math.hypot(seen.x - grasp[0], seen.y - grasp[1]) <= TAG_AT_LOCATION:
        # A miss at the map's grasp point: the package stands off its place, so pick where its
        # tag was seen.  First the map's point from the reached pose: a sighting from the side
        # is off by several centimetres (geometric noise, front/top tag), more than a pick allows.
        return pose_in_robot(p.pose, (seen.x, seen.y, seen.z, grasp[3])), "tag"
    at = previous_move(plan) or p.pose
    if grasp is None:
        raise ValueError(f"pick of tag {tag}: unknown location {step.param('location')!r}")
    return pose_in_robot(at, grasp), "map"


def arm_proc(behavior: str):
    def proc(inputs: dict, memory: tuple, fmap: FactoryMap):
        plan, step, evaluation = executive(inputs)
        p = percept_of(inputs)
        if step is None or step.behavior != behavior or p is None:
            return {"ur5": None}, memory
        # The command is fixed when first made (a pose re-estimated each cycle would not change it:
        # commands are edge-triggered by id), so the same step always sends the same command.
        for cid, request in memory:
            if cid == step.command_id:
                return {"ur5": MemoryObject(behavior, request, evaluation)}, memory
        slot, tag = int(step.param("slot")), int(step.param("tag"))
        loc = fmap.locations.get(step.param("location"))
        if loc is None:
            return {"ur5": None}, memory
        if behavior == "Pick":
            pose, _source = pick_pose(p, plan, step, fmap)
            command = PickCommand(step.command_id, pose, slot)
        else:
            at = previous_move(plan) or p.pose
            command = PlaceCommand(step.command_id, slot, pose_in_robot(at, loc.grasp))
        request = ArmRequest(command, tag)
        memory = (memory + ((step.command_id, request),))[-4:]
        return {"ur5": MemoryObject(behavior, request, evaluation)}, memory

    proc.__name__ = f"{behavior.lower()}_proc"
    return proc


class PickCodelet(Codelet):
    """Paper 4.1.7: a Pick step -> pickCommand(pose, slot), the pose from the package's AR tag."""

    inputs = {"executive_plan": MemoryObject, "percept": MemoryObject}
    outputs = {"ur5": None}
    memory = ()
    period = SYSTEM1_PERIOD
    proc = staticmethod(arm_proc("Pick"))

    def __init__(self, robot: str, fmap: FactoryMap, **kwargs):
        super().__init__(robot, params=fmap, **kwargs)


class PlaceCodelet(PickCodelet):
    """Paper 4.1.7: a Place step -> placeCommand(slot, pose) at the destination."""

    proc = staticmethod(arm_proc("Place"))


# ---- Communication ----------------------------------------------------------------------------


@value_type
class CommunicationMemory:
    outgoing: tuple = ()          # OutgoingMessage, newest last
    serial: int = 0
    last_status: float = -math.inf
    last_query: float = -math.inf
    last_inventory: float = -math.inf
    asked: tuple = ()             # tags already asked about
    reported: tuple = ()          # the (checked, sightings) of the last inventory report
    traffic_sent: int = 0         # the last AvoidCollision traffic serial queued


def _queue(memory: CommunicationMemory, message: OutgoingMessage) -> CommunicationMemory:
    if any(m.key == message.key for m in memory.outgoing):
        return memory
    return replace(memory, outgoing=(memory.outgoing + (message,))[-OUTGOING_WINDOW:])


def _next_key(memory: CommunicationMemory, kind: str) -> tuple[str, CommunicationMemory]:
    return f"{kind}..{memory.serial + 1}", replace(memory, serial=memory.serial + 1)


def answer_operator(p: Percept, plan: Plan | None, text: str) -> str:
    """A reply to an operator's question: where a package is, or what the robot is doing."""
    import re
    asked = re.search(r"package\s+(\d+)", text)
    if asked:
        tag = int(asked.group(1))
        if tag in p.cargo:
            return f"package {tag} is on board (slot {p.cargo.index(tag)})"
        seen = p.known_tag(tag)
        if seen is not None:
            return f"I saw package {tag} at ({seen.x:.1f}, {seen.y:.1f}) {p.time - seen.seen_at:.0f} s ago"
        return f"I have not seen package {tag}"
    doing = plan.purpose if plan is not None else "idle"
    return f"{doing}; battery {100 * p.battery:.0f} %; delivered {p.attended}"


def communication_proc(inputs: dict, memory: CommunicationMemory, params):
    p = percept_of(inputs)
    if p is None:
        return {}, memory
    t = p.time
    plan, step, evaluation = executive(inputs)
    before = memory
    if step is not None and step.behavior == "Communication":
        kind = step.param("kind")
        fields = tuple((k, v) for k, v in step.params if k != "kind")
        key = message_key(kind, step.param("request_id", 0), step.command_id)
        memory = _queue(memory, OutgoingMessage(key, kind, GM, fields))
    if t - memory.last_status >= STATUS_PERIOD:
        key, memory = _next_key(memory, "status")
        task = p.grants[0].request_id if p.grants else 0
        memory = _queue(memory, OutgoingMessage(key, "status", GM, (
            ("x", round(p.x, 3)), ("y", round(p.y, 3)), ("theta", round(p.theta, 4)),
            ("battery", round(min(1.0, max(0.0, p.battery)), 4)), ("task", task))))
        memory = replace(memory, last_status=t)
    if t - memory.last_query >= QUERY_PERIOD:
        key, memory = _next_key(memory, "requests_query")
        memory = replace(_queue(memory, OutgoingMessage(key, "requests_query", GM)), last_query=t)
    for tag in p.unresolved_tags:
        if tag not in memory.asked:
            key, memory = _next_key(memory, "tag_query")
            memory = replace(_queue(memory, OutgoingMessage(key, "tag_query", GM, (("tag", tag),))),
                             asked=memory.asked + (tag,))
    # Operators' questions (the Communication drive): answer each once, from the Percept.
    for ref, user, text in p.pending_replies:
        memory = _queue(memory, OutgoingMessage(reply_key(ref), "operator_reply", GM,
                                                (("ref", ref), ("text", answer_operator(p, plan, text)[:200]))))
    # Negotiation with the other robots (AvoidCollision's intents, proposals, yields).
    for serial, kind, recipient, fields in inputs.get("traffic") or ():
        if serial > memory.traffic_sent:
            memory = replace(_queue(memory, OutgoingMessage(f"traffic..{serial}", kind, recipient, fields)),
                             traffic_sent=serial)
    # Inventory (Consistency drive): what was checked and seen, when it changed.
    report = (tuple(sorted(set(p.checked))), tuple(sorted(set(p.sightings))))
    consistency = inputs.get("consistency_drive")
    # A discrepancy (the Consistency drive up) is reported at once; plain checks every INVENTORY_PERIOD.
    wait = DISCREPANCY_PERIOD if p.discrepancies else INVENTORY_PERIOD
    if (report[0] or report[1]) and report != memory.reported and t - memory.last_inventory >= wait:
        key, memory = _next_key(memory, "inventory")
        memory = _queue(memory, OutgoingMessage(key, "inventory_report", GM,
                                                (("checked", report[0]), ("seen", report[1]))))
        memory = replace(memory, last_inventory=t, reported=report,
                         # after a report the GM's view changes: ask again about the disputed tags
                         asked=tuple(a for a in memory.asked
                                     if not any(d.seen == a or d.expected == a for d in p.discrepancies)))
    if memory == before:
        return {}, memory
    urgency = max(evaluation, float(consistency.evaluation) if isinstance(consistency, MemoryObject) else 0.0)
    return {"socket": MemoryObject("Communication", memory.outgoing, max(urgency, 0.01))}, memory


class CommunicationCodelet(Codelet):
    """Paper 4.1.7: messages to the GM: plan steps (claim, picked, delivered, failed), status, inventory."""

    inputs = {"executive_plan": MemoryObject, "percept": MemoryObject, "consistency_drive": MemoryObject,
              "communication_drive": MemoryObject, "traffic": tuple}
    outputs = {"socket": None}
    memory = CommunicationMemory()
    period = SYSTEM1_PERIOD
    proc = staticmethod(communication_proc)


# ---- DisplayWriting ---------------------------------------------------------------------------------


def display_lines(robot: str, plan: Plan | None, p: Percept | None, motivation: MemoryObject | None,
                  self_criticism: MemoryObject | None) -> tuple[str, ...]:
    """The paper's display list: destination, scheduled destinations, packages, motivation, name."""
    lines = [f"robot {robot}"]
    if plan is not None:
        labels = []
        for s in plan.steps[plan.current_step:]:
            label = s.param("label") if s.behavior == "MoveToLocation" else ""
            if label and (not labels or labels[-1] != label):
                labels.append(label)
        lines.append(f"doing: {plan.purpose}")
        lines.append(f"destination: {labels[0] if labels else '-'}")
        lines.append(f"scheduled: {', '.join(labels[1:]) or '-'}")
    else:
        lines += ["doing: idle", "destination: -", "scheduled: -"]
    cargo = [str(tag) for tag in (p.cargo if p else ()) if tag]
    lines.append(f"on board: {', '.join(cargo) or '-'}")
    if isinstance(motivation, MemoryObject) and motivation.value is not None:
        lines.append(f"motivation: {motivation.value.name} {motivation.evaluation:.2f}")
    if p is not None:
        lines.append(f"battery: {100 * p.battery:.0f} %")
        s = p.self_stats
        # The Self-Criticism drive's benchmark (paper: Self-Monitoring and Benchmarking).
        lines.append(f"delivered {s.deliveries}; attend min/mean/max {s.attend_min:.0f}/{s.attend_mean:.0f}/"
                     f"{s.attend_max:.0f} s")
        lines.append(f"driven {s.distance_m:.0f} m; energy {100 * s.energy_used:.1f} %; tags {s.tags_identified} "
                     f"first seen at {s.identification_min:.1f}/{s.identification_mean:.1f}/"
                     f"{s.identification_max:.1f} m")
        if isinstance(self_criticism, MemoryObject) and self_criticism.evaluation > 0.25:
            lines.append("self-criticism: slower than my target")
    return tuple(lines)


def display_writing_proc(inputs: dict, memory, robot: str):
    plan, _, _ = executive(inputs)
    lines = display_lines(robot, plan, percept_of(inputs), inputs.get("motivation"),
                          inputs.get("self_criticism_drive"))
    return {"display": MemoryObject("DisplayWriting", DisplayText(lines), 1.0)}, memory


class DisplayWritingCodelet(Codelet):
    """Paper 4.1.7: the robot display's text, with the Self-Criticism drive's statistics."""

    inputs = {"executive_plan": MemoryObject, "percept": MemoryObject, "motivation": MemoryObject,
              "self_criticism_drive": MemoryObject}
    outputs = {"display": None}
    period = 1.0
    proc = staticmethod(display_writing_proc)

    def __init__(self, robot: str, **kwargs):
        super().__init__(robot, params=robot, **kwargs)


ACTION_CODELETS = (MoveToLocationCodelet, PickCodelet, PlaceCodelet, CommunicationCodelet,
                   DisplayWritingCodelet)
