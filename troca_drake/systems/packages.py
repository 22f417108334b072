"""Package custody: where every package is, as a SceneGraph source (paper 3, 5.1).

Every package is at exactly one place at all times: a location (cell spot or
shelf slot), a robot's deck slot, a robot's gripper, or standing loose where a
robot put it down away from any known location.  The arm drivers ask for
custody changes with `GripperEvent`s; this system decides them against the
true geometry (a pick succeeds only if a package really lies within 3 cm of the
gripper) and answers with a `GripperStatus`.  It is the ground truth of the
inventory: only metrics and tests read its `custody` output.

Ports:
  inputs   body_poses (the plant's), <robot>.gripper_event (abstract) per robot
  outputs  geometry_pose (FramePoseVector for SceneGraph), custody (abstract
           CustodyState), <robot>.gripper_status (abstract), <robot>.slot_occupancy
           (vector, one per deck slot)
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.geometry import (Box, FramePoseVector, GeometryFrame, GeometryInstance,
                              IllustrationProperties, Mesh, PerceptionProperties,
                              SceneGraph)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.common.value import AbstractValue

from troca_drake import robot_geometry as geo
from troca_drake.interfaces import value_type, abstract_value, replace
from troca_drake.leaf import LeafSystem
from troca_drake.scenario import Location
from troca_drake.systems import tags
from troca_drake.systems.world import facing_tag_pose, solid_instance
from troca_drake.systems.arm_driver import GripperEvent, GripperStatus
from troca_drake.systems.humans import HumanEvent, HumanStatus, person_name
from troca_drake.systems.robot import RobotHandles

PACKAGE_COLOR = [0.72, 0.55, 0.35, 1.0]
PACKAGE_TAG_SIDE = 0.12
# The front tag's centre in the package's grasp frame (top-face centre); it faces +x.
FRONT_TAG = (geo.PACKAGE_SIZE[0] / 2 + 0.001, 0.0, -geo.PACKAGE_SIZE[2] / 2)
CARRY_HEIGHT = 1.1  # m, top of a package a person carries
# Packages off the floor (waiting to be brought in, or gone) are kept out of sight.
OFFSTAGE_POSE = RigidTransform([0.0, 0.0, -50.0])


def front_tag_point(grasp) -> tuple[float, float, float, float]:
    """(x, y, z, facing yaw) of the front tag of a package standing at grasp pose (x, y, z, yaw)."""
    x, y, z, yaw = grasp
    c, s = math.cos(yaw), math.sin(yaw)
    return x + c * FRONT_TAG[0] - s * FRONT_TAG[1], y + s * FRONT_TAG[0] + c * FRONT_TAG[1], z + FRONT_TAG[2], yaw


# Custody kinds whose package moves with its holder.
MOVING = ("slot", "gripper", "carrier")


@value_type
class Custody:
    """Where one package is.  kind: "location", "slot", "gripper", "carrier", "loose", or
    "offstage" (off the factory floor: not yet brought in, or taken away at its destination)."""

    kind: str
    holder: str                 # location name, robot name, or person name (carrier)
    slot: int = -1              # deck slot, for kind "slot"
    pose: tuple = ()            # (x, y, z, yaw) of the grasp point, for kind "loose"
    origin: str = ""            # the location it was last picked from


@value_type
class CustodyState:
    packages: tuple[Custody, ...]             # in scenario package order
    statuses: tuple[GripperStatus, ...]       # per robot, the last event's outcome
    human_status: HumanStatus = HumanStatus()  # the people's last custody event's outcome
    picks: int = 0
    failed_picks: int = 0
    places: int = 0
    deliveries: int = 0                       # places at a location other than the origin
    delivered_to_destination: int = 0
    destinations: tuple[str, ...] = ()        # per package, where it is bound ("" = nowhere)
    demand_status: HumanStatus = HumanStatus()  # the last demand event's outcome
    arrivals: int = 0                         # packages brought onto the floor
    departures: int = 0                       # packages taken off the floor at their destination


@value_type
class DemandEvent:
    """The simulation manager bringing a package in from off the floor, or a cell taking one away."""

    seq: int
    kind: str          # "appear" or "depart"
    tag: int
    location: str
    destination: str = ""


@value_type
class PackageInfo:
    tag: int
    destination: str


def tcp_world(robot: RobotHandles, body_poses) -> np.ndarray:
    """Where the gripper's tool centre point really is."""
    return (body_poses[robot.tcp_body_index] @ robot.X_TcpBody).translation()


def package_world_poses(state: CustodyState, locations: dict[str, Location],
                        robots: list[RobotHandles], body_poses, human_xy=()) -> list[RigidTransform]:
    """The world pose of each package's grasp frame, from custody and the true poses
    of the robots and people."""
    index = {r.name: r for r in robots}
    poses = []
    for c in state.packages:
        if c.kind == "offstage":
            poses.append(OFFSTAGE_POSE)
            continue
        if c.kind == "carrier":
            k = int(c.holder.rsplit("_", 1)[1])
            # Held in front of the person's chest.
            x, y = (human_xy[2 * k], human_xy[2 * k + 1]) if len(human_xy) > 2 * k else (0.0, 0.0)
            poses.append(RigidTransform([x + 0.3, y, CARRY_HEIGHT]))
            continue
        if c.kind == "location":
            x, y, z, yaw = locations[c.holder].grasp
            poses.append(RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, z]))
        elif c.kind == "loose":
            x, y, z, yaw = c.pose
            poses.append(RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, z]))
        elif c.kind == "slot":
            X_WB = body_poses[index[c.holder].base_body_index]
            poses.append(X_WB @ RigidTransform(list(geo.slot_pose_in_base(c.slot))))
        else:  # gripper: the package's top face hangs at the tool centre point.
            r = index[c.holder]
            X_WT = body_poses[r.tcp_body_index] @ r.X_TcpBody
            yaw = math.atan2(X_WT.rotation().matrix()[1, 0], X_WT.rotation().matrix()[0, 0])
            poses.append(RigidTransform(RotationMatrix.MakeZRotation(yaw), X_WT.translation()))
    return poses


def nearest_package(packages, poses, p: np.ndarray) -> tuple[int, float]:
    """(index, distance in m) of the package lying at a location or loose whose body is nearest
    the world point `p` (-1, inf when none is); `poses` are the packages' body poses in order."""
    best, best_d = -1, math.inf
    for i, c in enumerate(packages):
        if c.kind in ("location", "loose"):
            d = float(np.linalg.norm(poses[i].translation() - p))
            if d < best_d:
                best, best_d = i, d
    return best, best_d


def apply_event(state: CustodyState, robot_index: int, robot: str, event: GripperEvent,
                X_WB: RigidTransform, p_tcp: np.ndarray, locations: dict[str, Location],
                package_info: tuple[PackageInfo, ...], body_poses_fn, n_slots: int = 4) -> CustodyState:
    """Decide one gripper event of `robot` against the true geometry.

    Grasps and releases happen where the tool centre point really is
    (`p_tcp`, world frame), not where the command said it should be.
    """
    packages = list(state.packages)
    in_gripper = [i for i, c in enumerate(packages) if c.kind == "gripper" and c.holder == robot]
    counters = dict(picks=state.picks, failed_picks=state.failed_picks, places=state.places,
                    deliveries=state.deliveries, delivered_to_destination=state.delivered_to_destination)
    ok, reason = True, ""
    if event.kind == "grasp_at":
        best, best_d = nearest_package(packages, body_poses_fn(), p_tcp)
        if in_gripper:
            ok, reason = False, f"gripper already holds package {package_info[in_gripper[0]].tag}"
        elif best < 0 or best_d > geo.PICK_TOLERANCE:
            ok = False
            reason = f"no package within {geo.PICK_TOLERANCE * 100:.0f} cm of the commanded pose"
            if best >= 0:
                reason += f" (nearest: package {package_info[best].tag} at {best_d * 100:.1f} cm)"
            counters["failed_picks"] += 1
        else:
            c = packages[best]
            origin = c.holder if c.kind == "location" else c.origin
            packages[best] = Custody("gripper", robot, origin=origin)
    elif event.kind == "release_to_slot":
        occupied = [i for i, c in enumerate(packages) if c.kind == "slot" and c.holder == robot
                    and c.slot == event.slot]
        if not 0 <= event.slot < n_slots:
            ok, reason = False, f"slot {event.slot} does not exist (the robot has {n_slots})"
        elif not in_gripper:
            ok, reason = False, "gripper is empty"
        elif occupied:
            ok, reason = False, f"slot {event.slot} already holds package {package_info[occupied[0]].tag}"
        else:
            i = in_gripper[0]
            packages[i] = Custody("slot", robot, slot=event.slot, origin=packages[i].origin)
            counters["picks"] += 1
    elif event.kind == "take_from_slot":
        held = [i for i, c in enumerate(packages) if c.kind == "slot" and c.holder == robot
                and c.slot == event.slot]
        if not 0 <= event.slot < n_slots:
            ok, reason = False, f"slot {event.slot} does not exist (the robot has {n_slots})"
        elif in_gripper:
            ok, reason = False, f"gripper already holds package {package_info[in_gripper[0]].tag}"
        elif not held:
            ok, reason = False, f"slot {event.slot} is empty"
        else:
            i = held[0]
            packages[i] = Custody("gripper", robot, origin=packages[i].origin)
    elif event.kind == "release_at":
        if not in_gripper:
            ok, reason = False, "gripper is empty"
        else:
            i = in_gripper[0]
            p = p_tcp
            taken = {c.holder for c in packages if c.kind == "location"}
            target = None
            for loc in locations.values():
                if loc.name not in taken and np.linalg.norm(np.array(loc.grasp[:3]) - p) <= geo.PICK_TOLERANCE:
                    target = loc
                    break
            if target is None:
                yaw = math.atan2(X_WB.rotation().matrix()[1, 0], X_WB.rotation().matrix()[0, 0])
                packages[i] = Custody("loose", "", pose=(float(p[0]), float(p[1]), float(p[2]), yaw),
                                      origin=packages[i].origin)
                reason = "placed away from any free location"
            else:
                if target.name != packages[i].origin:
                    counters["deliveries"] += 1
                if target.name == state.destinations[i]:
                    counters["delivered_to_destination"] += 1
                packages[i] = Custody("location", target.name)
            counters["places"] += 1
    else:
        ok, reason = False, f"unknown gripper event kind {event.kind!r}"
    statuses = list(state.statuses)
    statuses[robot_index] = GripperStatus(event.seq, ok, reason)
    return replace(state, packages=tuple(packages), statuses=tuple(statuses), **counters)


def apply_demand_event(state: CustodyState, event: DemandEvent, locations: dict[str, Location],
                       package_info: tuple[PackageInfo, ...]) -> CustodyState:
    """A package appears at a free location from off the floor, or departs from where it stands."""
    packages, destinations = list(state.packages), list(state.destinations)
    index = {info.tag: i for i, info in enumerate(package_info)}
    i = index.get(event.tag)
    ok, reason = True, ""
    arrivals, departures = state.arrivals, state.departures
    if i is None:
        ok, reason = False, f"unknown package {event.tag}"
    elif event.location not in locations:
        ok, reason = False, f"unknown location {event.location!r}"
    elif event.kind == "appear":
        if packages[i].kind != "offstage":
            ok, reason = False, f"package {event.tag} is already on the floor"
        elif any(c.kind == "location" and c.holder == event.location for c in packages):
            ok, reason = False, f"{event.location} is occupied"
        else:
            packages[i] = Custody("location", event.location)
            destinations[i] = event.destination
            arrivals += 1
    elif event.kind == "depart":
        if packages[i] != Custody("location", event.location):
            ok, reason = False, f"package {event.tag} is not at {event.location}"
        else:
            packages[i] = Custody("offstage", "")
            destinations[i] = ""
            departures += 1
    else:
        ok, reason = False, f"unknown demand event kind {event.kind!r}"
    return replace(state, packages=tuple(packages), destinations=tuple(destinations), arrivals=arrivals,
                   departures=departures, demand_status=HumanStatus(event.seq, ok, reason))


def apply_human_event(state: CustodyState, event: HumanEvent, locations: dict[str, Location],
                      package_info: tuple[PackageInfo, ...]) -> CustodyState:
    """A person takes the package at a location, or puts the one they carry there."""
    packages = list(state.packages)
    person = person_name(event.person)
    ok, reason = True, ""
    if event.location not in locations:
        ok, reason = False, f"unknown location {event.location!r}"
    elif event.kind == "take":
        here = [i for i, c in enumerate(packages) if c.kind == "location" and c.holder == event.location]
        carried = [i for i, c in enumerate(packages) if c.kind == "carrier" and c.holder == person]
        if carried:
            ok, reason = False, f"{person} already carries package {package_info[carried[0]].tag}"
        elif not here:
            ok, reason = False, f"no package at {event.location}"
        else:
            packages[here[0]] = Custody("carrier", person, origin=event.location)
    elif event.kind == "put":
        carried = [i for i, c in enumerate(packages) if c.kind == "carrier" and c.holder == person]
        taken = any(c.kind == "location" and c.holder == event.location for c in packages)
        if not carried:
            ok, reason = False, f"{person} carries nothing"
        elif taken:
            ok, reason = False, f"{event.location} is occupied"
        else:
            packages[carried[0]] = Custody("location", event.location)
    else:
        ok, reason = False, f"unknown human event kind {event.kind!r}"
    return replace(state, packages=tuple(packages), human_status=HumanStatus(event.seq, ok, reason))


def unaccounted(state: CustodyState, locations: dict[str, Location], robots: list[str], n_slots: dict[str, int],
                people: int = 0) -> int:
    """Packages whose custody is not one valid, exclusive place (0 in a sound run)."""
    seen: set = set()
    bad = 0
    for i, c in enumerate(state.packages):
        if c.kind == "location":
            key, valid = ("location", c.holder), c.holder in locations
        elif c.kind == "slot":
            key, valid = ("slot", c.holder, c.slot), c.holder in robots and 0 <= c.slot < n_slots[c.holder]
        elif c.kind == "gripper":
            key, valid = ("gripper", c.holder), c.holder in robots
        elif c.kind == "loose":
            key, valid = ("loose", c.pose), len(c.pose) == 4
        elif c.kind == "offstage":
            key, valid = ("offstage", i), True
        elif c.kind == "carrier":
            key = ("carrier", c.holder)
            valid = c.holder in {person_name(k) for k in range(people)}
        else:
            key, valid = ("?",), False
        if not valid or key in seen:
            bad += 1
        seen.add(key)
    return bad


class PackageCustody(LeafSystem):
    """The packages' custody and geometry (see module doc)."""

    def __init__(self, scene_graph: SceneGraph, packages, locations: tuple[Location, ...],
                 robots: list[RobotHandles], n_slots: dict[str, int], tag_dictionary: str,
                 cache_dir: str, people: int = 0, period: float = 0.05, has_demand: bool = False):
        super().__init__()
        self.set_name("package_custody")
        self._locations = {loc.name: loc for loc in locations}
        self._robots = list(robots)
        self._n_slots = dict(n_slots)
        self._people = people
        self._info = tuple(PackageInfo(p.tag, p.destination) for p in packages)
        self._demand = has_demand
        self._source_id = scene_graph.RegisterSource("packages")
        self._frames = []
        w, d, h = geo.PACKAGE_SIZE
        for p in packages:
            frame = scene_graph.RegisterFrame(self._source_id, GeometryFrame(f"package_{p.tag}"))
            self._frames.append(frame)
            scene_graph.RegisterGeometry(self._source_id, frame, solid_instance(
                RigidTransform([0, 0, -h / 2]), Box(w, d, h), f"package_{p.tag}", PACKAGE_COLOR))
            mesh = Mesh(tags.tag_mesh(p.tag, tag_dictionary, PACKAGE_TAG_SIDE, cache_dir))
            # Tags on the top face and on the face toward the robot: a package's +x
            # is its location's yaw, which points at the robot serving it.
            for side, X in (("top", RigidTransform([0, 0, 0.001])),
                            ("front", facing_tag_pose(*FRONT_TAG, 0.0))):
                tag = GeometryInstance(X, mesh, tags.tag_geometry_name(f"package_{p.tag}", p.tag, side))
                tag.set_illustration_properties(IllustrationProperties())
                tag.set_perception_properties(PerceptionProperties())
                scene_graph.RegisterGeometry(self._source_id, frame, tag)

        initial = CustodyState(
            packages=tuple(Custody("location", p.location) if p.location else Custody("offstage", "")
                           for p in packages),
            statuses=tuple(GripperStatus(0, True, "") for _ in robots),
            destinations=tuple(p.destination for p in packages))
        self._state = self.DeclareAbstractState(abstract_value(initial))
        self._body_poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()]))
        self._events = [self.DeclareAbstractInputPort(f"{r.name}.gripper_event", abstract_value(None))
                        for r in robots]
        self._human_event = self.DeclareAbstractInputPort("human_event", abstract_value(None))
        self._demand_event = self.DeclareAbstractInputPort("demand_event", abstract_value(None))
        self._human_poses = self.DeclareVectorInputPort("human_poses", 2 * people)
        # Package poses are state, refreshed by the periodic update: SceneGraph
        # pulls them at every plant step, and a state output costs no Python there.
        self._poses = self.DeclareAbstractState(AbstractValue.Make(self._frame_poses(initial, None, ())))
        self.DeclareStateOutputPort("geometry_pose", self._poses)
        self.DeclareStateOutputPort("custody", self._state)
        self.DeclareAbstractOutputPort(
            "human_status", lambda: abstract_value(HumanStatus()),
            lambda ctx, out: out.set_value(self._custody(ctx).human_status),
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        self.DeclareAbstractOutputPort(
            "demand_status", lambda: abstract_value(HumanStatus()),
            lambda ctx, out: out.set_value(self._custody(ctx).demand_status),
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        for k, r in enumerate(robots):
            self.DeclareAbstractOutputPort(
                f"{r.name}.gripper_status", lambda: abstract_value(GripperStatus(0, True, "")),
                lambda ctx, out, k=k: out.set_value(self._custody(ctx).statuses[k]),
                prerequisites_of_calc={self.abstract_state_ticket(self._state)})
            self.DeclareVectorOutputPort(
                f"{r.name}.slot_occupancy", self._n_slots[r.name],
                lambda ctx, out, name=r.name: out.SetFromVector(self.occupancy(self._custody(ctx), name)),
                prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    @property
    def source_id(self):
        return self._source_id

    @property
    def locations(self) -> dict[str, Location]:
        return self._locations

    @property
    def package_info(self) -> tuple[PackageInfo, ...]:
        return self._info

    def _custody(self, context) -> CustodyState:
        return context.get_abstract_state(int(self._state)).get_value()

    def occupancy(self, state: CustodyState, robot: str) -> np.ndarray:
        occ = np.zeros(self._n_slots[robot])
        for c in state.packages:
            if c.kind == "slot" and c.holder == robot:
                occ[c.slot] = 1.0
        return occ

    def unaccounted(self, state: CustodyState) -> int:
        return unaccounted(state, self._locations, [r.name for r in self._robots], self._n_slots, self._people)

    def _frame_poses(self, custody: CustodyState, body_poses, human_xy) -> FramePoseVector:
        fpv = FramePoseVector()
        for frame, X in zip(self._frames, package_world_poses(custody, self._locations, self._robots,
                                                              body_poses, human_xy)):
            fpv.set_value(frame, X)
        return fpv

    def _update(self, context, state):
        custody = self._custody(context)
        new = custody
        body_poses = None
        human_xy = self._human_poses.Eval(context) if self._people else ()
        for k, r in enumerate(self._robots):
            event = self._events[k].Eval(context)
            if event is None or event.seq <= new.statuses[k].seq:
                continue
            if body_poses is None:
                body_poses = self._body_poses.Eval(context)
            new = apply_event(new, k, r.name, event, body_poses[r.base_body_index],
                              tcp_world(r, body_poses), self._locations,
                              self._info, lambda s=new: package_world_poses(s, self._locations, self._robots,
                                                                              body_poses, human_xy),
                              n_slots=self._n_slots[r.name])
        if self._people:
            event = self._human_event.Eval(context)
            if event is not None and event.seq > new.human_status.seq:
                new = apply_human_event(new, event, self._locations, self._info)
        if self._demand:
            event = self._demand_event.Eval(context)
            if event is not None and event.seq > new.demand_status.seq:
                new = apply_demand_event(new, event, self._locations, self._info)
        if new is not custody:
            state.get_mutable_abstract_state(int(self._state)).set_value(new)
        # Only packages riding on robots or people move between custody changes.
        if new is not custody or any(c.kind in MOVING for c in new.packages):
            if body_poses is None:
                body_poses = self._body_poses.Eval(context)
            state.get_mutable_abstract_state(int(self._poses)).set_value(
                self._frame_poses(new, body_poses, human_xy))
