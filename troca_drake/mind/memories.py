"""What MECA's memories hold in the TROCA mind: Sensory Memory, the Percept,
Plans and PlanRequests (Imagination Memory), and Motor Memory commands.

Every value is frozen (``value_type``) so it can sit in a Drake context, be
compared (a codelet skips a cycle whose inputs did not change) and logged.
Codelets pass them wrapped in a ``MemoryObject`` whose ``evaluation`` is the
writer's activation, so MemoryContainers can arbitrate (dynamic subsumption).

Paper map: Sensory Memory (Fig. 4) holds one value per sensory codelet; the
Perception codelet (4.1.2) turns them into the ``Percept``; multistep
behaviours (4.1.6, Figs. 11-12) write ``Plan`` / ``PlanRequest``; action
behaviours (4.1.7, Fig. 13) write motor commands into the Motor Memory
(Fig. 8), read by the motor codelets.
"""

from __future__ import annotations

import math

import numpy as np

from troca_drake.interfaces import ActionFeedback, TagDetection, value_type

# ---- Sensory Memory (paper 4.1.1, Fig. 4) ------------------------------------------


@value_type
class CameraSensation:
    """The Camera codelet's reading of the ARUCO JSON: tags seen by each camera (pose in camera frame)."""

    stamp: float = 0.0
    left: tuple[TagDetection, ...] = ()
    right: tuple[TagDetection, ...] = ()
    malformed: int = 0            # ARUCO JSON strings that could not be parsed, so far


@value_type(eq=False)
class LaserSensation:
    """The Laser Range Finder codelet's output: both S300 scans as points in the base frame (m).

    `points` is a read-only (N, 2) array in beam order, front scanner first.
    """

    stamp: float = 0.0
    points: np.ndarray = None
    faulted: bool = False         # a scanner reads nothing (laser fault)


@value_type
class SocketSensation:
    """The Socket codelet's output: the valid messages addressed to this robot, by delivery seq."""

    messages: tuple = ()          # ((seq, Message), ...) in seq order, a bounded window
    malformed: int = 0            # inbox entries that were not a valid message, so far


@value_type
class BatterySensation:
    level: float = 1.0            # state of charge, 0..1


@value_type
class SlamSensation:
    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
    degraded: bool = False        # SLAM runs on odometry alone


@value_type
class ArmIssued:
    """An arm command the UR5 motor codelet sent, so feedback can be tied to a package."""

    request_id: int
    action: str                   # "pick" or "place"
    slot: int
    tag: int


@value_type
class FeedbackSensation:
    """The Feedback codelet's output: '<command> concluded' and the internal slots (paper 4.1.1)."""

    move: ActionFeedback = ActionFeedback("move")
    arm: ActionFeedback = ActionFeedback("pick")
    slots: tuple[bool, ...] = ()  # occupied per deck slot
    arm_issued: tuple[ArmIssued, ...] = ()   # recent arm commands, newest last
    sent: tuple = ()              # recent (key, msg_id) the socket motor sent, newest last


# ---- the Percept (paper 4.1.2) --------------------------------------------------------


@value_type
class PerceivedTag:
    """An AR tag the robot has seen, resolved to what it marks where known."""

    id: int
    x: float                      # world (map) frame estimate of the tag's grasp point / pose, m
    y: float
    z: float
    yaw: float
    seen_at: float                # s, last sighting
    distance: float               # m from the camera at the last sighting
    kind: str = "unknown"         # package, spot, shelf_slot, charger, robot, unknown
    name: str = ""                # location / robot name, or "" (packages: their tag)


@value_type
class PerceivedObstacle:
    """A laser cluster the static map does not explain (world frame)."""

    x: float
    y: float
    radius: float
    vx: float = 0.0
    vy: float = 0.0
    kind: str = "object"          # human, robot or object


@value_type
class OpenRequest:
    """A transport request as the GM lists it."""

    request_id: int
    tag: int
    pickup: str
    destination: str
    created_at: float = 0.0


@value_type
class Grant:
    """A request the GM granted to this robot (claim_granted)."""

    request_id: int
    tag: int
    pickup: str
    destination: str


@value_type
class Discrepancy:
    """An inventory discrepancy (paper 4.1.4, Consistency): kind missing / wrong / unexpected."""

    kind: str
    location: str
    expected: int                 # tag the GM expects there, 0 for none
    seen: int                     # tag seen there, 0 for none
    seen_at: float = 0.0


@value_type
class SelfStats:
    """The robot's own benchmark (paper: Self-Monitoring and Benchmarking), as it perceives it."""

    deliveries: int = 0
    attend_min: float = 0.0       # s, claim to delivery
    attend_mean: float = 0.0
    attend_max: float = 0.0
    distance_m: float = 0.0       # driven, from the SLAM pose
    energy_used: float = 0.0      # state of charge spent (charging not counted)
    tags_identified: int = 0
    identification_min: float = 0.0   # m, distance at which each tag was first identified
    identification_mean: float = 0.0
    identification_max: float = 0.0


@value_type
class Percept:
    """Everything System 1 knows about the situation now (paper 4.1.2)."""

    time: float = 0.0
    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
    slam_degraded: bool = False
    vx: float = 0.0                           # m/s, world frame, from the pose track
    vy: float = 0.0
    omega: float = 0.0                        # rad/s, yaw rate from the pose track
    battery: float = 1.0
    obstacles: tuple[PerceivedObstacle, ...] = ()
    closest_human_distance: float = math.inf  # m, body edge to the robot's outline
    free_distance: float = math.inf           # m, laser distance along the velocity (DangerAvoidance)
    visible_tags: tuple[PerceivedTag, ...] = ()
    known_tags: tuple[PerceivedTag, ...] = ()  # every tag seen so far, latest estimate, by id
    cargo: tuple[int, ...] = ()               # tag per deck slot, 0 when free
    slots_occupied: tuple[bool, ...] = ()     # as the robot senses them
    open_requests: tuple[OpenRequest, ...] = ()
    open_count: int = 0
    grants: tuple[Grant, ...] = ()            # granted and not yet delivered or given up
    rejected_claims: tuple[tuple[int, str], ...] = ()   # recent (request_id, reason)
    acked: tuple[tuple[str, str, str], ...] = ()        # recent (key, "accepted"/"rejected", reason)
    sent: tuple[str, ...] = ()                # recent message keys the socket motor sent
    pending_replies: tuple = ()               # operator messages to answer: ((ref, user, text), ...)
    help_answers: tuple = ()                  # recent (request_id, situation, choice) from the GM
    move_feedback: ActionFeedback = ActionFeedback("move")
    arm_feedback: ActionFeedback = ActionFeedback("pick")
    discrepancies: tuple[Discrepancy, ...] = ()
    checked: tuple[tuple[str, float], ...] = ()   # (location, time) looked at closely lately
    sightings: tuple[tuple[str, int, float], ...] = ()   # (location, package tag, time) seen there lately
    unresolved_tags: tuple[int, ...] = ()     # tags seen that neither the map nor the GM explained yet
    peers: tuple = ()                         # traffic.PeerIntent of the robots heard recently
    negotiations: tuple = ()                  # ((seq, Message), ...) `negotiate` messages received
    unknown_fraction: float = 1.0             # of the open floor not yet seen by the lasers
    oldest_visit_age: float = 0.0             # s since the least recently visited region was visited
    stale_region: tuple[float, float] | None = None   # centre of that region
    frontiers: tuple[tuple[float, float], ...] = ()   # nearest unswept open cells, nearest first
    attended: int = 0                         # requests this robot delivered
    mean_attend_time: float = 0.0             # s from claim to delivery
    self_stats: SelfStats = SelfStats()

    @property
    def pose(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.theta)

    def known_tag(self, tag: int) -> PerceivedTag | None:
        for t in self.known_tags:
            if t.id == tag:
                return t
        return None

    def free_slots(self) -> tuple[int, ...]:
        return tuple(i for i, tag in enumerate(self.cargo)
                     if tag == 0 and not (i < len(self.slots_occupied) and self.slots_occupied[i]))


# ---- Imagination Memory: plans (paper 4.1.6, Fig. 12) ------------------------------------

ALWAYS = ("always",)


@value_type
class PlanStep:
    """One step: the action behaviour that runs it, its parameters, and its conditions as data.

    Conditions are tuples, e.g. ``("move_succeeded", command_id)`` or
    ``("slot_holds", slot, tag)``; ``plans.condition_status`` evaluates them on a
    Percept.  `command_id` is unique per step (the robot command / message key
    the action sends), so feedback is tied to the step that caused it.
    """

    behavior: str
    params: tuple = ()            # ((key, value), ...)
    precondition: tuple = ALWAYS
    termination: tuple = ALWAYS
    command_id: int = 0

    def param(self, key: str, default=None):
        for k, v in self.params:
            if k == key:
                return v
        return default


@value_type
class Plan:
    """A multistep behaviour's plan: steps, the current step, and its activation (for the Plan container)."""

    plan_id: int
    requester: str                # the multistep codelet that wrote it
    steps: tuple[PlanStep, ...]
    current_step: int = 0
    activation: float = 0.0
    purpose: str = ""             # for the display and logs, e.g. "deliver 200 to shelf_1.L1S1"
    request_serial: int = -1      # the PlanRequest serial a System 2 plan answers (-1: a static plan)
    origin: tuple = ()            # (x, y) the robot planned from: a plan not started by the time
                                  # the robot is elsewhere is outdated (its first leg starts there)

    @property
    def step(self) -> PlanStep | None:
        return self.steps[self.current_step] if 0 <= self.current_step < len(self.steps) else None


@value_type
class PlanRequest:
    """A multistep codelet's request to System 2 for a plan (paper 4.1.6).

    `serial` grows each time the codelet wants a new plan (its plan became
    invalid or outdated), so System 2 answers each request once."""

    requester: str
    goal: str                     # the goal kind: "transport", "charge", "explore" or "avoid"
    params: tuple = ()
    activation: float = 0.0
    serial: int = 0


RUNNING_PLAN, DONE, FAILED_PLAN = "running", "done", "failed"


@value_type
class PlanProgress:
    """ActivityTracking's record of one plan: where it is and how it ended."""

    plan_id: int
    requester: str
    current_step: int = 0
    status: str = RUNNING_PLAN
    reason: str = ""
    step_since: float = 0.0       # s, when the current step became current


# ---- Motor Memory (paper Fig. 8) -------------------------------------------------------------


@value_type
class OutgoingMessage:
    """A message an action codelet wants sent: the Socket motor codelet gives it a msg_id."""

    key: str                      # unique; the Percept lists sent keys and the GM's answer to them
    kind: str
    recipient: str
    fields: tuple = ()            # ((name, value), ...)


# ---- System 2 memories (paper 4.2, Figs. 14-18) ----------------------------------------------


@value_type
class Goal:
    """Goal Memory: the plan request System 2 works on (PlanRequestAttention, Fig. 16)."""

    requester: str
    kind: str
    params: tuple = ()
    activation: float = 0.0
    serial: int = 0


@value_type
class CurrentPerception:
    """Current Perception Memory: what the Planning codelet needs of the Percept (SaliencyAttention, Fig. 15)."""

    time: float = 0.0
    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
    battery: float = 1.0
    cargo: tuple[int, ...] = ()
    free_slots: tuple[int, ...] = ()
    grants: tuple[Grant, ...] = ()
    frontiers: tuple[tuple[float, float], ...] = ()
    stale_region: tuple[float, float] | None = None
    oldest_visit_age: float = 0.0
    unknown_fraction: float = 1.0


@value_type(eq=False)
class VisuoSpatialMemory:
    """Visuo-Spatial Memory (MapUpdater, Fig. 17): known objects and an occupancy map for routes.

    `objects` are (kind, name, x, y) of what the robot knows to be where;
    `grid` is the route map (inflated for the footprint) with the static
    obstacles the robot has perceived added; `version` counts its changes."""

    objects: tuple = ()
    grid: object = None
    version: int = 0
