"""The UR5 driver: pickCommand(pose, slot) and placeCommand(pose, slot) (paper 4.1.3).

The paper's UR5 ROS services become an edge-triggered command port.  A pick
moves home -> pre-grasp -> grasp, asks the world's package-custody system to
attach the package (`grasp_at`), lifts, moves above the deck slot, lowers
and releases it there (`release_to_slot`), and returns home.  A place is the
mirror image (`take_from_slot`, then `release_at` the commanded pose).  A
gripper failure sends the arm back up and home and the action fails with the
custody's reason.  Grasping is a custody change, not contact.

Poses are grasp points (package top-face centre, z up) in the robot base
frame B; the UR5 base_link sits at robot_geometry.ARM_MOUNT with B's axes.
Grasps are top-down (tcp z pointing down), wrist_3 following the pose's yaw
modulo 90 degrees (packages are square).

Each joint path between two stops is a spline through IK waypoints timed by
TOPP-RA within V_LIMIT and ACCEL_LIMIT.  Only the waypoints and the start time
sit in the state; the timed trajectory is memoised per waypoint tuple in
`PathTimer`, a cache derived only from state.

The logic (`plan_pick`, `plan_place`, `arm_update`) is plain Python; `ArmDriver`
is the LeafSystem shell.

.. pydrake_system::

    name: ArmDriver
    input_ports:
    - arm_command       (abstract PickCommand | PlaceCommand | None)
    - arm_state         (12: q[6], v[6] of the UR5 joints)
    - gripper_status    (abstract GripperStatus)
    - slot_occupancy    (n_slots, 1.0 = occupied)
    - battery           (1: state of charge)
    output_ports:
    - desired_state     (12: q_d[6], v_d[6], to the plant's UR5 desired_state)
    - arm_feedback      (abstract ActionFeedback, action "pick" / "place")
    - gripper_event     (abstract GripperEvent)
"""

from __future__ import annotations

import functools
import math

import numpy as np
import toppra
import toppra.algorithm
import toppra.constraint

from troca_drake import interfaces as itf
from troca_drake import robot_geometry as geo
from troca_drake.interfaces import replace
from troca_drake.leaf import NOTHING, LeafSystem
from troca_drake.systems import ur5_kinematics as kin

# Approach heights of the tcp above a grasp point: the external pose (pre-grasp,
# pre-place) and a deck slot, where the carried package must clear its
# neighbours' tops.
APPROACH_HEIGHT = geo.APPROACH_HEIGHT   # m
SLOT_CLEARANCE = 0.15         # m
APPROACH_STEPS = 3            # IK points on the vertical approach, so it stays straight
# UR publishes 180 deg/s but no acceleration limit; 3 rad/s^2 keeps the PD
# tracking error small.  The 2% margin absorbs TOPP-RA's grid interpolation.
V_LIMIT = 0.98 * kin.V_MAX    # rad/s
ACCEL_LIMIT = 3.0             # rad/s^2
TOPPRA_GRIDPOINTS = 101
# Before a gripper event the arm waits until it is this close to the stop
# (or this long, in case gravity sag never lets it get there).
SETTLE_TOLERANCE = 0.005      # rad, max joint error
SETTLE_TIMEOUT = 1.0          # s
GRIPPER_TIMEOUT = 5.0         # s without a matching GripperStatus -> failure

# Gripper event kinds.
GRASP_AT = "grasp_at"
RELEASE_TO_SLOT = "release_to_slot"
TAKE_FROM_SLOT = "take_from_slot"
RELEASE_AT = "release_at"


@itf.value_type
class GripperEvent:
    """A request to the package-custody system; `seq` grows by one per event (0 = none)."""

    seq: int = 0
    kind: str = ""                 # GRASP_AT, RELEASE_TO_SLOT, TAKE_FROM_SLOT, RELEASE_AT
    slot: int = -1
    tcp_in_base: tuple[float, float, float] = (0.0, 0.0, 0.0)


@itf.value_type
class GripperStatus:
    """The custody system's answer to the gripper event with the same `seq`."""

    seq: int = 0
    success: bool = True
    reason: str = ""


@itf.value_type
class Move:
    """A joint path through `waypoints` (tuples of 6 angles), stopping at the last."""

    waypoints: tuple[tuple[float, ...], ...]


@itf.value_type
class Grip:
    """Emit a gripper event and wait for its status."""

    kind: str
    slot: int
    tcp_in_base: tuple[float, float, float]


@itf.value_type
class ArmTask:
    """What the driver remembers: the running script and where it stands."""

    action: str = ""                     # "pick" / "place" while busy, "" idle
    request_id: int = 0                  # of the running action
    steps: tuple = ()                    # Move / Grip script; () = idle
    index: int = 0
    step_start: float = 0.0              # s, when the current step began
    emitted: bool = False                # Grip step: event sent, awaiting status
    failure: str = ""                    # a gripper failure: the rest is the way home
    last_request: int = 0                # last request id handled (edge trigger)
    hold: tuple[float, ...] = tuple(kin.Q_HOME)   # joint target when not moving


@itf.value_type
class ArmInputs:
    command: object                      # PickCommand | PlaceCommand | None
    q: tuple[float, ...]                 # measured joint angles
    status: GripperStatus
    occupancy: tuple[float, ...]
    battery: float


class PathTimer:
    """TOPP-RA timing of joint paths, memoised by waypoint tuple.

    The cache holds only values recomputable from the waypoints, so it never
    changes results; it is bounded, evicting in insertion order.
    """

    def __init__(self, max_entries: int = 64):
        self._cache: dict = {}
        self._max = max_entries

    def trajectory(self, waypoints):
        traj = self._cache.get(waypoints)
        if traj is None and waypoints not in self._cache:
            traj = _time_path(waypoints)
            if len(self._cache) >= self._max:
                self._cache.pop(next(iter(self._cache)))
            self._cache[waypoints] = traj
        return traj

    def duration(self, waypoints) -> float:
        traj = self.trajectory(waypoints)
        return 0.0 if traj is None else float(traj.duration)

    def sample(self, waypoints, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """(q, v) at `tau` s into the path, clamped to its ends."""
        traj = self.trajectory(waypoints)
        if traj is None:
            return np.array(waypoints[-1]), np.zeros(6)
        if tau >= traj.duration:
            return np.array(waypoints[-1]), np.zeros(6)
        tau = max(0.0, tau)
        return np.asarray(traj(tau), dtype=float), np.asarray(traj(tau, 1), dtype=float)


def _time_path(waypoints):
    """TOPP-RA time-optimal timing of a natural spline through `waypoints`; None if zero-length."""
    W = np.array(waypoints, dtype=float)
    ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(W, axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(ss) > 1e-9])
    W, ss = W[keep], ss[keep]
    if len(ss) < 2:
        return None
    path = toppra.SplineInterpolator(ss / ss[-1], W, bc_type="natural")
    vlim = np.tile([-V_LIMIT, V_LIMIT], (6, 1))
    alim = np.tile([-ACCEL_LIMIT, ACCEL_LIMIT], (6, 1))
    algo = toppra.algorithm.TOPPRA(
        [toppra.constraint.JointVelocityConstraint(vlim),
         toppra.constraint.JointAccelerationConstraint(alim)],
        path, gridpoints=np.linspace(0.0, 1.0, TOPPRA_GRIDPOINTS),
        parametrizer="ParametrizeConstAccel")
    traj = algo.compute_trajectory(0.0, 0.0)
    if traj is None:
        raise RuntimeError(f"TOPP-RA found no timing for the path {waypoints}")
    return traj


# --------------------------------------------------------------------------
# Planning: command -> script of Move / Grip steps, or a failure reason.

def _arm_point(p_in_base) -> np.ndarray:
    return np.asarray(p_in_base[:3], dtype=float) - np.asarray(geo.ARM_MOUNT)


def _descent(p_tcp_arm, height: float, yaw: float, seed) -> list[np.ndarray] | None:
    """IK from `height` above `p_tcp_arm` straight down to it (top of list first)."""
    qs = []
    for i in range(APPROACH_STEPS + 1):
        h = height * (1.0 - i / APPROACH_STEPS)
        q = kin.ik_tcp(p_tcp_arm + np.array([0.0, 0.0, h]), "top-down", seed, yaw=yaw,
                       reach_margin=kin.REACH_MARGIN)
        if q is None:
            return None
        qs.append(q)
        seed = q
    return qs


def _best_descent(p_tcp_arm, height: float, yaw: float, seed) -> list[np.ndarray] | None:
    """The descent whose grasp configuration is nearest `seed`, over yaw + k*90 degrees."""
    best, best_cost = None, math.inf
    for k in range(4):
        qs = _descent(p_tcp_arm, height, yaw + k * math.pi / 2, seed)
        if qs is not None:
            cost = float(np.sum((qs[0] - seed) ** 2))
            if cost < best_cost - 1e-12:
                best, best_cost = qs, cost
    return best


def pick_reachable(pose7_in_robot, q_home) -> bool:
    """Whether ``plan_pick`` of a pick at this pose into slot 0 (empty) would find a script:
    a descent at some yaw of the four, and the slot's own.  It stops at the first yaw that
    works, where the plan compares all four."""
    p_grasp = _arm_point(pose7_in_robot)
    yaw = itf.yaw_of_pose7(pose7_in_robot)
    return any(_descent(p_grasp, APPROACH_HEIGHT, yaw + k * math.pi / 2, np.asarray(q_home, float)) is not None
               for k in range(4)) and _slot_descent(0, q_home) is not None


def _slot_descent(slot: int, q_home) -> list[np.ndarray] | None:
    """The descent into `slot` from SLOT_CLEARANCE above it: the same for every pick and place."""
    qs = _cached_slot_descent(int(slot), _tup(q_home))
    return None if qs is None else [np.array(q) for q in qs]


@functools.lru_cache(maxsize=64)
def _cached_slot_descent(slot: int, q_home: tuple) -> tuple | None:
    qs = _best_descent(_arm_point(geo.slot_pose_in_base(slot)), SLOT_CLEARANCE, 0.0, np.array(q_home))
    return None if qs is None else tuple(_tup(q) for q in qs)


def _tup(q) -> tuple[float, ...]:
    return tuple(float(x) for x in q)


def _move(*qs) -> Move:
    return Move(tuple(_tup(q) for q in qs))


def _check_slot(slot: int, n_slots: int) -> str:
    return "" if 0 <= slot < n_slots else f"slot {slot} does not exist"


def plan_pick(cmd: itf.PickCommand, q_from, occupancy, q_home) -> tuple[tuple, str]:
    """The pick script (paper 4.1.3), or ((), reason) when the pick cannot start."""
    reason = _check_slot(cmd.slot, len(occupancy))
    if reason:
        return (), reason
    if occupancy[cmd.slot] >= 0.5:
        return (), f"slot {cmd.slot} occupied"
    p_grasp = _arm_point(cmd.pose7_in_robot)
    down = _best_descent(p_grasp, APPROACH_HEIGHT, itf.yaw_of_pose7(cmd.pose7_in_robot), q_home)
    if down is None:
        return (), "pose out of reach"
    slot_b = geo.slot_pose_in_base(cmd.slot)
    into = _slot_descent(cmd.slot, q_home)
    if into is None:
        return (), f"slot {cmd.slot} out of reach"
    steps = (
        _move(q_from, q_home),
        _move(q_home, down[0]),
        _move(*down),
        Grip(GRASP_AT, cmd.slot, _tup(cmd.pose7_in_robot[:3])),
        _move(*reversed(down)),
        _move(down[0], into[0]),
        _move(*into),
        Grip(RELEASE_TO_SLOT, cmd.slot, _tup(slot_b)),
        _move(*reversed(into)),
        _move(into[0], q_home),
    )
    return steps, ""


def plan_place(cmd: itf.PlaceCommand, q_from, occupancy, q_home) -> tuple[tuple, str]:
    """The place script (paper 4.1.3), or ((), reason) when the place cannot start."""
    reason = _check_slot(cmd.slot, len(occupancy))
    if reason:
        return (), reason
    if occupancy[cmd.slot] < 0.5:
        return (), f"slot {cmd.slot} empty"
    slot_b = geo.slot_pose_in_base(cmd.slot)
    out_of = _slot_descent(cmd.slot, q_home)
    if out_of is None:
        return (), f"slot {cmd.slot} out of reach"
    p_place = _arm_point(cmd.pose7_in_robot)
    down = _best_descent(p_place, APPROACH_HEIGHT, itf.yaw_of_pose7(cmd.pose7_in_robot), q_home)
    if down is None:
        return (), "pose out of reach"
    steps = (
        _move(q_from, q_home),
        _move(q_home, out_of[0]),
        _move(*out_of),
        Grip(TAKE_FROM_SLOT, cmd.slot, _tup(slot_b)),
        _move(*reversed(out_of)),
        _move(out_of[0], down[0]),
        _move(*down),
        Grip(RELEASE_AT, cmd.slot, _tup(cmd.pose7_in_robot[:3])),
        _move(*reversed(down)),
        _move(down[0], q_home),
    )
    return steps, ""


# --------------------------------------------------------------------------
# The update: one tick of the driver.

def _feedback(action, request_id, status, t, reason="") -> itf.ActionFeedback:
    return itf.ActionFeedback(action=action, request_id=request_id, status=status,
                              reason=reason, time=t)


def _action_of(cmd) -> str:
    return "pick" if isinstance(cmd, itf.PickCommand) else "place"


def arm_update(t: float, task: ArmTask, feedback: itf.ActionFeedback, event: GripperEvent,
               inputs: ArmInputs, timer: PathTimer, q_home, lookahead: float = 0.0):
    """One driver tick: returns (task, feedback, event, q_d, v_d).

    `lookahead` samples the trajectory ahead of `t` (half the update period
    centres the held set-point on the true path).
    """
    cmd = inputs.command
    # 1. A new request (edge-triggered by request_id).
    if cmd is not None and cmd.request_id != task.last_request:
        action = _action_of(cmd)
        task = replace(task, last_request=cmd.request_id)
        if task.steps:
            feedback = _feedback(action, cmd.request_id, itf.FAILED, t, "arm busy")
        elif inputs.battery <= 0.0:
            feedback = _feedback(action, cmd.request_id, itf.FAILED, t, "battery empty")
        else:
            plan = plan_pick if action == "pick" else plan_place
            steps, reason = plan(cmd, task.hold, inputs.occupancy, q_home)
            if reason:
                feedback = _feedback(action, cmd.request_id, itf.FAILED, t, reason)
            else:
                task = replace(task, action=action, request_id=cmd.request_id, steps=steps,
                               index=0, step_start=t, emitted=False, failure="")
                feedback = _feedback(action, cmd.request_id, itf.RUNNING, t)

    # 2. An empty battery stops the arm where it is.
    if task.steps and inputs.battery <= 0.0:
        step = task.steps[task.index]
        q_now = task.hold
        if isinstance(step, Move):
            q_now = _tup(timer.sample(step.waypoints, t - task.step_start)[0])
        feedback = _feedback(task.action, task.request_id, itf.FAILED, t, "battery empty")
        task = replace(task, action="", steps=(), index=0, hold=q_now, emitted=False)

    # 3. Advance the script (several zero-length steps may pass in one tick).
    while task.steps:
        step = task.steps[task.index]
        if isinstance(step, Move):
            if t - task.step_start + 1e-9 < timer.duration(step.waypoints):
                q_d, v_d = timer.sample(step.waypoints, t - task.step_start + lookahead)
                return task, feedback, event, q_d, v_d
            task = replace(task, index=task.index + 1, step_start=t, hold=step.waypoints[-1])
        elif not task.emitted:
            settled = np.max(np.abs(np.subtract(inputs.q, task.hold))) < SETTLE_TOLERANCE
            if not settled and t - task.step_start < SETTLE_TIMEOUT:
                break
            event = GripperEvent(event.seq + 1, step.kind, step.slot, step.tcp_in_base)
            task = replace(task, emitted=True, step_start=t)
            break
        elif inputs.status.seq == event.seq or t - task.step_start >= GRIPPER_TIMEOUT:
            ok = inputs.status.seq == event.seq and inputs.status.success
            if ok:
                task = replace(task, index=task.index + 1, step_start=t, emitted=False)
            else:
                reason = (inputs.status.reason or f"{step.kind} failed") \
                    if inputs.status.seq == event.seq else "gripper did not answer"
                # Back up the way the arm came down, then home.
                descent = task.steps[task.index - 1]
                retreat = (_move(*reversed(descent.waypoints)),
                           _move(descent.waypoints[0], q_home))
                task = replace(task, steps=task.steps[:task.index + 1] + retreat,
                               index=task.index + 1, step_start=t, emitted=False,
                               failure=reason)
        else:
            break
        if task.index >= len(task.steps):
            status = itf.FAILED if task.failure else itf.SUCCEEDED
            feedback = _feedback(task.action, task.request_id, status, t, task.failure)
            task = replace(task, action="", steps=(), index=0, failure="")
    return task, feedback, event, np.array(task.hold), np.zeros(6)


# --------------------------------------------------------------------------

class ArmDriver(LeafSystem):
    """pickCommand / placeCommand driver of one UR5 (paper 4.1.3); ports in the module doc.

    Runs a periodic unrestricted update every `period` s; desired_state is
    discrete state, so the plant's PD interpolates between updates.  At
    initialization the held target is the measured arm position.
    """

    def __init__(self, n_slots: int, period: float = 0.05, q_home=kin.Q_HOME):
        LeafSystem.__init__(self)
        self._n_slots = n_slots
        self._period = period
        self._q_home = np.array(q_home, dtype=float)
        self._timer = PathTimer()
        self._command = self.DeclareAbstractInputPort("arm_command", itf.abstract_value(None))
        self._arm_state = self.DeclareVectorInputPort("arm_state", 12)
        self._status = self.DeclareAbstractInputPort(
            "gripper_status", itf.abstract_value(GripperStatus()))
        self._occupancy = self.DeclareVectorInputPort("slot_occupancy", n_slots)
        self._battery = self.DeclareVectorInputPort("battery", 1)
        self._xd = self.DeclareDiscreteState(np.concatenate([self._q_home, np.zeros(6)]))
        self._task = self.DeclareAbstractState(
            itf.abstract_value(ArmTask(hold=_tup(self._q_home))))
        self._fb = self.DeclareAbstractState(itf.abstract_value(itf.ActionFeedback()))
        self._ev = self.DeclareAbstractState(itf.abstract_value(GripperEvent()))
        self.DeclareStateOutputPort("desired_state", self._xd)
        self.DeclareStateOutputPort("arm_feedback", self._fb)
        self.DeclareStateOutputPort("gripper_event", self._ev)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._Initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._Update)

    def _Initialize(self, context, state):
        q = _tup(self._arm_state.Eval(context)[:6])
        task = context.get_abstract_state(self._task).get_value()
        state.get_mutable_abstract_state(self._task).set_value(replace(task, hold=q))
        state.get_mutable_discrete_state(self._xd).SetFromVector(
            np.concatenate([q, np.zeros(6)]))

    def _Update(self, context, state):
        task = context.get_abstract_state(self._task).get_value()
        command = self._command.Eval(context)
        if not task.steps and (command is None or command.request_id == task.last_request):
            return NOTHING  # idle, holding: the state is already the answer
        x = self._arm_state.Eval(context)
        inputs = ArmInputs(
            command=command,
            q=_tup(x[:6]),
            status=self._status.Eval(context),
            occupancy=_tup(self._occupancy.Eval(context)),
            battery=float(self._battery.Eval(context)[0]))
        task, feedback, event, q_d, v_d = arm_update(
            context.get_time(), task,
            context.get_abstract_state(self._fb).get_value(),
            context.get_abstract_state(self._ev).get_value(),
            inputs, self._timer, self._q_home, lookahead=self._period / 2)
        state.get_mutable_abstract_state(self._task).set_value(task)
        state.get_mutable_abstract_state(self._fb).set_value(feedback)
        state.get_mutable_abstract_state(self._ev).set_value(event)
        state.get_mutable_discrete_state(self._xd).SetFromVector(np.concatenate([q_d, v_d]))
