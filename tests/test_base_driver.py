"""BaseDriver (moveToPosition + wheel odometry): pure planning and profiles, the
odometry integrator, the LeafSystem with fixed inputs, and a closed loop on the
MiR100 model in a plant."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from troca_drake import robot_geometry as geo
from troca_drake.interfaces import FAILED, RUNNING, SUCCEEDED, ActionFeedback, MoveToPosition
from troca_drake.scenario import Scenario
from troca_drake.systems import base_driver as bd
from troca_drake.systems.robot import wrap_angle

START = (6.0, 5.0, 0.0)
NO_BIAS = (0.0, 0.0, 0.0)
ZERO = np.zeros(2)


# ---------------------------------------------------------------- plan_move / MoveProfile


def test_plan_move_rotate_drive_rotate():
    plan = bd.plan_move(MoveToPosition(7, 7.0, 6.0, math.pi / 2), START, t0=2.0)
    assert plan.request_id == 7 and plan.t0 == 2.0
    assert plan.start == START and plan.goal == (7.0, 6.0, math.pi / 2)
    assert plan.heading == pytest.approx(math.pi / 4)
    assert plan.distance == pytest.approx(math.sqrt(2))
    assert plan.turn1 == pytest.approx(math.pi / 4)
    assert plan.turn2 == pytest.approx(math.pi / 4)


def test_plan_move_takes_the_short_way_round():
    # 2 m behind the robot: heading pi, turn1 must be +-pi, not 3*pi; goal yaw -170 deg from heading pi.
    plan = bd.plan_move(MoveToPosition(1, 4.0, 5.0, math.radians(-170)), (6.0, 5.0, math.radians(10)), 0.0)
    assert not plan.reverse and abs(plan.turn1) <= math.pi + 1e-12
    assert wrap_angle(plan.start[2] + plan.turn1 - plan.heading) == pytest.approx(0.0, abs=1e-12)
    assert plan.turn2 == pytest.approx(math.radians(10))


def test_plan_move_backs_out_to_a_goal_close_behind():
    # 1 m or less behind: no turn on the spot, the body keeps its yaw and drives backwards.
    plan = bd.plan_move(MoveToPosition(1, 5.4, 5.0, 0.0), (6.0, 5.0, 0.0), 0.0)
    assert plan.reverse and plan.turn1 == pytest.approx(0.0) and plan.turn2 == pytest.approx(0.0)
    assert plan.heading == pytest.approx(math.pi) and plan.distance == pytest.approx(0.6)
    profile = bd.MoveProfile(plan)
    mid = profile.sample(profile.durations[0] + profile.durations[1] / 2)
    assert mid[0] == pytest.approx(5.7, abs=0.02) and mid[2] == pytest.approx(0.0) and mid[3] < 0.0
    assert abs(mid[3]) <= bd.REVERSE_SPEED + 1e-9


def test_plan_move_tiny_distance_is_a_turn_in_place():
    plan = bd.plan_move(MoveToPosition(1, 6.001, 5.0, 1.0), START, 0.0)
    assert plan.distance == 0.0 and plan.heading == START[2]
    assert plan.turn1 == 0.0 and plan.turn2 == pytest.approx(1.0)
    profile = bd.MoveProfile(plan)
    assert profile.phases[0] is None and profile.phases[1] is None
    end = profile.sample(profile.duration + 1.0)
    # The planned end is the start position (the 1 mm is within tolerance), goal yaw.
    assert end[:2] == pytest.approx(START[:2]) and end[2] == pytest.approx(1.0)


@pytest.fixture(scope="module")
def profile():
    plan = bd.plan_move(MoveToPosition(1, 9.0, 7.0, -math.pi / 2), START, t0=1.0)
    return bd.MoveProfile(plan)


def test_profile_starts_and_ends_at_rest_at_the_poses(profile):
    plan = profile.plan
    start = profile.sample(plan.t0)
    assert start[:3] == pytest.approx(list(START), abs=1e-9)
    assert start[3:] == pytest.approx([0, 0, 0], abs=1e-9)
    end = profile.sample(plan.t0 + profile.duration)
    assert end[:2] == pytest.approx([9.0, 7.0], abs=1e-9)
    assert wrap_angle(end[2] - (-math.pi / 2)) == pytest.approx(0.0, abs=1e-9)
    assert end[3:] == pytest.approx([0, 0, 0], abs=1e-9)
    after = profile.sample(plan.t0 + profile.duration + 10.0)
    assert after == pytest.approx(end)
    # All three phases exist and the phase clock reports them in order, then done.
    d1, d2, d3 = profile.durations
    assert min(d1, d2, d3) > 0
    assert profile.phase_at(0.5 * d1) == bd.TURNING
    assert profile.phase_at(d1 + 0.5 * d2) == bd.DRIVING
    assert profile.phase_at(d1 + d2 + 0.5 * d3) == bd.TURNING
    assert profile.phase_at(profile.duration + 0.01) == 0


def test_profile_within_limits_and_never_sideways(profile):
    t = np.linspace(profile.plan.t0, profile.plan.t0 + profile.duration, 2000)
    samples = np.array([profile.sample(ti) for ti in t])
    x, y, yaw, vx, vy, wz = samples.T
    speed = np.hypot(vx, vy)
    assert speed.max() <= geo.MAX_SPEED + 1e-6
    assert np.abs(wz).max() <= geo.MAX_YAW_RATE + 1e-6
    assert speed.max() > 0.5 and np.abs(wz).max() > 0.3    # it does move and turn
    # Velocity in the robot frame: lateral component zero; never drive and turn together.
    lateral = -np.sin(yaw) * vx + np.cos(yaw) * vy
    assert np.abs(lateral).max() < 1e-9
    assert np.all((speed < 1e-9) | (np.abs(wz) < 1e-9))
    # Positions are continuous (no jumps between phases) and consistent with velocities.
    dt = t[1] - t[0]
    assert np.abs(np.diff(x)).max() < geo.MAX_SPEED * dt * 1.5 + 1e-6
    assert np.abs(np.diff(yaw)).max() < geo.MAX_YAW_RATE * dt * 1.5 + 1e-6
    assert np.trapezoid(vx, t) == pytest.approx(3.0, abs=0.02)


# ---------------------------------------------------------------- odometry_step


def _true_path():
    """A drive, a turn in place, and another drive, in 5 cm / 0.05 rad increments."""
    poses = [np.array([1.0, 2.0, 0.3])]
    for _ in range(40):
        x, y, th = poses[-1]
        poses.append(np.array([x + 0.05 * math.cos(th), y + 0.05 * math.sin(th), th]))
    for _ in range(30):
        x, y, th = poses[-1]
        poses.append(np.array([x, y, wrap_angle(th + 0.05)]))
    for _ in range(40):
        x, y, th = poses[-1]
        poses.append(np.array([x + 0.05 * math.cos(th), y + 0.05 * math.sin(th), th]))
    return poses


def test_odometry_without_noise_or_bias_integrates_exactly():
    params = bd.OdometryNoise()
    poses = _true_path()
    odo = poses[0].copy()
    for prev, true in zip(poses[:-1], poses[1:]):
        odo = bd.odometry_step(odo, prev, true, ZERO, NO_BIAS, params)
    assert odo[:2] == pytest.approx(poses[-1][:2], abs=1e-9)
    assert wrap_angle(odo[2] - poses[-1][2]) == pytest.approx(0.0, abs=1e-9)


def test_odometry_in_its_own_frame_from_an_offset_start():
    # The odometry frame starts wherever odo starts; increments are frame-invariant.
    params = bd.OdometryNoise()
    poses = _true_path()
    odo = np.array([0.0, 0.0, 0.0])
    for prev, true in zip(poses[:-1], poses[1:]):
        odo = bd.odometry_step(odo, prev, true, ZERO, NO_BIAS, params)
    d = poses[-1][:2] - poses[0][:2]
    c, s = math.cos(-0.3), math.sin(-0.3)
    assert odo[:2] == pytest.approx([c * d[0] - s * d[1], s * d[0] + c * d[1]], abs=1e-9)
    assert odo[2] == pytest.approx(wrap_angle(poses[-1][2] - 0.3), abs=1e-9)


def test_odometry_with_noise_and_bias_drifts_and_standing_still_does_not():
    params = bd.OdometryNoise()
    poses = _true_path()
    rng = np.random.default_rng(0)
    odo = poses[0].copy()
    for prev, true in zip(poses[:-1], poses[1:]):
        odo = bd.odometry_step(odo, prev, true, rng.standard_normal(2), (0.02, -0.01, 0.003), params)
    err = math.hypot(*(odo[:2] - poses[-1][:2]))
    assert 1e-3 < err < 0.5
    # At rest, noise scales with sqrt(distance) = 0: no drift at all.
    still = np.array([1.0, 2.0, 0.3])
    odo2 = still.copy()
    for _ in range(100):
        odo2 = bd.odometry_step(odo2, still, still, rng.standard_normal(2), (0.02, -0.01, 0.003), params)
    assert odo2 == pytest.approx(still, abs=1e-12)


def test_odometry_bias_is_seeded_per_robot():
    a = bd.BaseDriver("r1", START, seed=1)
    b = bd.BaseDriver("r1", START, seed=1)
    c = bd.BaseDriver("r2", START, seed=1)
    assert a._bias == b._bias
    assert a._bias != c._bias


# ---------------------------------------------------------------- step(): pure driver cycle


def _cycle(driver, mode, command, base, desired, t, battery=1.0, stop=False):
    return driver.step(t, mode, command, base, battery, desired, stop)


def test_step_blocked_for_timeout_fails_and_holds_position():
    driver = bd.BaseDriver("r", START, seed=0)
    base = np.array([*START, 0, 0, 0])
    desired = base.copy()
    mode = bd.BaseDriverState()
    command = MoveToPosition(3, 9.0, 5.0, 0.0)
    mode, desired = _cycle(driver, mode, command, base, desired, 0.0)
    assert mode.feedback.status == RUNNING
    t = 0.0
    while mode.plan is not None and t < bd.BLOCKED_TIMEOUT + 5:
        t += driver._period
        mode, desired = _cycle(driver, mode, command, base, desired, t, stop=True)
    assert mode.plan is None
    assert mode.feedback.status == FAILED and mode.feedback.request_id == 3
    assert mode.feedback.reason.startswith("blocked")
    assert t == pytest.approx(bd.BLOCKED_TIMEOUT, abs=2 * driver._period)
    assert desired[3:] == pytest.approx([0, 0, 0])
    # The same command id does not restart the move.
    mode2, _ = _cycle(driver, mode, command, base, desired, t + 0.05)
    assert mode2.plan is None and mode2.feedback.status == FAILED


def test_step_a_short_stop_does_not_fail():
    driver = bd.BaseDriver("r", START, seed=0)
    base = np.array([*START, 0, 0, 0])
    mode, desired = _cycle(driver, bd.BaseDriverState(), MoveToPosition(1, 9.0, 5.0, 0.0), base, base, 0.0)
    for k in range(1, 100):
        mode, desired = _cycle(driver, mode, MoveToPosition(1, 9.0, 5.0, 0.0), base, desired, k * 0.05,
                               stop=k < 50)
    assert mode.feedback.status == RUNNING and mode.blocked_for == 0.0 and mode.rate > 0


def test_step_battery_empty_fails_new_and_running_moves():
    driver = bd.BaseDriver("r", START, seed=0)
    base = np.array([*START, 0, 0, 0])
    mode, desired = _cycle(driver, bd.BaseDriverState(), MoveToPosition(1, 9.0, 5.0, 0.0), base, base, 0.0,
                           battery=0.0)
    assert (mode.feedback.status, mode.feedback.request_id, mode.feedback.reason) == (FAILED, 1, "battery empty")
    assert desired == pytest.approx(base)
    # A running move fails when the battery dies.
    mode, desired = _cycle(driver, bd.BaseDriverState(), MoveToPosition(2, 9.0, 5.0, 0.0), base, base, 0.0)
    assert mode.feedback.status == RUNNING
    mode, desired = _cycle(driver, mode, MoveToPosition(2, 9.0, 5.0, 0.0), base, desired, 0.05, battery=0.0)
    assert (mode.feedback.status, mode.feedback.request_id, mode.feedback.reason) == (FAILED, 2, "battery empty")
    assert desired[3:] == pytest.approx([0, 0, 0])


# ---------------------------------------------------------------- the LeafSystem, inputs fixed


def _leaf(pose=START):
    driver = bd.BaseDriver("r", pose, seed=3)
    ctx = driver.CreateDefaultContext()
    driver.GetInputPort("move_to_position").FixValue(ctx, None)
    driver.GetInputPort("base_state").FixValue(ctx, np.array([*pose, 0, 0, 0]))
    driver.GetInputPort("battery").FixValue(ctx, [1.0])
    driver.GetInputPort("protective_stop").FixValue(ctx, [0.0])
    return driver, ctx, Simulator(driver, ctx)


def test_leaf_ports_and_initial_outputs():
    driver, ctx, _ = _leaf()
    names = [driver.get_input_port(i).get_name() for i in range(driver.num_input_ports())]
    assert names == ["move_to_position", "base_state", "battery", "protective_stop"]
    outs = {driver.get_output_port(i).get_name() for i in range(driver.num_output_ports())}
    assert outs == {"desired_state", "odometry", "motion_intent", "move_feedback"}
    assert driver.GetOutputPort("desired_state").Eval(ctx) == pytest.approx([*START, 0, 0, 0])
    assert driver.GetOutputPort("odometry").Eval(ctx) == pytest.approx(list(START))
    fb = driver.GetOutputPort("move_feedback").Eval(ctx)
    assert fb == ActionFeedback(action="move") and fb.concluded
    assert driver.GetOutputPort("motion_intent").Eval(ctx) == pytest.approx([0, 0, 0])


def test_leaf_non_finite_target_fails_without_moving():
    driver, ctx, sim = _leaf()
    driver.GetInputPort("move_to_position").FixValue(ctx, MoveToPosition(5, float("nan"), 5.0, 0.0))
    sim.AdvanceTo(0.01)
    fb = driver.GetOutputPort("move_feedback").Eval(ctx)
    assert (fb.status, fb.request_id) == (FAILED, 5) and "finite" in fb.reason
    assert driver.GetOutputPort("desired_state").Eval(ctx) == pytest.approx([*START, 0, 0, 0])
    driver.GetInputPort("move_to_position").FixValue(ctx, MoveToPosition(6, 6.0, float("inf"), 0.0))
    sim.AdvanceTo(0.06)
    fb = driver.GetOutputPort("move_feedback").Eval(ctx)
    assert (fb.status, fb.request_id) == (FAILED, 6)
    assert np.all(np.isfinite(driver.GetOutputPort("desired_state").Eval(ctx)))


def test_leaf_battery_empty_fails():
    driver, ctx, sim = _leaf()
    driver.GetInputPort("battery").FixValue(ctx, [0.0])
    driver.GetInputPort("move_to_position").FixValue(ctx, MoveToPosition(9, 8.0, 5.0, 0.0))
    sim.AdvanceTo(0.01)
    fb = driver.GetOutputPort("move_feedback").Eval(ctx)
    assert (fb.status, fb.request_id, fb.reason) == (FAILED, 9, "battery empty")


def test_leaf_accepts_a_move_and_reports_intent():
    driver, ctx, sim = _leaf()
    driver.GetInputPort("move_to_position").FixValue(ctx, MoveToPosition(1, 9.0, 5.0, 0.0))
    sim.AdvanceTo(0.01)
    fb = driver.GetOutputPort("move_feedback").Eval(ctx)
    assert (fb.status, fb.request_id) == (RUNNING, 1)
    sim.AdvanceTo(1.01)
    intent = driver.GetOutputPort("motion_intent").Eval(ctx)
    assert intent[0] == bd.DRIVING and intent[1] == pytest.approx(0.0) and intent[2] > 0
    desired = driver.GetOutputPort("desired_state").Eval(ctx)
    assert desired[0] > START[0] and desired[3] > 0 and desired[4] == pytest.approx(0.0)
    # The base input never moved, so odometry stays put.
    assert driver.GetOutputPort("odometry").Eval(ctx) == pytest.approx(list(START))


def test_leaf_odometry_follows_base_state_input():
    driver, ctx, sim = _leaf()
    driver._noise.samples[:] = 0.0      # isolate the integrator from noise (bias stays)
    sim.AdvanceTo(0.01)
    driver.GetInputPort("base_state").FixValue(ctx, np.array([6.5, 5.0, 0.0, 0, 0, 0]))
    sim.AdvanceTo(0.06)
    odo = driver.GetOutputPort("odometry").Eval(ctx)
    # Exactly one integrator step with the robot's own bias and zero noise.
    expected = bd.odometry_step(np.array(START), np.array(START), np.array([6.5, 5.0, 0.0]), ZERO,
                                driver._bias, driver._odometry_noise)
    assert odo == pytest.approx(expected, abs=1e-12)
    assert odo[0] - START[0] == pytest.approx(0.5 * (1 + driver._bias[0]), abs=1e-3)
    assert not np.allclose(odo, [6.5, 5.0, 0.0], atol=1e-6)     # biased: it drifts


# ---------------------------------------------------------------- closed loop on the MiR100 plant


def _closed_loop(pose=START, time_step=Scenario.time_step):
    from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
    from pydrake.systems.framework import DiagramBuilder

    from troca_drake.systems.robot import add_robot, set_arm_default
    from troca_drake.systems.ur5_kinematics import Q_HOME

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=time_step, discrete_contact_approximation="sap"), builder)
    handles = add_robot(plant, "r", pose)
    set_arm_default(plant, handles, Q_HOME)
    plant.Finalize()
    driver = builder.AddSystem(bd.BaseDriver("r", pose, seed=0, period=0.05))
    builder.Connect(plant.get_state_output_port(handles.base), driver.GetInputPort("base_state"))
    builder.Connect(driver.GetOutputPort("desired_state"), plant.get_desired_state_input_port(handles.base))
    for port in ("move_to_position", "battery", "protective_stop"):
        builder.ExportInput(driver.GetInputPort(port), port)
    builder.ExportInput(plant.get_desired_state_input_port(handles.arm), "arm_desired")
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    diagram.GetInputPort("move_to_position").FixValue(ctx, None)
    diagram.GetInputPort("battery").FixValue(ctx, [1.0])
    diagram.GetInputPort("protective_stop").FixValue(ctx, [0.0])
    diagram.GetInputPort("arm_desired").FixValue(ctx, np.concatenate([Q_HOME, np.zeros(6)]))
    sim.Initialize()

    def base():
        return plant.get_state_output_port(handles.base).Eval(plant.GetMyContextFromRoot(ctx))

    def feedback():
        return driver.GetOutputPort("move_feedback").Eval(driver.GetMyContextFromRoot(ctx))

    return diagram, sim, ctx, base, feedback


def _command(diagram, ctx, cmd):
    diagram.GetInputPort("move_to_position").FixValue(ctx, cmd)


def _run_until_concluded(sim, ctx, feedback, request_id, limit):
    t = ctx.get_time()
    while ctx.get_time() < t + limit:
        sim.AdvanceTo(ctx.get_time() + 0.25)
        fb = feedback()
        if fb.request_id == request_id and fb.concluded:
            return fb
    return feedback()


def _assert_at(base, goal):
    b = base()
    assert math.hypot(b[0] - goal[0], b[1] - goal[1]) <= geo.MOVE_TOLERANCE
    assert abs(wrap_angle(b[2] - goal[2])) <= geo.MOVE_YAW_TOLERANCE


# The shipped plant step, and the 0.01 s the gains were first checked at.
@pytest.fixture(scope="module", params=sorted({0.01, Scenario.time_step}))
def loop(request):
    return _closed_loop(time_step=request.param)


def test_closed_loop_reaches_goals_and_reports_success(loop):
    diagram, sim, ctx, base, feedback = loop
    goals = [(1, (7.5, 6.0, math.pi / 2)), (2, (6.0, 5.0, math.radians(-150))), (3, (6.0, 5.0, 0.4))]
    for rid, goal in goals:
        _command(diagram, ctx, MoveToPosition(rid, *goal))
        fb = _run_until_concluded(sim, ctx, feedback, rid, 20.0)
        assert (fb.status, fb.request_id, fb.action) == (SUCCEEDED, rid, "move"), fb.reason
        _assert_at(base, goal)
        assert fb.time <= ctx.get_time()


def test_closed_loop_new_request_preempts(loop):
    diagram, sim, ctx, base, feedback = loop
    _command(diagram, ctx, MoveToPosition(10, 9.0, 5.0, 0.0))
    sim.AdvanceTo(ctx.get_time() + 2.0)
    assert feedback().status == RUNNING and feedback().request_id == 10
    goal = (7.0, 4.0, -math.pi / 2)
    _command(diagram, ctx, MoveToPosition(11, *goal))
    sim.AdvanceTo(ctx.get_time() + 0.1)
    assert (feedback().status, feedback().request_id) == (RUNNING, 11)
    fb = _run_until_concluded(sim, ctx, feedback, 11, 25.0)
    assert (fb.status, fb.request_id) == (SUCCEEDED, 11), fb.reason
    _assert_at(base, goal)


def test_closed_loop_protective_stop_pauses_and_resumes(loop):
    diagram, sim, ctx, base, feedback = loop
    start = base()[:3].copy()
    goal = (float(start[0]) + 3.0 * math.cos(start[2]), float(start[1]) + 3.0 * math.sin(start[2]),
            float(start[2]))
    _command(diagram, ctx, MoveToPosition(20, *goal))
    sim.AdvanceTo(ctx.get_time() + 1.5)
    assert np.hypot(*base()[3:5]) > 0.2          # driving
    diagram.GetInputPort("protective_stop").FixValue(ctx, [1.0])
    sim.AdvanceTo(ctx.get_time() + 1.0)          # brake
    held = base().copy()
    assert np.hypot(*held[3:5]) < 0.02
    sim.AdvanceTo(ctx.get_time() + 2.0)          # held
    assert math.hypot(*(base()[:2] - held[:2])) < 0.01
    assert (feedback().status, feedback().request_id) == (RUNNING, 20)
    diagram.GetInputPort("protective_stop").FixValue(ctx, [0.0])
    fb = _run_until_concluded(sim, ctx, feedback, 20, 20.0)
    assert (fb.status, fb.request_id) == (SUCCEEDED, 20), fb.reason
    _assert_at(base, goal)


def test_rejected_request_during_a_move_keeps_feedback_on_the_latest_id():
    driver = bd.BaseDriver("r", START, seed=0)
    desired = np.array([*START, 0, 0, 0])
    mode = bd.BaseDriverState()
    command = MoveToPosition(1, 6.5, 5.0, 0.0)
    ids = []
    for k in range(200):
        if k == 10:
            command = MoveToPosition(2, float("nan"), 5.0, 0.0)
        base = np.array([*desired[:3], 0, 0, 0])       # perfect tracking
        mode, desired = driver.step(k * 0.05, mode, command, base, 1.0, desired)
        ids.append(mode.feedback.request_id)
    assert ids[10] == 2 and mode.feedback.status == FAILED
    # Feedback is for the latest request: its id never goes back to an older one.
    assert all(b >= a for a, b in zip(ids, ids[1:])), sorted(set(ids))


def test_a_small_first_turn_is_steered_along_the_drive():
    """Backing 0.5 m off with a 1 deg heading correction: no turn on the spot (whose
    protective field is the circle it may sweep), the yaw eases along the drive, and the
    move ends at the goal; a 10 deg correction still turns first."""
    start = (5.0, 5.0, 0.0)
    goal = (5.0 - 0.5 * math.cos(math.radians(1)), 5.0 - 0.5 * math.sin(math.radians(1)), 0.0)
    plan = bd.plan_move(MoveToPosition(1, *goal), start, t0=0.0)
    assert plan.reverse and abs(plan.turn1) == pytest.approx(math.radians(1))
    profile = bd.MoveProfile(plan)
    assert profile.durations[0] == 0.0 and profile.phase_at(0.01) == bd.DRIVING
    t = np.linspace(0.0, profile.durations[1], 200)
    yaw = np.array([profile.sample(ti)[2] for ti in t])
    assert np.all(np.diff(yaw) * np.sign(plan.turn1) >= -1e-12)          # monotonic, no overshoot
    end = profile.sample(profile.duration)
    assert end[:2] == pytest.approx(goal[:2], abs=1e-9) and wrap_angle(end[2]) == pytest.approx(0.0, abs=1e-9)
    wide = bd.MoveProfile(bd.plan_move(MoveToPosition(2, 5.0 - 0.5, 5.0 - 0.09, 0.0), start, t0=0.0))
    assert wide.durations[0] > 0.0 and wide.phase_at(0.01) == bd.TURNING
