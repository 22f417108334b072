"""Benchmarking the fleet: distances, battery, collisions, package accounting.

Paper 3, "Self-Monitoring and Benchmarking": the simulation measures itself
from ground truth (true base poses, true custody).  The agents never read this
system; only metrics.json, plots and tests do.

Ports:
  inputs   <robot>.base_state (6), <robot>.battery (1) and <robot>.protective_stop (1)
  state    per robot: distance travelled, minimum battery, last (x, y),
           protective stops and the time spent in them;
           fleet: collision events, and which contacts were active last check
"""

from __future__ import annotations

import math

import numpy as np

from troca_drake import robot_geometry as geo
from troca_drake.leaf import LeafSystem, eval_or
from troca_drake.scenario import OVERLAP_AREA_TOLERANCE, overlap_area, robot_footprint


# Collision events kept for the report (the count is kept in full).
MAX_EVENTS = 20
# Discrete state entries per robot (see FleetMetrics).
PER_ROBOT = 7


def polygons_overlap(convex: np.ndarray, other: np.ndarray) -> bool:
    """True where a convex CCW polygon (a footprint or field) and any simple polygon
    share area; polygons that only touch at an edge or corner do not overlap."""
    return overlap_area(other, convex) > OVERLAP_AREA_TOLERANCE


def footprint_distance(footprint: np.ndarray, x: float, y: float) -> float:
    """Distance from a point to a convex CCW polygon (0 inside)."""
    inside = True
    best = math.inf
    n = len(footprint)
    for i in range(n):
        a, b = footprint[i], footprint[(i + 1) % n]
        ab = b - a
        if ab[0] * (y - a[1]) - ab[1] * (x - a[0]) < 0:
            inside = False
        u = np.clip(((x - a[0]) * ab[0] + (y - a[1]) * ab[1]) / float(ab @ ab), 0.0, 1.0)
        best = min(best, math.hypot(x - a[0] - u * ab[0], y - a[1] - u * ab[1]))
    return 0.0 if inside else best


def obstacle_boxes(obstacles: list[tuple[str, np.ndarray]]) -> np.ndarray:
    """Axis-aligned bounding boxes (N x 4: x0, y0, x1, y1) of the obstacles."""
    if not obstacles:
        return np.zeros((0, 4))
    return np.array([[*poly.min(axis=0), *poly.max(axis=0)] for _, poly in obstacles])


def contacts(poses: list[tuple[float, float, float]], obstacles: list[tuple[str, np.ndarray]],
             floor_size: tuple[float, float], people_xy=(), person_radius: float = 0.25,
             boxes: np.ndarray | None = None) -> set[tuple[str, str]]:
    """Every robot-obstacle, robot-robot, robot-person and robot-wall overlap,
    as (robot index, other) pairs.  `boxes` (N x 4: x0, y0, x1, y1 of each
    obstacle) may be passed precomputed."""
    found: set[tuple[str, str]] = set()
    prints = [robot_footprint(*p) for p in poses]
    if boxes is None:
        boxes = obstacle_boxes(obstacles)
    radius = geo.FOOTPRINT_RADIUS
    for i, fp in enumerate(prints):
        for k, (hx, hy) in enumerate(people_xy):
            # Beyond the circumscribed circle plus a person's radius no edge can be near.
            if math.hypot(hx - poses[i][0], hy - poses[i][1]) < radius + person_radius and \
                    footprint_distance(fp, hx, hy) < person_radius:
                found.add((str(i), f"person_{k}"))
    sx, sy = floor_size
    for i, fp in enumerate(prints):
        if fp[:, 0].min() < 0 or fp[:, 1].min() < 0 or fp[:, 0].max() > sx or fp[:, 1].max() > sy:
            found.add((str(i), "wall"))
        # Cheap reject on bounding boxes grown by the footprint radius, then the exact test.
        x, y = poses[i][0], poses[i][1]
        near = np.nonzero((x > boxes[:, 0] - radius) & (x < boxes[:, 2] + radius)
                          & (y > boxes[:, 1] - radius) & (y < boxes[:, 3] + radius))[0]
        for k in near:
            name, poly = obstacles[k]
            if polygons_overlap(fp, poly):
                found.add((str(i), name))
        for j in range(i + 1, len(prints)):
            if math.hypot(poses[i][0] - poses[j][0], poses[i][1] - poses[j][1]) < 2 * radius \
                    and polygons_overlap(fp, prints[j]):
                found.add((str(i), f"robot{j}"))
    return found


class FleetMetrics(LeafSystem):
    """Ground-truth fleet statistics, updated periodically (see module doc)."""

    def __init__(self, robot_names: list[str], obstacles: list[tuple[str, np.ndarray]],
                 floor_size: tuple[float, float], initial_batteries: list[float], initial_poses,
                 people: int = 0, person_radius: float = 0.25, period: float = 0.1):
        super().__init__()
        self.set_name("fleet_metrics")
        self._names = list(robot_names)
        self._obstacles = [(name, np.asarray(poly, dtype=float)) for name, poly in obstacles]
        self._boxes = obstacle_boxes(self._obstacles)
        self._floor = tuple(floor_size)
        n = len(robot_names)
        self._base = [self.DeclareVectorInputPort(f"{r}.base_state", 6) for r in robot_names]
        self._battery = [self.DeclareVectorInputPort(f"{r}.battery", 1) for r in robot_names]
        self._stop = [self.DeclareVectorInputPort(f"{r}.protective_stop", 1) for r in robot_names]
        self._period = period
        # [distance, min_battery, last_x, last_y, stops, stopped_s, was_stopped] per robot.
        per_robot = np.zeros(PER_ROBOT * n)
        for i in range(n):
            per_robot[PER_ROBOT * i + 1] = initial_batteries[i]
            per_robot[PER_ROBOT * i + 2: PER_ROBOT * i + 4] = initial_poses[i][:2]
        self._robots = self.DeclareDiscreteState(per_robot)
        self._collisions = self.DeclareDiscreteState(np.zeros(1))
        # Closest approach of any robot footprint to any person's body, m.
        self._people, self._person_radius = people, person_radius
        self._human_poses = self.DeclareVectorInputPort("human_poses", 2 * people)
        self._min_human = self.DeclareDiscreteState(np.array([math.inf]))
        # The set of active contacts, and the first collision events (time, robot, other).
        self._active = self.DeclareAbstractState(_abstract(frozenset()))
        self._events = self.DeclareAbstractState(_abstract(()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    def _update(self, context, state):
        robots = context.get_discrete_state(self._robots).get_value().copy()
        poses = []
        for i in range(len(self._names)):
            k = PER_ROBOT * i
            base = self._base[i].Eval(context)
            battery = float(self._battery[i].Eval(context)[0])
            stopped = self._stop[i].Eval(context)[0] > 0.5
            x, y = float(base[0]), float(base[1])
            robots[k] += math.hypot(x - robots[k + 2], y - robots[k + 3])
            robots[k + 1] = min(robots[k + 1], battery)
            robots[k + 2: k + 4] = (x, y)
            if stopped and robots[k + 6] < 0.5:
                robots[k + 4] += 1
            robots[k + 5] += self._period if stopped else 0.0
            robots[k + 6] = 1.0 if stopped else 0.0
            poses.append((x, float(base[1]), float(base[2])))
        state.get_mutable_discrete_state(self._robots).set_value(robots)
        people = self._human_poses.Eval(context).reshape(-1, 2) if self._people else np.zeros((0, 2))
        if len(people):
            # The same outline-to-body gap the mind's HumanCare measures.
            closest = min(float(np.min(geo.outline_distance(people, p))) for p in poses) - self._person_radius
            previous_min = context.get_discrete_state(self._min_human).get_value()[0]
            state.get_mutable_discrete_state(self._min_human).set_value([min(previous_min, closest)])
        active = frozenset(contacts(poses, self._obstacles, self._floor, people, self._person_radius,
                                    self._boxes))
        previous = context.get_abstract_state(int(self._active)).get_value()
        new_events = sorted(active - previous)
        if new_events:
            count = context.get_discrete_state(self._collisions).get_value()[0] + len(new_events)
            state.get_mutable_discrete_state(self._collisions).set_value([count])
            events = context.get_abstract_state(int(self._events)).get_value()
            t = round(context.get_time(), 3)
            events += tuple((t, self._names[int(i)], self._names[int(other[5:])] if other.startswith("robot")
                             else other) for i, other in new_events)
            state.get_mutable_abstract_state(int(self._events)).set_value(events[:MAX_EVENTS])
        if active != previous:
            state.get_mutable_abstract_state(int(self._active)).set_value(active)

    def summary(self, context) -> dict:
        """The metrics this system owns, from its context."""
        robots = context.get_discrete_state(self._robots).get_value()
        out = {"safety.collisions": int(context.get_discrete_state(self._collisions).get_value()[0]),
               "safety.collision_events": [list(e) for e in context.get_abstract_state(int(self._events)).get_value()]}
        for i, name in enumerate(self._names):
            k = PER_ROBOT * i
            out[f"robots.{name}.distance_m"] = float(robots[k])
            out[f"robots.{name}.min_battery"] = float(robots[k + 1])
            out[f"robots.{name}.protective_stops"] = int(robots[k + 4])
            out[f"robots.{name}.protective_stop_s"] = float(robots[k + 5])
        if self._people:
            out["safety.min_human_distance_m"] = float(context.get_discrete_state(self._min_human).get_value()[0])
        out["safety.protective_stops"] = int(sum(robots[PER_ROBOT * i + 4] for i in range(len(self._names))))
        return out


def _abstract(value):
    from troca_drake.interfaces import abstract_value
    return abstract_value(value)


class TagMetrics(LeafSystem):
    """The paper's AR-tag benchmark: detections, and the distance at which each
    tag was first identified by each robot (3, "Self-Monitoring and Benchmarking").

    Ports: inputs <robot>.tag_detections (abstract TagDetections) per robot.
    """

    def __init__(self, robot_names: list[str], period: float = 0.2):
        super().__init__()
        self.set_name("tag_metrics")
        self._names = list(robot_names)
        self._inputs = [self.DeclareAbstractInputPort(f"{r}.tag_detections", _abstract(None))
                        for r in robot_names]
        # (detections, last stamp per robot) and the first identifications ((robot, tag) -> distance).
        self._count = self.DeclareDiscreteState(np.zeros(1 + len(robot_names)))
        self._first = self.DeclareAbstractState(_abstract(()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    def _update(self, context, state):
        counts = context.get_discrete_state(self._count).get_value().copy()
        first = context.get_abstract_state(int(self._first)).get_value()
        known = {(r, tag) for r, tag, _ in first}
        added = []
        for i, port in enumerate(self._inputs):
            detections = eval_or(port, context)
            if detections is None or detections.stamp <= counts[1 + i]:
                continue  # no new frame since the last count
            counts[1 + i] = detections.stamp
            for d in detections.left + detections.right:
                counts[0] += 1
                key = (self._names[i], d.id)
                if key not in known:
                    known.add(key)
                    added.append((self._names[i], d.id, round(math.hypot(*d.pose[:3]), 4)))
        state.get_mutable_discrete_state(self._count).set_value(counts)
        if added:
            state.get_mutable_abstract_state(int(self._first)).set_value(first + tuple(sorted(added)))

    def summary(self, context) -> dict:
        count = int(context.get_discrete_state(self._count).get_value()[0])
        first = context.get_abstract_state(int(self._first)).get_value()
        out = {"tags.detections": count, "tags.identified": len({tag for _, tag, _ in first})}
        distances = [d for _, _, d in first]
        if distances:
            out.update({"tags.distance_to_identification_m.min": min(distances),
                        "tags.distance_to_identification_m.mean": sum(distances) / len(distances),
                        "tags.distance_to_identification_m.max": max(distances)})
        for name in self._names:
            mine = [d for r, _, d in first if r == name]
            if mine:
                out[f"robots.{name}.tags_identified"] = len(mine)
                out[f"robots.{name}.distance_to_identification_m.mean"] = sum(mine) / len(mine)
        return out
