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
robot keeps its field; while turning in place, what the turn sweeps: the circle of
the footprint's corners, or for a turn of less than FULL_SWEEP the footprint grown by
the arc its corners travel (a 1 deg correction before a straight back-off swept the
whole circle, and a robot 1 m off held it there for good).

Ports:
  inputs   <robot>.base_state (6) and <robot>.motion_intent (3: phase, heading,
           planned speed, or the turn's angle while turning) per robot; human_poses
           (2 x people: x, y of each person)
  outputs  <robot>.protective_stop (1: 1.0 while the field is violated), from state
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from troca_drake import robot_geometry as geo
from troca_drake.scenario import rectangle, robot_footprint
from troca_drake.systems.humans import HUMAN_RADIUS
from troca_drake.systems.metrics import polygons_overlap

RESPONSE_TIME = 0.08      # s, S300 basic response time
BRAKE_DECEL = 1.5         # m/s^2, protective stop deceleration of the driver
FIELD_SUPPLEMENT = 0.25   # m, fixed supplement beyond the stopping distance
FIELD_MARGIN = 0.10       # m, each side of the base
CREEP_SPEED = 0.3         # m/s: the smallest speed a driving field is sized for
TURN_MARGIN = 0.10        # m beyond the footprint circle while turning
FULL_SWEEP = math.pi / 3  # rad: a turn this large is fielded by the whole circle it may sweep
IDLE, TURNING, DRIVING = 0, 1, 2


def field_length(speed: float) -> float:
    return speed * RESPONSE_TIME + speed * speed / (2 * BRAKE_DECEL) + FIELD_SUPPLEMENT


def protective_field(x: float, y: float, intent: np.ndarray, yaw: float = 0.0) -> np.ndarray | None:
    """The field polygon of a base at (x, y, yaw) with motion intent [phase, heading, speed]
    (while turning, [phase, heading, |turn angle|])."""
    phase, heading, speed = int(intent[0]), float(intent[1]), float(intent[2])
    if phase == DRIVING:
        length = field_length(max(speed, CREEP_SPEED))
        front = geo.BASE_LENGTH / 2
        cx = x + math.cos(heading) * (front + length / 2)
        cy = y + math.sin(heading) * (front + length / 2)
        return rectangle(cx, cy, heading, length, geo.BASE_WIDTH + 2 * FIELD_MARGIN)
    if phase == TURNING and speed < FULL_SWEEP:
        grow = TURN_MARGIN + geo.FOOTPRINT_RADIUS * speed     # no corner moves farther than this
        return rectangle(x, y, yaw, geo.BASE_LENGTH + 2 * grow, geo.BASE_WIDTH + 2 * grow)
    if phase == TURNING:
        r = geo.FOOTPRINT_RADIUS + TURN_MARGIN
        angles = np.linspace(0, 2 * math.pi, 16, endpoint=False)
        return np.c_[x + r * np.cos(angles), y + r * np.sin(angles)]
    return None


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
        field = protective_field(float(s[0]), float(s[1]), intent, float(s[2]))
        hit = False
        if field is not None:
            reach = float(np.max(np.hypot(field[:, 0] - s[0], field[:, 1] - s[1])))
            for j, other in enumerate(centres):
                if j != i and math.hypot(other[0] - s[0], other[1] - s[1]) < reach + geo.FOOTPRINT_RADIUS \
                        and polygons_overlap(field, outline(j)):
                    hit = True
                    break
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
        for index, stop in zip(self._stops, field_violations(states, intents, people, HUMAN_RADIUS)):
            discrete_state.get_mutable_vector(index).SetAtIndex(0, 1.0 if stop else 0.0)
