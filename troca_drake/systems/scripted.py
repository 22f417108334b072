"""The scripted controller: proves the robot interface end to end.

It uses only the robot interface (move_to_position, arm_command in;
move_feedback, arm_feedback out), with waypoints computed from the scenario's
known layout and no perception: drive to a cell spot, pick its package, drive
to a free shelf slot, place the package there, and go to a charger.  It is
what `--controller scripted` selects.

Ports:
  inputs   move_feedback, arm_feedback (abstract ActionFeedback)
  outputs  move_to_position, arm_command (abstract, from state)
"""

from __future__ import annotations

import math

from troca_drake.interfaces import (value_type, SUCCEEDED, ActionFeedback, MoveToPosition, PickCommand,
                                    PlaceCommand, abstract_value, pose7_from_xyz_yaw, replace)
from troca_drake.leaf import LeafSystem
from troca_drake.navigation import OccupancyGrid, plan_route
from troca_drake.scenario import Location, Scenario, locations

# The final approach to a spot, slot or dock is a straight drive of this length.
FINAL_APPROACH = 0.6  # m


@value_type
class Step:
    kind: str                      # "move", "pick", "place", "dwell", "loop" or "wait"
    pose: tuple = ()               # move: (x, y, theta); pick/place: Pose7 in the robot frame
    slot: int = -1                 # pick/place: deck slot; loop: the step to jump back to
    on_fail: int = -1              # step to jump to on failure (-1: the next one)
    seconds: float = 0.0           # dwell: how long to stay
    note: str = ""


@value_type
class ScriptState:
    step: int = 0
    next_request_id: int = 1
    move: MoveToPosition | None = None
    arm: PickCommand | PlaceCommand | None = None
    issued_step: int = -1          # the step whose command is out
    succeeded: int = 0
    failed: int = 0
    wait_until: float = 0.0


def pose_in_robot(base_pose: tuple[float, float, float], grasp: tuple[float, float, float, float]):
    """The Pose7 of a grasp point (x, y, z, yaw) in the frame of a base at (x, y, yaw)."""
    bx, by, byaw = base_pose
    gx, gy, gz, gyaw = grasp
    c, s = math.cos(byaw), math.sin(byaw)
    dx, dy = gx - bx, gy - by
    return pose7_from_xyz_yaw(c * dx + s * dy, -s * dx + c * dy, gz, gyaw - byaw)


def _behind(pose: tuple[float, float, float], d: float) -> tuple[float, float]:
    x, y, yaw = pose
    return x - d * math.cos(yaw), y - d * math.sin(yaw)


def route_moves(grid: OccupancyGrid, start_xy, goal: tuple[float, float, float]) -> list[Step]:
    """Moves along an A* route to a point behind `goal`, then straight in to it."""
    pre = _behind(goal, FINAL_APPROACH)
    waypoints = plan_route(grid, start_xy, pre)
    if waypoints is None:
        raise ValueError(f"no route from {start_xy} to {pre}")
    points = [tuple(start_xy)] + [tuple(w) for w in waypoints] + [goal[:2]]
    steps = []
    for a, b in zip(points[:-1], points[1:]):
        if math.hypot(b[0] - a[0], b[1] - a[1]) < 1e-3:
            continue
        steps.append((b[0], b[1], math.atan2(b[1] - a[1], b[0] - a[0])))
    steps[-1] = goal
    return [Step("move", tuple(float(v) for v in s)) for s in steps]


def tour_script(scenario: Scenario, robot_index: int, grid: OccupancyGrid) -> tuple[Step, ...]:
    """Spot -> pick -> free shelf slot -> place -> charger, for the robot at `robot_index`.

    Robot i takes the i-th package standing at a cell spot and a free shelf
    slot on the i-th shelf (round robin), so tours never share a target and
    robots do not work side by side at one shelf.  After charging for a while it
    patrols: round all the cells and shelves on one loop that every robot drives
    in the same direction, so their cameras and scanners survey the whole floor.
    """
    robot = scenario.robots[robot_index]
    locs = {loc.name: loc for loc in locations(scenario)}
    at = {p.location: p for p in scenario.packages}
    spot_packages = [p for p in scenario.packages if locs[p.location].kind == "spot"]
    free = [loc for loc in locs.values() if loc.kind == "shelf_slot" and loc.name not in at]
    # Interleave the shelves: the first free slot of each shelf, then the second...
    by_shelf: dict[str, list[Location]] = {}
    for loc in free:
        by_shelf.setdefault(loc.owner, []).append(loc)
    free_slots = [column[k] for k in range(max((len(c) for c in by_shelf.values()), default=0))
                  for column in by_shelf.values() if k < len(column)]
    x, y, _ = robot.pose
    steps: list[Step] = []
    here = (x, y)
    if spot_packages and free_slots:
        package = spot_packages[robot_index % len(spot_packages)]
        source: Location = locs[package.location]
        target: Location = free_slots[robot_index % len(free_slots)]
        steps += route_moves(grid, here, source.approach)
        pick_at = len(steps)
        steps.append(Step("pick", pose_in_robot(source.approach, source.grasp), slot=0,
                          note=f"package {package.tag} at {source.name}"))
        steps += route_moves(grid, source.approach[:2], target.approach)
        steps.append(Step("place", pose_in_robot(target.approach, target.grasp), slot=0,
                          note=f"to {target.name}"))
        here = target.approach[:2]
        # A failed pick skips the drive to the shelf and the place.
        steps[pick_at] = replace(steps[pick_at], on_fail=len(steps))
    if scenario.chargers:
        charger = scenario.chargers[robot_index % len(scenario.chargers)]
        cx, cy, cyaw = charger.pose
        steps += route_moves(grid, here, (cx, cy, math.radians(cyaw)))
        here = (cx, cy)
        steps.append(Step("dwell", seconds=PATROL_DWELL))
    ring = patrol_ring(scenario, grid)
    if len(ring) < 2:
        steps.append(Step("wait"))
        return tuple(steps)
    # Join the ring at its point nearest to here, then go round for ever.
    start = min(range(len(ring)), key=lambda k: math.hypot(ring[k][0] - here[0], ring[k][1] - here[1]))
    ring = ring[start:] + ring[:start]
    loop_start = len(steps)
    for point in ring + ring[:1]:
        steps += _route_to_point(grid, here, point)
        here = point
    steps.append(Step("loop", slot=loop_start))
    return tuple(steps)


# Seconds a robot charges after its delivery, before it starts patrolling.
PATROL_DWELL = 20.0
# The patrol ring keeps this far out from the approach poses it passes.
PATROL_OFFSET = 1.2  # m


def patrol_ring(scenario: Scenario, grid: OccupancyGrid) -> list[tuple[float, float]]:
    """Points in front of every cell spot and shelf, ordered round the floor centre."""
    sx, sy = scenario.floor.size
    points = []
    for loc in locations(scenario):
        x, y, yaw = loc.approach
        # Stand back from the approach pose, away from what it serves.
        px, py = x - PATROL_OFFSET * math.cos(yaw), y - PATROL_OFFSET * math.sin(yaw)
        if grid.is_free(grid.cell_of(px, py)):
            points.append((px, py))
    # One point per shelf face or spot: merge points closer than 2 m.
    merged: list[tuple[float, float]] = []
    for p in points:
        if all(math.hypot(p[0] - q[0], p[1] - q[1]) > 2.0 for q in merged):
            merged.append(p)
    merged.sort(key=lambda p: math.atan2(p[1] - sy / 2, p[0] - sx / 2))
    return merged


def _route_to_point(grid: OccupancyGrid, start_xy, goal_xy) -> list[Step]:
    waypoints = plan_route(grid, start_xy, goal_xy)
    if not waypoints:
        return []
    points = [tuple(start_xy)] + [tuple(w) for w in waypoints]
    return [Step("move", (float(b[0]), float(b[1]), math.atan2(b[1] - a[1], b[0] - a[0])))
            for a, b in zip(points[:-1], points[1:]) if math.hypot(b[0] - a[0], b[1] - a[1]) >= 1e-3]


def advance(state: ScriptState, script: tuple[Step, ...], t: float,
            move_fb: ActionFeedback, arm_fb: ActionFeedback) -> ScriptState:
    """One controller cycle: issue the current step's command, or move on when it concluded."""
    if state.step >= len(script) or script[state.step].kind == "wait":
        return state
    step = script[state.step]
    if step.kind == "loop":
        return replace(state, step=step.slot, issued_step=-1)
    if step.kind == "dwell":
        if state.issued_step != state.step:
            return replace(state, issued_step=state.step, wait_until=t + step.seconds)
        return replace(state, step=state.step + 1) if t >= state.wait_until else state
    if state.issued_step != state.step:
        rid = state.next_request_id
        if step.kind == "move":
            cmd = MoveToPosition(rid, *step.pose)
            return replace(state, move=cmd, issued_step=state.step, next_request_id=rid + 1)
        cmd = (PickCommand(rid, step.pose, step.slot) if step.kind == "pick"
               else PlaceCommand(rid, step.slot, step.pose))
        return replace(state, arm=cmd, issued_step=state.step, next_request_id=rid + 1)
    cmd, fb = (state.move, move_fb) if step.kind == "move" else (state.arm, arm_fb)
    if fb.request_id != cmd.request_id or not fb.concluded:
        return state
    if fb.status == SUCCEEDED:
        return replace(state, step=state.step + 1, succeeded=state.succeeded + 1)
    nxt = step.on_fail if step.on_fail >= 0 else state.step + 1
    return replace(state, step=nxt, failed=state.failed + 1)


class ScriptedController(LeafSystem):
    """Runs a fixed script of robot-interface commands (see module doc)."""

    def __init__(self, name: str, script: tuple[Step, ...], period: float = 0.1):
        super().__init__()
        self.set_name(f"{name}.scripted_controller")
        self.script = script
        self._move_fb = self.DeclareAbstractInputPort("move_feedback", abstract_value(ActionFeedback("move")))
        self._arm_fb = self.DeclareAbstractInputPort("arm_feedback", abstract_value(ActionFeedback("pick")))
        self._state = self.DeclareAbstractState(abstract_value(ScriptState()))
        for port, field in (("move_to_position", "move"), ("arm_command", "arm")):
            self.DeclareAbstractOutputPort(
                port, lambda: abstract_value(None),
                lambda ctx, out, field=field: out.set_value(getattr(self._script_state(ctx), field)),
                prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    def _script_state(self, context) -> ScriptState:
        return context.get_abstract_state(int(self._state)).get_value()

    def progress(self, context) -> ScriptState:
        return self._script_state(context)

    def _update(self, context, state):
        current = self._script_state(context)
        new = advance(current, self.script, context.get_time(),
                      self._move_fb.Eval(context), self._arm_fb.Eval(context))
        if new is not current:
            state.get_mutable_abstract_state(int(self._state)).set_value(new)
