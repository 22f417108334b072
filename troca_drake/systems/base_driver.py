"""moveToPosition for the MiR100 base, with wheel odometry (paper 4.1.3).

The MIR100 Motor Codelet calls the moveToPosition ROS service; the service
drives the base to (x, y, theta) and sends "moveToPosition concluded".  Here the
service is `BaseDriver`: a rotate-drive-rotate motion of three jerk-limited
Ruckig profiles within MiR100 limits, so the base never moves sideways
(non-holonomic), fed to the plant's PD desired state.  It reports success once
the true pose is within 2 cm and 1 degree, and puts out drifting wheel odometry
for SLAM.

Ports:
  inputs   move_to_position (abstract MoveToPosition | None), base_state (6:
           x, y, yaw, vx, vy, wz from the plant), battery (1: state of charge),
           protective_stop (1: 1.0 while the S300 protective field is violated)
  outputs  desired_state (6), move_feedback (abstract ActionFeedback),
           motion_intent (3: phase 0 idle / 1 turning / 2 driving, heading rad,
           planned speed m/s, or while turning the turn's end yaw and angle rad) for the
           protective field,
           odometry (3: x, y, theta in the odometry frame, which starts at the
           robot's initial pose)
"""

from __future__ import annotations

import math

import numpy as np
from ruckig import InputParameter, Ruckig, Trajectory

from troca_drake import robot_geometry as geo
from troca_drake.interfaces import (value_type, FAILED, RUNNING, SUCCEEDED, ActionFeedback,
                                    MoveToPosition, abstract_value, replace)
from troca_drake.leaf import NOTHING, LeafSystem, eval_or
from troca_drake.noise import NormalTable
from troca_drake.systems.robot import wrap_angle

# The robot must settle within tolerance this long after its profile ends.
SETTLE_TIMEOUT = 3.0  # s
SETTLED_SPEED = 0.02  # m/s and rad/s
# Shorter drives than this are skipped: the move becomes a turn on the spot.
MIN_DRIVE = 0.005  # m
# Motion intent phases (the `motion_intent` output selects the protective field).
TURNING, DRIVING = 1, 2
# A protective stop slows the plan clock to 0 over this time (a hard stop, as
# the S300's OSSDs cut the drive), and a move held longer than BLOCKED_TIMEOUT fails.
STOP_RAMP = 0.3  # s
RESUME_RAMP = 1.0  # s
BLOCKED_TIMEOUT = 30.0  # s
# Goals at most this far behind the robot are reached driving backwards.
REVERSE_MAX = 1.0  # m
REVERSE_SPEED = 0.3  # m/s, backwards (the rear scanner's field covers it)
# A first turn this small is steered along the drive (the yaw eases to the drive's as
# the base goes straight, slipping sideways by at most sin 3 deg of its speed), not
# turned on the spot: a 1 deg turn before backing off from a robot 1 m away put the
# base in its turning field, which that robot held (paper_factory seed 23).
STEER_TURN = math.radians(3.0)  # rad


@value_type
class OdometryNoise:
    """Wheel-odometry error model: a per-robot scale and heading bias, plus noise."""

    scale_sigma: float = 0.01          # std of the per-robot distance scale error
    yaw_scale_sigma: float = 0.01      # std of the per-robot turn scale error
    distance_noise: float = 0.01       # m per sqrt(m) travelled
    yaw_noise: float = 0.005           # rad per sqrt(m + rad) travelled
    yaw_drift_per_m: float = 0.002     # std of a per-robot heading drift, rad per m


@value_type
class MovePlan:
    """A rotate-drive-rotate motion, fully determined by these values."""

    request_id: int
    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    t0: float
    heading: float   # direction of travel, rad
    distance: float  # m, >= 0
    turn1: float     # rad, start yaw -> the body yaw while driving
    turn2: float     # rad, that yaw -> goal yaw
    reverse: bool = False  # driving backwards (the body yaw is heading + pi)


@value_type
class BaseDriverState:
    last_request_id: int = 0
    plan: MovePlan | None = None
    feedback: ActionFeedback = ActionFeedback(action="move")
    progress: float = 0.0        # s along the plan's profiles (the plan clock)
    rate: float = 1.0            # plan clock rate: 1 driving, 0 held by the protective field
    blocked_for: float = 0.0     # s the protective field has held the motion


def plan_move(request: MoveToPosition, start: tuple[float, float, float], t0: float) -> MovePlan:
    """Rotate to face the goal, drive straight to it, rotate to the goal yaw.

    A goal at most REVERSE_MAX behind the robot is reached backwards without
    the first turn, as a MiR leaves a docking or service pose: turning on the
    spot there would sweep the footprint's corners into the station."""
    dx, dy = request.x - start[0], request.y - start[1]
    distance = math.hypot(dx, dy)
    if distance < MIN_DRIVE:
        heading, distance = start[2], 0.0
    else:
        heading = math.atan2(dy, dx)
    reverse = distance <= REVERSE_MAX and abs(wrap_angle(heading - start[2])) > math.pi / 2
    body = wrap_angle(heading + math.pi) if reverse else heading
    return MovePlan(
        request_id=request.request_id, start=start, goal=(request.x, request.y, request.theta),
        t0=t0, heading=heading, distance=distance,
        turn1=wrap_angle(body - start[2]), turn2=wrap_angle(request.theta - body), reverse=reverse)


# Profiles are tabulated at this step and interpolated: ruckig objects are not
# kept alive (nanobind reports them as leaks at interpreter exit).
PROFILE_STEP = 0.005  # s


class Profile1D:
    """A jerk-limited rest-to-rest 1-DOF Ruckig profile from 0 to `length`, tabulated."""

    def __init__(self, length: float, v_max: float, a_max: float, j_max: float):
        inp = InputParameter(1)
        inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [0.0], [0.0]
        inp.target_position, inp.target_velocity, inp.target_acceleration = [length], [0.0], [0.0]
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v_max], [a_max], [j_max]
        trajectory = Trajectory(1)
        Ruckig(1).calculate(inp, trajectory)
        self.duration = trajectory.duration
        n = max(2, int(math.ceil(self.duration / PROFILE_STEP)) + 1)
        self.t = np.linspace(0.0, self.duration, n)
        samples = [trajectory.at_time(float(ti)) for ti in self.t]
        self.p = np.array([s[0][0] for s in samples])
        self.v = np.array([s[1][0] for s in samples])
        self.p[-1], self.v[-1] = length, 0.0
        del trajectory

    def at_time(self, t: float) -> tuple[float, float]:
        return float(np.interp(t, self.t, self.p)), float(np.interp(t, self.t, self.v))


class MoveProfile:
    """The three Ruckig profiles of a MovePlan, and the desired base state along them."""

    def __init__(self, plan: MovePlan):
        self.plan = plan
        turn = (geo.MAX_YAW_RATE, geo.MAX_YAW_ACCEL, geo.MAX_YAW_JERK)
        self.steered = plan.distance > 0 and abs(plan.turn1) <= STEER_TURN
        self.phases = [
            Profile1D(plan.turn1, *turn) if abs(plan.turn1) > 1e-9 and not self.steered else None,
            Profile1D(plan.distance, REVERSE_SPEED if plan.reverse else geo.MAX_SPEED, geo.MAX_ACCEL,
                      geo.MAX_JERK) if plan.distance > 0 else None,
            Profile1D(plan.turn2, *turn) if abs(plan.turn2) > 1e-9 else None,
        ]
        self.durations = [p.duration if p is not None else 0.0 for p in self.phases]
        self.duration = sum(self.durations)

    def phase_at(self, s: float) -> int:
        """Which motion runs s seconds into the plan: TURNING, DRIVING or 0 (done)."""
        d1, d2, d3 = self.durations
        if s < d1:
            return TURNING
        if s < d1 + d2:
            return DRIVING
        return TURNING if s < d1 + d2 + d3 else 0

    def sample(self, t: float) -> np.ndarray:
        """Desired [x, y, yaw, vx, vy, wz] at time t (absolute)."""
        plan = self.plan
        s = t - plan.t0
        x0, y0, yaw0 = plan.start
        c, sn = math.cos(plan.heading), math.sin(plan.heading)
        # Yaw is unwrapped along the motion so the PD never sees a 2*pi jump.
        yaw_heading = yaw0 + plan.turn1
        d1, d2, d3 = self.durations
        if s < d1:
            p, v = self.phases[0].at_time(s)
            return np.array([x0, y0, yaw0 + p, 0.0, 0.0, v])
        s -= d1
        if s < d2:
            p, v = self.phases[1].at_time(s)
            if self.steered:
                k = plan.turn1 / plan.distance
                return np.array([x0 + c * p, y0 + sn * p, yaw0 + k * p, c * v, sn * v, k * v])
            return np.array([x0 + c * p, y0 + sn * p, yaw_heading, c * v, sn * v, 0.0])
        s -= d2
        xe, ye = x0 + c * plan.distance, y0 + sn * plan.distance
        if s < d3:
            p, v = self.phases[2].at_time(s)
            return np.array([xe, ye, yaw_heading + p, 0.0, 0.0, v])
        return np.array([xe, ye, yaw_heading + plan.turn2, 0.0, 0.0, 0.0])


def pose_error(actual: np.ndarray, goal: tuple[float, float, float]) -> tuple[float, float]:
    """(position error m, yaw error rad) of an actual (x, y, yaw) against the goal."""
    return (math.hypot(actual[0] - goal[0], actual[1] - goal[1]),
            abs(wrap_angle(actual[2] - goal[2])))


def odometry_step(odo: np.ndarray, prev_true: np.ndarray, true: np.ndarray,
                  noise: np.ndarray, bias: tuple[float, float, float], params: OdometryNoise) -> np.ndarray:
    """Integrate one wheel-odometry increment.

    The true increment is expressed in the robot's previous frame (what the
    wheel encoders measure), corrupted by the robot's scale biases, a heading
    drift and zero-mean noise, and composed onto the odometry pose.
    """
    dxw, dyw = true[0] - prev_true[0], true[1] - prev_true[1]
    c, s = math.cos(prev_true[2]), math.sin(prev_true[2])
    forward = c * dxw + s * dyw   # the base never slides sideways
    dyaw = wrap_angle(true[2] - prev_true[2])
    scale, yaw_scale, drift = bias
    dist = abs(forward)
    forward_m = forward * (1 + scale) + params.distance_noise * math.sqrt(dist) * noise[0]
    dyaw_m = (dyaw * (1 + yaw_scale) + drift * dist
              + params.yaw_noise * math.sqrt(dist + abs(dyaw)) * noise[1])
    mid = odo[2] + dyaw_m / 2
    return np.array([odo[0] + forward_m * math.cos(mid), odo[1] + forward_m * math.sin(mid),
                     wrap_angle(odo[2] + dyaw_m)])


class BaseDriver(LeafSystem):
    """The moveToPosition service and the wheel odometry of one MiR100 (see module doc)."""

    def __init__(self, name: str, initial_pose: tuple[float, float, float], seed: int,
                 period: float = 0.05, odometry_noise: OdometryNoise = OdometryNoise()):
        super().__init__()
        self.set_name(f"{name}.base_driver")
        self._period = period
        self._odometry_noise = odometry_noise
        self._noise = NormalTable(seed, f"{name}.odometry")
        bias_rng = np.random.default_rng(self._noise.samples[:4].view(np.uint64))
        self._bias = (float(bias_rng.normal(0, odometry_noise.scale_sigma)),
                      float(bias_rng.normal(0, odometry_noise.yaw_scale_sigma)),
                      float(bias_rng.normal(0, odometry_noise.yaw_drift_per_m)))
        self._profiles: dict[MovePlan, MoveProfile] = {}

        self._command = self.DeclareAbstractInputPort("move_to_position", abstract_value(None))
        self._base_state = self.DeclareVectorInputPort("base_state", 6)
        self._battery = self.DeclareVectorInputPort("battery", 1)
        self._protective_stop = self.DeclareVectorInputPort("protective_stop", 1)

        x0 = np.array([*initial_pose, 0.0, 0.0, 0.0])
        self._desired = self.DeclareDiscreteState(x0)
        self._odometry = self.DeclareDiscreteState(np.array(initial_pose, dtype=float))
        self._intent = self.DeclareDiscreteState(np.zeros(3))
        # The true pose at the last odometry update, and the noise counter.
        self._odometry_memory = self.DeclareDiscreteState(np.array([*initial_pose, 0.0]))
        self._mode = self.DeclareAbstractState(abstract_value(BaseDriverState()))

        self.DeclareStateOutputPort("desired_state", self._desired)
        self.DeclareStateOutputPort("odometry", self._odometry)
        self.DeclareStateOutputPort("motion_intent", self._intent)
        self.DeclareAbstractOutputPort(
            "move_feedback", lambda: abstract_value(ActionFeedback(action="move")),
            self._calc_feedback, prerequisites_of_calc={self.abstract_state_ticket(self._mode)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    def _calc_feedback(self, context, output):
        output.set_value(context.get_abstract_state(int(self._mode)).get_value().feedback)

    def profile(self, plan: MovePlan) -> MoveProfile:
        """The Ruckig profiles of `plan`, computed once (a cache derived from state)."""
        profile = self._profiles.get(plan)
        if profile is None:
            if len(self._profiles) > 8:
                self._profiles.clear()
            profile = self._profiles[plan] = MoveProfile(plan)
        return profile

    def _update(self, context, state):
        t = context.get_time()
        mode: BaseDriverState = context.get_abstract_state(int(self._mode)).get_value()
        base = self._base_state.Eval(context)
        battery = float(self._battery.Eval(context)[0])
        command = self._command.Eval(context)
        desired = context.get_discrete_state(self._desired).get_value()
        stop_signal = eval_or(self._protective_stop, context)
        stop = stop_signal is not None and stop_signal[0] > 0.5
        idle = mode.plan is None and (command is None or command.request_id == mode.last_request_id) \
            and battery > 0.0
        if not idle:
            new_mode, new_desired = self.step(t, mode, command, base, battery, desired, stop)
            if new_mode is not mode:
                state.get_mutable_abstract_state(int(self._mode)).set_value(new_mode)
            state.get_mutable_discrete_state(self._desired).set_value(new_desired)
            state.get_mutable_discrete_state(self._intent).set_value(self.intent(new_mode))

        memory = context.get_discrete_state(self._odometry_memory).get_value()
        if idle and memory[0] == base[0] and memory[1] == base[1] and memory[2] == base[2]:
            return NOTHING  # standing still (and idle, so nothing was written): nothing to integrate
        odo = context.get_discrete_state(self._odometry).get_value()
        counter = int(memory[3])
        new_odo = odometry_step(odo, memory[:3], base[:3], self._noise.draw(counter, 2),
                                self._bias, self._odometry_noise)
        state.get_mutable_discrete_state(self._odometry).set_value(new_odo)
        state.get_mutable_discrete_state(self._odometry_memory).set_value(
            np.array([base[0], base[1], base[2], float((counter + 2) % self._noise.size)]))

    def intent(self, mode: BaseDriverState) -> np.ndarray:
        """[phase, heading, planned speed] of the running plan, held while it is paused;
        while turning, [phase, the turn's end yaw, its whole angle (rad)]: the field covers
        what is left of the turn from the base's yaw."""
        if mode.plan is None:
            return np.zeros(3)
        plan = mode.plan
        profile = self.profile(plan)
        phase = profile.phase_at(mode.progress)
        heading, speed = plan.heading, 0.0
        if phase == DRIVING:
            speed = abs(profile.phases[1].at_time(mode.progress - profile.durations[0])[1])
        elif phase == TURNING:
            first = mode.progress < profile.durations[0]
            heading = wrap_angle(plan.start[2] + plan.turn1 + (0.0 if first else plan.turn2))
            speed = abs(plan.turn1 if first else plan.turn2)
        return np.array([float(phase), heading, speed])

    def step(self, t: float, mode: BaseDriverState, command, base: np.ndarray, battery: float,
             desired: np.ndarray, stop: bool = False) -> tuple[BaseDriverState, np.ndarray]:
        """One driver cycle: accept a new request, follow the plan, report its end."""
        if battery <= 0.0:
            if mode.plan is not None or (command is not None and command.request_id != mode.last_request_id):
                rid = command.request_id if command is not None else mode.last_request_id
                fb = ActionFeedback("move", rid, FAILED, "battery empty", t)
                return BaseDriverState(rid, None, fb), np.array([*base[:3], 0.0, 0.0, 0.0])
            return mode, np.array([*desired[:3], 0.0, 0.0, 0.0])
        if command is not None and command.request_id != mode.last_request_id:
            if command.hold:
                # Stop at the PD setpoint the motion has reached (the human-care stop).
                fb = ActionFeedback("move", command.request_id, SUCCEEDED, "held", t)
                return BaseDriverState(command.request_id, None, fb), np.array([*desired[:3], 0.0, 0.0, 0.0])
            if not all(math.isfinite(v) for v in (command.x, command.y, command.theta)):
                # The new request replaces the running one: fail it and hold here.
                fb = ActionFeedback("move", command.request_id, FAILED, "target pose is not finite", t)
                return BaseDriverState(command.request_id, None, fb), np.array([*desired[:3], 0.0, 0.0, 0.0])
            # Plan from the current desired pose (the PD setpoint), so a request that
            # pre-empts a running motion continues smoothly from where the robot is headed.
            start = (float(base[0]), float(base[1]), float(desired[2])) if mode.plan is None \
                else (float(desired[0]), float(desired[1]), float(desired[2]))
            plan = plan_move(command, start, t)
            mode = BaseDriverState(command.request_id, plan,
                                   ActionFeedback("move", command.request_id, RUNNING, "", t))
        if mode.plan is None:
            return mode, desired
        profile = self.profile(mode.plan)
        # The plan clock slows to a halt while the protective field is violated
        # and resumes when it clears, so the motion brakes and restarts smoothly.
        step = self._period / STOP_RAMP
        # Resume gently (over a second), stop hard.
        rate = max(0.0, mode.rate - step) if stop else min(1.0, mode.rate + self._period / RESUME_RAMP)
        blocked_for = mode.blocked_for + self._period if stop else 0.0
        if blocked_for >= BLOCKED_TIMEOUT:
            fb = ActionFeedback("move", mode.plan.request_id, FAILED,
                                f"blocked: protective field violated for {BLOCKED_TIMEOUT:.0f} s", t)
            return BaseDriverState(mode.last_request_id, None, fb), np.array([*desired[:3], 0.0, 0.0, 0.0])
        # Sample half a period ahead: the plant holds this setpoint for one period.
        target = profile.sample(mode.plan.t0 + mode.progress + rate * self._period / 2)
        target[3:] *= rate
        mode = replace(mode, progress=mode.progress + rate * self._period, rate=rate, blocked_for=blocked_for)
        elapsed = mode.progress
        if elapsed >= profile.duration:
            pos_err, yaw_err = pose_error(base, mode.plan.goal)
            settled = abs(base[3]) + abs(base[4]) < SETTLED_SPEED and abs(base[5]) < SETTLED_SPEED
            if pos_err <= geo.MOVE_TOLERANCE and yaw_err <= geo.MOVE_YAW_TOLERANCE and settled:
                fb = ActionFeedback("move", mode.plan.request_id, SUCCEEDED, "", t)
                return BaseDriverState(mode.last_request_id, None, fb), target
            if elapsed >= profile.duration + SETTLE_TIMEOUT:
                fb = ActionFeedback("move", mode.plan.request_id, FAILED,
                                    f"stopped {pos_err * 100:.1f} cm, {math.degrees(yaw_err):.1f} deg from the target", t)
                return BaseDriverState(mode.last_request_id, None, fb), target
        return mode, target
