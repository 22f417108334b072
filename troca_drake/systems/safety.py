"""The S300 protective field: the MiR100's own safety stop (fleet_anchors: S300, Nav2).

The MiR100's safety scanners switch a protective field that grows with speed;
when anything enters it the base brakes and waits until the field is clear.
This is hardware below every controller, so it reads the true footprints of
the other robots (and later the humans) the way the scanners' OSSD does, not
the mind's perception.  Static obstacles are excluded: the robots serve spot
tables and shelves by driving right up to them.

The driver selects the field from its motion intent, as the MiR's field sets
are switched by the commanded motion: while driving, a rectangle ahead of the
base in its direction of travel, as wide as the base plus a margin and as long
as the distance needed to stop plus an EN ISO 13855 style supplement,
v * T_response + v^2 / (2 a) + Z, with v never below a creep speed so a paused
robot keeps its field; while turning in place, what the rest of the turn sweeps, from
the base's yaw to the turn's end: the footprint grown by a margin, every SWEEP_STEP over
that arc, a union of convex pieces (a half turn sweeps the whole circle of the corners;
the pieces' hull would nearly do so for a quarter turn).  A bound of the sweep grown
evenly by the arc the corners travel stopped turns that clear a neighbour: troca_3's
46 deg turn, troca_1's outline 0.78 m from its centre and its corners reaching 0.53 m,
was held for 900 s (paper_factory seed 19, 873-1800 s).

Ports:
  inputs   <robot>.base_state (6) and <robot>.motion_intent (3: phase, heading and
           planned speed; while turning, the turn's end yaw and whole angle) per robot; human_poses
           (2 x people: x, y of each person)
  outputs  <robot>.protective_stop (1: 1.0 while the field is violated), from state
"""

from __future__ import annotations

import math

import numpy as np

from troca_drake import robot_geometry as geo
from troca_drake.leaf import NOTHING, LeafSystem
from troca_drake.scenario import rectangle, robot_footprint, wrap_angle
from troca_drake.systems.humans import HUMAN_RADIUS
from troca_drake.systems.laser import convex_hull_2d

RESPONSE_TIME = 0.08      # s, S300 basic response time
BRAKE_DECEL = 1.5         # m/s^2, protective stop deceleration of the driver
FIELD_SUPPLEMENT = 0.25   # m, fixed supplement beyond the stopping distance
FIELD_MARGIN = 0.10       # m, each side of the base
CREEP_SPEED = 0.3         # m/s: the smallest speed a driving field is sized for
TURN_MARGIN = 0.10        # m beyond the footprint's sweep while turning
SWEEP_STEP = math.radians(5.0)  # rad between the footprints whose union fields a turn
IDLE, TURNING, DRIVING = 0, 1, 2


def field_length(speed: float) -> float:
    return speed * RESPONSE_TIME + speed * speed / (2 * BRAKE_DECEL) + FIELD_SUPPLEMENT


def _grown_footprint(margin: float) -> np.ndarray:
    """The footprint at the origin, yaw 0, grown by `margin` (its corners rounded by an
    octagon circumscribing the margin's circle): a convex CCW polygon."""
    directions = np.c_[np.cos(np.arange(8) * math.pi / 4), np.sin(np.arange(8) * math.pi / 4)] / math.cos(math.pi / 8)
    corners = robot_footprint(0.0, 0.0, 0.0)
    return convex_hull_2d((corners[:, None, :] + margin * directions[None]).reshape(-1, 2))


# Between two footprints SWEEP_STEP apart, no point of the base moves farther than this.
_STEP_TRAVEL = 2 * geo.FOOTPRINT_RADIUS * math.sin(SWEEP_STEP / 4)
_TURN_PIECE = _grown_footprint(TURN_MARGIN + _STEP_TRAVEL)
# The farthest a turn's field reaches from the base's centre.
TURN_REACH = float(np.max(np.hypot(_TURN_PIECE[:, 0], _TURN_PIECE[:, 1]))) + 1e-9


def turn_sweep(x: float, y: float, yaw: float, end_yaw: float) -> np.ndarray:
    """What the base sweeps turning in place at (x, y) from `yaw` to `end_yaw` (the short way),
    grown by TURN_MARGIN: the union of convex pieces (P x M x 2), the grown footprint every
    SWEEP_STEP (grown a little more, by what a point of the base travels between two of them)."""
    turn = wrap_angle(end_yaw - yaw)
    n = max(1, math.ceil(abs(turn) / SWEEP_STEP))
    a = yaw + turn * np.arange(n + 1) / n
    c, s = np.cos(a)[:, None], np.sin(a)[:, None]
    px, py = _TURN_PIECE[:, 0][None], _TURN_PIECE[:, 1][None]
    return np.stack([x + c * px - s * py, y + s * px + c * py], axis=-1)


def _normals(polygons: np.ndarray) -> np.ndarray:
    """The outward edge normals (..., M, 2) of CCW polygons (..., M, 2), not normalised."""
    edges = np.roll(polygons, -1, axis=-2) - polygons
    return np.stack([edges[..., 1], -edges[..., 0]], axis=-1)


def convex_overlaps(pieces: np.ndarray, other: np.ndarray, tol: float = 1e-9) -> bool:
    """Whether any of the convex CCW `pieces` (P x M x 2) shares area with the convex CCW
    polygon `other` (K x 2): the separating axis test, every edge normal of both.  Polygons
    that only touch, or overlap by less than `tol` m along some axis, do not overlap."""
    axes = np.concatenate([_normals(pieces), np.broadcast_to(_normals(other), (len(pieces), *other.shape))], axis=1)
    axes = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
    mine = np.einsum("pad,pmd->pam", axes, pieces)          # P x A x M
    theirs = np.einsum("pad,kd->pak", axes, other)          # P x A x K
    gap = np.maximum(theirs.min(-1) - mine.max(-1), mine.min(-1) - theirs.max(-1))
    return bool(np.any(np.all(gap < -tol, axis=1)))


def protective_field(x: float, y: float, intent: np.ndarray, yaw: float = 0.0) -> np.ndarray:
    """The field of a base at (x, y, yaw) with motion intent [phase, heading, speed] (while
    turning, [phase, end yaw, |turn angle|]): the convex CCW polygons (P x M x 2) whose union
    it is, none when idle."""
    phase, heading, speed = int(intent[0]), float(intent[1]), float(intent[2])
    if phase == DRIVING:
        length = field_length(max(speed, CREEP_SPEED))
        front = geo.BASE_LENGTH / 2
        cx = x + math.cos(heading) * (front + length / 2)
        cy = y + math.sin(heading) * (front + length / 2)
        return rectangle(cx, cy, heading, length, geo.BASE_WIDTH + 2 * FIELD_MARGIN)[None]
    if phase == TURNING:
        return turn_sweep(x, y, yaw, heading)
    return np.zeros((0, 4, 2))


def circle(x: float, y: float, r: float, n: int = 12) -> np.ndarray:
    """A CCW n-gon circumscribing the circle (x, y, r)."""
    angles = np.linspace(0, 2 * math.pi, n, endpoint=False)
    R = r / math.cos(math.pi / n)
    return np.c_[x + R * np.cos(angles), y + R * np.sin(angles)]


def field_violations(states: list[np.ndarray], intents: list[np.ndarray],
                     people_xy: np.ndarray = np.zeros((0, 2)), person_radius: float = 0.25) -> list[bool]:
    """For each robot, whether another robot's footprint or a person lies in its protective field."""
    centres = [(float(s[0]), float(s[1])) for s in states] + [(float(p[0]), float(p[1])) for p in people_xy]
    prints: dict[int, np.ndarray] = {}

    def outline(j: int) -> np.ndarray:  # built only for bodies near a field
        if j not in prints:
            if j < len(states):
                prints[j] = robot_footprint(float(states[j][0]), float(states[j][1]), float(states[j][2]))
            else:
                p = people_xy[j - len(states)]
                prints[j] = circle(float(p[0]), float(p[1]), person_radius)
        return prints[j]
    stops = []
    for i, (s, intent) in enumerate(zip(states, intents)):
        if int(intent[0]) == TURNING and not any(
                j != i and math.hypot(c[0] - s[0], c[1] - s[1]) < TURN_REACH + geo.FOOTPRINT_RADIUS
                for j, c in enumerate(centres)):
            stops.append(False)        # nothing within reach of any turn: the sweep is not built
            continue
        field = protective_field(float(s[0]), float(s[1]), intent, float(s[2]))
        hit = False
        if len(field):
            reach = float(np.max(np.hypot(field[..., 0] - s[0], field[..., 1] - s[1])))
            hit = any(j != i and math.hypot(other[0] - s[0], other[1] - s[1]) < reach + geo.FOOTPRINT_RADIUS
                      and convex_overlaps(field, outline(j)) for j, other in enumerate(centres))
        stops.append(hit)
    return stops


class ProtectiveFields(LeafSystem):
    """Every robot's S300 protective field (see module doc)."""

    def __init__(self, robot_names: list[str], people: int = 0, period: float = 0.05):
        super().__init__()
        self.set_name("protective_fields")
        self._names = list(robot_names)
        self._inputs = [self.DeclareVectorInputPort(f"{r}.base_state", 6) for r in robot_names]
        self._intents = [self.DeclareVectorInputPort(f"{r}.motion_intent", 3) for r in robot_names]
        self._people = people
        self._human_poses = self.DeclareVectorInputPort("human_poses", 2 * people)
        self._stops = [self.DeclareDiscreteState(1) for _ in robot_names]
        for name, index in zip(robot_names, self._stops):
            self.DeclareStateOutputPort(f"{name}.protective_stop", index)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def _update(self, context, discrete_state):
        states = [port.Eval(context) for port in self._inputs]
        intents = [port.Eval(context) for port in self._intents]
        people = self._human_poses.Eval(context).reshape(-1, 2) if self._people else np.zeros((0, 2))
        changed = False
        for index, stop in zip(self._stops, field_violations(states, intents, people, HUMAN_RADIUS)):
            value = 1.0 if stop else 0.0
            if context.get_discrete_state(index).GetAtIndex(0) != value:
                discrete_state.get_mutable_vector(index).SetAtIndex(0, value)
                changed = True
        return None if changed else NOTHING
