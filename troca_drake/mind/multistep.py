"""The multistep Behavioral codelets (paper 4.1.6, Figs. 11-12).

Each writes a ``Plan`` (or None) into its slot of the Plan container, with
its activation as the evaluation, and a ``PlanRequest`` (or None) into the
PlanRequest memory for System 2.  Plans here are static ("a priori", built in
code from the Percept and the FactoryMap); a plan arriving on ``global_input``
(System 2's broadcast) for this codelet replaces the static one.  Each codelet
reads the ActivityTracking progress to know how its last plan ended.

Activation follows MECA's BehaviorCodelet (the mean of its input drives'
evaluations), with two TROCA rules the paper asks for:
* AvoidCollision "usually has the highest activity level, in order to subsume
  all other plans": 1.0 whenever it has a correction or a human-care stop;
* a started errand is not dropped for a slightly stronger whim: charging
  keeps CHARGING_ACTIVATION until the battery is full ("staying there until
  the batteries are recharged"), and a granted transport keeps at least
  COMMITTED_ACTIVATION.

=====================  =========================================  ======================
codelet                drives                                      plan
=====================  =========================================  ======================
GoToEnergySpot         Energy                                     route to the nearest
                                                                  reachable charger, stay
                                                                  until full
AvoidCollision         DangerAvoidance, HumanCare                 one step: hold while a
                                                                  human is close, or the
                                                                  OSQP clearance correction
ProvideTransportation  Transportation                             claim; route, pick, picked;
                                                                  route, place, delivered
Exploration            Curiosity, Consistency                     unseen floor first, then the
                                                                  stalest region or a shelf pass
=====================  =========================================  ======================

Command ids: plan_id = serial * 8 + codelet index, and a step's command id
is plan_id * STEPS_PER_PLAN + step index + 1, so every robot command and
message key is unique and tied to its step.

The shell's activation (its ``activation`` port, which a consciousness
codelet can read) is MECA's: the mean of the codelet's drives.
"""

from __future__ import annotations

import math

import numpy as np

from troca_drake import robot_geometry as geo
from troca_drake.interfaces import value_type, replace
from troca_drake.messages import GM, Window
from troca_drake.mind import geometry as mg
from troca_drake.mind.codelet import Codelet
from troca_drake.mind.memories import (DONE, FAILED_PLAN, RUNNING_PLAN, Percept, Plan, PlanRequest, PlanStep)
from troca_drake.mind.memory import MemoryObject
from troca_drake.mind.perception import FactoryMap
from troca_drake.mind.plans import SYSTEM1_PERIOD, find_progress
from troca_drake.navigation import OccupancyGrid, line_of_sight, plan_route, snap_to_free

CHARGING_ACTIVATION = 0.9     # while GoToEnergySpot's plan runs after an urgent start
CHARGED_LEVEL = 0.9           # state of charge at which charging ends
COMMITTED_ACTIVATION = 0.7    # a granted transport, whatever the Transportation drive says
TRAFFIC_ACTIVATION = 0.95     # giving way to a robot subsumes every errand, below the safety stops
ASK_AFTER = 60.0              # s of a human-care stop before asking an operator to clear the way
RETREAT_AFTER = 15.0          # s of a stop with the person standing still before backing off from them
CORRECTION_HELD = 3.0         # s a danger correction may stand without moving the robot before it is given up
HELD_SPOT = 0.05              # m: a correction given up is not tried again before the robot has moved this far
RETREAT_STEP = 1.0            # m, at most
RETREAT_GAIN = 0.05           # m of room a retreat must add to be worth driving
RETREAT_SLACK = 0.05          # m a person may seem to come nearer (cluster noise) before a retreat is broken off
RETREAT_HELD = 10.0           # s a retreat's move may take (1 m: about 4 s) before it is given up
REVERSE_SPARE = 0.25          # m a backward retreat stays short of the base's reverse reach
STILL_SPEED = 0.1             # m/s
SECURITY_DISTANCE = 1.0       # m, HumanCare: stop while a human is this close (scenario mind.security_distance)
CLEAR_MARGIN = 0.3            # m, resume only once the human is this much farther
# The stop comes this long before a person would reach the security distance at the
# present closing speed: a laser scan, a mind cycle and a driver tick pass before the
# base brakes, and the base needs a moment to stop.
HUMAN_REACTION = 0.4          # s: the stop's look-ahead beyond one mind period (a person unseen that long)


def human_lookahead(period: float, plant_step: float = 0.0) -> float:
    """How far ahead (s) the human-care stop looks, with System 1 running every `period` s and
    the plant stepping every `plant_step` s: between two steps the lasers read the poses of the
    last one, up to a step old (at 0.05 s against 0.02 s, the closest approach to a person came
    4 cm nearer over six 1800 s seeds: seed 11, 1.017 m against 1.099 m)."""
    return HUMAN_REACTION + period + plant_step


HUMAN_LOOKAHEAD = human_lookahead(SYSTEM1_PERIOD)
TURNING_RATE = 0.05           # rad/s, yaw rate above which the stop also looks at the turning outline
# Giving way at a crossing (crossing_peer): another robot within CROSS_RANGE, moving, whose
# seen side would come within CROSS_GAP of my outline within CROSS_HORIZON s.
CROSS_RANGE = 3.0             # m
CROSS_MOVING = 0.15           # m/s
CROSS_HORIZON = 1.5           # s
CROSS_SAMPLES = 15
CROSS_GAP = 0.15              # m
CROSS_MAX_HOLD = 6.0          # s: then the negotiation's rules take over (a peer that stopped in my way)
TURN_SAMPLES = 5              # outline poses checked over the look-ahead of a turn
SWEEP_STEP = math.radians(5)  # rad between the outline poses checked over a turn about to be made
CLEARANCE = geo.FOOTPRINT_RADIUS + 0.15   # m, AvoidCollision keeps obstacle points this far from the centre
FINAL_APPROACH = 0.6          # m, straight in to a service pose
MAX_MOVE_RETRIES = 3
MAX_PICK_RETRIES = 1
CLAIM_AVOID = 60.0            # s, a request whose claim was rejected is not claimed again for this long
GM_CLOSE_WAIT = 3.0           # s, a robot holds this long at most for the GM to close a request it served
INSPECTION_STANDOFF = 1.4     # m, a shelf pass drives parallel to the shelf face this far out
STEPS_PER_PLAN = 256          # command ids: plan_id * STEPS_PER_PLAN + step index + 1
CODELET_INDEX = {"GoToEnergySpot": 0, "AvoidCollision": 1, "ProvideTransportation": 2, "Exploration": 3}


def drives_activation(*keys):
    """The shell's activation for a multistep codelet: MECA's mean of its drives' evaluations."""
    def activation(inputs: dict, memory, params) -> float:
        return mean_activation(*(inputs.get(k) for k in keys))
    return activation


def drive_value(mo) -> float:
    return float(mo.evaluation) if isinstance(mo, MemoryObject) else 0.0


def drive_urgent(mo) -> bool:
    return bool(isinstance(mo, MemoryObject) and getattr(mo.value, "urgent", False))


def mean_activation(*drives) -> float:
    """MECA's BehaviorCodelet activation: the mean of the input drives' evaluations."""
    return min(1.0, max(0.0, sum(drive_value(d) for d in drives) / max(1, len(drives))))


# ---- building plans ---------------------------------------------------------------------


@value_type
class MultistepMemory:
    serial: int = 0               # plans built so far
    plan: Plan | None = None      # the plan in the slot
    retries: int = 0              # failed moves of the current errand
    misses: int = 0               # ProvideTransportation: failed picks of the current request
    note: str = ""                # what the codelet is after (e.g. a request id, a target)
    avoid: tuple = ()             # (thing, until): targets not to try again for a while
    extra: tuple = ()             # codelet-specific small state
    request: PlanRequest | None = None   # the open request to System 2
    requested_at: float = 0.0
    requested_from: tuple = ()    # the robot's (x, y) when it asked
    request_serial: int = 0
    waiting: tuple = ()           # (what it waits for, hold plan) kept in the slot meanwhile (holding)
    system2: bool = False         # System 2 is wired to the global input (the agent sets it)
    traffic: object = None        # AvoidCollision: the negotiation with other robots (traffic.TrafficState)
    outgoing: tuple = ()          # AvoidCollision: recent (serial, kind, recipient, fields) to send
    hold_since: float = -1.0      # AvoidCollision: when the current human-care stop began
    asked_at: float = -1.0        # AvoidCollision: when it last asked a person to clear the way
    retreated_at: float = -1.0    # AvoidCollision: when it last made way for a person
    retreat_gap: float = 0.0      # AvoidCollision: the room to the people, looking ahead, as that retreat began
    correct_since: float = -1.0   # AvoidCollision: when the current danger correction began
    held_at: tuple = ()           # AvoidCollision: (x, y) where a correction was held and given up
    crossing: tuple = ()          # AvoidCollision: (peer, since, my vx, my vy) while giving way at a crossing


def number_plan(plan_id: int, requester: str, steps: list[PlanStep], activation: float, purpose: str) -> Plan:
    """A Plan whose steps carry command ids plan_id * STEPS_PER_PLAN + index + 1, bound into their
    own feedback conditions and message keys."""
    if len(steps) >= STEPS_PER_PLAN:
        raise ValueError(f"{requester}: a plan of {len(steps)} steps exceeds {STEPS_PER_PLAN - 1}")
    numbered = []
    for i, s in enumerate(steps):
        cid = plan_id * STEPS_PER_PLAN + i + 1
        s = replace(s, command_id=cid, termination=_bind(s.termination, cid))
        if s.behavior == "Communication" and s.termination == ("message_sent", "?"):
            s = replace(s, termination=("message_sent", message_key(s.param("kind"), s.param("request_id", 0), cid)))
        numbered.append(s)
    return Plan(plan_id, requester, tuple(numbered), 0, activation, purpose)


def new_plan(memory: MultistepMemory, requester: str, steps: list[PlanStep], activation: float,
             purpose: str, origin: tuple = ()) -> tuple[Plan, MultistepMemory]:
    """A System 1 (static) plan: plan_id = serial * 8 + the codelet's index (System 2 uses 4 + index)."""
    plan = number_plan(memory.serial * 8 + CODELET_INDEX[requester], requester, steps, activation, purpose)
    plan = replace(plan, origin=tuple(origin))
    return plan, replace(memory, serial=memory.serial + 1, plan=plan)


def drop_outdated(inputs: dict, memory: MultistepMemory, grid: OccupancyGrid | None = None) -> MultistepMemory:
    """Forget a plan whose next leg no longer starts where the robot is: one that never started
    and was made elsewhere (it waited in its slot while stronger plans moved the robot), one
    that another errand pre-empted, or (with the `grid`) one whose current leg AvoidCollision
    moved the robot off (one of its plans began after the leg did), when the straight way
    from here to the leg's end crosses the map.
    MoveToLocation is blind (paper 4.1.6): resuming a far leg from somewhere else would drive
    a straight line the route never checked (seed 13: a detour cut short by a person left
    troca_1 1.8 m off its leg, and the leg's resumed 14 m line ran through two shelves)."""
    plan, p = memory.plan, _percept(inputs)
    if plan is None or p is None:
        return memory
    progress = inputs.get("plan_progress") or ()
    record = find_progress(progress, plan.plan_id)
    if record is None:
        if plan.origin and math.hypot(p.x - plan.origin[0], p.y - plan.origin[1]) > STALE_MOVE:
            return replace(memory, plan=None)
        return memory
    if record.status == RUNNING_PLAN and any(
            r.requester not in (plan.requester, "AvoidCollision") and r.step_since > record.step_since
            for r in progress):
        return replace(memory, plan=None)
    # Only a detour moves the robot off a leg.  Without one, a SLAM pose off the leg is the
    # estimate's error, not the robot's place: seed 19, 1043 s, troca_3 stood at c_in's outer
    # approach with its SLAM pose 0.32 m off; the last leg in was dropped and planned again
    # for 800 s, and the package on board was never delivered.
    detoured = any(r.requester == "AvoidCollision" and r.step_since > record.step_since for r in progress)
    if record.status == RUNNING_PLAN and grid is not None and detoured:
        k = record.current_step
        goal = step_goal(plan, k)
        # Where the leg began: the previous step's goal, or for the first step the plan's origin.
        if k > 0:
            previous = step_goal(plan, k - 1)
            start = previous[:2] if previous is not None else None
        else:
            start = plan.origin or None
        if goal is not None and start is not None and mg.point_segment(p.pose[:2], start, goal[:2])[0] > STALE_MOVE \
                and not line_of_sight(grid, p.pose[:2], goal[:2]):
            return replace(memory, plan=None)
    return memory


def _bind(condition: tuple, command_id: int) -> tuple:
    """Put the step's command id into its own feedback conditions ("?" placeholders)."""
    if not condition:
        return condition
    if condition[0] == "all":
        return ("all",) + tuple(_bind(c, command_id) for c in condition[1:])
    if condition[0] in ("move_succeeded", "arm_succeeded") and condition[1:] == ("?",):
        return (condition[0], command_id)
    return condition


def message_key(kind: str, request_id: int, command_id: int) -> str:
    """The Communication step's message key: '<kind>.<request id>.<command id>' (Perception parses it)."""
    return f"{kind}.{request_id}.{command_id}"


def move_step(x: float, y: float, theta: float, label: str = "", extra_termination: tuple = ()) -> PlanStep:
    term = ("move_succeeded", "?")
    if extra_termination:
        term = ("all", term, extra_termination)
    return PlanStep("MoveToLocation", (("x", float(x)), ("y", float(y)), ("theta", float(theta)),
                                       ("label", label)), termination=term)


def free_goal(grid: OccupancyGrid, goal: tuple[float, float, float]) -> tuple[float, float, float] | None:
    """`goal`, or the nearest free cell's centre when it lies in the inflated map (exploration
    targets are floor cells, some of them too close to a wall for the base), or None."""
    if grid.is_free(grid.cell_of(goal[0], goal[1])):
        return goal
    cell = snap_to_free(grid, goal[:2])
    if cell is None:
        return None
    x, y = grid.center_of(cell)
    return (x, y, goal[2])


def route_steps(grid: OccupancyGrid, start_xy, goal: tuple[float, float, float], label: str = "",
                final_termination: tuple = (), snap: bool = False) -> list[PlanStep] | None:
    """MoveToLocation steps along an A* route to a point behind `goal`, then straight in.
    With `snap` (a floor target, not a station), a goal inside the inflated map moves to the
    nearest free cell and the route goes straight to it."""
    if snap:
        goal = free_goal(grid, goal)
        if goal is None:
            return None
    steps: list[PlanStep] = []
    if len(start_xy) > 2:
        sx, sy, syaw = start_xy[:3]
        ahead = (sx + FINAL_APPROACH * math.cos(syaw), sy + FINAL_APPROACH * math.sin(syaw))
        out = (sx - FINAL_APPROACH * math.cos(syaw), sy - FINAL_APPROACH * math.sin(syaw))
        if (not grid.is_free(grid.cell_of(sx, sy)) or not grid.is_free(grid.cell_of(*ahead))) \
                and grid.is_free(grid.cell_of(*out)):
            # At a service or docking pose (in the inflated map, or facing it closely): back
            # straight out first (moveToPosition reverses to a goal close behind), so the base
            # never turns on the spot next to the station.
            steps.append(move_step(out[0], out[1], syaw, label))
            start_xy = out
    gx, gy, gyaw = goal
    # A station is entered straight, from FINAL_APPROACH behind it; a floor target (snap) is
    # reached by the route itself (a point behind it could lie in the inflated map).
    pre = (gx, gy) if snap else (gx - FINAL_APPROACH * math.cos(gyaw), gy - FINAL_APPROACH * math.sin(gyaw))
    waypoints = plan_route(grid, tuple(start_xy[:2]), pre)
    if waypoints is None:
        return None
    points = [tuple(start_xy[:2])] + [tuple(w) for w in waypoints] + [(gx, gy)]
    for a, b in zip(points[:-1], points[1:]):
        if math.hypot(b[0] - a[0], b[1] - a[1]) < 1e-3:
            continue
        steps.append(move_step(b[0], b[1], math.atan2(b[1] - a[1], b[0] - a[0]), label))
    steps.append(move_step(gx, gy, gyaw, label, final_termination))
    if len(steps) >= 2 and math.hypot(steps[-2].param("x") - gx, steps[-2].param("y") - gy) < 1e-3:
        steps.pop(-2)
    return steps


def route_length(grid: OccupancyGrid, start_xy, goal_xy) -> float:
    w = plan_route(grid, tuple(start_xy), tuple(goal_xy))
    if w is None:
        return math.inf
    pts = [tuple(start_xy)] + [tuple(p) for p in w]
    return float(sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(pts[:-1], pts[1:])))


def _global_plan(inputs: dict, requester: str) -> Plan | None:
    """A System 2 plan broadcast to this codelet, or None: the broadcast reaches every
    multistep codelet's global input, and only the requester takes it."""
    mo = inputs.get("global_input")
    plan = mo.value if isinstance(mo, MemoryObject) else mo
    return plan if isinstance(plan, Plan) and plan.requester == requester else None


SYSTEM2_TIMEOUT = 5.0     # s, without an answer the codelet falls back on its static plan
STALE_MOVE = 0.3          # m, a plan answering a request made farther from here is outdated
WAITING = "waiting"


def ask_system2(inputs: dict, memory: MultistepMemory, requester: str, goal: str, params: tuple,
                activation: float, t: float):
    """(System 2's plan | WAITING | None on timeout or without System 2, memory).

    A new request gets a new serial; the broadcast plan is taken only when it
    answers that serial."""
    if not memory.system2:
        return None, memory
    request = memory.request
    # A request stays open until answered or timed out, even when its params move on (new
    # frontiers every sweep): renewing it would restart the wait and could starve the codelet.
    p = _percept(inputs)
    here = (p.x, p.y) if p is not None else ()
    if request is None or request.goal != goal:
        request = PlanRequest(requester, goal, params, activation, memory.request_serial + 1)
        memory = replace(memory, request=request, requested_at=t, request_serial=request.serial,
                         requested_from=here)
    plan = _global_plan(inputs, requester)
    if plan is not None and plan.request_serial == request.serial:
        if here and memory.requested_from and \
                math.hypot(here[0] - memory.requested_from[0], here[1] - memory.requested_from[1]) > STALE_MOVE:
            # Planned from where the robot was: outdated now (its first leg starts elsewhere).
            return WAITING, replace(memory, request=None)
        return plan, replace(memory, request=None, waiting=())
    if t - memory.requested_at > SYSTEM2_TIMEOUT:
        return None, replace(memory, request=None, waiting=())
    return WAITING, memory


def holding(memory: MultistepMemory, requester: str, activation: float, p: Percept, key: tuple,
            label: str) -> tuple[Plan, MultistepMemory]:
    """The plan a codelet keeps in its slot while it waits for `key` (System 2's plan, the GM's
    answer): stay where the robot is.

    An empty slot would hand the robot to a weaker plan for the second the wait takes: an
    exploration move started and cancelled, twice an errand (paper_factory, 300 s: 20 a robot).
    One hold a wait: the same plan while `key` is the same."""
    if not memory.waiting or memory.waiting[0] != key:
        step = PlanStep("MoveToLocation", (("hold", True), ("label", label)), termination=("never",))
        hold, made = new_plan(memory, requester, [step], activation, label, origin=(p.x, p.y))
        memory = replace(made, plan=memory.plan, waiting=(key, hold))
    return memory.waiting[1], memory


def hold_while_planning(memory: MultistepMemory, requester: str, activation: float,
                        p: Percept) -> tuple[Plan, MultistepMemory]:
    """``holding`` for the open System 2 request (after ``ask_system2`` answered WAITING)."""
    serial = memory.request.serial if memory.request is not None else -1
    return holding(memory, requester, activation, p, ("system2", serial), "waiting for System 2")


def _status(inputs: dict, memory: MultistepMemory) -> str:
    if memory.plan is None:
        return ""
    record = find_progress(inputs.get("plan_progress") or (), memory.plan.plan_id)
    return record.status if record is not None else RUNNING_PLAN


def _reason(inputs: dict, memory: MultistepMemory) -> str:
    record = find_progress(inputs.get("plan_progress") or (), memory.plan.plan_id) if memory.plan else None
    return record.reason if record is not None else ""


def _percept(inputs: dict) -> Percept | None:
    mo = inputs.get("percept")
    return mo.value if isinstance(mo, MemoryObject) else None


def _write(requester: str, plan: Plan | None, activation: float, request: PlanRequest | None = None) -> dict:
    """The codelet's two outputs: its Plan slot and its PlanRequest slot (System 2)."""
    out = {"plan": None if plan is None else MemoryObject(requester, replace(plan, activation=activation),
                                                          activation),
           "plan_request": None if request is None else MemoryObject(f"R_{requester}", request,
                                                                     request.activation)}
    return out


# ---- GoToEnergySpot -------------------------------------------------------------------------


def go_to_energy_spot_proc(inputs: dict, memory: MultistepMemory, params):
    fmap, grid = params
    me = "GoToEnergySpot"
    p = _percept(inputs)
    energy = inputs.get("energy_drive")
    if p is None:
        return {}, memory
    activation = mean_activation(energy)
    charging = bool(memory.extra and memory.extra[0])
    memory = drop_outdated(inputs, memory, grid)
    status = _status(inputs, memory)
    if charging:
        if p.battery >= CHARGED_LEVEL or status == DONE or \
                (status == FAILED_PLAN and memory.retries >= MAX_MOVE_RETRIES):
            return _write(me, None, activation), replace(memory, plan=None, extra=(False,), retries=0)
        if status == FAILED_PLAN:
            memory = replace(memory, plan=None, retries=memory.retries + 1)
    elif not drive_urgent(energy):
        return _write(me, None, activation), replace(memory, plan=None)
    activation = max(activation, CHARGING_ACTIVATION)
    if memory.plan is None:
        plan, memory = ask_system2(inputs, memory, me, "charge", (), activation, p.time)
        if plan is WAITING:
            hold, memory = hold_while_planning(memory, me, activation, p)
            return _write(me, hold, activation, memory.request), replace(memory, extra=(True,))
        if plan is not None:
            return _write(me, plan, activation), replace(memory, plan=plan, extra=(True,), note="system 2")
    if memory.plan is None:
        best = None
        for name, tag, dock in fmap.chargers:
            length = route_length(grid, p.pose[:2], dock[:2])
            if best is None or length < best[0]:
                best = (length, name, dock)
        steps = None if best is None or not math.isfinite(best[0]) else \
            route_steps(grid, p.pose, best[2], f"charger {best[1]}", ("battery_at_least", CHARGED_LEVEL))
        if steps is None:
            return _write(me, None, activation), replace(memory, note="no reachable charger")
        plan, memory = new_plan(memory, me, steps, activation, f"charge at {best[1]}", origin=(p.x, p.y))
        memory = replace(memory, note=best[1])
    return _write(me, memory.plan, activation), replace(memory, extra=(True,))


class GoToEnergySpotCodelet(Codelet):
    """Paper 4.1.6: go to the nearest reachable charger and stay until the battery is full."""

    inputs = {"percept": MemoryObject, "energy_drive": MemoryObject, "plan_progress": tuple,
              "global_input": MemoryObject}
    outputs = {"plan": None, "plan_request": None}
    memory = MultistepMemory(extra=(False,))
    period = SYSTEM1_PERIOD
    activation = staticmethod(drives_activation("energy_drive"))
    proc = staticmethod(go_to_energy_spot_proc)

    def __init__(self, robot: str, fmap: FactoryMap, grid: OccupancyGrid, **kwargs):
        super().__init__(robot, params=(fmap, grid), **kwargs)


# ---- AvoidCollision ----------------------------------------------------------------------------


def obstacle_points(p: Percept, samples: int = 8) -> np.ndarray:
    """Points on the rim of every perceived obstacle (world frame), for the clearance QP."""
    if not p.obstacles:
        return np.zeros((0, 2))
    a = np.arange(samples) * (2 * math.pi / samples)
    rims = [np.stack([o.x + o.radius * np.cos(a), o.y + o.radius * np.sin(a)], axis=1) for o in p.obstacles]
    return np.concatenate(rims)


@value_type
class AvoidParams:
    """AvoidCollision's params: the HumanCare security distance, the route grid for side steps,
    the traffic negotiation's parameters, and the robot's name."""

    security_distance: float = 1.0
    grid: object = None
    traffic: object = None
    robot: str = ""
    static: object = None      # the uninflated map of static structure (corrections keep off it)
    period: float = SYSTEM1_PERIOD   # s, System 1's (the human-care stop looks one period farther)
    plant_step: float = 0.0          # s, the plant's (and one step farther: human_lookahead)


def my_intent(p: Percept, plan: Plan | None, robot: str):
    """What this robot tells the others: pose, its next waypoints, its request's priority."""
    from troca_drake.mind import traffic
    waypoints = []
    if plan is not None:
        for s in plan.steps[plan.current_step:]:
            if s.behavior == "MoveToLocation" and not s.param("hold"):
                waypoints.append((s.param("x"), s.param("y")))
            if len(waypoints) == traffic.MAX_WAYPOINTS:
                break
    # The older request first: GM request ids grow with creation time.
    rid = min((g.request_id for g in p.grants), default=0)
    created_at = float(rid) if rid else math.inf
    moving = math.hypot(p.vx, p.vy) > 0.05
    return traffic.make_intent(robot, p.pose, waypoints, created_at, rid, moving, p.time)


def negotiate_with_robots(inputs: dict, memory: MultistepMemory, p: Percept, params: AvoidParams):
    """One traffic cycle: (decision, memory); the messages to send go to `memory.outgoing`."""
    from troca_drake.mind import traffic
    mo = inputs.get("executive_plan")
    plan = mo.value if isinstance(mo, MemoryObject) and isinstance(mo.value, Plan) else None
    if plan is not None and plan.requester == "AvoidCollision":
        plan = memory.extra[1] if len(memory.extra) > 1 else None    # the errand we interrupted
    errand = plan if isinstance(plan, Plan) else None
    me = my_intent(p, errand, params.robot)
    state = memory.traffic if memory.traffic is not None else traffic.TrafficState()
    state, decision, out = traffic.step(state, me, p.peers, p.negotiations, p.time,
                                        params.traffic or traffic.TrafficParams(), params.grid)
    serial = memory.outgoing[-1][0] if memory.outgoing else 0
    fresh = tuple((serial + i + 1, kind, recipient, fields) for i, (kind, recipient, fields) in enumerate(out))
    return decision, replace(memory, traffic=state, outgoing=Window((memory.outgoing + fresh)[-16:]))


def keeps_off_structure(static, here, target, radius: float = CLEARANCE) -> bool:
    """Whether a correction from `here` to `target` comes no nearer static structure (the
    uninflated map's occupied cells) than the robot is now, where that is within `radius`.
    The correction's QP sees only the obstacles the map does not explain."""
    if static is None:
        return True

    def nearest(xy) -> float:          # inf beyond `radius`
        pts = mg.occupied_points_near(static, xy, radius)
        return float(np.min(np.hypot(pts[:, 0] - xy[0], pts[:, 1] - xy[1]))) if len(pts) else math.inf
    return nearest(target) >= min(nearest(here), radius) - 1e-9


def gap_and_closing(p: Percept, o) -> tuple[float, float | None]:
    """The room (m) between the robot's outline and obstacle `o`, and the speed (m/s) at which
    the two close in on each other (None with `o` at the robot's centre)."""
    gap = float(geo.outline_distance(((o.x, o.y),), p.pose)[0]) - o.radius
    d = math.hypot(o.x - p.x, o.y - p.y)
    if d < 1e-9:
        return gap, None
    return gap, ((p.vx - o.vx) * (o.x - p.x) + (p.vy - o.vy) * (o.y - p.y)) / d


def human_too_close(p: Percept, security_distance: float, lookahead: float = HUMAN_LOOKAHEAD) -> bool:
    """Whether a perceived person is within the security distance of the robot's outline,
    or would be within `lookahead` s at the speed robot and person close in on each other,
    or as the robot turns: a turn in place swings the corners of its outline out by up to
    FOOTPRINT_RADIUS - BASE_WIDTH / 2 (0.24 m on a MiR100) with no closing speed at all."""
    if p.closest_human_distance <= security_distance:
        return True
    turning = abs(p.omega) > TURNING_RATE
    for o in p.obstacles:
        if o.kind != "human":
            continue
        gap, closing = gap_and_closing(p, o)
        if closing is None:
            return True
        if gap - max(0.0, closing) * lookahead <= security_distance:
            return True
        if turning and gap - lookahead * (abs(p.omega) * geo.FOOTPRINT_RADIUS
                                          + math.hypot(p.vx - o.vx, p.vy - o.vy)) <= security_distance:
            # The outline over the look-ahead, the turn and both motions carried on.
            s = lookahead * np.arange(1, TURN_SAMPLES + 1) / TURN_SAMPLES
            for k in s:
                ahead = (p.x + p.vx * k, p.y + p.vy * k, p.theta + p.omega * k)
                person = ((o.x + o.vx * k, o.y + o.vy * k),)
                if float(geo.outline_distance(person, ahead)[0]) - o.radius <= security_distance:
                    return True
    return False


def human_room(p: Percept, lookahead: float) -> float:
    """The least room (m) between the robot's outline and a perceived person, less what the
    speed at which they close in on each other takes of it within `lookahead` s."""
    room = math.inf
    for o in p.obstacles:
        if o.kind == "human":
            gap, closing = gap_and_closing(p, o)
            room = min(room, gap - max(0.0, closing or 0.0) * lookahead)
    return room


def crossing_gap(p: Percept, o, v_me: tuple[float, float]) -> tuple[float, float]:
    """(gap now, smallest gap within CROSS_HORIZON s): my outline against obstacle `o`'s
    cluster, both carried on at their velocities (mine `v_me`).  The cluster is the side of
    the other body the lasers see, the side that would touch."""
    k = np.linspace(0.0, CROSS_HORIZON, CROSS_SAMPLES + 1)
    rel = np.stack([o.x + (o.vx - v_me[0]) * k, o.y + (o.vy - v_me[1]) * k], axis=1)
    gaps = geo.outline_distance(rel, p.pose) - o.radius
    return float(gaps[0]), float(gaps.min())


def crossing_peer(p: Percept, robot: str, v_me: tuple[float, float], only: str | None = None) -> str | None:
    """The moving robot I (`robot`) would run into within CROSS_HORIZON s, both of us carrying
    on, and that goes first (``traffic.priority_wins``): I give way to it.  `only`: that peer alone.

    The negotiation leaves crossings alone (waiting for every crossing within its horizon
    kept the fleet standing), and a protective field looks only where its robot drives:
    one robot driving into another's flank is stopped by neither (paper_factory seed 19 with
    System 1 at 5 Hz, 1441.4 s).  This looks only CROSS_HORIZON ahead, at footprints, so
    robots passing side by side or driving away are no crossing."""
    from troca_drake.mind import traffic
    me = None
    for o in p.obstacles:
        if o.kind != "robot" or math.hypot(o.vx, o.vy) < CROSS_MOVING:
            continue
        if math.hypot(o.x - p.x, o.y - p.y) > CROSS_RANGE:
            continue
        peer = min(p.peers, key=lambda q: math.hypot(q.x - o.x, q.y - o.y), default=None)
        if peer is None or (only is not None and peer.name != only):
            continue
        # The right of way reads only the request's priority key, not the path: no plan needed.
        me = me or my_intent(p, None, robot)
        if traffic.priority_wins(me, peer):
            continue
        now, soonest = crossing_gap(p, o, v_me)
        if soonest < CROSS_GAP and soonest < now - 0.05:
            return peer.name
    return None


def crossing_hold(memory: MultistepMemory, p: Percept, peer: str, errand) -> MultistepMemory:
    """AvoidCollision's plan while it gives way to `peer` at a crossing: stand still."""
    hold = PlanStep("MoveToLocation", (("hold", True), ("label", f"giving way to {peer}")), termination=("never",))
    plan, memory = new_plan(memory, "AvoidCollision", [hold], TRAFFIC_ACTIVATION,
                            f"giving way to {peer} at a crossing", origin=(p.x, p.y))
    return replace(memory, extra=("crossing", errand), note=f"crossing {peer}")


def step_goal(plan: Plan, k: int) -> tuple[float, float, float] | None:
    """The (x, y, theta) of `plan`'s step k if it drives the base somewhere, else None."""
    if not 0 <= k < len(plan.steps) or plan.steps[k].behavior != "MoveToLocation":
        return None
    args = dict(plan.steps[k].params)
    if args.get("hold") or not {"x", "y", "theta"} <= set(args):
        return None
    return (float(args["x"]), float(args["y"]), float(args["theta"]))


def current_step(plan: Plan, progress) -> int:
    """The index of `plan`'s current step, as ActivityTracking's progress records it."""
    record = find_progress(progress or (), plan.plan_id)
    return record.current_step if record is not None else plan.current_step


def move_goal(plan: Plan | None, progress) -> tuple[float, float, float] | None:
    """The (x, y, theta) of `plan`'s current step if it drives the base somewhere, else None."""
    return None if plan is None else step_goal(plan, current_step(plan, progress))


def arm_working(plan: Plan | None, progress) -> bool:
    """Whether `plan`'s current step is the arm's (a Pick or a Place under way)."""
    if plan is None:
        return False
    k = current_step(plan, progress)
    return 0 <= k < len(plan.steps) and plan.steps[k].behavior in ("Pick", "Place")


def turn_sweeps_near_human(p: Percept, goal: tuple[float, float, float], security_distance: float) -> bool:
    """Whether the turn in place the base makes first on its way to `goal` (to face it, or at
    the goal to its yaw: systems.base_driver.plan_move, from where the robot stands) would
    swing the outline within the security distance of a perceived person.  The yaw rate the
    stop looks ahead with sees a turn only once it has begun, and a turn starts slowly:
    troca_2 turned 44 degrees beside a person standing 1.19 m away and its corner reached
    0.98 m before the stop (paper_factory, seed 11, 199-200 s)."""
    from troca_drake.interfaces import MoveToPosition
    from troca_drake.systems.base_driver import plan_move
    swing = geo.FOOTPRINT_RADIUS - geo.BASE_WIDTH / 2 + 0.05   # the most a turn brings the outline nearer
    near = [o for o in p.obstacles if o.kind == "human"
            and float(geo.outline_distance(((o.x, o.y),), p.pose)[0]) - o.radius <= security_distance + swing]
    if not near:
        return False
    move = plan_move(MoveToPosition(0, *goal), p.pose, 0.0)
    turn = move.turn1 if move.distance > 0.0 else move.turn2
    n = math.ceil(abs(turn) / SWEEP_STEP)
    points, radii = [(o.x, o.y) for o in near], np.array([o.radius for o in near])
    return any(float(np.min(geo.outline_distance(points, (p.x, p.y, p.theta + turn * k / n)) - radii))
               <= security_distance for k in range(1, n + 1))


def retreat_from_humans(p: Percept, humans, grid: OccupancyGrid, static=None,
                        security_distance: float = SECURITY_DISTANCE) -> tuple[float, float, float] | None:
    """Where to back off from people who stand and wait, as (x, y, yaw): straight ahead or
    straight back along the robot's heading (up to RETREAT_STEP; backwards at most the base's
    reverse reach), so the base makes no turn, whose swinging corners would come nearer them
    (paper_factory, 1214 s: a sideways retreat's turn took troca_1 from 1.17 to 0.98 m of a
    person).  With no room that way, a turn first, to one of 16 directions, where the turn
    keeps the security distance from them (``turn_sweeps_near_human``): seed 13, 815-1120 s,
    troca_1 and troca_3 each had a shelf behind and the person ahead, 2 m off, and the three
    waited for each other.  The candidate that leaves the most room to them, if it adds some;
    None when none does."""
    from troca_drake.interfaces import MoveToPosition
    from troca_drake.systems.base_driver import REVERSE_MAX, plan_move

    def gap(pose) -> float:
        return min(float(geo.outline_distance(((o.x, o.y),), pose)[0]) - o.radius for o in humans)

    def fits(target, heading, length, yaw) -> bool:
        if not (grid.is_free(grid.cell_of(*target)) and line_of_sight(grid, (p.x, p.y), target)
                and keeps_off_structure(static, p.pose[:2], target)):
            return False
        # Never nearer on the way: driving on past a person beside the robot first closes in.
        c, s = math.cos(heading), math.sin(heading)
        way = np.linspace(0.0, length, int(math.ceil(length / 0.05)) + 1)
        return min(gap((p.x + u * c, p.y + u * s, yaw)) for u in way) >= now - 1e-9
    now = gap(p.pose)
    c, s = math.cos(p.theta), math.sin(p.theta)
    best, best_gap = None, now + RETREAT_GAIN
    for k in (1.0, 0.75, 0.5, 0.25):
        for sign in (-1.0, 1.0):
            # Backwards well short of the base's reverse reach: the driver plans from the true
            # pose, off the SLAM one, and drives a goal beyond its reach forwards, turning 180
            # degrees on the spot there and back (troca_1, paper_factory 465 s; with 5 cm to
            # spare, seed 13 at 704 s was 13 cm off, and the turn back swung a corner to 0.98 m
            # of a person who had come up meanwhile).
            step = min(k * RETREAT_STEP, REVERSE_MAX - REVERSE_SPARE) if sign < 0 else k * RETREAT_STEP
            target = (p.x + sign * step * c, p.y + sign * step * s)
            g = gap((target[0], target[1], p.theta))
            if g > best_gap + 1e-9 and fits(target, p.theta if sign > 0 else p.theta + math.pi, step, p.theta):
                best, best_gap = (target[0], target[1], p.theta), g
    if best is not None:
        return best
    for k in (1.0, 0.75, 0.5):
        for j in range(16):
            a = j * math.pi / 8
            target = (p.x + k * RETREAT_STEP * math.cos(a), p.y + k * RETREAT_STEP * math.sin(a))
            move = plan_move(MoveToPosition(0, target[0], target[1], p.theta), p.pose, 0.0)
            body = p.theta + move.turn1            # the yaw it drives at (and stays at)
            g = gap((target[0], target[1], body))
            if g > best_gap + 1e-9 and not turn_sweeps_near_human(p, (target[0], target[1], body), security_distance) \
                    and fits(target, a, k * RETREAT_STEP, body):
                best, best_gap = (target[0], target[1], body), g
    return best


def avoid_collision_proc(inputs: dict, memory: MultistepMemory, params):
    me = "AvoidCollision"
    params = params if isinstance(params, AvoidParams) else AvoidParams(float(params))
    security_distance = params.security_distance
    p = _percept(inputs)
    danger, human = inputs.get("danger_avoidance_drive"), inputs.get("human_care_drive")
    if p is None:
        return {}, memory
    activation = mean_activation(danger, human)
    mode = memory.extra[0] if memory.extra else ""
    status = _status(inputs, memory)
    decision = None
    if params.robot:
        # The errand being driven (for the intent) is the executive plan unless it is our own.
        mo = inputs.get("executive_plan")
        if isinstance(mo, MemoryObject) and isinstance(mo.value, Plan) and mo.value.requester != me:
            memory = replace(memory, extra=(mode, mo.value))
        decision, memory = negotiate_with_robots(inputs, memory, p, params)
        out_traffic = {"traffic": memory.outgoing}
    else:
        out_traffic = {}
    errand = memory.extra[1] if len(memory.extra) > 1 else None

    def write(plan, act):
        return {**_write(me, plan, act), **out_traffic}
    # Human care (its drive is urgent within the security distance): stop and wait
    # until the closest human is beyond the security limit.
    executing = inputs.get("executive_plan")
    executing = executing.value if isinstance(executing, MemoryObject) and isinstance(executing.value, Plan) else None
    goal = move_goal(executing, inputs.get("plan_progress"))
    # With the arm out in a shelf or on a table, the base stands until it is done: a correction,
    # a side step or a back-off would pull the gripper off its package (seed 7, 110.8 s: troca_3
    # backed off 0.6 m for troca_2 0.6 s into a pick, which then failed 38.6 cm from the package).
    # Only the human-care stop applies, and a standing robot's protective field does the rest.
    arm_out = arm_working(executing, inputs.get("plan_progress"))
    if arm_out:
        decision = None
    lookahead = human_lookahead(params.period, params.plant_step)
    near_human = drive_urgent(human) or human_too_close(p, security_distance, lookahead) \
        or (goal is not None and turn_sweeps_near_human(p, goal, security_distance))
    if mode == "hold" and memory.note == "retreated" and goal is not None \
            and p.time - memory.retreated_at >= RETREAT_HELD:
        # A retreat whose move stands is given up: the plain stop while a person is near, the
        # traffic rules otherwise (seed 7, 1514-1761 s: troca_2's protective field held troca_3's
        # retreat 1.15 m off, and both stood 250 s).
        mode = "hold" if near_human else ""
        memory = replace(memory, plan=None, extra=(mode, errand), note="human" if near_human else "")
    if near_human or (mode == "hold" and status == RUNNING_PLAN):
        # A retreat's move stops too when a person comes nearer while it drives or turns; not for
        # being within the security distance, where the person who waits for it may stand
        # (seed 19, 1134-1800 s: each retreat from a person 0.98 m off was broken off at once).
        if mode != "hold" or memory.plan is None or (
                near_human and memory.note == "retreated" and goal is not None
                and (human_room(p, lookahead) < memory.retreat_gap - RETREAT_SLACK
                     or turn_sweeps_near_human(p, goal, security_distance))):
            step = PlanStep("MoveToLocation", (("hold", True), ("label", "waiting for a human")),
                            termination=("all", ("move_succeeded", "?"),
                                         ("human_clear", security_distance + CLEAR_MARGIN)))
            plan, memory = new_plan(memory, me, [step], 1.0, "waiting for a human to pass", origin=(p.x, p.y))
            # A retreat broken off is the same stop: its clock runs on, or no operator would ever
            # be asked (seed 13: a retreat every 15-50 s restarted it for 1200 s).
            since = memory.hold_since if mode == "hold" and memory.hold_since >= 0.0 else p.time
            memory = replace(memory, extra=("hold", errand), note="human", hold_since=since)
        humans = [o for o in p.obstacles if o.kind == "human"]
        still = all(math.hypot(o.vx, o.vy) < STILL_SPEED for o in humans)
        if humans and still and memory.note in ("human", "retreated") and params.grid is not None \
                and not arm_out and p.time - max(memory.hold_since, memory.retreated_at) >= RETREAT_AFTER:
            # People give way to robots: one who stands and waits for us is waiting for us to
            # move.  Back off, away from them, and wait there; again while they still wait (a
            # person cornered north of cell_a stood 1.14 m from troca_1 for 800 s, each waiting
            # for the other, after one retreat).
            memory = replace(memory, retreated_at=p.time, retreat_gap=human_room(p, lookahead))
            target = retreat_from_humans(p, humans, params.grid, params.static, security_distance)
            if target is not None:
                hold = PlanStep("MoveToLocation", (("hold", True), ("label", "waiting for a human")),
                                termination=("human_clear", security_distance + CLEAR_MARGIN))
                plan, memory = new_plan(memory, me, [move_step(*target, "making way"), hold],
                                        1.0, "making way for a human", origin=(p.x, p.y))
                memory = replace(memory, extra=("hold", errand), note="retreated")
        if params.robot and p.time - memory.hold_since >= ASK_AFTER and p.time - memory.asked_at >= ASK_AFTER:
            # A person keeps blocking the passage: ask an operator to clear it (the robot keeps waiting).
            rid = min((g.request_id for g in p.grants), default=0)
            fields = (("request_id", rid), ("situation", "passage_blocked"),
                      ("question", f"{params.robot} has been waiting {p.time - memory.hold_since:.0f} s for a person "
                                   f"at ({p.x:.1f}, {p.y:.1f}) to clear the way. Ask them to step aside?"),
                      ("options", ("wait", "ask_person")))
            serial = memory.outgoing[-1][0] if memory.outgoing else 0
            memory = replace(memory, asked_at=p.time,
                             outgoing=Window((memory.outgoing + ((serial + 1, "help_request", GM, fields),))[-16:]))
            out_traffic = {"traffic": memory.outgoing}
        return write(memory.plan, 1.0), memory
    # Danger: a small correction of the pose keeping clearance from the obstacle points.  A
    # straight back-off the negotiation decided comes first: it keeps the heading (no turn to
    # sweep into the robot this near) and ends clear of it, and its peer counts on it.
    backing = decision is not None and decision.action == "step_aside" and decision.straight \
        and decision.conflict != "crossing"
    if mode == "correct" and status == RUNNING_PLAN and not backing:
        origin = memory.plan.origin if memory.plan is not None else ()
        if not (origin and p.time - memory.correct_since >= CORRECTION_HELD
                and math.hypot(p.x - origin[0], p.y - origin[1]) < HELD_SPOT):
            return write(memory.plan, 1.0), memory
        # Held where it stood (its protective field stops the correction's turn, the other body
        # this near): given up, and not tried again from here, or it holds the robot for good
        # and the traffic rules below never act (seed 23, 960-1030 s: troca_3 "keeping clear"
        # of troca_1 1.15 m off, 30 s a correction, its "making room" never driven).
        memory = replace(memory, plan=None, extra=("", errand), note="", held_at=origin)
        mode = ""
    held_here = bool(memory.held_at) and math.hypot(p.x - memory.held_at[0], p.y - memory.held_at[1]) < HELD_SPOT
    if drive_urgent(danger) and not held_here and not backing and not arm_out:
        target = mg.clearance_correction(obstacle_points(p), p.pose[:2], CLEARANCE)
        if target is not None and not keeps_off_structure(params.static, p.pose[:2], target):
            target = None      # the correction would push the robot into a shelf or a wall: hold on instead
        if target is not None:
            step = move_step(target[0], target[1], p.theta, "clearance")
            plan, memory = new_plan(memory, me, [step], 1.0, "keeping clear of an obstacle", origin=(p.x, p.y))
            return write(plan, 1.0), replace(memory, extra=("correct", errand), note="obstacle",
                                             correct_since=p.time, held_at=())
    # A robot about to run into my flank or I into its: the one without the right of way
    # stops until the other has gone by (crossing_peer), at most CROSS_MAX_HOLD s.
    if params.robot and not backing and not arm_out:
        held = memory.crossing
        if held:
            # Judged at the speed I stopped from: stopped, I would run into nobody.
            if crossing_peer(p, params.robot, (held[2], held[3]), only=held[0]) is None:
                memory, held = replace(memory, crossing=()), ()
            elif p.time - held[1] < CROSS_MAX_HOLD:
                if memory.note != f"crossing {held[0]}" or memory.plan is None:
                    memory = crossing_hold(memory, p, held[0], errand)
                return write(memory.plan, TRAFFIC_ACTIVATION), memory
        if not held:
            peer = crossing_peer(p, params.robot, (p.vx, p.vy))
            if peer is not None:
                memory = replace(crossing_hold(memory, p, peer, errand), crossing=(peer, p.time, p.vx, p.vy))
                return write(memory.plan, TRAFFIC_ACTIVATION), memory
    # Other robots: wait, or step aside, as the negotiation decided (below the safety stops).
    # Crossing paths are left to the guard above, the protective fields and the danger
    # correction: waiting for every crossing within the horizon kept the fleet standing
    # (paper_factory, 600 s).
    if decision is not None and decision.action == "detour":
        # Round a robot that stands on the way, to the errand's next waypoint (the errand goes on from there).
        key = ("traffic", decision.action, decision.peer, decision.target)
        if memory.note != repr(key) or memory.plan is None:
            tx, ty, tt = decision.target
            points = list(decision.via) + [(tx, ty)]
            steps, here = [], (p.x, p.y)
            for x, y in points[:-1]:
                steps.append(move_step(x, y, math.atan2(y - here[1], x - here[0]), decision.note))
                here = (x, y)
            steps.append(move_step(tx, ty, tt, decision.note))
            plan, memory = new_plan(memory, me, steps, TRAFFIC_ACTIVATION, decision.note, origin=(p.x, p.y))
            memory = replace(memory, extra=("traffic", errand), note=repr(key))
        return write(memory.plan, TRAFFIC_ACTIVATION), memory
    if decision is not None and decision.action in ("wait", "step_aside") and decision.conflict != "crossing":
        key = ("traffic", decision.action, decision.peer, decision.target)
        if memory.note != repr(key) or memory.plan is None:
            hold = PlanStep("MoveToLocation", (("hold", True), ("label", f"giving way to {decision.peer}")),
                            termination=("never",))
            steps = [hold]
            if decision.action == "step_aside" and decision.target is not None and decision.straight:
                # Backing off (or pulling ahead): straight through the points, the heading kept (no turn).
                tx, ty, tt = decision.target
                label = "backing off" if decision.reverse else "pulling ahead"
                steps = [move_step(x, y, tt, label) for x, y in decision.via]
                steps += [move_step(tx, ty, tt, label), hold]
            elif decision.action == "step_aside" and decision.target is not None:
                tx, ty, tt = decision.target
                steps = [move_step(x, y, math.atan2(y - p.y, x - p.x), "stepping aside") for x, y in decision.via]
                steps += [move_step(tx, ty, tt, "stepping aside"), hold]
                if params.grid is not None:
                    # A routed side step (backing out of a station first): the direct moves are blind.
                    routed = route_steps(params.grid, p.pose, (tx, ty, tt), "stepping aside", snap=True)
                    if routed is not None:
                        steps = routed + [hold]
            plan, memory = new_plan(memory, me, steps, TRAFFIC_ACTIVATION,
                                    f"{decision.action.replace('_', ' ')} for {decision.peer}", origin=(p.x, p.y))
            memory = replace(memory, extra=("traffic", errand), note=repr(key))
        return write(memory.plan, TRAFFIC_ACTIVATION), memory
    return write(None, activation), replace(memory, plan=None, extra=("", errand), note="", hold_since=-1.0,
                                            retreated_at=-1.0, held_at=memory.held_at if held_here else ())


class AvoidCollisionCodelet(Codelet):
    """Paper 4.1.6: one-step corrections that subsume the other plans near obstacles and humans."""

    inputs = {"percept": MemoryObject, "danger_avoidance_drive": MemoryObject,
              "human_care_drive": MemoryObject, "plan_progress": tuple, "global_input": MemoryObject,
              "executive_plan": MemoryObject}
    outputs = {"plan": None, "plan_request": None, "traffic": Window()}
    memory = MultistepMemory(extra=("",))
    params = AvoidParams(SECURITY_DISTANCE)
    period = SYSTEM1_PERIOD
    activation = staticmethod(drives_activation("danger_avoidance_drive", "human_care_drive"))
    proc = staticmethod(avoid_collision_proc)


# ---- ProvideTransportation -------------------------------------------------------------------


def reachable_locations(fmap: FactoryMap) -> frozenset:
    """Locations the UR5 can pick at from their approach pose (checked once with the arm's IK)."""
    from troca_drake.systems.baseline import arm_reaches
    return frozenset(name for name, loc in fmap.locations.items() if arm_reaches(loc))


def pick_steps(grant, slot: int, location, retry: bool = False) -> list[PlanStep]:
    """Pick the granted package into `slot` at `location` (the robot at its approach), then say so.
    A retry picks at the map's grasp point whatever the camera saw."""
    return [PlanStep("Pick", (("tag", grant.tag), ("slot", slot), ("location", location.name), ("retry", retry)),
                     precondition=("slot_empty", slot), termination=("arm_succeeded", "?")),
            PlanStep("Communication", (("kind", "picked"), ("request_id", grant.request_id), ("tag", grant.tag)),
                     termination=("message_sent", "?"))]


def place_steps(grant, slot: int, location) -> list[PlanStep]:
    """Place the package in `slot` at `location`, then report the delivery."""
    return [PlanStep("Place", (("tag", grant.tag), ("slot", slot), ("location", location.name)),
                     precondition=("slot_holds", slot, grant.tag), termination=("arm_succeeded", "?")),
            PlanStep("Communication", (("kind", "delivered"), ("request_id", grant.request_id),
                                       ("location", location.name)), termination=("message_sent", "?"))]


def transport_steps(grid: OccupancyGrid, p: Percept, fmap: FactoryMap, grant, slot: int,
                    carrying: bool, retry: bool = False) -> list[PlanStep] | None:
    pickup, dest = fmap.locations.get(grant.pickup), fmap.locations.get(grant.destination)
    if dest is None or (pickup is None and not carrying):
        return None
    steps: list[PlanStep] = []
    here = p.pose
    if not carrying:
        to_pickup = route_steps(grid, here, pickup.approach, f"pickup {pickup.name}")
        if to_pickup is None:
            return None
        steps += to_pickup + pick_steps(grant, slot, pickup, retry)
        here = pickup.approach
    to_dest = route_steps(grid, here, dest.approach, f"deliver {dest.name}")
    if to_dest is None:
        return None
    return steps + to_dest + place_steps(grant, slot, dest)


def failure_step(request_id: int, reason: str) -> PlanStep:
    return PlanStep("Communication", (("kind", "failed"), ("request_id", request_id), ("reason", reason[:200])),
                    termination=("message_sent", "?"))


def claim_step(request_id: int) -> PlanStep:
    return PlanStep("Communication", (("kind", "claim"), ("request_id", request_id)),
                    termination=("claim_granted", request_id))


def _given_back(memory: MultistepMemory, plan: Plan, request_id: int, t: float) -> MultistepMemory:
    """The memory of a request being given back to the GM by `plan`: not claimed again for
    CLAIM_AVOID s, its move and pick failures forgotten."""
    return replace(memory, plan=plan, extra=("fail", request_id), retries=0, misses=0,
                   avoid=memory.avoid + ((request_id, t + CLAIM_AVOID),))


def provide_transportation_proc(inputs: dict, memory: MultistepMemory, params):
    fmap, grid, reach = params
    me = "ProvideTransportation"
    p = _percept(inputs)
    drive = inputs.get("transportation_drive")
    if p is None:
        return {}, memory
    t = p.time
    activation = mean_activation(drive)
    avoid = tuple(a for a in memory.avoid if a[1] > t)
    memory = replace(memory, avoid=avoid)
    memory = drop_outdated(inputs, memory, grid)
    status = _status(inputs, memory)
    kind = memory.extra[0] if memory.extra else ""
    grant = next((g for g in p.grants if g.request_id == (memory.extra[1] if len(memory.extra) > 1 else -1)),
                 None) or (p.grants[0] if p.grants else None)

    if status == RUNNING_PLAN and memory.plan is not None:
        # A claim already made, a request being served or given up: the GM's open count no
        # longer includes it, so the drive alone would drop the errand half-way.
        act = max(activation, COMMITTED_ACTIVATION)
        return _write(me, memory.plan, act), memory
    if status == DONE and kind == "ask" and grant is not None:
        # A person answered: try once more, or give the request back.
        choice = next((a[2] for a in reversed(p.help_answers) if a[0] == grant.request_id), "skip")
        if choice == "retry":
            memory = replace(memory, retries=0, misses=0, plan=None, extra=("", grant.request_id))
            kind, status = "", ""
        else:
            plan, memory = new_plan(memory, me, [failure_step(grant.request_id, "pick failed twice; operator: skip")],
                                    COMMITTED_ACTIVATION, f"give up request {grant.request_id}", origin=(p.x, p.y))
            memory = _given_back(memory, plan, grant.request_id, t)
            return _write(me, memory.plan, COMMITTED_ACTIVATION), memory
    if status == FAILED_PLAN and kind == "serve" and grant is not None:
        why = _reason(inputs, memory)
        # Picks and moves fail for different reasons, and are counted apart: a move blocked on
        # the way had made the first pick a retry, at a side sighting's pose 11 cm off, whose
        # miss then reported the package missing (seed 23, 138 s; it stood on its slot).
        pick = "pick" in why
        tries, limit = (memory.misses, MAX_PICK_RETRIES) if pick else (memory.retries, MAX_MOVE_RETRIES)
        if "no package" in why and memory.misses >= 1:
            # The package is not where the GM says: tell it (an inventory report of the
            # pickup, checked and empty), ask a person, and give the request back.
            pickup = fmap.locations.get(grant.pickup)
            steps = [PlanStep("Communication", (("kind", "inventory_report"), ("checked", (grant.pickup,)),
                                                ("seen", ())), termination=("message_sent", "?")),
                     PlanStep("Communication", (("kind", "help_request"), ("request_id", grant.request_id),
                                                ("situation", "package_missing"),
                                                ("question", f"{me}: package {grant.tag} is not at {grant.pickup}. "
                                                             f"Wait for it or cancel?"),
                                                ("options", ("wait", "cancel"))), termination=("message_sent", "?")),
                     failure_step(grant.request_id, f"package {grant.tag} missing at {grant.pickup}")]
            if pickup is None:
                steps = steps[1:]
            plan, memory = new_plan(memory, me, steps, COMMITTED_ACTIVATION, f"report {grant.tag} missing",
                                    origin=(p.x, p.y))
            memory = _given_back(memory, plan, grant.request_id, t)
            return _write(me, memory.plan, COMMITTED_ACTIVATION), memory
        if pick and tries >= limit and not memory.extra[2:]:
            # Paper: communication with human operators to solve problems.
            step = PlanStep("Communication", (("kind", "help_request"), ("request_id", grant.request_id),
                                              ("situation", "pick_failed"),
                                              ("question", f"{me}: the pick of package {grant.tag} at "
                                                           f"{grant.pickup} failed twice ({why[:80]}). Retry?"),
                                              ("options", ("retry", "skip"))),
                            termination=("help_answered", grant.request_id, "pick_failed"))
            plan, memory = new_plan(memory, me, [step], COMMITTED_ACTIVATION, f"ask for help with {grant.tag}",
                                    origin=(p.x, p.y))
            memory = replace(memory, plan=plan, extra=("ask", grant.request_id, "asked"))
            return _write(me, memory.plan, COMMITTED_ACTIVATION), memory
        if tries >= limit:
            plan, memory = new_plan(memory, me, [failure_step(grant.request_id, why)], COMMITTED_ACTIVATION,
                                    f"give up request {grant.request_id}", origin=(p.x, p.y))
            memory = _given_back(memory, plan, grant.request_id, t)
            return _write(me, memory.plan, COMMITTED_ACTIVATION), memory
        memory = replace(memory, retries=memory.retries + (not pick), misses=memory.misses + pick, plan=None)
    elif status in (DONE, FAILED_PLAN):
        if kind == "claim" and status == FAILED_PLAN:
            memory = replace(memory, avoid=memory.avoid + ((memory.extra[1], t + CLAIM_AVOID),))
        if kind == "serve" and status == DONE:
            memory = replace(memory, avoid=memory.avoid + ((memory.extra[1], t + CLAIM_AVOID),))
        serving = kind == "serve"
        memory = replace(memory, plan=None, extra=("",), retries=memory.retries if serving else 0,
                         misses=memory.misses if serving else 0)

    # A granted request: serve it (the package may already be on board).
    if grant is not None and not any(a[0] == grant.request_id for a in memory.avoid):
        act = max(activation, COMMITTED_ACTIVATION)
        requests = tuple(sorted(g.request_id for g in p.grants))
        plan, memory = ask_system2(inputs, memory, me, "transport", (("requests", requests),), act, t)
        if plan is WAITING:
            hold, memory = hold_while_planning(memory, me, act, p)
            return _write(me, hold, act, memory.request), memory
        carrying = grant.tag in p.cargo
        slot = p.cargo.index(grant.tag) if carrying else (p.free_slots()[0] if p.free_slots() else -1)
        if plan is None:
            if slot < 0:
                return _write(me, None, activation), memory
            steps = transport_steps(grid, p, fmap, grant, slot, carrying, retry=memory.misses > 0)
            if steps is None:
                plan, memory = new_plan(memory, me, [failure_step(grant.request_id, "no route")],
                                        COMMITTED_ACTIVATION, f"give up request {grant.request_id}", origin=(p.x, p.y))
                memory = replace(memory, plan=plan, extra=("fail", grant.request_id))
                return _write(me, memory.plan, COMMITTED_ACTIVATION), memory
            plan, memory = new_plan(memory, me, steps, activation,
                                    f"deliver {grant.tag} from {grant.pickup} to {grant.destination}",
                                    origin=(p.x, p.y))
        else:
            if memory.misses > 0:      # System 2 knows nothing of the miss: the retry flag is ours
                plan = replace(plan, steps=tuple(
                    replace(s, params=tuple((k, True if k == "retry" else v) for k, v in s.params))
                    if s.behavior == "Pick" else s for s in plan.steps))
            memory = replace(memory, plan=plan)
        memory = replace(memory, extra=("serve", grant.request_id))
        return _write(me, memory.plan, act), memory

    # Otherwise claim the cheapest open request the arm can serve.
    since = {r: until - CLAIM_AVOID for r, until in memory.avoid}
    if p.grants and all(t - since.get(g.request_id, -math.inf) <= GM_CLOSE_WAIT for g in p.grants):
        # Served or given up, and the GM has yet to close it: wait here for the next claim
        # (the GM answers within a second; a grant it never closes is left to the old rule).
        done = min(g.request_id for g in p.grants)
        hold, memory = holding(memory, me, activation, p, ("gm", done), f"waiting for the GM to close {done}")
        return _write(me, hold, activation), memory
    if not p.free_slots() or p.grants:
        return _write(me, None, activation), memory
    best = None
    for r in p.open_requests:
        if any(a[0] == r.request_id for a in memory.avoid) or r.pickup not in reach or r.destination not in reach:
            continue
        pick, dest = fmap.locations[r.pickup], fmap.locations[r.destination]
        cost = math.hypot(pick.approach[0] - p.x, pick.approach[1] - p.y) + \
            math.hypot(dest.approach[0] - pick.approach[0], dest.approach[1] - pick.approach[1])
        key = (r.created_at, cost, r.request_id)    # the older request first
        if best is None or key < best[0]:
            best = (key, r)
    if best is None:
        return _write(me, None, activation), memory
    r = best[1]
    plan, memory = new_plan(memory, me, [claim_step(r.request_id)], activation, f"claim request {r.request_id}",
                            origin=(p.x, p.y))
    memory = replace(memory, extra=("claim", r.request_id))
    return _write(me, plan, activation), memory


class ProvideTransportationCodelet(Codelet):
    """Paper 4.1.6: claim a request, go to the pick spot, pick, go to the destination, place."""

    inputs = {"percept": MemoryObject, "transportation_drive": MemoryObject, "plan_progress": tuple,
              "global_input": MemoryObject}
    outputs = {"plan": None, "plan_request": None}
    memory = MultistepMemory(extra=("",))
    period = SYSTEM1_PERIOD
    activation = staticmethod(drives_activation("transportation_drive"))
    proc = staticmethod(provide_transportation_proc)

    def __init__(self, robot: str, fmap: FactoryMap, grid: OccupancyGrid, **kwargs):
        super().__init__(robot, params=(fmap, grid, reachable_locations(fmap)), **kwargs)


# ---- Exploration ----------------------------------------------------------------------------------


def shelf_passes(fmap: FactoryMap) -> tuple[tuple[str, tuple, tuple], ...]:
    """(shelf, start pose, end pose) of a drive along each shelf face, for inventory."""
    shelves: dict[str, list] = {}
    for loc in fmap.locations.values():
        if loc.kind == "shelf_slot":
            shelves.setdefault(loc.name.split(".")[0], []).append(loc)
    passes = []
    for name in sorted(shelves):
        locs = shelves[name]
        yaw = locs[0].grasp[3]          # points out of the shelf face, toward a serving robot
        xs = [(l.grasp[0], l.grasp[1]) for l in locs]
        nx, ny = math.cos(yaw), math.sin(yaw)
        tx, ty = -ny, nx                # along the face
        along = [x * tx + y * ty for x, y in xs]
        cx = sum(x for x, _ in xs) / len(xs) + nx * INSPECTION_STANDOFF
        cy = sum(y for _, y in xs) / len(xs) + ny * INSPECTION_STANDOFF
        half = (max(along) - min(along)) / 2 + 0.5
        heading = math.atan2(ty, tx)
        start = (cx - tx * half, cy - ty * half, heading)
        end = (cx + tx * half, cy + ty * half, heading)
        passes.append((name, start, end))
    return tuple(passes)


def exploration_proc(inputs: dict, memory: MultistepMemory, params):
    fmap, grid, passes = params
    me = "Exploration"
    p = _percept(inputs)
    curiosity, consistency = inputs.get("curiosity_drive"), inputs.get("consistency_drive")
    if p is None:
        return {}, memory
    t = p.time
    activation = mean_activation(curiosity, consistency)
    memory = drop_outdated(inputs, memory, grid)
    status = _status(inputs, memory)
    last_pass = dict(memory.extra) if memory.extra else {}
    if status == RUNNING_PLAN and memory.plan is not None:
        return _write(me, memory.plan, activation), memory
    if status == FAILED_PLAN:
        memory = replace(memory, avoid=(memory.avoid + ((memory.note, t + 120.0),))[-16:])
    if status == DONE and memory.note.startswith("pass "):
        last_pass[memory.note[5:]] = t
    memory = replace(memory, plan=None, extra=tuple(sorted(last_pass.items())))
    if activation <= 0.0:
        return _write(me, None, activation), memory
    avoided = {a[0] for a in memory.avoid if a[1] > t}
    # Unseen floor first, then whichever shelf pass or region was visited longest ago.
    # Ages in whole minutes, so a request to System 2 does not change every cycle.
    targets = []
    if p.unknown_fraction > 0.05:
        targets += [(f"frontier {f[0]:.1f},{f[1]:.1f}", f, None, 1.0, 0.0) for f in p.frontiers]
    for name, start, end in passes:
        targets.append((f"pass {name}", start, end, 0.0, min(t - last_pass.get(name, 0.0), t)))
    if p.stale_region is not None:
        targets.append((f"region {p.stale_region[0]:.1f},{p.stale_region[1]:.1f}", p.stale_region, None, 0.0,
                        p.oldest_visit_age))
    targets = [(note, goal, end, unknown, 60.0 * math.floor(age / 60.0)) for note, goal, end, unknown, age in targets]
    targets.sort(key=lambda c: (-c[3], -c[4]))     # stable: frontiers stay nearest first
    candidates = tuple((note, round(goal[0], 2), round(goal[1], 2), unknown, age, end)
                       for note, goal, end, unknown, age in targets if note not in avoided)
    if candidates:
        plan, memory = ask_system2(inputs, memory, me, "explore", (("targets", candidates),), activation, t)
        if plan is WAITING:
            return _write(me, None, activation, memory.request), memory
        if plan is not None:
            label = plan.steps[0].param("label", "") if plan.steps else ""
            return _write(me, plan, activation), replace(memory, plan=plan, note=label)
    for note, goal, end, _, _ in targets:
        if note in avoided:
            continue
        if end is None:
            heading = math.atan2(goal[1] - p.y, goal[0] - p.x)
            steps = route_steps(grid, p.pose, (goal[0], goal[1], heading), note, snap=True)
        else:
            steps = route_steps(grid, p.pose, goal, note, snap=True)
            end = free_goal(grid, end)
            if steps is not None and end is not None:
                steps.append(move_step(end[0], end[1], end[2], note))
        if steps is None:
            memory = replace(memory, avoid=(memory.avoid + ((note, t + 120.0),))[-16:])
            continue
        plan, memory = new_plan(memory, me, steps, activation, f"explore: {note}", origin=(p.x, p.y))
        return _write(me, plan, activation), replace(memory, note=note)
    return _write(me, None, activation), memory


class ExplorationCodelet(Codelet):
    """Paper 4.1.6: unknown regions first, then shelf passes for inventory and the stalest regions."""

    inputs = {"percept": MemoryObject, "curiosity_drive": MemoryObject, "consistency_drive": MemoryObject,
              "plan_progress": tuple, "global_input": MemoryObject}
    outputs = {"plan": None, "plan_request": None}
    memory = MultistepMemory()
    period = SYSTEM1_PERIOD
    activation = staticmethod(drives_activation("curiosity_drive", "consistency_drive"))
    proc = staticmethod(exploration_proc)

    def __init__(self, robot: str, fmap: FactoryMap, grid: OccupancyGrid, **kwargs):
        super().__init__(robot, params=(fmap, grid, shelf_passes(fmap)), **kwargs)


MULTISTEP_CODELETS = (AvoidCollisionCodelet, GoToEnergySpotCodelet, ProvideTransportationCodelet,
                      ExplorationCodelet)
