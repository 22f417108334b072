"""Human operators' bodies on the factory floor (paper 3 and 5.4).

People walk the open space between the cells and the warehouse, linger, and
now and then take a package off a shelf or move it to another slot without
telling the General Manager — the perturbations the robots' inventory task must
discover.  Their bodies are a SceneGraph source (upright cylinders), so the
lasers and cameras see them; the truth of every perturbation is recorded for
the metrics.  People keep clear of the robots: a walking person stands while a
robot's outline is within KEEP_CLEAR ahead of them, and takes no step that
brings them closer than KEEP_CLEAR to any robot, moving or at rest.  Kept
waiting YIELD_PATIENCE, they walk round the robots to where they were going, or
with no way round go somewhere else.  A person
who carries a package away puts it back on a free shelf slot after
`humans.keep_s`, and is then free for the next perturbation.

Ports:
  inputs   body_poses (the plant's, for where robots are), custody (abstract
           CustodyState, which slots hold packages), human_status (abstract
           HumanStatus from package custody)
  outputs  geometry_pose (FramePoseVector), human_poses (vector 2 x count:
           x, y of each person), human_event (abstract HumanEvent for custody),
           humans (abstract HumansState, ground truth for metrics)
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (Cylinder, FramePoseVector, GeometryFrame, SceneGraph, Sphere)
from pydrake.math import RigidTransform

from troca_drake import robot_geometry as geo
from troca_drake.interfaces import value_type, abstract_value, replace
from troca_drake.leaf import LeafSystem
from troca_drake.navigation import OccupancyGrid, grid_from_polygons, inflate, plan_route
from troca_drake.noise import rng_for
from troca_drake.scenario import Location, Scenario
from troca_drake.systems.world import solid_instance

HUMAN_RADIUS = 0.25        # m, body cylinder
HUMAN_HEIGHT = 1.70        # m
HUMAN_COLOR = [0.95, 0.45, 0.1, 1.0]   # high-visibility vest orange
# People keep clear of the robots, as a factory floor's rules ask: a walking person
# stands while a robot's outline is this close (from their body's edge) anywhere ahead
# of them, a little beyond the robots' 1 m security distance.
KEEP_CLEAR = 1.2           # m
YIELD_HALF_ANGLE = math.radians(90)
# A person kept waiting this long by a robot (itself stopped for them) walks round
# it, or, with no way round, goes somewhere else: either breaks the standoff.
YIELD_PATIENCE = 4.0       # s
# The way round keeps every robot's centre this far from the person's: its outline
# then stays KEEP_CLEAR from their body's edge, whichever way the robot faces.
ROUND_ROBOT = geo.FOOTPRINT_RADIUS + HUMAN_RADIUS + KEEP_CLEAR
# People stand this far out in front of a shelf slot's grasp point (0.5 m from its face) to
# handle its package.
HANDLING_STANDOFF = 0.65   # m
# Humans plan on a coarser grid than robots: they are small and patient.
HUMAN_GRID = 0.2           # m
UNIFORM_TABLE = 1 << 14


@value_type
class HumanEvent:
    """A person taking a package from, or putting one at, a location."""

    seq: int
    person: int
    kind: str          # "take" or "put"
    location: str


@value_type
class HumanStatus:
    seq: int = 0
    success: bool = True
    reason: str = ""


@value_type
class Perturbation:
    """The truth of one inventory perturbation, for the metrics."""

    time: float
    person: int
    package: int       # tag
    kind: str          # "moved", "removed" or "returned" (put back after being carried away)
    source: str
    target: str = ""   # for "moved" and "returned"
    taken_at: float = -1.0   # "moved": when it was taken from `source` (its place was empty from then)

    @property
    def start(self) -> float:
        """When the registry went wrong: a moved package was missing from its place since its take."""
        return self.taken_at if self.taken_at >= 0.0 else self.time


@value_type
class Person:
    x: float
    y: float
    yaw: float
    route: tuple = ()          # remaining waypoints
    mode: str = "deciding"     # "deciding", "walking", "lingering", "handling"
    until: float = 0.0
    errand: tuple = ()         # ("take", location) or ("put", location), while walking to it
    carrying: int = -1         # package tag
    keeps: bool = False        # a taken package is carried away rather than moved
    keep_until: float = 0.0    # s, when a carried-away package is put back
    taken_from: str = ""       # where the package in hand came from, for the record
    taken_at: float = 0.0      # s, when it was taken
    blocked_for: float = 0.0   # s spent standing aside for a robot


@value_type
class HumansState:
    people: tuple[Person, ...]
    counter: int = 0
    event: HumanEvent | None = None
    next_perturbation: int = 0
    perturbations: tuple[Perturbation, ...] = ()
    event_seq: int = 0         # seq of the last custody event asked for


def person_name(k: int) -> str:
    return f"person_{k}"


def perturbation_times(rate_per_hour: float, duration: float, seed: int) -> tuple[float, ...]:
    """A seeded Poisson stream of perturbation times over the run."""
    if rate_per_hour <= 0:
        return ()
    rng = rng_for(seed, "humans.perturbations")
    times, t = [], 0.0
    while True:
        t += float(rng.exponential(3600.0 / rate_per_hour))
        if t >= duration:
            return tuple(times)
        times.append(round(t, 3))


def walk(person: Person, speed: float, dt: float, robot_poses: np.ndarray) -> Person:
    """Advance along the route by speed*dt, unless a robot (N x 3 base poses) is close ahead
    or the step would bring the person within KEEP_CLEAR of one."""
    if not person.route:
        return person
    tx, ty = person.route[0]
    dx, dy = tx - person.x, ty - person.y
    dist = math.hypot(dx, dy)
    heading = math.atan2(dy, dx) if dist > 1e-9 else person.yaw
    arrives = speed * dt >= dist
    nx, ny = (tx, ty) if arrives else (person.x + dx / dist * speed * dt, person.y + dy / dist * speed * dt)
    for pose in robot_poses:
        ox, oy = pose[0] - person.x, pose[1] - person.y
        gap, after = (float(v) - HUMAN_RADIUS for v in geo.outline_distance(((person.x, person.y), (nx, ny)), pose))
        ahead = gap < KEEP_CLEAR and abs(math.remainder(math.atan2(oy, ox) - heading, 2 * math.pi)) < YIELD_HALF_ANGLE
        if ahead or after < min(gap, KEEP_CLEAR):
            return replace(person, yaw=heading, blocked_for=person.blocked_for + dt)
    return replace(person, x=nx, y=ny, yaw=heading, route=person.route[1:] if arrives else person.route,
                   blocked_for=0.0)


def walking_grid(floor_size, polygons) -> OccupancyGrid:
    """The floor people plan their walks on: HUMAN_GRID cells, the obstacles grown by a
    body's radius and a hand's breadth."""
    return inflate(grid_from_polygons(floor_size, polygons, resolution=HUMAN_GRID), HUMAN_RADIUS + 0.15)


def stand_point(loc: Location) -> tuple[float, float]:
    """Where a person stands to handle the package at `loc`: in front of it, on the side the
    robots serve it from (a grasp's yaw points out of the shelf, to the aisle).  Behind a
    shelf slot is its back panel, which nobody reaches through."""
    x, y, _, yaw = loc.grasp
    return (x + HANDLING_STANDOFF * math.cos(yaw), y + HANDLING_STANDOFF * math.sin(yaw))


def route_round_robots(grid, person: Person, robot_poses: np.ndarray) -> tuple:
    """A way from the person to the end of their route that keeps ROUND_ROBOT from every robot
    (N x 3 base poses), on the people's inflated grid; () when there is none.  The person,
    standing within that of a robot, first steps out of its disc: the nearest free cell."""
    if not person.route:
        return ()
    goal = person.route[-1]
    if any(math.hypot(goal[0] - x, goal[1] - y) < ROUND_ROBOT for x, y, _ in robot_poses):
        return ()                      # the goal itself is beside a robot: nothing to go round
    route = plan_route(grid.with_discs([(x, y) for x, y, _ in robot_poses], ROUND_ROBOT),
                       (person.x, person.y), goal, snap_radius=ROUND_ROBOT + HUMAN_GRID)
    return tuple(tuple(float(v) for v in w) for w in route) if route else ()


class HumanOperators(LeafSystem):
    """The people on the floor (see module doc)."""

    def __init__(self, scene_graph: SceneGraph, scenario: Scenario, locations: tuple[Location, ...],
                 obstacles: list[tuple[str, np.ndarray]], robot_body_indices: list[int],
                 package_tags: tuple[int, ...], period: float = 0.1):
        super().__init__()
        self.set_name("human_operators")
        cfg = scenario.humans
        self._speed, self._pause, self._keep, self._period = cfg.speed, cfg.pause_s, cfg.keep_s, period
        self._robots = list(robot_body_indices)
        self._tags = tuple(package_tags)
        self._slots = tuple(loc for loc in locations if loc.kind == "shelf_slot")
        self._grid = walking_grid(scenario.floor.size, [p for _, p in obstacles])
        free = np.argwhere(~self._grid.occupied)
        self._free_cells = free[np.lexsort((free[:, 1], free[:, 0]))]
        self._uniform = rng_for(scenario.seed, "humans").random(UNIFORM_TABLE)
        self._schedule = perturbation_times(cfg.perturbations_per_hour, scenario.duration, scenario.seed)
        self._n = cfg.count

        self._source_id = scene_graph.RegisterSource("humans")
        self._frames = []
        for k in range(self._n):
            frame = scene_graph.RegisterFrame(self._source_id, GeometryFrame(person_name(k)))
            self._frames.append(frame)
            for name, shape, X in (("body", Cylinder(HUMAN_RADIUS, HUMAN_HEIGHT - 0.25),
                                    RigidTransform([0, 0, (HUMAN_HEIGHT - 0.25) / 2])),
                                   ("head", Sphere(0.12), RigidTransform([0, 0, HUMAN_HEIGHT - 0.12]))):
                scene_graph.RegisterGeometry(self._source_id, frame,
                                             solid_instance(X, shape, f"{person_name(k)}/{name}", HUMAN_COLOR))

        # Nobody starts beside a robot (seed 11 put person_0 0.4 m from troca_3 at t = 0).
        centres = np.array([self._grid.center_of((int(r), int(c))) for r, c in self._free_cells]).reshape(-1, 2)
        clear = np.ones(len(centres), dtype=bool)
        for robot in scenario.robots:
            clear &= np.hypot(centres[:, 0] - robot.pose[0], centres[:, 1] - robot.pose[1]) >= ROUND_ROBOT
        start_cells = self._free_cells[clear] if clear.any() else self._free_cells
        people = []
        for k in range(self._n):
            row, col = start_cells[int(self._uniform[k] * len(start_cells))]
            x, y = self._grid.center_of((int(row), int(col)))
            people.append(Person(float(x), float(y), 0.0))
        self._initial = HumansState(tuple(people), counter=self._n)
        self._state = self.DeclareAbstractState(abstract_value(self._initial))
        self._body_poses = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self._custody = self.DeclareAbstractInputPort("custody", abstract_value(None))
        self._status = self.DeclareAbstractInputPort("human_status", abstract_value(HumanStatus()))
        state_ticket = {self.abstract_state_ticket(self._state)}
        # Body poses are state too: SceneGraph pulls them at every plant step.
        self._poses = self.DeclareAbstractState(AbstractValue.Make(self._frame_poses(self._initial.people)))
        self.DeclareStateOutputPort("geometry_pose", self._poses)
        self.DeclareVectorOutputPort("human_poses", 2 * self._n, self._calc_human_poses,
                                     prerequisites_of_calc=state_ticket)
        self.DeclareAbstractOutputPort("human_event", lambda: abstract_value(None),
                                       lambda ctx, out: out.set_value(self._humans(ctx).event),
                                       prerequisites_of_calc=state_ticket)
        self.DeclareStateOutputPort("humans", self._state)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    @property
    def source_id(self):
        return self._source_id

    @property
    def count(self) -> int:
        return self._n

    @property
    def package_tags(self) -> tuple[int, ...]:
        """The tag of each package, in custody's order (the packages people can take)."""
        return self._tags

    def _humans(self, context) -> HumansState:
        return context.get_abstract_state(int(self._state)).get_value()

    def _frame_poses(self, people) -> FramePoseVector:
        fpv = FramePoseVector()
        for frame, p in zip(self._frames, people):
            fpv.set_value(frame, RigidTransform([p.x, p.y, 0.0]))
        return fpv

    def _calc_human_poses(self, context, output):
        people = self._humans(context).people
        output.SetFromVector(np.array([v for p in people for v in (p.x, p.y)], dtype=float))

    # -- decisions ---------------------------------------------------------------

    def _u(self, state: HumansState) -> tuple[float, HumansState]:
        return float(self._uniform[state.counter % UNIFORM_TABLE]), replace(state, counter=state.counter + 1)

    def _route(self, person: Person, goal) -> tuple:
        route = plan_route(self._grid, (person.x, person.y), goal)
        return tuple(tuple(float(v) for v in w) for w in route) if route else ()

    def decide(self, k: int, person: Person, state: HumansState, t: float, custody) -> tuple[Person, HumansState]:
        """Choose what person k does next: an errand if one is due, else a stroll."""
        occupied = {c.holder for c in custody.packages if c.kind == "location"} if custody is not None else set()
        if person.carrying >= 0 and (not person.keeps or t >= person.keep_until):
            # Elsewhere: a package put back where it was taken from perturbs nothing.
            free = [s for s in self._slots if s.name not in occupied and s.name != person.taken_from]
            if free:
                u, state = self._u(state)
                target = free[int(u * len(free))]
                return replace(person, route=self._route(person, stand_point(target)), mode="walking",
                               errand=("put", target.name)), state
        due = (state.next_perturbation < len(self._schedule) and t >= self._schedule[state.next_perturbation]
               and state.next_perturbation % max(self._n, 1) == k and person.carrying < 0)
        if due:
            stocked = [s for s in self._slots if s.name in occupied]
            state = replace(state, next_perturbation=state.next_perturbation + 1)
            if stocked:
                u, state = self._u(state)
                target = stocked[int(u * len(stocked))]
                return replace(person, route=self._route(person, stand_point(target)), mode="walking",
                               errand=("take", target.name)), state
        u, state = self._u(state)
        row, col = self._free_cells[int(u * len(self._free_cells))]
        goal = self._grid.center_of((int(row), int(col)))
        return replace(person, route=self._route(person, goal), mode="walking", errand=()), state

    def _update(self, context, state_out):
        t = context.get_time()
        state = self._humans(context)
        poses = self._body_poses.Eval(context)
        robot_poses = np.array([(*poses[i].translation()[:2], poses[i].rotation().ToRollPitchYaw().yaw_angle())
                                for i in self._robots]).reshape(-1, 3)
        custody = self._custody.Eval(context)
        status = self._status.Eval(context)
        people = list(state.people)
        for k, person in enumerate(people):
            if person.mode == "handling":
                event = state.event
                if event is None or status is None or status.seq != event.seq:
                    continue
                if event.kind == "take":
                    tag = self._tag_at(custody, k, event.location)
                    if status.success and tag >= 0:
                        u, state = self._u(state)
                        keeps = u < 0.5
                        record = Perturbation(t, k, tag, "removed", event.location) if keeps else None
                        person = replace(person, carrying=tag, keeps=keeps, keep_until=t + self._keep,
                                         taken_from=event.location, taken_at=t, mode="lingering",
                                         until=t + self._pause)
                        state = replace(state, perturbations=state.perturbations + ((record,) if record else ()))
                    else:
                        person = replace(person, mode="lingering", until=t + self._pause)
                else:
                    if status.success:
                        record = Perturbation(t, k, person.carrying, "returned" if person.keeps else "moved",
                                              person.taken_from, event.location,
                                              -1.0 if person.keeps else person.taken_at)
                        state = replace(state, perturbations=state.perturbations + (record,))
                        person = replace(person, carrying=-1, keeps=False, taken_from="")
                    person = replace(person, mode="lingering", until=t + self._pause)
                state = replace(state, event=None)
            elif person.mode == "lingering":
                if t >= person.until:
                    person = replace(person, mode="deciding")
            elif person.mode == "walking":
                person = walk(person, self._speed, self._period, robot_poses)
                if person.blocked_for > YIELD_PATIENCE:
                    # Round the robots, on the same errand; else somewhere else.
                    way = route_round_robots(self._grid, person, robot_poses)
                    person = (replace(person, route=way, blocked_for=0.0) if way else
                              replace(person, route=(), errand=(), mode="deciding", blocked_for=0.0))
                elif not person.route:
                    if person.errand and state.event is None:
                        event = HumanEvent(state.event_seq + 1, k, person.errand[0], person.errand[1])
                        state = replace(state, event=event, event_seq=event.seq)
                        person = replace(person, mode="handling", errand=())
                    elif person.errand:
                        continue  # wait for the other person's handling to finish
                    else:
                        person = replace(person, mode="lingering", until=t + self._pause)
            if person.mode == "deciding":
                person, state = self.decide(k, person, state, t, custody)
            people[k] = person
        state = replace(state, people=tuple(people))
        state_out.get_mutable_abstract_state(int(self._state)).set_value(state)
        state_out.get_mutable_abstract_state(int(self._poses)).set_value(self._frame_poses(state.people))

    def _tag_at(self, custody, k: int, location: str) -> int:
        """The tag of the package person k just took from `location` (now in their hands)."""
        if custody is None:
            return -1
        for tag, c in zip(self._tags, custody.packages):
            if c.kind == "carrier" and c.holder == person_name(k) and c.origin == location:
                return tag
        return -1
