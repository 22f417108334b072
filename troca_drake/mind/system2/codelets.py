"""System 2's codelets (paper 4.2, Figs. 14-18), each a discrete-update LeafSystem at 1 Hz.

=====================  ===========================  ==================================================
codelet                inputs                       output
=====================  ===========================  ==================================================
PlanRequestAttention   plan_request (the PlanRequest  goal (Goal Memory: the strongest open request)
                       container's winner)
SaliencyAttention      percept                      current_perception (CurrentPerception)
MapUpdater             percept                      visuo_spatial (VisuoSpatialMemory: objects, route grid)
Planning               goal, current_perception,    plan (Plans memory: a Plan for the goal's requester)
                       visuo_spatial
Consciousness          plan                         broadcast (the Global Workspace: the plan, once)
=====================  ===========================  ==================================================

Planning puts the goal, the perception and the map on Soar's input-link
(``planning.soar_plan``: a fresh init-soar and a fixed srand per request, so
a plan is a function of its inputs), reads Soar's ordered actions, and expands
each move with A* on the Visuo-Spatial Memory's grid (``multistep.route_steps``)
into the PlanSteps System 1's action codelets execute.  Consciousness
broadcasts the plan to every multistep codelet's global input; only the
requester takes it (``multistep._global_plan`` matches the requester).

The Soar kernel is a resource of the Planning system, outside Drake's state:
the plan is a pure function of the three inputs, so rewinding a context or
running a second one gives the same plans.
"""

from __future__ import annotations

import math

import numpy as np

from troca_drake import robot_geometry as geo
from troca_drake.interfaces import value_type, replace
from troca_drake.mind.codelet import Codelet
from troca_drake.mind.memories import (CurrentPerception, Goal, Percept, Plan, PlanRequest, PlanStep,
                                       VisuoSpatialMemory)
from troca_drake.mind.memory import MemoryObject
from troca_drake.mind.multistep import (CHARGED_LEVEL, CODELET_INDEX, free_goal, move_step, number_plan,
                                        pick_steps, place_steps, route_steps)
from troca_drake.mind.perception import FactoryMap
from troca_drake.navigation import OccupancyGrid

SYSTEM2_PERIOD = 1.0          # s, DESIGN.md: System 2 at 1 Hz
OBSTACLE_MEMORY = 30.0        # s, a static object seen this recently stays on the Visuo-Spatial map
ROUTE_CLEARANCE = geo.FOOTPRINT_RADIUS + 0.15   # m, obstacle disks are inflated this much
# Energy model for the plan check: idle power at nominal speed plus driving, per metre (state of charge).
NOMINAL_SPEED = 0.8           # m/s, a route's average with turns and stops
RESERVE = 0.05                # state of charge that must remain on reaching a charger
DRIVE_POWER_W = 20.0          # W, rolling resistance of the loaded MiR100 at the nominal speed (battery.py)


def value(inputs: dict, key: str):
    mo = inputs.get(key)
    return mo.value if isinstance(mo, MemoryObject) else None


# ---- PlanRequestAttention (Fig. 16) --------------------------------------------------------


def plan_request_attention_proc(inputs: dict, memory, params):
    mo = inputs.get("plan_request")
    request = mo.value if isinstance(mo, MemoryObject) else None
    if not isinstance(request, PlanRequest):
        return {"goal": None}, memory
    goal = Goal(request.requester, request.goal, request.params, request.activation, request.serial)
    return {"goal": MemoryObject("Goal", goal, request.activation)}, memory


class PlanRequestAttentionCodelet(Codelet):
    """Paper 4.2, Fig. 16: the strongest PlanRequest becomes the goal in the Goal Memory."""

    inputs = {"plan_request": MemoryObject}
    outputs = {"goal": None}
    period = SYSTEM2_PERIOD
    proc = staticmethod(plan_request_attention_proc)


# ---- SaliencyAttention (Fig. 15) -----------------------------------------------------------


def saliency_attention_proc(inputs: dict, memory, params):
    p = value(inputs, "percept")
    if not isinstance(p, Percept):
        return {}, memory
    cp = CurrentPerception(p.time, p.x, p.y, p.theta, p.battery, p.cargo, p.free_slots(), p.grants,
                           p.frontiers, p.stale_region, p.oldest_visit_age, p.unknown_fraction)
    return {"current_perception": MemoryObject("CurrentPerception", cp, 1.0)}, memory


class SaliencyAttentionCodelet(Codelet):
    """Paper 4.2, Fig. 15: selects from the Percept what the Planning codelet needs."""

    inputs = {"percept": MemoryObject}
    outputs = {"current_perception": None}
    period = SYSTEM2_PERIOD
    proc = staticmethod(saliency_attention_proc)


# ---- MapUpdater (Fig. 17) ----------------------------------------------------------------------


@value_type
class MapUpdaterMemory:
    objects: tuple = ()           # (kind, name, x, y)
    static: tuple = ()            # (x, y, radius, last seen) of static obstacles
    version: int = 0


def map_updater_proc(inputs: dict, memory: MapUpdaterMemory, params):
    route_grid, static_grid = params
    p = value(inputs, "percept")
    if not isinstance(p, Percept):
        return {}, memory
    t = p.time
    objects = tuple(sorted((tag.kind, tag.name or str(tag.id), round(tag.x, 2), round(tag.y, 2))
                           for tag in p.known_tags))
    static = [s for s in memory.static if t - s[3] <= OBSTACLE_MEMORY]
    for o in p.obstacles:
        if o.kind == "object" and math.hypot(o.vx, o.vy) < 0.05 and o.radius <= 1.0:
            near = [s for s in static if math.hypot(s[0] - o.x, s[1] - o.y) < 0.3]
            static = [s for s in static if s not in near] + [(round(o.x, 1), round(o.y, 1), round(o.radius, 2), t)]
    static.sort()
    shape_changed = [s[:3] for s in static] != [s[:3] for s in memory.static]
    if objects == memory.objects and not shape_changed:
        memory = replace(memory, static=tuple(static))
        return {}, memory
    version = memory.version + 1
    grid = route_grid
    if static:
        extra = disks_on_grid(route_grid, [(x, y, r + ROUTE_CLEARANCE) for x, y, r, _ in static])
        grid = OccupancyGrid(route_grid.origin_xy, route_grid.resolution, route_grid.occupied | extra)
    memory = MapUpdaterMemory(objects, tuple(static), version)
    return {"visuo_spatial": MemoryObject("VisuoSpatialMemory", VisuoSpatialMemory(objects, grid, version), 1.0)}, \
        memory


def disks_on_grid(grid: OccupancyGrid, disks) -> np.ndarray:
    """Bool cells of `grid`'s layout whose centres lie inside any (x, y, radius) disk."""
    rows, cols = grid.shape
    out = np.zeros((rows, cols), dtype=bool)
    ox, oy = grid.origin_xy
    res = grid.resolution
    for x, y, r in disks:
        r0, r1 = max(0, int((y - r - oy) / res)), min(rows, int((y + r - oy) / res) + 2)
        c0, c1 = max(0, int((x - r - ox) / res)), min(cols, int((x + r - ox) / res) + 2)
        if r0 >= r1 or c0 >= c1:
            continue
        cy = oy + (np.arange(r0, r1) + 0.5) * res
        cx = ox + (np.arange(c0, c1) + 0.5) * res
        out[r0:r1, c0:c1] |= (cx[None, :] - x) ** 2 + (cy[:, None] - y) ** 2 <= r * r
    return out


class MapUpdaterCodelet(Codelet):
    """Paper 4.2, Fig. 17: the Visuo-Spatial Memory, known objects and the route occupancy map."""

    inputs = {"percept": MemoryObject}
    outputs = {"visuo_spatial": None}
    memory = MapUpdaterMemory()
    period = SYSTEM2_PERIOD
    proc = staticmethod(map_updater_proc)

    def __init__(self, robot: str, route_grid: OccupancyGrid, static_grid: OccupancyGrid, **kwargs):
        super().__init__(robot, params=(route_grid, static_grid), **kwargs)


# ---- Planning (Fig. 17) --------------------------------------------------------------------------


def energy_per_metre(idle_power_w: float, drive_power_w: float, capacity_wh: float) -> float:
    """State of charge used per metre at the nominal speed (idle plus driving power)."""
    return (idle_power_w + drive_power_w) / NOMINAL_SPEED / (capacity_wh * 3600.0)


@value_type
class PlanningMemory:
    answered: tuple = ()          # ((requester, serial), ...) already planned
    serial: int = 0
    latencies: tuple = ()         # Soar decision cycles of the recent plans (for metrics)


def expand(soar_plan, cp: CurrentPerception, fmap: FactoryMap, grid: OccupancyGrid,
           ends: dict | None = None) -> list[PlanStep] | None:
    """Soar's ordered actions as System 1 PlanSteps: an A* route before each, then its action.
    `ends` gives the far end of a visit that is a pass along a shelf."""
    ends = ends or {}
    from troca_drake.mind.memories import Grant
    here = (cp.x, cp.y, cp.theta)
    grants = {g.request_id: g for g in cp.grants}
    steps: list[PlanStep] = []
    for s in soar_plan.steps:
        if s.action == "charge":
            dock = next((d for name, _, d in fmap.chargers if name == s.place.name), None)
            if dock is None:
                return None
            leg = route_steps(grid, here, dock, f"charger {s.place.name}", ("battery_at_least", CHARGED_LEVEL))
            target = dock
        elif s.action in ("pick", "place"):
            loc = fmap.locations.get(s.place.name)
            grant = grants.get(s.request_id) or Grant(s.request_id, s.tag, "", s.place.name)
            if loc is None:
                return None
            leg = route_steps(grid, here, loc.approach, f"{'pickup' if s.action == 'pick' else 'deliver'} {loc.name}")
            if leg is not None:
                leg = leg + (pick_steps(grant, s.slot, loc) if s.action == "pick" else place_steps(grant, s.slot, loc))
            target = loc.approach
        elif s.action == "visit":
            heading = math.atan2(s.place.y - here[1], s.place.x - here[0])
            target = (s.place.x, s.place.y, heading)
            leg = route_steps(grid, here, target, s.place.name, snap=True)
            if leg:
                last = leg[-1]
                target = (last.param("x"), last.param("y"), last.param("theta"))
            end = ends.get(s.place.name)
            end = free_goal(grid, end) if end is not None else None
            if leg is not None and end is not None:      # a shelf pass: drive along the face
                leg.append(move_step(end[0], end[1], end[2], s.place.name))
                target = end
        else:
            return None
        if leg is None:
            return None
        steps += leg
        here = target
    return steps


def planning_proc(inputs: dict, memory: PlanningMemory, params):
    fmap, planner, energy_per_m = params
    goal, cp, vsm = value(inputs, "goal"), value(inputs, "current_perception"), value(inputs, "visuo_spatial")
    if not isinstance(goal, Goal) or not isinstance(cp, CurrentPerception) or goal.requester not in CODELET_INDEX:
        return {}, memory
    key = (goal.requester, goal.serial)
    if key in memory.answered:
        return {}, memory
    grid = vsm.grid if isinstance(vsm, VisuoSpatialMemory) and vsm.grid is not None else planner.route_grid
    problem = planning_problem(goal, cp, fmap, energy_per_m)
    try:
        soar_plan = planner.plan(problem)
        ends = {c[0]: c[5] for c in dict(goal.params).get("targets", ()) if c[5] is not None}
        steps = expand(soar_plan, cp, fmap, grid, ends)
    except (ValueError, RuntimeError):
        steps, soar_plan = None, None
    answered = (memory.answered + (key,))[-16:]
    if not steps:
        return {"plan": None}, replace(memory, answered=answered)
    plan_id = memory.serial * 8 + 4 + CODELET_INDEX[goal.requester]
    purpose = f"{goal.kind} (System 2): " + ", ".join(f"{s.action} {s.place.name}" for s in soar_plan.steps)
    plan = replace(number_plan(plan_id, goal.requester, steps, goal.activation, purpose[:160]),
                   request_serial=goal.serial, origin=(cp.x, cp.y))
    latencies = (memory.latencies + (soar_plan.decisions,))[-32:]
    memory = PlanningMemory(answered, memory.serial + 1, latencies)
    return {"plan": MemoryObject("Plans", plan, goal.activation)}, memory


def planning_problem(goal: Goal, cp: CurrentPerception, fmap: FactoryMap, energy_per_m: float):
    """The goal, the perception and the map as Soar's input (planning.PlanningProblem)."""
    from troca_drake.mind.system2 import planning as sp
    def place(name: str) -> "sp.Place":
        loc = fmap.locations[name]
        return sp.Place(name, loc.approach[0], loc.approach[1])
    deliveries, pickups = [], []
    for g in cp.grants:
        if g.destination not in fmap.locations:
            continue
        if g.tag in cp.cargo:
            deliveries.append(sp.Delivery(g.request_id, g.tag, cp.cargo.index(g.tag), place(g.destination)))
        elif g.pickup in fmap.locations:
            pickups.append(sp.Pickup(g.request_id, g.tag, place(g.pickup), place(g.destination)))
    chargers = tuple(sp.Place(name, dock[0], dock[1]) for name, _, dock in fmap.chargers)
    # Exploration's candidates: (name, x, y, unknown, age, pass end or None).
    targets = [sp.Target(name, x, y, age, unknown)
               for name, x, y, unknown, age, _ in dict(goal.params).get("targets", ())]
    kind = goal.kind if goal.kind in ("transport", "charge", "explore") else "transport"
    return sp.PlanningProblem(kind, cp.x, cp.y, cp.battery, energy_per_m, RESERVE, tuple(cp.free_slots),
                              tuple(deliveries), tuple(pickups), chargers, tuple(targets))


class PlanningCodelet(Codelet):
    """Paper 4.2, Fig. 17: Soar makes the plan for the goal; A* expands its moves."""

    inputs = {"goal": MemoryObject, "current_perception": MemoryObject, "visuo_spatial": MemoryObject}
    outputs = {"plan": None}
    memory = PlanningMemory()
    period = SYSTEM2_PERIOD
    proc = staticmethod(planning_proc)

    def __init__(self, robot: str, fmap: FactoryMap, route_grid: OccupancyGrid, energy_per_m: float, **kwargs):
        from troca_drake.mind.system2.planning import SoarPlanner
        planner = SoarPlanner()
        planner.route_grid = route_grid
        self.planner = planner
        super().__init__(robot, params=(fmap, planner, energy_per_m), **kwargs)


# ---- Consciousness (Fig. 18) --------------------------------------------------------------------------------


def consciousness_proc(inputs: dict, memory, params):
    mo = inputs.get("plan")
    plan = mo.value if isinstance(mo, MemoryObject) else None
    if not isinstance(plan, Plan):
        return {}, memory
    return {"broadcast": MemoryObject("GlobalWorkspace", plan, mo.evaluation)}, memory


class ConsciousnessCodelet(Codelet):
    """Paper 4.2, Fig. 18: broadcasts the chosen plan through the Global Workspace to System 1."""

    inputs = {"plan": MemoryObject}
    outputs = {"broadcast": None}
    period = SYSTEM2_PERIOD
    proc = staticmethod(consciousness_proc)


SYSTEM2_CODELETS = (PlanRequestAttentionCodelet, SaliencyAttentionCodelet, MapUpdaterCodelet, PlanningCodelet,
                    ConsciousnessCodelet)
