"""The baseline controller: a conventional AGV-fleet controller on the robot interface.

What a logistics engineer would deploy with a pre-built map and a fleet
registry, and no cognition: it knows the scenario's locations and chargers,
localises with `slam_pose`, and talks to the General Manager ("gm") over its
socket.

Allocation (Open-RMF style, cost based)
  Idle, it asks the GM for the open requests (`requests_query`, and the GM
  broadcasts every change of the list).  The cost of serving a request is the
  travel to the pickup (straight line from the robot) plus pickup -> destination
  (A* route length on the known map, cached per location pair), in seconds at
  the nominal speed, plus fixed handling time.  Every robot runs the same
  greedy joint assignment over itself and the peers that announce themselves
  available (cheapest (robot, request) pair first, ties by name and id), so the
  fleet behaves like one central dispatcher without one; a robot claims the
  request assigned to it, or, when a request has been open for DEFER_S without
  its assignee taking it, its own cheapest.  `claim_rejected` -> the next.
Execution
  A* route to the pickup's approach pose with a straight final approach
  (`scripted.route_moves`), pick into a free deck slot (`scripted.pose_in_robot`,
  the robot at the commanded approach pose), `picked`, route to the
  destination, place, `delivered`.  A failed pick or place is reported with
  `failed(reason)` (the GM reopens the request); a failed move is replanned from
  `slam_pose` (around the peers' positions when it was "blocked"), at most
  MAX_MOVE_RETRIES times before a task to the pickup is given up.
Traffic (reservations)
  Each robot broadcasts a `baseline_traffic` message (registered here, robot ->
  robot) every TRAFFIC_PERIOD and at every leg start: its pose, the end of the
  leg it drives (its reservation), its final goal, whether it moves and whether
  it is available for work.  Before each leg it waits while a peer stands within
  CLEAR_RADIUS of the leg's end, or while a peer of higher priority (smaller
  name) holds a reservation there or drives a head-on leg against it.  After
  RETREAT_AFTER s waiting for a robot of higher priority it backs off RETREAT m
  away from it (giving way: this breaks two-robot stand-offs); after
  WAIT_REPLAN s of waiting it replans around the peers; after WAIT_GIVE_UP s it
  goes anyway (the S300 fields still stop it, and a move blocked for 30 s fails
  and is replanned).  Held by its protective field for STOP_DETOUR_S (people
  give way to robots and so can stand in a field for ever), it marks a disk
  DETOUR_AHEAD in front of it as an obstacle and replans round it.
Charging
  Below LOW_BATTERY (and with nothing on board) it declines work and docks at
  the nearest charger no peer stands at or heads for, and stays until
  FULL_BATTERY.  An idle robot parks at a free charger after PARK_AFTER s
  (opportunistic charging) and leaves as soon as work comes.
Reach
  Requests whose pickup or destination the arm cannot reach from the approach
  pose (checked once with the arm's kinematics, `arm_driver.pick_reachable`) are
  never claimed: in paper_factory the top shelf level (grasp 0.87 m) is out of
  the descent's reach.
Display
  name, destination, packages on board, task (paper 4.1.3).

Ports:
  inputs   move_feedback, arm_feedback (ActionFeedback), battery, slot_occupancy,
           slam_pose, protective_stop (vectors), inbox (tuple of (seq, Message))
  outputs  move_to_position, arm_command, outbox (Window), display_text (DisplayText)
"""

from __future__ import annotations

import functools
import math

import numpy as np

from troca_drake import messages as msgs
from troca_drake.interfaces import (SUCCEEDED, ActionFeedback, DisplayText, MoveToPosition, PickCommand,
                                    PlaceCommand, abstract_value, value_type, replace)
from troca_drake.leaf import LeafSystem
from troca_drake.messages import BOOL, FLOAT, ROBOT, Field, KindSpec, Message, Window
from troca_drake.navigation import OccupancyGrid, plan_route
from troca_drake.scenario import Scenario, locations
from troca_drake.systems.scripted import pose_in_robot, route_moves

TRAFFIC = "baseline_traffic"
if TRAFFIC not in msgs.SCHEMAS:
    msgs.register_kind(KindSpec(
        TRAFFIC, (ROBOT,), (ROBOT,),
        (Field("x", FLOAT), Field("y", FLOAT), Field("tx", FLOAT, doc="end of the leg being driven"),
         Field("ty", FLOAT), Field("gx", FLOAT, doc="final goal"), Field("gy", FLOAT),
         Field("moving", BOOL), Field("available", BOOL, doc="idle and able to take work")),
        "Baseline controller: a robot's position and reservation, broadcast to the other robots."))

PERIOD = 0.2              # s, controller update
STATUS_PERIOD = 2.0       # s, status to the GM
TRAFFIC_PERIOD = 1.0      # s, traffic broadcast
QUERY_PERIOD = 5.0        # s, requests_query while idle
CLAIM_TIMEOUT = 5.0       # s without an answer to a claim
PEER_STALE = 3.0          # s after which a peer's traffic is ignored
DEFER_S = 15.0            # s a request waits for its assignee before anyone claims it
LOW_BATTERY = 0.30
FULL_BATTERY = 0.95
PARK_AFTER = 15.0         # s idle before parking at a charger
CLEAR_RADIUS = 1.5        # m around a leg's end that must be free of other robots
HEAD_ON_RADIUS = 1.2      # m: legs closer than this, driven in opposite directions, conflict
WAIT_REPLAN = 15.0        # s waiting before replanning around the peers
WAIT_GIVE_UP = 40.0       # s waiting before driving anyway
RETREAT_AFTER = 5.0       # s waiting for a robot of higher priority before backing off
RETREAT = 2.0             # m backed off, away from it
PEER_OBSTACLE_RADIUS = 1.1  # m disk marked around a peer when planning around it
MAX_MOVE_RETRIES = 3
STOP_DETOUR_S = 8.0       # s held by the protective field before detouring round what is ahead
DETOUR_AHEAD = 1.0        # m ahead of the robot where the unseen obstacle is assumed
DETOUR_RADIUS = 0.8       # m disk marked there
MAX_DETOURS = 3           # per drive
AVOID_AFTER_FAIL = 60.0   # s a request that failed here is not claimed again
SPEED = 1.0               # m/s nominal, for costs
HANDLING_S = 40.0         # s for a pick plus a place, for costs
OUTBOX_CAPACITY = 16

IDLE, CLAIMING, DRIVE, PICK, PLACE, CHARGING = "idle", "claiming", "drive", "pick", "place", "charging"


@value_type
class Task:
    request_id: int
    tag: int
    pickup: str
    destination: str
    slot: int = -1
    picked: bool = False


@value_type
class Peer:
    name: str
    x: float
    y: float
    tx: float
    ty: float
    gx: float
    gy: float
    moving: bool
    available: bool
    heard: float


@value_type
class BaseState:
    mode: str = IDLE
    task: Task | None = None
    purpose: str = ""             # drive: "pickup", "deliver" or "charge"
    must_charge: bool = False
    legs: tuple = ()              # remaining (x, y, theta) of the drive; legs[0] is the current one
    goal: tuple = ()              # the drive's final (x, y, theta)
    leg_out: bool = False         # legs[0] has been commanded
    wait_since: float = -1.0
    replanned_wait: bool = False
    move_retries: int = 0
    stop_since: float = -1.0      # when the protective field began holding the base, -1 when free
    detours: int = 0
    at: tuple | None = None       # the commanded pose of the last move that succeeded
    next_cmd: int = 1
    move: MoveToPosition | None = None
    arm: PickCommand | PlaceCommand | None = None
    msg_id: int = 0
    outbox: Window = Window()
    last_seq: int = 0
    open_requests: tuple = ()     # records (request_id, tag, pickup, destination, created_at)
    pending_claim: int = 0
    claim_at: float = 0.0
    rejected: tuple = ()          # request ids rejected since the list last changed
    avoid: tuple = ()             # (request_id, until)
    peers: tuple = ()             # Peer, by name
    last_status: float = -1e9
    last_traffic: float = -1e9
    last_query: float = -1e9
    idle_since: float = 0.0
    cargo: tuple = ()             # (slot, tag) on board
    delivered: int = 0
    failures: int = 0             # failed moves, picks, places and given-up tasks
    succeeded: int = 0            # robot commands that succeeded (simulation metrics read it)
    failed: int = 0               # robot commands that failed
    note: str = ""


@value_type
class Inputs:
    move_fb: ActionFeedback
    arm_fb: ActionFeedback
    battery: float
    slots: tuple
    pose: tuple                   # slam_pose (x, y, theta)
    inbox: tuple
    stopped: bool = False         # protective_stop


# ---- pure helpers -----------------------------------------------------------------------

def path_length(points) -> float:
    return float(sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(points[:-1], points[1:])))


class Config:
    """The controller's fixed knowledge: the map, the locations, the chargers (not state)."""

    def __init__(self, name: str, scenario: Scenario, grid: OccupancyGrid):
        self.name = name
        self.grid = grid
        self.locations = {loc.name: loc for loc in locations(scenario)}
        self.docks = tuple((c.name, (float(c.pose[0]), float(c.pose[1]), math.radians(c.pose[2])))
                           for c in scenario.chargers)
        self.slots = scenario.robots[[r.name for r in scenario.robots].index(name)].slots \
            if name in [r.name for r in scenario.robots] else 4
        self._lengths: dict = {}
        # The arm's own reach model (pure kinematics, as an integrator would configure it): a location
        # whose grasp cannot be reached from its approach pose is never claimed.
        self.reachable = frozenset(n for n, loc in self.locations.items() if arm_reaches(loc))

    def route_length(self, a: str, b: str) -> float:
        """A* route length between two locations' approach poses (cached; a pure function of the map)."""
        key = (a, b)
        if key not in self._lengths:
            pa, pb = self.locations[a].approach, self.locations[b].approach
            route = plan_route(self.grid, pa[:2], pb[:2])
            self._lengths[key] = (path_length([pa[:2]] + list(route)) if route is not None else math.inf)
        return self._lengths[key]


def arm_reaches(location) -> bool:
    """Whether the UR5 can pick at (and so place at) `location` from its approach pose."""
    return _arm_reaches(tuple(location.approach), tuple(location.grasp))


@functools.lru_cache(maxsize=4096)
def _arm_reaches(approach, grasp) -> bool:
    # A pure function of the geometry: every robot's mind and the baseline ask it of the
    # same locations, and each answer costs a few dozen IK solutions.
    from troca_drake.systems.arm_driver import pick_reachable
    from troca_drake.systems.ur5_kinematics import Q_HOME
    return pick_reachable(pose_in_robot(approach, grasp), Q_HOME)


def request_cost(cfg: Config, xy, record) -> float:
    """Seconds to serve a request from `xy`: to the pickup (straight line), pickup -> destination (A*).

    Infinite when either end is unknown or out of the arm's reach."""
    _, _, pickup, destination, _ = record
    if pickup not in cfg.reachable or destination not in cfg.reachable:
        return math.inf
    p = cfg.locations[pickup].approach
    return (math.hypot(p[0] - xy[0], p[1] - xy[1]) + cfg.route_length(pickup, destination)) / SPEED + HANDLING_S


def assign(cfg: Config, me: str, my_xy, peers: tuple, records: tuple, t: float):
    """Greedy joint assignment over me and the available peers: my request record, or None.

    Records open for DEFER_S or more whose assignee did not take them fall back
    to my own cheapest."""
    robots = [(me, tuple(my_xy))] + [(p.name, (p.x, p.y)) for p in peers
                                     if p.available and t - p.heard <= PEER_STALE and p.name != me]
    pairs = sorted((request_cost(cfg, xy, r), name, r[0], r) for name, xy in robots for r in records)
    taken_r, taken_robot = set(), set()
    for cost, name, rid, record in pairs:
        if math.isinf(cost) or rid in taken_r or name in taken_robot:
            continue
        if name == me:
            return record
        taken_r.add(rid)
        taken_robot.add(name)
    old = [r for r in records if t - r[4] >= DEFER_S]
    costs = sorted((request_cost(cfg, my_xy, r), r[0], r) for r in old)
    return costs[0][2] if costs and not math.isinf(costs[0][0]) else None


def candidates(state: BaseState, t: float) -> tuple:
    """The open requests this robot may claim: not rejected, not recently failed here."""
    avoid = {rid for rid, until in state.avoid if until > t}
    return tuple(r for r in state.open_requests if r[0] not in state.rejected and r[0] not in avoid)


def needs_charge(battery: float, cargo: tuple) -> bool:
    """Decline work and go charging: battery below LOW_BATTERY and nothing on board."""
    return battery < LOW_BATTERY and not cargo


def charged(battery: float) -> bool:
    return battery >= FULL_BATTERY


def choose_dock(cfg: Config, xy, peers: tuple, t: float):
    """The nearest dock pose no fresh peer stands at or heads for (the nearest when all are taken)."""
    if not cfg.docks:
        return None
    fresh = [p for p in peers if t - p.heard <= PEER_STALE]

    def taken(pose):
        return any(math.hypot(p.x - pose[0], p.y - pose[1]) < CLEAR_RADIUS
                   or math.hypot(p.gx - pose[0], p.gy - pose[1]) < 0.5 for p in fresh)

    ranked = sorted(cfg.docks, key=lambda d: (math.hypot(d[1][0] - xy[0], d[1][1] - xy[1]), d[0]))
    free = [d for d in ranked if not taken(d[1])]
    return (free or ranked)[0][1]


def _seg_dist(p, a, b) -> float:
    ax, ay = b[0] - a[0], b[1] - a[1]
    n2 = ax * ax + ay * ay
    u = 0.0 if n2 == 0 else max(0.0, min(1.0, ((p[0] - a[0]) * ax + (p[1] - a[1]) * ay) / n2))
    return math.hypot(a[0] + u * ax - p[0], a[1] + u * ay - p[1])


def head_on(a0, a1, b0, b1) -> bool:
    """Two legs driven towards each other along (nearly) the same line."""
    da, db = (a1[0] - a0[0], a1[1] - a0[1]), (b1[0] - b0[0], b1[1] - b0[1])
    la, lb = math.hypot(*da), math.hypot(*db)
    if la < 0.3 or lb < 0.3 or (da[0] * db[0] + da[1] * db[1]) / (la * lb) > -0.7:
        return False
    return min(_seg_dist(b0, a0, a1), _seg_dist(b1, a0, a1), _seg_dist(a0, b0, b1),
               _seg_dist(a1, b0, b1)) < HEAD_ON_RADIUS


def leg_blocker(me: str, start, target, peers: tuple, t: float) -> str | None:
    """The peer this robot must wait for before driving start -> target, or None."""
    for p in peers:
        if p.name == me or t - p.heard > PEER_STALE:
            continue
        if math.hypot(p.x - target[0], p.y - target[1]) < CLEAR_RADIUS:
            return p.name
        if p.moving and p.name < me:
            if math.hypot(p.tx - target[0], p.ty - target[1]) < CLEAR_RADIUS:
                return p.name
            if head_on(start, target, (p.x, p.y), (p.tx, p.ty)):
                return p.name
    return None


def grid_with_disks(grid: OccupancyGrid, disks) -> OccupancyGrid:
    """`grid` with the disks (x, y, radius) marked occupied."""
    occ = np.array(grid.occupied, copy=True)
    rows, cols = occ.shape
    for x, y, radius in disks:
        r = int(math.ceil(radius / grid.resolution))
        ci, cj = grid.cell_of(x, y)
        for di in range(-r, r + 1):
            for dj in range(-r, r + 1):
                if (di * di + dj * dj) * grid.resolution ** 2 <= radius ** 2:
                    i, j = ci + di, cj + dj
                    if 0 <= i < rows and 0 <= j < cols:
                        occ[i, j] = True
    return OccupancyGrid(grid.origin_xy, grid.resolution, occ)


def grid_without_peers(grid: OccupancyGrid, peers: tuple, me: str, t: float) -> OccupancyGrid:
    return grid_with_disks(grid, [(p.x, p.y, PEER_OBSTACLE_RADIUS) for p in peers
                                  if p.name != me and t - p.heard <= PEER_STALE])


def plan_legs(grid: OccupancyGrid, start_xy, goal) -> tuple:
    """(x, y, theta) legs of an A* route to `goal` with a straight final approach; () when none."""
    try:
        return tuple(s.pose for s in route_moves(grid, tuple(start_xy), tuple(goal)))
    except (ValueError, IndexError):
        return ()


# ---- messages ---------------------------------------------------------------------------

def send(state: BaseState, cfg: Config, t: float, kind: str, recipient: str = msgs.GM, **fields) -> BaseState:
    mid = state.msg_id + 1
    m = msgs.make(kind, cfg.name, recipient, mid, t, **fields)
    return replace(state, msg_id=mid, outbox=msgs.append_window(state.outbox, (m,), OUTBOX_CAPACITY))


def handle_inbox(cfg: Config, state: BaseState, inbox, t: float) -> BaseState:
    """Apply the inbox entries with seq above the last handled."""
    entries = inbox if isinstance(inbox, tuple) else ()
    fresh = sorted((e for e in entries if isinstance(e, tuple) and len(e) == 2 and isinstance(e[0], int)
                    and e[0] > state.last_seq), key=lambda e: e[0])
    for seq, m in fresh:
        state = replace(state, last_seq=seq)
        if isinstance(m, Message):
            state = handle_message(cfg, state, m, t)
    return state


def handle_message(cfg: Config, state: BaseState, m: Message, t: float) -> BaseState:
    if m.kind == "requests":
        records = tuple(tuple(r) for r in m.get("requests"))
        keep = tuple(rid for rid in state.rejected if any(r[0] == rid for r in records))
        return replace(state, open_requests=records, rejected=keep)
    if m.kind == TRAFFIC:
        peer = Peer(m.sender, m.get("x"), m.get("y"), m.get("tx"), m.get("ty"), m.get("gx"), m.get("gy"),
                    bool(m.get("moving")), bool(m.get("available")), t)
        peers = tuple(sorted([p for p in state.peers if p.name != m.sender] + [peer], key=lambda p: p.name))
        return replace(state, peers=peers)
    if m.kind == "claim_granted":
        rid = int(m.get("request_id"))
        if state.task is not None and state.task.request_id == rid:
            return state                                   # a repeated answer
        if state.task is not None or not (state.mode in (IDLE, CLAIMING) or (
                state.purpose == "charge" and not state.must_charge)):
            # Granted after the claim timed out, while busy: give it back at once.
            return send(state, cfg, t, "failed", request_id=rid, reason=f"{cfg.name} is busy")
        task = Task(int(m.get("request_id")), int(m.get("tag")), m.get("pickup"), m.get("destination"))
        if task.pickup not in cfg.locations or task.destination not in cfg.locations:
            state = replace(state, pending_claim=0, mode=IDLE)
            return send(state, cfg, t, "failed", request_id=task.request_id, reason="unknown location")
        return replace(state, pending_claim=0, task=task, mode=DRIVE, purpose="pickup", legs=(), goal=(),
                       leg_out=False, move_retries=0, must_charge=False,
                       open_requests=tuple(r for r in state.open_requests if r[0] != task.request_id),
                       note=f"claimed request {task.request_id}")
    if m.kind == "claim_rejected" and m.get("request_id") == state.pending_claim:
        return replace(state, pending_claim=0, mode=IDLE, rejected=state.rejected + (int(m.get("request_id")),),
                       note=f"claim {m.get('request_id')} rejected")
    return state


# ---- the controller step ----------------------------------------------------------------

def available(state: BaseState, battery: float) -> bool:
    """Idle (or only parking / topping up) and fit for work."""
    free_mode = state.mode == IDLE or (state.mode in (DRIVE, CHARGING) and state.purpose == "charge"
                                       and not state.must_charge)
    return free_mode and state.task is None and not needs_charge(battery, state.cargo)


def _xy(state: BaseState, inp: Inputs):
    return tuple(state.at[:2]) if state.at is not None else (float(inp.pose[0]), float(inp.pose[1]))


def _free_slot(inp: Inputs, state: BaseState) -> int:
    used = {s for s, _ in state.cargo}
    for i, v in enumerate(inp.slots):
        if v < 0.5 and i not in used:
            return i
    return -1


def _start_drive(state: BaseState, purpose: str, goal, t: float, **kw) -> BaseState:
    return replace(state, mode=DRIVE, purpose=purpose, goal=tuple(goal), legs=(), leg_out=False,
                   move_retries=0, detours=0, stop_since=-1.0, wait_since=-1.0, replanned_wait=False, **kw)


def step(cfg: Config, state: BaseState, inp: Inputs, t: float) -> BaseState:
    """One controller cycle (pure)."""
    state = handle_inbox(cfg, state, inp.inbox, t)
    xy = _xy(state, inp)
    theta = state.at[2] if state.at is not None else float(inp.pose[2])
    if t - state.last_status >= STATUS_PERIOD:
        state = send(state, cfg, t, "status", x=float(xy[0]), y=float(xy[1]), theta=float(theta),
                     battery=float(min(1.0, max(0.0, inp.battery))),
                     task=state.task.request_id if state.task else 0)
        state = replace(state, last_status=t)
    state = _act(cfg, state, inp, t, xy)
    if t - state.last_traffic >= TRAFFIC_PERIOD:
        state = broadcast_traffic(cfg, state, inp, t)
    return state


def broadcast_traffic(cfg: Config, state: BaseState, inp: Inputs, t: float) -> BaseState:
    xy = (float(inp.pose[0]), float(inp.pose[1]))
    moving = state.mode == DRIVE and state.leg_out and bool(state.legs)
    target = state.legs[0][:2] if moving else xy
    goal = state.goal[:2] if state.mode in (DRIVE, CHARGING) and state.goal else xy
    state = send(state, cfg, t, TRAFFIC, msgs.BROADCAST, x=xy[0], y=xy[1], tx=float(target[0]),
                 ty=float(target[1]), gx=float(goal[0]), gy=float(goal[1]), moving=moving,
                 available=available(state, inp.battery))
    return replace(state, last_traffic=t)


def _act(cfg: Config, state: BaseState, inp: Inputs, t: float, xy) -> BaseState:
    # Claiming is possible whenever the robot is available (idle, parking or topping up).
    if state.mode == CLAIMING and t - state.claim_at > CLAIM_TIMEOUT:
        state = replace(state, mode=IDLE, pending_claim=0, note="claim unanswered")
    if available(state, inp.battery):
        state = _maybe_claim(cfg, state, inp, t, xy)
    if state.mode == IDLE:
        if needs_charge(inp.battery, state.cargo) or (t - state.idle_since >= PARK_AFTER and cfg.docks
                                                     and not _at_dock(cfg, xy)):
            must = needs_charge(inp.battery, state.cargo)
            dock = choose_dock(cfg, xy, state.peers, t)
            if dock is not None:
                return _start_drive(state, "charge", dock, t, must_charge=must,
                                    note="low battery: to the charger" if must else "parking at a charger")
        return state
    if state.mode == CHARGING:
        if state.must_charge and charged(inp.battery):
            return replace(state, mode=IDLE, must_charge=False, idle_since=t, note="charged")
        if not state.must_charge and needs_charge(inp.battery, state.cargo):
            return replace(state, must_charge=True, note="charging")
        return state
    if state.mode == DRIVE:
        return _drive(cfg, state, inp, t, xy)
    if state.mode in (PICK, PLACE):
        return _arm(cfg, state, inp, t)
    return state


def _at_dock(cfg: Config, xy) -> bool:
    return any(math.hypot(d[0] - xy[0], d[1] - xy[1]) < 0.3 for _, d in cfg.docks)


def _maybe_claim(cfg: Config, state: BaseState, inp: Inputs, t: float, xy) -> BaseState:
    if state.mode == CLAIMING:
        return state
    records = candidates(state, t)
    if not records:
        if state.mode == IDLE and t - state.last_query >= QUERY_PERIOD:
            state = send(state, cfg, t, "requests_query")
            state = replace(state, last_query=t)
        return state
    if _free_slot(inp, state) < 0:
        return state
    record = assign(cfg, cfg.name, xy, state.peers, records, t)
    if record is None:
        return state
    state = send(state, cfg, t, "claim", request_id=int(record[0]))
    # A claim from a drive to a charger stops that drive.
    return replace(state, mode=CLAIMING, pending_claim=int(record[0]), claim_at=t, legs=(), leg_out=False,
                   purpose="", goal=(), note=f"claiming request {record[0]}")


def _drive(cfg: Config, state: BaseState, inp: Inputs, t: float, xy) -> BaseState:
    task = state.task
    if not state.goal:
        loc = cfg.locations[task.destination if task.picked else task.pickup]
        state = replace(state, goal=tuple(loc.approach))
    if not state.legs and not state.leg_out:
        legs = plan_legs(cfg.grid, xy, state.goal)
        if not legs:
            return _drive_failed(cfg, state, t, "no route")
        state = replace(state, legs=legs)
    if not state.leg_out:
        start = xy
        target = state.legs[0]
        blocker = leg_blocker(cfg.name, start, target, state.peers, t)
        if blocker is not None:
            since = state.wait_since if state.wait_since >= 0 else t
            state = replace(state, wait_since=since, note=f"waiting for {blocker}")
            waited = t - since
            peer = next((p for p in state.peers if p.name == blocker), None)
            if peer is not None and blocker < cfg.name and waited >= RETREAT_AFTER and not state.replanned_wait:
                # Give way to the robot with priority: back off RETREAT m away from it, then go on.
                dx, dy = xy[0] - peer.x, xy[1] - peer.y
                n = math.hypot(dx, dy) or 1.0
                for k in (1.0, 0.6):
                    rx, ry = xy[0] + RETREAT * k * dx / n, xy[1] + RETREAT * k * dy / n
                    if cfg.grid.in_bounds(cfg.grid.cell_of(rx, ry)) and cfg.grid.is_free(cfg.grid.cell_of(rx, ry)):
                        rest = plan_legs(cfg.grid, (rx, ry), state.goal)
                        if rest:
                            back = (rx, ry, math.atan2(ry - xy[1], rx - xy[0]))
                            return replace(state, legs=(back,) + rest, replanned_wait=True, wait_since=-1.0,
                                           note=f"giving way to {blocker}")
            if waited >= WAIT_REPLAN and not state.replanned_wait and len(state.legs) > 1:
                legs = plan_legs(grid_without_peers(cfg.grid, state.peers, cfg.name, t), xy, state.goal)
                return replace(state, legs=legs or state.legs, replanned_wait=True)
            if waited < WAIT_GIVE_UP:
                return state
        rid = state.next_cmd
        move = MoveToPosition(rid, *[float(v) for v in target])
        state = replace(state, move=move, next_cmd=rid + 1, leg_out=True, at=None, wait_since=-1.0)
        return broadcast_traffic(cfg, state, inp, t)
    fb = inp.move_fb
    if state.move is None or fb.request_id != state.move.request_id or not fb.concluded:
        return _watch_stop(cfg, state, inp, t)
    if fb.status == SUCCEEDED:
        m = state.move
        state = replace(state, at=(m.x, m.y, m.theta), succeeded=state.succeeded + 1, legs=state.legs[1:], leg_out=False, replanned_wait=False)
        if state.legs:
            return state
        return _arrived(cfg, state, inp, t)
    # A failed move: replan from slam_pose (around the peers when blocked).
    retries = state.move_retries + 1
    state = replace(state, failed=state.failed + 1)
    if retries > MAX_MOVE_RETRIES and state.purpose == "pickup":
        return _drive_failed(cfg, state, t, f"move failed: {fb.reason}")
    grid = grid_without_peers(cfg.grid, state.peers, cfg.name, t) if "block" in fb.reason else cfg.grid
    here = (float(inp.pose[0]), float(inp.pose[1]))
    legs = plan_legs(grid, here, state.goal) or plan_legs(cfg.grid, here, state.goal)
    return replace(state, legs=legs, leg_out=False, move_retries=retries, failures=state.failures + 1,
                   note=f"replanning: {fb.reason}")


def _watch_stop(cfg: Config, state: BaseState, inp: Inputs, t: float) -> BaseState:
    """Held by the protective field for STOP_DETOUR_S: plan round what stands ahead (a person, say)."""
    if not inp.stopped:
        return state if state.stop_since < 0 else replace(state, stop_since=-1.0)
    if state.stop_since < 0:
        return replace(state, stop_since=t)
    if t - state.stop_since < STOP_DETOUR_S or state.detours >= MAX_DETOURS or not state.legs:
        return state
    x, y = float(inp.pose[0]), float(inp.pose[1])
    tx, ty = state.legs[0][:2]
    d = math.hypot(tx - x, ty - y)
    if d < DETOUR_AHEAD + DETOUR_RADIUS:
        return state        # the obstacle stands at the leg's end: wait for the driver's verdict
    heading = math.atan2(ty - y, tx - x)
    disk = (x + DETOUR_AHEAD * math.cos(heading), y + DETOUR_AHEAD * math.sin(heading), DETOUR_RADIUS)
    legs = plan_legs(grid_with_disks(grid_without_peers(cfg.grid, state.peers, cfg.name, t), [disk]),
                     (x, y), state.goal)
    if not legs:
        return replace(state, detours=state.detours + 1)
    return replace(state, legs=legs, leg_out=False, stop_since=-1.0, detours=state.detours + 1, at=None,
                   note="detour round an obstacle ahead")


def _drive_failed(cfg: Config, state: BaseState, t: float, reason: str) -> BaseState:
    if state.purpose == "pickup" and state.task is not None:
        state = send(state, cfg, t, "failed", request_id=state.task.request_id, reason=reason)
        return replace(state, mode=IDLE, task=None, legs=(), goal=(), leg_out=False, idle_since=t,
                       avoid=state.avoid + ((state.task.request_id, t + AVOID_AFTER_FAIL),),
                       failures=state.failures + 1, note=reason)
    # Delivering or charging: try again later from wherever the robot is.
    return replace(state, legs=(), leg_out=False, wait_since=-1.0, note=reason,
                   mode=DRIVE if state.purpose == "deliver" else IDLE, idle_since=t)


def _arrived(cfg: Config, state: BaseState, inp: Inputs, t: float) -> BaseState:
    rid = state.next_cmd
    if state.purpose == "charge":
        return replace(state, mode=CHARGING, note="charging" if state.must_charge else "parked at a charger")
    task = state.task
    if state.purpose == "pickup":
        loc = cfg.locations[task.pickup]
        slot = _free_slot(inp, state)
        if slot < 0:
            return _drive_failed(cfg, state, t, "no free deck slot")
        cmd = PickCommand(rid, pose_in_robot(state.at, loc.grasp), slot)
        return replace(state, mode=PICK, arm=cmd, next_cmd=rid + 1, task=replace(task, slot=slot),
                       note=f"picking package {task.tag}")
    loc = cfg.locations[task.destination]
    cmd = PlaceCommand(rid, task.slot, pose_in_robot(state.at, loc.grasp))
    return replace(state, mode=PLACE, arm=cmd, next_cmd=rid + 1, note=f"placing package {task.tag}")


def _arm(cfg: Config, state: BaseState, inp: Inputs, t: float) -> BaseState:
    fb, task = inp.arm_fb, state.task
    if state.arm is None or fb.request_id != state.arm.request_id or not fb.concluded:
        return state
    state = (replace(state, succeeded=state.succeeded + 1) if fb.status == SUCCEEDED
             else replace(state, failed=state.failed + 1))
    if state.mode == PICK:
        if fb.status == SUCCEEDED:
            state = send(state, cfg, t, "picked", request_id=task.request_id, tag=task.tag)
            return _start_drive(state, "deliver", cfg.locations[task.destination].approach, t,
                                task=replace(task, picked=True), cargo=state.cargo + ((task.slot, task.tag),),
                                note=f"delivering package {task.tag}")
        state = send(state, cfg, t, "failed", request_id=task.request_id, reason=f"pick failed: {fb.reason}"[:200])
        return replace(state, mode=IDLE, task=None, idle_since=t, failures=state.failures + 1,
                       avoid=state.avoid + ((task.request_id, t + AVOID_AFTER_FAIL),),
                       note=f"pick failed: {fb.reason}")
    cargo = tuple(c for c in state.cargo if c[0] != task.slot)
    if fb.status == SUCCEEDED:
        state = send(state, cfg, t, "delivered", request_id=task.request_id, location=task.destination)
        return replace(state, mode=IDLE, task=None, cargo=cargo, idle_since=t, delivered=state.delivered + 1,
                       note=f"delivered package {task.tag}")
    # The package stays on board: report it; the slot stays taken.
    state = send(state, cfg, t, "failed", request_id=task.request_id, reason=f"place failed: {fb.reason}"[:200])
    return replace(state, mode=IDLE, task=None, idle_since=t, failures=state.failures + 1,
                   note=f"place failed: {fb.reason}")


def display(cfg: Config, state: BaseState) -> DisplayText:
    """Name, destination, packages on board and task (paper 4.1.3)."""
    task = state.task
    if state.mode == DRIVE and state.purpose == "charge" or state.mode == CHARGING:
        dest = "charger"
    elif task is not None:
        dest = task.destination if task.picked else task.pickup
    else:
        dest = "-"
    doing = (f"request {task.request_id}: package {task.tag} {task.pickup} -> {task.destination}"
             if task else state.note or state.mode)
    on_board = ", ".join(str(tag) for _, tag in state.cargo) or "none"
    return DisplayText((cfg.name, f"destination: {dest}", f"packages: {on_board}", f"task: {doing}"[:200]))


class BaselineController(LeafSystem):
    """The conventional fleet controller (see module doc)."""

    def __init__(self, name: str, scenario: Scenario, index: int, grid: OccupancyGrid, period: float = PERIOD):
        super().__init__()
        self.set_name(f"{name}.baseline_controller")
        self.cfg = Config(name, scenario, grid)
        self._move_fb = self.DeclareAbstractInputPort("move_feedback", abstract_value(ActionFeedback("move")))
        self._arm_fb = self.DeclareAbstractInputPort("arm_feedback", abstract_value(ActionFeedback("pick")))
        self._battery = self.DeclareVectorInputPort("battery", 1)
        self._slots = self.DeclareVectorInputPort("slot_occupancy", scenario.robots[index].slots)
        self._pose = self.DeclareVectorInputPort("slam_pose", 3)
        self._stop = self.DeclareVectorInputPort("protective_stop", 1)
        self._inbox = self.DeclareAbstractInputPort("inbox", abstract_value(()))
        self._state = self.DeclareAbstractState(abstract_value(BaseState()))
        ticket = {self.abstract_state_ticket(self._state)}
        for port, get in (("move_to_position", lambda s: s.move), ("arm_command", lambda s: s.arm),
                          ("outbox", lambda s: s.outbox), ("display_text", lambda s: display(self.cfg, s))):
            self.DeclareAbstractOutputPort(
                port, lambda: abstract_value(None),
                lambda ctx, out, get=get: out.set_value(get(self.progress(ctx))),
                prerequisites_of_calc=ticket)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    def progress(self, context) -> BaseState:
        return context.get_abstract_state(int(self._state)).get_value()

    def _update(self, context, state):
        current = self.progress(context)
        inp = Inputs(self._move_fb.Eval(context), self._arm_fb.Eval(context),
                     float(self._battery.Eval(context)[0]), tuple(float(v) for v in self._slots.Eval(context)),
                     tuple(float(v) for v in self._pose.Eval(context)), self._inbox.Eval(context),
                     bool(self._stop.Eval(context)[0] > 0.5))
        new = step(self.cfg, current, inp, context.get_time())
        if new is not current:
            state.get_mutable_abstract_state(int(self._state)).set_value(new)
