"""Robots among robots: intents, conflicts and a negotiation protocol (paper 3, "Dealing with other robots").

"Robots should be able to communicate with each other in order to solve
deadlocks, e.g. dispute for passageway, and perform local coordination of
activities."  This module is the pure logic for that, with no Drake and no
clock of its own (every function takes the simulation time ``t``), so the
same inputs always give the same outputs.

Messages (registered at import, robot -> robot; recipient ``"*"`` is a
broadcast the network hands to every other robot)

  ``intent``     x, y, theta, waypoints (up to 4 (x, y) pairs: the robot's next
                 path), created_at + request_id (its request's priority key;
                 request_id 0 = no request, created_at then ignored), moving.
                 Broadcast every ``intent_period`` and when ``moving`` changes.
  ``negotiate``  to one robot: action "propose" | "yield" | "forfeit", conflict
                 (the pair's id, ``"a|b"`` with the names sorted), and the
                 sender's created_at + request_id.

Geometry (``conflict``)
  Robots are discs of radius ``robot_geometry.FOOTPRINT_RADIUS`` (R); two
  robots conflict when their centres would come closer than
  ``threshold(clearance) = 2 R + clearance`` (``clearance`` is the free gap
  kept between the two footprints).  Each robot's path is its position then its
  intent waypoints, cut at ``horizon`` m.  "head_on": segments in opposite
  directions (cos < -0.7) within the threshold whose projections overlap;
  "blocking": the peer's position is within the threshold of my path ahead of
  me (not a peer driving away in my direction); "crossing": segments at an
  angle (|cos| <= 0.9) within the threshold.  ``pair_conflict`` looks from
  both robots (head_on first) so both see the same conflict.

Priority (``priority_wins``)
  A robot going somewhere before one going nowhere (no waypoints); then the
  older request first (smaller created_at; no request = +inf), then the
  smaller robot name.  Both robots compute it from the same keys, so they agree
  without a round of messages; the messages confirm it and carry the yield.

Protocol (``step``, one robot, one call per mind cycle)
  * a new conflict: send ``propose`` (my key); the higher-priority robot repeats
    it every ``repeat_s`` while the conflict lasts (message loss);
  * the lower-priority robot answers every ``propose`` with ``yield`` and waits
    (blocking, crossing) or steps aside (head_on: a pose ~``side_step`` m off
    its path, clear of the peer's path, in free space of the grid if given,
    then waits there);
  * the higher-priority robot goes once it has the yield (or a forfeit), or when
    the other is not moving; it still holds while the other's body stands on its
    path within ``threshold + hold_margin`` and moves, or stopped less than
    ``detour_after`` s ago (it is still getting out of the way), or stands in the way
    to its next waypoint;
  * waiting longer than ``forfeit_after`` s: send ``forfeit``, decision "replan"; the
    lower-priority robot then makes room as in a deadlock (back off, else step aside):
    a winner that says it moves but does not is held, by its protective field or a person;
  * a forfeit from the robot with the right of way hands it over: both turn the conflict's
    priority round (``Negotiation.conceded``) until the conflict ends, so a winner that
    waited ``forfeit_after`` s for a loser that cannot move lets it go first;
  * both robots stopped with a path for ``deadlock_timeout`` s while one waits for
    the other, or tries to get round or out of its way and is held there: a
    deadlock, counted once per conflict in ``TrafficState.deadlocks``;
    the lower-priority robot breaks it by routing round the standing winner to its own
    next waypoint (``detour_target``; dropped if the winner moves off), else by backing
    straight off or, with no room behind, pulling straight ahead (``back_off_target``: no
    turn, which the other robot this close would block; BREAK_EXTRA farther at each later
    break of the same deadlock), else by stepping aside, and tries again every
    ``deadlock_timeout`` while it lasts;
  * a winner still stopped by the same deadlock ``deadlock_timeout`` s after the loser had
    its turn to make room backs straight off itself (``TrafficState.retreat``), so the loser
    has room to turn; at the break after that it hands the loser the right of way (a
    forfeit) and gives way to it as the loser;
  * a robot held still on its way round a standing peer for ``deadlock_timeout`` s
    (each one's turn stopped by the protective field, the other this near) backs straight
    off from it (``TrafficState.retreat``: no turn, the point may lie on the peer's path),
    a deadlock too, and plans its way round anew from there;
  * a side step or back-off for one peer keeps clear of the other robots heard too;
  * the higher-priority robot whose next waypoint lies beyond a yielding robot that has
    stood on the way for ``detour_after`` s routes round it (``detour_target``: A* on
    the grid with every standing robot stamped in), to that waypoint, and broadcasts the
    way round as its intent; a lower-priority robot still waiting where the winner must
    pass or stop (its station) after ``2 detour_after`` s steps aside anew.

The decision for the mind is one of "go", "detour" (the points to drive
through to the next waypoint), "wait", "step_aside" (with the target pose, the
points to drive through, and where to rejoin the path) and "replan".
"""

from __future__ import annotations

import math
from typing import Iterable

from troca_drake import messages as msgs
from troca_drake import robot_geometry as geo
from troca_drake.interfaces import value_type, replace
from troca_drake.messages import (BOOL, COUNT, FLOAT, MAX_NAME, ROBOT, Field, FieldType, KindSpec, Message)
from troca_drake.mind.geometry import point_segment as _point_seg
from troca_drake.navigation import OccupancyGrid, line_of_sight, plan_route

INTENT, NEGOTIATE = "intent", "negotiate"
PROPOSE, YIELD, FORFEIT = "propose", "yield", "forfeit"
ACTIONS = (PROPOSE, YIELD, FORFEIT)
BLOCKING, HEAD_ON, CROSSING = "blocking", "head_on", "crossing"
GO, DETOUR, WAIT, STEP_ASIDE, REPLAN = "go", "detour", "wait", "step_aside", "replan"
SEVERITY = {GO: 0, DETOUR: 1, WAIT: 2, STEP_ASIDE: 3, REPLAN: 4}
MAX_WAYPOINTS = 4
BREAK_EXTRA = 0.75              # m farther back at each later break of the same deadlock
R = geo.FOOTPRINT_RADIUS
NO_REQUEST = math.inf            # created_at of a robot without a request

BACK_OFF_STEP = 0.75             # m between the points of a retreat (the base reverses up to 1 m)
HEAD_ON_COS = -0.7               # segments at least this opposed run against each other
CROSSING_COS = 0.9               # |cos| up to this: an angle, not a lane shared
FOLLOW_COS = 0.7                 # a peer moving this much along my direction is followed, not blocking
_EPS = 1e-6


def _short(value) -> str:
    try:
        text = repr(value)
    except Exception:  # a value whose repr raises is still reported
        text = f"<{type(value).__name__}>"
    return text if len(text) <= 40 else text[:37] + "..."


# ---- message kinds -------------------------------------------------------------------------

def _waypoints_problem(v) -> str | None:
    if not isinstance(v, tuple):
        return f"must be a tuple of (x, y) pairs, got {type(v).__name__}"
    if len(v) > MAX_WAYPOINTS:
        return f"too many waypoints ({len(v)} > {MAX_WAYPOINTS})"
    for i, item in enumerate(v):
        if not isinstance(item, tuple) or len(item) != 2:
            return f"[{i}] must be an (x, y) pair, got {_short(item)}"
        for axis, value in zip("xy", item):
            problem = FLOAT.check(value)
            if problem:
                return f"[{i}] {axis} {problem}"
    return None


def _action_problem(v) -> str | None:
    if not isinstance(v, str) or v not in ACTIONS:
        return f"must be one of {', '.join(ACTIONS)}, got {_short(v)}"
    return None


def _conflict_id_problem(v) -> str | None:
    if not isinstance(v, str):
        return f"must be a string, got {type(v).__name__} {_short(v)}"
    if not v:
        return "must not be empty"
    if len(v) > 2 * MAX_NAME + 1:
        return f"conflict id too long ({len(v)} > {2 * MAX_NAME + 1} characters)"
    return None


WAYPOINTS = FieldType(f"tuple[(x, y)] (at most {MAX_WAYPOINTS})", _waypoints_problem)
ACTION = FieldType("propose | yield | forfeit", _action_problem)
CONFLICT_ID = FieldType("conflict id", _conflict_id_problem)

if INTENT not in msgs.SCHEMAS:
    msgs.register_kind(KindSpec(
        INTENT, (ROBOT,), (ROBOT,),
        (Field("x", FLOAT, doc="m, map frame"), Field("y", FLOAT, doc="m"), Field("theta", FLOAT, doc="rad"),
         Field("waypoints", WAYPOINTS, doc="the next (x, y) of the robot's path, at most 4"),
         Field("created_at", FLOAT, doc="s, creation time of the request it serves (ignored if request_id 0)"),
         Field("request_id", COUNT, doc="the request it serves, 0 for none"),
         Field("moving", BOOL)),
        "TROCA traffic: a robot's position, next path and priority key, broadcast to the other robots."))
if NEGOTIATE not in msgs.SCHEMAS:
    msgs.register_kind(KindSpec(
        NEGOTIATE, (ROBOT,), (ROBOT,),
        (Field("action", ACTION), Field("conflict", CONFLICT_ID, doc="'a|b', the two names sorted"),
         Field("created_at", FLOAT, doc="the sender's priority key"), Field("request_id", COUNT)),
        "TROCA traffic: propose / yield / forfeit about a conflict between two robots."))


def conflict_id(a: str, b: str) -> str:
    """The id both robots give the conflict between `a` and `b`."""
    return "|".join(sorted((a, b)))


def intent_message(sender, recipient, msg_id, sent_at, x, y, theta, waypoints, created_at, request_id, moving):
    return msgs.make(INTENT, sender, recipient, msg_id, sent_at, x=float(x), y=float(y), theta=float(theta),
                     waypoints=tuple((float(a), float(b)) for a, b in waypoints)[:MAX_WAYPOINTS],
                     created_at=float(created_at), request_id=int(request_id), moving=bool(moving))


def negotiate_message(sender, recipient, msg_id, sent_at, action, conflict, created_at, request_id):
    return msgs.make(NEGOTIATE, sender, recipient, msg_id, sent_at, action=action, conflict=conflict,
                     created_at=float(created_at), request_id=int(request_id))


def to_message(outgoing: tuple, sender: str, msg_id: int, sent_at: float) -> Message:
    """One (kind, recipient, fields) of `step`'s outgoing as a Message."""
    kind, recipient, fields = outgoing
    return msgs.make(kind, sender, recipient, msg_id, sent_at, **dict(fields))


# ---- peers ------------------------------------------------------------------------------------

@value_type
class PeerIntent:
    """What a robot announced: pose, next waypoints, priority key (created_at, request_id, name)."""

    name: str
    x: float
    y: float
    theta: float = 0.0
    waypoints: tuple = ()         # ((x, y), ...), at most MAX_WAYPOINTS
    priority: tuple = (NO_REQUEST, 0, "")
    moving: bool = False
    heard_at: float = 0.0

    @property
    def xy(self) -> tuple[float, float]:
        return (self.x, self.y)


def priority_key(created_at: float, request_id: int, name: str) -> tuple:
    """(created_at, request_id, name); no request (id 0) counts as created at +inf."""
    return (float(created_at) if int(request_id) > 0 else NO_REQUEST, int(request_id), name)


def make_intent(name: str, pose, waypoints=(), created_at: float = 0.0, request_id: int = 0,
                moving: bool = False, heard_at: float = 0.0) -> PeerIntent:
    """A robot's own intent (what the mind builds from its Percept and plan)."""
    return PeerIntent(name, float(pose[0]), float(pose[1]), float(pose[2]) if len(pose) > 2 else 0.0,
                      tuple((float(a), float(b)) for a, b in waypoints)[:MAX_WAYPOINTS],
                      priority_key(created_at, request_id, name), bool(moving), float(heard_at))


def intent_fields(me: PeerIntent) -> tuple:
    """The body of my `intent` broadcast, as ((name, value), ...)."""
    created_at, request_id, _ = me.priority
    return (("x", float(me.x)), ("y", float(me.y)), ("theta", float(me.theta)),
            ("waypoints", tuple((float(a), float(b)) for a, b in me.waypoints)[:MAX_WAYPOINTS]),
            ("created_at", float(created_at) if math.isfinite(created_at) else 0.0),
            ("request_id", int(request_id)), ("moving", bool(me.moving)))


def _message_of(entry) -> Message | None:
    if isinstance(entry, Message):
        return entry
    if isinstance(entry, tuple) and len(entry) == 2 and isinstance(entry[1], Message):
        return entry[1]        # (seq, Message) as the socket delivers them
    return None


def intent_from_message(m: Message) -> PeerIntent | None:
    """The PeerIntent a valid `intent` message announces (heard at its sent_at), or None."""
    if not isinstance(m, Message) or m.kind != INTENT or msgs.validate(m) is not None:
        return None
    body = m.as_dict()
    return PeerIntent(m.sender, float(body["x"]), float(body["y"]), float(body["theta"]),
                      tuple((float(a), float(b)) for a, b in body["waypoints"]),
                      priority_key(body["created_at"], body["request_id"], m.sender),
                      bool(body["moving"]), float(m.sent_at))


def peers_from_messages(previous: tuple, messages: Iterable, t: float, timeout: float,
                        me: str = "") -> tuple:
    """The latest intent per robot (sorted by name), dropping robots silent for more than `timeout` s.

    `messages` may hold Messages or (seq, Message) pairs, of any kind (only valid
    `intent`s count, `me`'s own excluded).  A robot is heard at its message's
    sent_at, so a window of messages read again does not refresh it.
    """
    latest: dict[str, PeerIntent] = {p.name: p for p in previous if isinstance(p, PeerIntent)}
    for entry in messages:
        m = _message_of(entry)
        if m is None or m.kind != INTENT or not isinstance(m.sender, str) or m.sender == me:
            continue
        old = latest.get(m.sender)
        if old is not None and isinstance(m.sent_at, float) and m.sent_at < old.heard_at:
            continue       # older than what was heard: the window re-read, no need to validate again
        intent = intent_from_message(m)
        if intent is None:
            continue
        if old is None or intent.heard_at >= old.heard_at:
            latest[intent.name] = intent
    return tuple(p for _, p in sorted(latest.items()) if t - p.heard_at <= timeout and p.name != me)


def priority_wins(a, b) -> bool:
    """Whether `a` goes before `b` (PeerIntents or priority keys): older request, then smaller name."""
    ka = a.priority if isinstance(a, PeerIntent) else tuple(a)
    kb = b.priority if isinstance(b, PeerIntent) else tuple(b)
    return (ka[0], ka[-1]) < (kb[0], kb[-1])


# ---- geometry -------------------------------------------------------------------------------------

def threshold(clearance: float) -> float:
    """Centre distance below which two footprints come closer than `clearance`."""
    return 2.0 * R + float(clearance)


def _path(p: PeerIntent, horizon: float = math.inf) -> list[tuple[float, float]]:
    """The robot's position then its waypoints, cut at `horizon` m of travel (repeated points dropped)."""
    points = [p.xy]
    left = horizon
    for w in p.waypoints:
        a = points[-1]
        d = math.hypot(w[0] - a[0], w[1] - a[1])
        if d < _EPS:
            continue
        if d >= left:
            points.append((a[0] + (w[0] - a[0]) * left / d, a[1] + (w[1] - a[1]) * left / d))
            break
        points.append((float(w[0]), float(w[1])))
        left -= d
    return points


def _cross(u, v) -> float:
    return u[0] * v[1] - u[1] * v[0]


def _seg_seg(a0, a1, b0, b1) -> tuple[float, float, float]:
    """Distance between segments a0-a1 and b0-b1 and the parameters (ua, ub) of the closest points."""
    d1 = (a1[0] - a0[0], a1[1] - a0[1])
    d2 = (b1[0] - b0[0], b1[1] - b0[1])
    den = _cross(d1, d2)
    if abs(den) > 1e-12:
        w = (b0[0] - a0[0], b0[1] - a0[1])
        ua, ub = _cross(w, d2) / den, _cross(w, d1) / den
        if 0.0 <= ua <= 1.0 and 0.0 <= ub <= 1.0:
            return 0.0, ua, ub
    options = []
    d, u = _point_seg(a0, b0, b1)
    options.append((d, 0.0, u))
    d, u = _point_seg(a1, b0, b1)
    options.append((d, 1.0, u))
    d, u = _point_seg(b0, a0, a1)
    options.append((d, u, 0.0))
    d, u = _point_seg(b1, a0, a1)
    options.append((d, u, 1.0))
    return min(options)


def _polyline_distance(p, points) -> tuple[float, float, int]:
    """Distance from p to the polyline, the arc length of the closest point, and its segment index."""
    best = (math.hypot(p[0] - points[0][0], p[1] - points[0][1]), 0.0, 0)
    s = 0.0
    for i, (a, b) in enumerate(zip(points[:-1], points[1:])):
        length = math.hypot(b[0] - a[0], b[1] - a[1])
        d, u = _point_seg(p, a, b)
        if d < best[0] - 1e-12:
            best = (d, s + u * length, i)
        s += length
    return best


def _unit(a, b) -> tuple[float, float, float]:
    dx, dy = b[0] - a[0], b[1] - a[1]
    n = math.hypot(dx, dy)
    return (dx / n, dy / n, n) if n > _EPS else (0.0, 0.0, 0.0)


def conflict(me: PeerIntent, peer: PeerIntent, clearance: float = 0.3, horizon: float = 4.0) -> str | None:
    """How `peer` is in the way of my next path: "head_on", "blocking", "crossing" or None.

    `clearance` is the free gap kept between the two footprints (radius
    FOOTPRINT_RADIUS each); only the first `horizon` m of each path count.
    """
    thr = threshold(clearance)
    mine = _path(me, horizon)
    if len(mine) < 2:
        return None                         # I am going nowhere: nothing of mine is in the way
    theirs = _path(peer, horizon)
    pairs = []
    for i, (a0, a1) in enumerate(zip(mine[:-1], mine[1:])):
        ux, uy, la = _unit(a0, a1)
        for j, (b0, b1) in enumerate(zip(theirs[:-1], theirs[1:])):
            vx, vy, lb = _unit(b0, b1)
            if la < 0.05 or lb < 0.05:
                continue
            d, ua, ub = _seg_seg(a0, a1, b0, b1)
            if d >= thr:
                continue
            cos = ux * vx + uy * vy
            pairs.append((i, j, cos, ua, ub))
            if cos < HEAD_ON_COS:
                p0 = (b0[0] - a0[0]) * ux + (b0[1] - a0[1]) * uy
                p1 = (b1[0] - a0[0]) * ux + (b1[1] - a0[1]) * uy
                if min(max(p0, p1), la) - max(min(p0, p1), 0.0) > _EPS:
                    return HEAD_ON
    d, s, i = _polyline_distance(peer.xy, mine)
    if d < thr and s > _EPS:
        ux, uy, _ = _unit(mine[i], mine[i + 1])
        vx, vy, lb = _unit(theirs[0], theirs[1]) if len(theirs) > 1 else (0.0, 0.0, 0.0)
        if not (peer.moving and lb > 0.0 and ux * vx + uy * vy > FOLLOW_COS):
            return BLOCKING
    for i, j, cos, ua, ub in pairs:
        if abs(cos) <= CROSSING_COS and not (i == 0 and j == 0 and ua < _EPS and ub < _EPS):
            return CROSSING
    return None


def pair_conflict(me: PeerIntent, peer: PeerIntent, clearance: float = 0.3, horizon: float = 4.0) -> str | None:
    """The conflict between two robots as both see it: head_on if either sees one, else mine, else theirs."""
    # Each path stays within `horizon` of its robot: robots farther apart than both horizons
    # and the threshold cannot be in each other's way (1 cm spares the cut points' rounding).
    if math.hypot(me.x - peer.x, me.y - peer.y) >= 2.0 * horizon + threshold(clearance) + 0.01:
        return None
    a = conflict(me, peer, clearance, horizon)
    b = conflict(peer, me, clearance, horizon)
    if HEAD_ON in (a, b):
        return HEAD_ON
    return a or b


def on_my_path(me: PeerIntent, peer: PeerIntent, clearance: float, horizon: float, near: float) -> bool:
    """The peer's body stands on my path ahead (within the threshold) and within `near` m of me."""
    mine = _path(me, horizon)
    if len(mine) < 2:
        return False
    d, s, _ = _polyline_distance(peer.xy, mine)
    return d < threshold(clearance) and s > _EPS and math.hypot(peer.x - me.x, peer.y - me.y) < near


# ---- parameters, state, decision ------------------------------------------------------------------

@value_type
class TrafficParams:
    clearance: float = 0.3         # m, free gap kept between two footprints (centres 2 R + clearance)
    horizon: float = 4.0           # m of each path checked for conflicts
    peer_timeout: float = 3.0      # s, an intent older than this is forgotten
    intent_period: float = 0.5     # s between intent broadcasts (and at every change of `moving`)
    repeat_s: float = 1.0          # s between repeated proposes while a conflict lasts
    forfeit_after: float = 20.0    # s of waiting before forfeiting and replanning
    deadlock_timeout: float = 6.0  # s both robots stopped, one waiting for the other: a deadlock
    side_step: float = 1.0         # m, smallest lateral offset of a side step
    side_step_max: float = 2.0     # m, largest lateral offset tried
    side_step_increment: float = 0.25   # m between offsets and between stations along the path
    back_max: float = 3.0          # m, how far back along my heading a side step may start
    hold_margin: float = 1.5       # m beyond the threshold: a winner holds for a peer on its path this near
    aside_tolerance: float = 0.1   # m, a side-step target counts as reached (targets keep this much extra room)
    pass_clearance: float = -1.0   # m, gap kept from the peer's path by a side step (< 0: `clearance`); a
                                   # smaller one lets robots pass in a corridor only a little wider than two
    detour_after: float = 4.0      # s a yielding peer stands on my way before I route around it; twice
                                   # that, a loser standing in the winner's way steps aside anew
    detour_timeout: float = 30.0   # s a detour may take before it is given up (and may be planned anew)


@value_type
class Negotiation:
    """One conflict with one peer, as this robot tracks it."""

    peer: str
    conflict_id: str
    kind: str                      # blocking, head_on, crossing
    wins: bool                     # my priority wins
    since: float
    last_propose: float = -math.inf
    yielded: bool = False          # the peer yielded (or forfeited) to me
    wait_since: float = -1.0       # my current wait started, -1 when not waiting
    stopped_since: float = -1.0    # both stopped since, -1 when one moves
    aside: tuple = ()              # (x, y, theta) I step aside to, () for none
    aside_reached: bool = False
    still_since: float = -1.0      # the peer stands (not moving) since, -1 while it moves
    in_way_since: float = -1.0     # (loser) I stand in the winner's way since, -1 when not
    breaks: int = 0                # deadlock breaks in this conflict so far (> 0: a deadlock, counted once)
    conceded: bool = False         # the right of way changed hands (a forfeit by whoever had it):
                                   # `wins` is then the reverse of the priority, to the conflict's end


@value_type
class Decision:
    """What the robot should do now."""

    action: str = GO               # go, detour, wait, step_aside, replan
    target: tuple | None = None    # step_aside: the (x, y, theta) to stand at; detour: the point to reach
    via: tuple = ()                # step_aside, detour: (x, y) points to drive through before the target
    rejoin: tuple | None = None    # step_aside: (x, y) where to come back onto the path
    rejoin_index: int = 0          # step_aside: index in my waypoints of the first point after `rejoin`
    peer: str = ""                 # the robot it concerns
    conflict: str = ""
    note: str = ""
    reverse: bool = False          # step_aside: drive there backwards (back_off_target; straight too)
    straight: bool = False         # step_aside: straight along my heading, back or ahead, no turn (back_off_target)


@value_type
class TrafficState:
    negotiations: tuple = ()       # Negotiation, by peer name
    heard: tuple = ()              # (sender, sent_at, msg_id) of the last negotiate handled from each
    last_intent: float = -math.inf
    last_moving: bool = False
    aside: Decision | None = None  # the side step under way (its Decision), kept until the conflict ends
    detour: Decision | None = None # the detour under way (its Decision), kept until reached or timed out
    detour_since: float = -1.0
    detour_from: tuple = ()        # (x, y) where the detour began
    retreat: Decision | None = None  # a straight back-off of my own from a held detour (below)
    held_since: float = -1.0       # I stand still with a detour or retreat under way since, -1 when not
    deadlocks: int = 0             # deadlocks detected
    detours: int = 0               # detours planned
    forfeits: int = 0              # forfeits sent
    forfeits_heard: int = 0
    proposals: int = 0             # proposes sent
    yields: int = 0                # yields sent
    decision: str = GO


# ---- side step ---------------------------------------------------------------------------------------

def _free(grid: OccupancyGrid | None, xy) -> bool:
    return grid is None or grid.is_free(grid.cell_of(xy[0], xy[1]))


def _sight(grid: OccupancyGrid | None, a, b) -> bool:
    return grid is None or line_of_sight(grid, (float(a[0]), float(a[1])), (float(b[0]), float(b[1])))


def _clear_of_others(others, target, legs, room: float, thr: float) -> bool:
    """Whether a step's target keeps `room` from each robot of `others`, and the way there
    (legs (a, b) from where I stand) `thr` from them, or no nearer than I stand already: a
    robot giving way must not back or step into a third robot, nor through its peer (three
    robots at a shelf's end once gave way to each other into a standstill)."""
    for q in others:
        if math.hypot(target[0] - q.x, target[1] - q.y) < room:
            return False
        limit = min(thr, math.hypot(legs[0][0][0] - q.x, legs[0][0][1] - q.y) - _EPS)
        if any(_point_seg((q.x, q.y), a, b)[0] < limit for a, b in legs):
            return False
    return True


def passing_clearance(params: TrafficParams) -> float:
    """The gap kept between two robots passing each other (a side step's room, the winner's hold)."""
    return params.pass_clearance if params.pass_clearance >= 0 else params.clearance


def side_step_target(me: PeerIntent, peer: PeerIntent, params: TrafficParams = TrafficParams(),
                     grid: OccupancyGrid | None = None, others: tuple = ()) -> Decision | None:
    """A pose off my path, ~side_step m to one side, clear of the peer and its path: the cheapest found.

    Stations: along my path ahead (every side_step_increment m, up to the
    horizon, staying the threshold away from the peer) and straight back along
    my heading (up to back_max m, costing half a metre more).  From each, lateral
    offsets from side_step to side_step_max, right side first.  A target must be
    threshold + aside_tolerance away from the peer's path and position (so a
    robot stopped just short of it is clear too); with a grid (the
    inflated planning grid, a free cell fits the robot's centre) the station and
    target must be free and in line of sight.  The ``others`` (the robots other than the
    peer) must be as clear of the target, and the way there no nearer to them than the
    threshold or than I stand now (``_clear_of_others``).  None when nothing fits.
    """
    thr = threshold(params.clearance)
    room = threshold(passing_clearance(params)) + params.aside_tolerance   # the target keeps clear even if stopped short of it
    inc = max(0.05, params.side_step_increment)
    mine = _path(me, params.horizon)
    theirs = _path(peer)
    heading0 = _unit(mine[0], mine[1])[:2] if len(mine) > 1 else (math.cos(me.theta), math.sin(me.theta))
    stations = []                  # (cost, backward, s, station, heading, via, rejoin_index)
    stations.append((0.0, False, 0.0, mine[0], heading0, (), 0))
    s0 = 0.0
    for i, (a, b) in enumerate(zip(mine[:-1], mine[1:])):
        ux, uy, length = _unit(a, b)
        k = 1
        while True:
            s = k * inc
            if s - s0 > length + _EPS:
                break
            if s > s0 + _EPS:
                u = min(s - s0, length)
                st = (a[0] + ux * u, a[1] + uy * u)
                stations.append((s, False, s, st, (ux, uy), tuple(mine[1:i + 1]) + (st,), i))
            k += 1
        s0 += length
    k = 1
    while k * inc <= params.back_max + _EPS:
        s = k * inc
        st = (mine[0][0] - heading0[0] * s, mine[0][1] - heading0[1] * s)
        stations.append((s + 0.5, True, -s, st, heading0, (st,), 0))
        k += 1
    offsets = []
    o = params.side_step
    while o <= params.side_step_max + _EPS:
        offsets.append(o)
        o += inc
    candidates = []
    for cost, backward, s, st, (hx, hy), via, idx in stations:
        for o in offsets:
            for side, (nx, ny) in enumerate(((hy, -hx), (-hy, hx))):      # right, then left
                candidates.append((cost + o, backward, side, abs(s), o, st, (hx, hy), via, idx, nx, ny))
    candidates.sort(key=lambda c: c[:5])
    checked_station: dict = {}
    for total, backward, side, _, o, st, (hx, hy), via, idx, nx, ny in candidates:
        key = (round(st[0], 9), round(st[1], 9))
        if key not in checked_station:
            ok = math.hypot(st[0] - peer.x, st[1] - peer.y) >= thr and _free(grid, st)
            if ok and backward:
                ok = _sight(grid, mine[0], st)
            checked_station[key] = ok
        if not checked_station[key]:
            continue
        target = (st[0] + nx * o, st[1] + ny * o)
        if math.hypot(target[0] - peer.x, target[1] - peer.y) < room:
            continue
        if len(theirs) > 1 and _polyline_distance(target, theirs)[0] < room:
            continue
        if not _free(grid, target) or not _sight(grid, st, target):
            continue
        way = ((me.x, me.y),) + tuple(via) + (st, target)
        if others and not _clear_of_others(others, target, tuple(zip(way[:-1], way[1:])), room, thr):
            continue
        if backward and not _clear_of_others((peer,), target, ((mine[0], st),), room, thr):
            continue     # a station behind me is no way out when the peer is there
        via_points = tuple(v for v in via if math.hypot(v[0] - me.x, v[1] - me.y) > _EPS)
        return Decision(STEP_ASIDE, (float(target[0]), float(target[1]), math.atan2(hy, hx)),
                        tuple((float(a), float(b)) for a, b in via_points), (float(st[0]), float(st[1])),
                        int(idx), peer.name, "", f"stepping aside for {peer.name}")
    return None


def back_off_target(me: PeerIntent, peer: PeerIntent, params: TrafficParams = TrafficParams(),
                    grid: OccupancyGrid | None = None, others: tuple = (),
                    clear_of_path: bool = True, extra: float = 0.0) -> Decision | None:
    """Where to back off to break a deadlock (two robots stopped close, each on the
    other's way): straight back along my heading, keeping it, to the nearest point (every
    side_step_increment m, up to back_max) that is free, in line of sight, and as clear of
    the peer and its path as a side step's target, and of the ``others`` (side_step_target);
    else, the same way, straight ahead.  None if none.  ``clear_of_path=False`` asks only
    for room to turn: the point may lie on the peer's path (a winner backing off along it,
    which it then leaves by a detour).

    Straight, because the base then drives without turning: a turn in place sweeps a
    circle that the other robot, this close, is inside of, and the protective field would
    stop it.  The base reaches goals up to 1 m behind it that way, so the retreat goes
    through points BACK_OFF_STEP apart.  Ahead, when the peer stands behind my side:
    seed 13, 940 s, troca_1's side step began with a 96 degree turn its field stopped, the
    winner 1.1 m off, and backing would have come nearer it; both stood for 180 s.
    ``extra`` m more room from the peer: a deadlock that a first back-off did not break
    may need the peer to back off too, and it needs room behind it."""
    room = threshold(passing_clearance(params)) + params.aside_tolerance
    peer_room = room + extra
    inc = max(0.05, params.side_step_increment)
    theirs = _path(peer)
    steps = int(math.floor(params.back_max / inc + _EPS))
    for sign, k in [(-1.0, k) for k in range(1, steps + 1)] + [(1.0, k) for k in range(1, steps + 1)]:
        d = k * inc
        ux, uy = sign * math.cos(me.theta), sign * math.sin(me.theta)
        target = (me.x + ux * d, me.y + uy * d)
        if math.hypot(target[0] - peer.x, target[1] - peer.y) < peer_room:
            continue
        if clear_of_path and len(theirs) > 1 and _polyline_distance(target, theirs)[0] < room:
            continue
        if not _free(grid, target) or not _sight(grid, (me.x, me.y), target):
            continue
        # Away from the peer too: a peer behind me leaves nothing to back off to.
        if not _clear_of_others((peer,) + tuple(others), target, (((me.x, me.y), target),), room,
                                threshold(params.clearance)):
            continue
        n = math.ceil(d / BACK_OFF_STEP - _EPS) if sign < 0 else 1
        via = tuple((float(me.x + ux * d * i / n), float(me.y + uy * d * i / n)) for i in range(1, n))
        note = f"backing off for {peer.name}" if sign < 0 else f"pulling ahead for {peer.name}"
        return Decision(STEP_ASIDE, (float(target[0]), float(target[1]), float(me.theta)), via,
                        (float(me.x), float(me.y)), 0, peer.name, "", note, reverse=sign < 0, straight=True)
    return None


# ---- the state machine ------------------------------------------------------------------------------

def _ahead(start, points: tuple, xy) -> tuple:
    """The points of the polyline start -> points still ahead of a robot at `xy` (nearest leg on)."""
    legs = [tuple(start)] + [tuple(q) for q in points]
    best = min(range(len(legs) - 1), key=lambda i: _point_seg(xy, legs[i], legs[i + 1])[0]) if len(legs) > 1 else 0
    return tuple(legs[best + 1:])


def stands_in_my_way(me: PeerIntent, peer: PeerIntent, params: TrafficParams) -> bool:
    """The peer's body stands on my path to my next waypoint, where I cannot pass it: nearest
    to the leg some way along it (aside_tolerance), not abeam of where I stand, whose leg
    then only takes me farther from it."""
    if not me.waypoints:
        return False
    leg = [me.xy, tuple(me.waypoints[0])]
    d, s, _ = _polyline_distance(peer.xy, leg)
    return d < threshold(passing_clearance(params)) and s > params.aside_tolerance


def room_to_make(me: PeerIntent, peer: PeerIntent, params: TrafficParams, grid: OccupancyGrid | None,
                 others: tuple = (), extra: float = 0.0) -> Decision | None:
    """How a loser that stands close makes room: straight back off first (stopped this close, a
    side step's turn in place would sweep into the other robot, and the protective field would
    hold it), else a side step; None when neither has room.  ``extra``: farther back first
    (back_off_target)."""
    return (back_off_target(me, peer, params, grid, others, extra=extra)
            or (back_off_target(me, peer, params, grid, others) if extra > 0.0 else None)
            or side_step_target(me, peer, params, grid, others))


def detour_target(me: PeerIntent, peer: PeerIntent, params: TrafficParams, grid: OccupancyGrid,
                  others: tuple = ()) -> Decision | None:
    """A route around a peer that stands on my way to my next waypoint, to that waypoint.

    Every robot standing still (the peer and `others` not moving) is a disc of radius
    ``threshold(clearance)`` stamped into the inflated grid, which keeps my centre that far
    from theirs (the conflict's own gap, wider than a squeeze past); A* routes on it.
    None when the waypoint is itself inside a disc or no route exists.  The route ends at my next waypoint, so the errand carries on
    from there (its step to that point succeeds at once).
    """
    goal = (float(me.waypoints[0][0]), float(me.waypoints[0][1]))
    radius = threshold(params.clearance)
    standing = (peer,) + tuple(o for o in others if not o.moving)
    if any(math.hypot(goal[0] - q.x, goal[1] - q.y) < radius for q in standing):
        return None
    route = plan_route(grid.with_discs([(q.x, q.y) for q in standing], radius), me.xy, goal)
    if not route:
        return None
    points = [me.xy] + [tuple(w) for w in route]
    # The route keeps the gap to a cell; its first leg may start nearer (I crept up to the
    # peer), and then must not come nearer still.
    start = math.hypot(me.x - peer.x, me.y - peer.y)
    for i, (a, b) in enumerate(zip(points[:-1], points[1:])):
        limit = (min(radius, start) if i == 0 else radius) - grid.resolution
        if _point_seg((peer.x, peer.y), a, b)[0] < limit:
            return None
    heading = math.atan2(goal[1] - points[-2][1], goal[0] - points[-2][0])
    return Decision(DETOUR, target=(goal[0], goal[1], heading), via=tuple(points[1:-1]), peer=peer.name,
                    note=f"passing {peer.name}")


def _negotiations_in(messages: Iterable, me: str, heard: dict) -> tuple[dict, dict]:
    """New valid `negotiate` messages to `me`: {sender: [(action, conflict id), ...]} and the updated marks."""
    fresh = []
    for entry in messages:
        m = _message_of(entry)
        if m is None or m.kind != NEGOTIATE or m.recipient != me or m.sender == me or msgs.validate(m):
            continue
        fresh.append(m)
    fresh.sort(key=lambda m: (m.sent_at, m.sender, m.msg_id))
    events: dict[str, list] = {}
    heard = dict(heard)
    for m in fresh:
        mark = (m.sent_at, m.msg_id)
        if m.sender in heard and mark <= heard[m.sender]:
            continue
        heard[m.sender] = mark
        events.setdefault(m.sender, []).append((m.get("action"), m.get("conflict")))
    return events, heard


def negotiation(me: PeerIntent, peer: str, action: str) -> tuple:
    """The outgoing (kind, recipient, fields) of my `negotiate` `action` to `peer`."""
    created_at, request_id, _ = me.priority
    return (NEGOTIATE, peer, (("action", action), ("conflict", conflict_id(me.name, peer)),
                              ("created_at", float(created_at) if math.isfinite(created_at) else 0.0),
                              ("request_id", int(request_id))))


def step(state: TrafficState, me: PeerIntent, peers: tuple, inbox_negotiations: Iterable, t: float,
         params: TrafficParams = TrafficParams(), grid: OccupancyGrid | None = None):
    """One cycle of the negotiation for robot `me`: (TrafficState, Decision, outgoing).

    `peers` are the PeerIntents heard (``peers_from_messages``); `inbox_negotiations`
    the messages (or (seq, Message) pairs) received, of which the valid `negotiate`s
    to `me` count, each once.  `outgoing` is a tuple of (kind, recipient, fields).
    `grid` is the inflated planning grid side steps must land in (optional).
    """
    t = float(t)
    out: list[tuple] = []
    if me.moving != state.last_moving or t - state.last_intent >= params.intent_period:
        out.append((INTENT, msgs.BROADCAST, intent_fields(me)))
        state = replace(state, last_intent=t, last_moving=me.moving)
    events, heard = _negotiations_in(inbox_negotiations, me.name, {s: (a, b) for s, a, b in state.heard})
    state = replace(state, heard=tuple(sorted((s, a, b) for s, (a, b) in heard.items())))
    previous = {n.peer: n for n in state.negotiations}
    fresh = sorted((p for p in peers if isinstance(p, PeerIntent) and p.name != me.name
                    and t - p.heard_at <= params.peer_timeout), key=lambda p: p.name)
    negotiations = []
    decisions: list[Decision] = []
    deadlocks, forfeits, heard_forfeits = state.deadlocks, state.forfeits, state.forfeits_heard
    proposals, yields = state.proposals, state.yields
    aside = state.aside
    detour, detour_since, detours, detour_from = state.detour, state.detour_since, state.detours, state.detour_from
    if detour is not None and (math.hypot(me.x - detour.target[0], me.y - detour.target[1]) <= 2 * params.aside_tolerance
                               or t - detour_since >= params.detour_timeout):
        detour = None                  # reached (the errand goes on from there) or given up
    retreat = state.retreat
    held = (detour is not None or retreat is not None) and not me.moving
    held_since = (state.held_since if state.held_since >= 0 else t) if held else -1.0
    if retreat is not None and (math.hypot(me.x - retreat.target[0], me.y - retreat.target[1])
                                <= params.aside_tolerance or (held and t - held_since >= params.deadlock_timeout)):
        retreat, held_since = None, -1.0   # backed off (or held there too): the errand goes on
    if detour is not None:
        # What I tell the others is the way round, so the robot I pass sees it is out of my way.
        me = replace(me, waypoints=_ahead(detour_from, detour.via + (detour.target[:2],), me.xy)[:MAX_WAYPOINTS])

    def others(p: PeerIntent) -> tuple:
        return tuple(q for q in fresh if q.name != p.name)

    for p in fresh:
        cid = conflict_id(me.name, p.name)
        got = [a for a, c in events.get(p.name, ()) if c == cid]
        heard_forfeits += got.count(FORFEIT)
        kind = pair_conflict(me, p, params.clearance, params.horizon)
        if kind is None:
            continue                                   # no conflict (any more): the negotiation ends
        # A robot going nowhere gives way to one with somewhere to go, whatever their requests'
        # ages: an idle robot on a station kept another from it 1200 s (paper_factory, a_side).
        base = bool(me.waypoints) if bool(me.waypoints) != bool(p.waypoints) else priority_wins(me, p)
        n = previous.get(p.name)
        if n is None:
            n = Negotiation(p.name, cid, kind, base, since=t)
        if FORFEIT in got and base == n.conceded:
            n = replace(n, conceded=not n.conceded)     # the one with the right of way handed it to me
        wins = base != n.conceded
        n = replace(n, kind=kind, wins=wins)
        if YIELD in got or FORFEIT in got:
            n = replace(n, yielded=True)
        # Messages: propose on a new conflict, the winner again every repeat_s; the loser yields to each propose.
        if n.last_propose == -math.inf or (wins and t - n.last_propose >= params.repeat_s):
            out.append(negotiation(me, p.name, PROPOSE))
            proposals += 1
            n = replace(n, last_propose=t)
        if not wins and PROPOSE in got:
            out.append(negotiation(me, p.name, YIELD))
            yields += 1
        # Decision for this peer.
        note = ""
        n = replace(n, still_since=(n.still_since if n.still_since >= 0 else t) if not p.moving else -1.0)
        if wins:
            act = GO if (n.yielded or not p.moving) else WAIT
            note = "has right of way" if act == GO else f"awaiting {p.name}'s answer"
            # A peer on my path near me is still getting out of my way while it moves, and a
            # little after; one that stands, and is not in the way itself (the detour below is
            # for that), does not hold me: seed 13, 940 s, a winner waited 180 s for a loser
            # whose side step its field held, the loser 1.1 m off its path's start.
            getting_out = p.moving or (n.still_since >= 0 and t - n.still_since < params.detour_after)
            if act == GO and on_my_path(me, p, params.clearance, params.horizon,
                                        threshold(passing_clearance(params)) + params.hold_margin) \
                    and (getting_out or stands_in_my_way(me, p, params)):
                act, note = WAIT, f"{p.name} still on my path"
            # A yielding robot that stays on my way (it found no room, or a third robot holds
            # it): I go round it rather than stand behind it (paper_factory: troca_3 waited on
            # the north aisle for troca_2 for 200 s, troca_2 creeping up to it and back).
            if detour is not None and detour.peer == p.name:
                act, note = DETOUR, detour.note
            elif detour is None and grid is not None and kind != CROSSING and n.still_since >= 0 \
                    and t - n.still_since >= params.detour_after and stands_in_my_way(me, p, params):
                found = detour_target(me, p, params, grid, others(p))
                if found is not None:
                    detour, detour_since, detours = replace(found, conflict=kind), t, detours + 1
                    detour_from = me.xy
                    act, note = DETOUR, found.note
        elif detour is not None and detour.peer == p.name:
            # My way round a winner that stood in my way (planned at a deadlock), while it stands.
            if p.moving:
                detour = None
                act, note = WAIT, f"yielding to {p.name}: it moves again"
            else:
                act, note = DETOUR, detour.note
        elif n.aside:
            if n.aside_reached or math.hypot(me.x - n.aside[0], me.y - n.aside[1]) <= params.aside_tolerance:
                n = replace(n, aside_reached=True)
                act, note = WAIT, f"aside for {p.name}"
            else:
                backing = aside is not None and aside.peer == p.name and aside.reverse
                act, note = STEP_ASIDE, f"{'backing off' if backing else 'stepping aside'} for {p.name}"
        elif kind == HEAD_ON:
            target = side_step_target(me, p, params, grid, others(p))
            if target is not None:
                n = replace(n, aside=target.target, aside_reached=False)
                aside = replace(target, conflict=kind)
                act, note = STEP_ASIDE, target.note
            else:
                act, note = WAIT, f"yielding to {p.name}, no room to step aside"
        else:
            act, note = WAIT, f"yielding to {p.name}"
        if not wins:
            # Waiting, aside or not, where the winner must pass or stop (its next waypoint, or the
            # way there): after twice detour_after (the winner may route round me first), I step
            # aside anew, clear of its present path.  paper_factory: troca_3 waited "aside"
            # 0.6 m from troca_2's shelf station for 1200 s, troca_2 creeping up to it and back.
            in_way = act == WAIT and stands_in_my_way(p, me, params)
            n = replace(n, in_way_since=(n.in_way_since if n.in_way_since >= 0 else t) if in_way else -1.0)
            if in_way and t - n.in_way_since >= 2 * params.detour_after:
                target = (side_step_target(me, p, params, grid, others(p))
                          or back_off_target(me, p, params, grid, others(p)))
                n = replace(n, in_way_since=t)
                if target is not None and target.target != n.aside:
                    n = replace(n, aside=target.target, aside_reached=False)
                    aside = replace(target, conflict=kind, note=f"out of {p.name}'s way: {target.note}")
                    act, note = STEP_ASIDE, aside.note
        n = replace(n, wait_since=(n.wait_since if n.wait_since >= 0 else t) if act == WAIT else -1.0)
        # Deadlock: both stopped with somewhere to go, one waiting for the other or trying to
        # get round or out of its way and held there (paper_factory seed 23: a winner's detour
        # and a loser's side step, each turn stopped by the protective field with the other
        # 1 m off, stood for 1600 s).  A robot at work on its errand (GO) is not stuck.
        stopped = act in (WAIT, DETOUR, STEP_ASIDE) and not me.moving and not p.moving \
            and bool(me.waypoints) and bool(p.waypoints)
        n = replace(n, stopped_since=(n.stopped_since if n.stopped_since >= 0 else t) if stopped else -1.0)
        # Counted once per conflict; broken again every deadlock_timeout while it lasts (a
        # robot that found no room may find some once the other has moved or turned).
        if stopped and t - n.stopped_since >= params.deadlock_timeout:
            if not n.breaks:
                deadlocks += 1
            breaks = n.breaks
            n = replace(n, stopped_since=t, breaks=n.breaks + 1)
            note = f"deadlock with {p.name}"
            if wins and breaks >= 2:
                # Backed off once, and the loser still has not moved: it cannot.  I hand it the
                # right of way (a forfeit), and give way as the loser from now on, so that it
                # goes and I step aside or back off for it (seed 23, 960-1800 s: troca_1 boxed
                # in at its shelf station, its way out through troca_3's, troca_3 backing off
                # and driving back beside it, 41 breaks).
                out.append(negotiation(me, p.name, FORFEIT))
                forfeits += 1
                n = replace(n, conceded=not n.conceded, wait_since=-1.0, aside=(), aside_reached=False)
                note = f"deadlock: giving way to {p.name}"
            if wins and breaks and grid is not None and detour is None and retreat is None:
                # The loser had its turn to make room and stands still: boxed in, its turns held
                # by the protective fields this near, no room straight ahead or behind.  I back
                # straight off to give it room to turn (seed 23, 1050-1800 s: troca_1 between a
                # shelf and troca_3 0.96 m off; three robots stood at the aisle's mouth).
                target = back_off_target(me, p, params, grid, others(p), clear_of_path=False)
                if target is not None:
                    retreat, held_since = replace(target, conflict=kind, note=f"deadlock: making room for {p.name}"), -1.0
                    note = retreat.note
            found = None
            if not wins and grid is not None and detour is None:
                # A way round the winner first: it stands with somewhere to go, so something
                # else holds it (its own work, a person), and backing off only brings me back
                # to wait again (a loser backed off and returned every 7 s for minutes).
                found = detour_target(me, p, params, grid, others(p))
            if found is not None:
                detour = replace(found, conflict=kind, note=f"deadlock: {found.note}")
                detour_since, detours, detour_from = t, detours + 1, me.xy
                n = replace(n, wait_since=-1.0)
                act, note = DETOUR, detour.note
            elif not wins:
                # Each break of the same deadlock backs off farther (BREAK_EXTRA), so a winner
                # boxed in by a third robot gets room to back off in turn (seed 23, 1000-1800 s:
                # three robots in a column at the aisle's mouth, each backing off just clear).
                target = room_to_make(me, p, params, grid, others(p), extra=BREAK_EXTRA * min(breaks, 2))
                if target is not None:
                    n = replace(n, aside=target.target, aside_reached=False, wait_since=-1.0)
                    aside = replace(target, conflict=kind, note=f"deadlock: {target.note}")
                    act, note = STEP_ASIDE, aside.note
        # Forfeit: waited too long.
        if act == WAIT and t - n.wait_since >= params.forfeit_after:
            out.append(negotiation(me, p.name, FORFEIT))
            forfeits += 1
            # A winner's forfeit hands the peer the right of way (the peer turns it over too).
            n = replace(n, wait_since=-1.0, stopped_since=-1.0, aside=(), aside_reached=False,
                        conceded=n.conceded != wins)
            act, note = REPLAN, f"forfeit to {p.name}: replan"
            if not wins:
                # Waited this long for a winner that says it moves: it is held (its protective
                # field stops it with me this near), so no deadlock is seen.  Make room as in one
                # (paper_factory seed 7: troca_2 waited 0.83 m from troca_3 for 1200 s, forfeiting
                # every 20 s, troca_3 creeping in its field).
                target = room_to_make(me, p, params, grid, others(p))
                if target is not None:
                    n = replace(n, aside=target.target, aside_reached=False)
                    aside = replace(target, conflict=kind, note=f"forfeit: {target.note}")
                    act, note = STEP_ASIDE, aside.note
        negotiations.append(n)
        if act == STEP_ASIDE and aside is not None and aside.peer == p.name:
            decisions.append(replace(aside, note=note))
        elif act == DETOUR:
            pass                       # the detour under way is decided below, conflict or not
        else:
            decisions.append(Decision(act, peer=p.name, conflict=kind, note=note))
    # The side step under way lasts as long as its negotiation does.
    live = {n.peer for n in negotiations if n.aside}
    if aside is not None and aside.peer not in live:
        aside = None
    passed = next((q for q in fresh if detour is not None and q.name == detour.peer), None)
    if passed is not None and not passed.moving and held_since >= 0 and t - held_since >= params.deadlock_timeout:
        # Held on my way round a robot that stands too (paper_factory seed 23: each one's turn
        # stopped by the protective field with the other 1 m off, for 1600 s, the detour
        # planned anew every detour_timeout): a deadlock, which I break by backing straight
        # off (no turn), away from it, until a turn clears it; the way round is planned
        # anew from there, and the other robot has room too.
        if not any(n.peer == passed.name and n.breaks for n in negotiations):
            deadlocks += 1
        target = back_off_target(me, passed, params, grid, others(passed), clear_of_path=False)
        detour, held_since = None, t
        if target is not None:
            retreat = replace(target, note=f"deadlock: {target.note}")
    if detour is not None:
        # Kept to its end (or its timeout) even once the conflict is gone: going round the
        # peer is what ends it, and the straight way would bring it back.
        decisions.append(detour)
    if retreat is not None:
        decisions.append(retreat)
    decision = Decision(GO, note="clear")
    for d in decisions:
        if SEVERITY[d.action] > SEVERITY[decision.action]:
            decision = d
    state = replace(state, negotiations=tuple(negotiations), deadlocks=deadlocks, forfeits=forfeits,
                    forfeits_heard=heard_forfeits, proposals=proposals, yields=yields, aside=aside,
                    detour=detour, detour_since=detour_since if detour is not None else -1.0, detours=detours,
                    retreat=retreat, held_since=held_since,
                    detour_from=detour_from if detour is not None else (),
                    decision=decision.action)
    return state, decision, tuple(out)
