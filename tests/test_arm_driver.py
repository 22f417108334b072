"""ArmDriver: pick/place planning, the tick logic, the LeafSystem, and a closed loop on a UR5 plant."""

import math
from pathlib import Path

import numpy as np
import pytest

from troca_drake import interfaces as itf
from troca_drake import robot_geometry as geo
from troca_drake.scenario import Scenario
from troca_drake.systems import arm_driver as ad
from troca_drake.systems import ur5_kinematics as kin

URDF = str(Path(__file__).resolve().parents[1] / "models" / "ur5" / "ur5.urdf")
FREE = (0.0, 0.0, 0.0, 0.0)
FRONT = itf.pose7_from_xyz_yaw(0.80, 0.05, geo.PACKAGE_SIZE[2], 0.3)   # a package on the floor


def _run_logic(commands, occupancy=FREE, answer=lambda ev: ad.GripperStatus(ev.seq, True, ""),
               t_end=30.0, battery=lambda t: 1.0, dt=0.05):
    """Drive arm_update with perfect tracking; `commands(t)` gives the command input."""
    timer = ad.PathTimer()
    task, fb, ev = ad.ArmTask(), itf.ActionFeedback(), ad.GripperEvent()
    status = ad.GripperStatus()
    q = kin.Q_HOME.copy()
    log = []   # (t, feedback, event, q_d, v_d)
    t = 0.0
    while t < t_end:
        inputs = ad.ArmInputs(commands(t), tuple(q), status, occupancy, battery(t))
        task, fb, ev, q_d, v_d = ad.arm_update(t, task, fb, ev, inputs, timer, kin.Q_HOME, dt / 2)
        log.append((t, fb, ev, q_d, v_d, q.copy()))
        if ev.seq > status.seq:
            status = answer(ev)
        q = q_d
        t += dt
    return log, task


def _events(log):
    seen, out = 0, []
    for t, _, ev, _, _, q in log:
        if ev.seq != seen:
            seen = ev.seq
            out.append((ev, q))
    return out


def test_plan_pick_rejects_bad_slots_and_unreachable_poses():
    cmd = itf.PickCommand(1, FRONT, 5)
    assert ad.plan_pick(cmd, kin.Q_HOME, FREE, kin.Q_HOME) == ((), "slot 5 does not exist")
    cmd = itf.PickCommand(1, FRONT, 1)
    assert ad.plan_pick(cmd, kin.Q_HOME, (0, 1, 0, 0), kin.Q_HOME) == ((), "slot 1 occupied")
    far = itf.PickCommand(1, itf.pose7_from_xyz_yaw(2.0, 0.0, 0.12, 0.0), 0)
    assert ad.plan_pick(far, kin.Q_HOME, FREE, kin.Q_HOME) == ((), "pose out of reach")
    place = itf.PlaceCommand(1, 2, FRONT)
    assert ad.plan_place(place, kin.Q_HOME, FREE, kin.Q_HOME) == ((), "slot 2 empty")


def test_plan_pick_descends_vertically_top_down_with_the_pose_yaw():
    steps, reason = ad.plan_pick(itf.PickCommand(1, FRONT, 2), kin.Q_HOME, FREE, kin.Q_HOME)
    assert reason == ""
    kinds = [s.kind for s in steps if isinstance(s, ad.Grip)]
    assert kinds == [ad.GRASP_AT, ad.RELEASE_TO_SLOT]
    descent = steps[2]
    p_grasp = np.array(FRONT[:3]) - geo.ARM_MOUNT
    tops = [kin.fk_tcp(q) for q in descent.waypoints]
    for T in tops:
        assert np.allclose(T[:2, 3], p_grasp[:2], atol=1e-6)      # straight down
        assert np.allclose(T[:3, 2], [0, 0, -1], atol=1e-6)       # tool pointing down
    assert tops[0][2, 3] == pytest.approx(p_grasp[2] + ad.APPROACH_HEIGHT)
    assert tops[-1][2, 3] == pytest.approx(p_grasp[2])
    # Gripper x axis at the package yaw modulo 90 degrees (square package).
    yaw = math.atan2(tops[-1][1, 0], tops[-1][0, 0])
    d = (yaw - 0.3) / (math.pi / 2)
    assert d == pytest.approx(round(d), abs=1e-6)
    # Slot descent ends at the slot's grasp point.
    slot = np.array(geo.slot_pose_in_base(2)) - geo.ARM_MOUNT
    assert np.allclose(kin.fk_tcp(steps[6].waypoints[-1])[:3, 3], slot, atol=1e-6)


def test_toppra_timing_respects_velocity_and_acceleration_limits():
    timer = ad.PathTimer()
    steps, _ = ad.plan_pick(itf.PickCommand(1, FRONT, 3), kin.Q_HOME, FREE, kin.Q_HOME)
    wp = steps[5].waypoints    # above the package -> above the slot, a long swing
    T = timer.duration(wp)
    assert T > 0.5
    ts = np.linspace(0, T, 400)
    vs = np.array([timer.sample(wp, t)[1] for t in ts])
    assert np.abs(vs).max() <= kin.V_MAX * 1.001
    acc = np.diff(vs, axis=0) / np.diff(ts)[:, None]
    assert np.abs(acc).max() <= ad.ACCEL_LIMIT * 1.05
    assert np.allclose(timer.sample(wp, 0.0)[0], wp[0], atol=1e-9)
    assert np.allclose(timer.sample(wp, T + 1)[0], wp[-1])
    # The memo gives back the same trajectory object; a fresh timer the same numbers.
    assert timer.trajectory(wp) is timer.trajectory(wp)
    assert np.allclose(ad.PathTimer().sample(wp, 0.37 * T)[0], timer.sample(wp, 0.37 * T)[0])


def test_logic_pick_succeeds_with_events_in_order_and_ends_home():
    cmd = itf.PickCommand(7, FRONT, 0)
    log, task = _run_logic(lambda t: cmd)
    evs = _events(log)
    assert [e.kind for e, _ in evs] == [ad.GRASP_AT, ad.RELEASE_TO_SLOT]
    assert [e.seq for e, _ in evs] == [1, 2]
    assert np.allclose(kin.fk_tcp(evs[0][1])[:3, 3] + geo.ARM_MOUNT, FRONT[:3], atol=1e-6)
    assert evs[1][0].tcp_in_base == pytest.approx(geo.slot_pose_in_base(0))
    fb = log[-1][1]
    assert (fb.action, fb.request_id, fb.status) == ("pick", 7, itf.SUCCEEDED)
    assert any(f.status == itf.RUNNING for _, f, *_ in log)
    assert np.allclose(log[-1][3], kin.Q_HOME) and task.steps == ()


def test_logic_failed_grasp_goes_back_up_and_home_with_the_custody_reason():
    cmd = itf.PickCommand(3, FRONT, 0)
    log, _ = _run_logic(lambda t: cmd,
                        answer=lambda ev: ad.GripperStatus(ev.seq, False, "no package within 3 cm"))
    assert [e.kind for e, _ in _events(log)] == [ad.GRASP_AT]
    fb = log[-1][1]
    assert (fb.status, fb.reason, fb.request_id) == (itf.FAILED, "no package within 3 cm", 3)
    assert np.allclose(log[-1][3], kin.Q_HOME)
    # After the failed grasp the tcp rises straight back up before leaving.
    i = next(i for i, (_, _, ev, *_) in enumerate(log) if ev.seq == 1)
    later = [kin.fk_tcp(e[3])[:3, 3] for e in log[i:i + 8]]
    assert later[-1][2] > later[0][2] + 0.05


def test_logic_place_mirrors_pick():
    cmd = itf.PlaceCommand(4, 1, FRONT)
    log, _ = _run_logic(lambda t: cmd, occupancy=(0, 1, 0, 0))
    evs = _events(log)
    assert [e.kind for e, _ in evs] == [ad.TAKE_FROM_SLOT, ad.RELEASE_AT]
    assert np.allclose(kin.fk_tcp(evs[0][1])[:3, 3] + geo.ARM_MOUNT,
                       geo.slot_pose_in_base(1), atol=1e-6)
    assert evs[1][0].tcp_in_base == pytest.approx(FRONT[:3])
    assert log[-1][1].status == itf.SUCCEEDED and log[-1][1].action == "place"


def test_logic_busy_and_battery():
    first, second = itf.PickCommand(1, FRONT, 0), itf.PickCommand(2, FRONT, 1)
    log, _ = _run_logic(lambda t: first if t < 1.0 else second)
    fbs = [f for _, f, *_ in log]
    assert any(f.request_id == 2 and f.reason == "arm busy" for f in fbs)
    assert fbs[-1].request_id == 1 and fbs[-1].status == itf.SUCCEEDED   # first went on
    # An empty battery refuses a new command ...
    log, _ = _run_logic(lambda t: first, battery=lambda t: 0.0, t_end=1.0)
    assert log[-1][1].reason == "battery empty" and np.allclose(log[-1][3], kin.Q_HOME)
    # ... and stops a running one where it is.
    log, _ = _run_logic(lambda t: first, battery=lambda t: 1.0 if t < 1.0 else 0.0, t_end=3.0)
    assert log[-1][1].status == itf.FAILED and log[-1][1].reason == "battery empty"
    held = [e[3] for e in log if e[0] > 1.2]
    assert all(np.allclose(h, held[0]) for h in held)
    assert not np.allclose(held[0], kin.Q_HOME)


def test_logic_joint_limits_and_velocities_respected_along_a_pick():
    log, _ = _run_logic(lambda t: itf.PickCommand(1, FRONT, 3))
    qs = np.array([e[3] for e in log])
    vs = np.array([e[4] for e in log])
    assert np.all(qs >= kin.Q_LOWER) and np.all(qs <= kin.Q_UPPER)
    assert np.abs(vs).max() <= kin.V_MAX * 1.001


# ---------------------------------------------------------------- Drake

def test_leaf_system_ports_and_one_update():
    driver = ad.ArmDriver(n_slots=4)
    names = [driver.get_input_port(i).get_name() for i in range(driver.num_input_ports())]
    assert names == ["arm_command", "arm_state", "gripper_status", "slot_occupancy", "battery"]
    assert driver.GetOutputPort("desired_state").size() == 12
    ctx = driver.CreateDefaultContext()
    driver.GetInputPort("arm_command").FixValue(ctx, itf.PickCommand(1, FRONT, 9))
    driver.GetInputPort("arm_state").FixValue(ctx, np.concatenate([kin.Q_HOME, np.zeros(6)]))
    driver.GetInputPort("gripper_status").FixValue(ctx, ad.GripperStatus())
    driver.GetInputPort("slot_occupancy").FixValue(ctx, np.zeros(4))
    driver.GetInputPort("battery").FixValue(ctx, [1.0])
    from pydrake.systems.analysis import Simulator
    sim = Simulator(driver, ctx)
    sim.AdvanceTo(0.01)        # initialization + the update at t = 0
    fb = driver.GetOutputPort("arm_feedback").Eval(ctx)
    assert (fb.status, fb.reason) == (itf.FAILED, "slot 9 does not exist")
    assert np.allclose(driver.GetOutputPort("desired_state").Eval(ctx)[:6], kin.Q_HOME)
    assert driver.GetOutputPort("gripper_event").Eval(ctx) == ad.GripperEvent()
    # A valid pick starts: feedback running, the set-point leaves home within a few ticks.
    driver.GetInputPort("arm_command").FixValue(ctx, itf.PickCommand(2, FRONT, 0))
    sim.AdvanceTo(0.31)
    fb = driver.GetOutputPort("arm_feedback").Eval(ctx)
    assert (fb.status, fb.request_id) == (itf.RUNNING, 2)
    assert not np.allclose(driver.GetOutputPort("desired_state").Eval(ctx)[:6], kin.Q_HOME)


def _closed_loop(gravity: bool, time_step: float = Scenario.time_step):
    from pydrake.math import RigidTransform
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
    from pydrake.multibody.tree import PdControllerGains
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=time_step, discrete_contact_approximation="sap"), builder)
    arm = Parser(plant).AddModels(URDF)[0]
    # The world stands in for the robot base frame B.
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", arm),
                     RigidTransform(list(geo.ARM_MOUNT)))
    # (GetJointActuatorIndices(arm) is empty before Finalize: look actuators up by name.)
    for name in kin.ACTUATOR_NAMES:
        plant.GetJointActuatorByName(name, arm).set_controller_gains(
            PdControllerGains(p=2e3, d=1e2))
    plant.set_gravity_enabled(arm, gravity)
    plant.Finalize()
    for name, q in zip(kin.JOINT_NAMES, kin.Q_HOME):
        plant.GetJointByName(name, arm).set_default_angle(q)
    driver = builder.AddNamedSystem("arm_driver", ad.ArmDriver(n_slots=4))
    builder.Connect(plant.get_state_output_port(arm), driver.GetInputPort("arm_state"))
    builder.Connect(driver.GetOutputPort("desired_state"), plant.get_desired_state_input_port(arm))
    for name in ("arm_command", "gripper_status", "slot_occupancy", "battery"):
        builder.ExportInput(driver.GetInputPort(name), name)
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    plant_ctx = plant.GetMyContextFromRoot(ctx)
    driver_ctx = driver.GetMyContextFromRoot(ctx)
    diagram.GetInputPort("gripper_status").FixValue(ctx, ad.GripperStatus())
    diagram.GetInputPort("slot_occupancy").FixValue(ctx, np.zeros(4))
    diagram.GetInputPort("battery").FixValue(ctx, [1.0])
    diagram.GetInputPort("arm_command").FixValue(ctx, None)
    tcp = plant.GetFrameByName("tcp", arm)

    def run(cmd, success: bool, t_max=20.0, occupancy=FREE):
        """Send `cmd`, answer gripper events like a fake custody; returns (events, feedback, q)."""
        diagram.GetInputPort("slot_occupancy").FixValue(ctx, np.array(occupancy))
        diagram.GetInputPort("arm_command").FixValue(ctx, cmd)
        events, seen = [], driver.GetOutputPort("gripper_event").Eval(driver_ctx).seq
        t_end = ctx.get_time() + t_max
        while ctx.get_time() < t_end:
            sim.AdvanceTo(ctx.get_time() + 0.05)
            ev = driver.GetOutputPort("gripper_event").Eval(driver_ctx)
            if ev.seq != seen:
                seen = ev.seq
                events.append((ev, tcp.CalcPoseInWorld(plant_ctx).translation().copy()))
                diagram.GetInputPort("gripper_status").FixValue(
                    ctx, ad.GripperStatus(ev.seq, success, "" if success else "no package within 3 cm"))
            fb = driver.GetOutputPort("arm_feedback").Eval(driver_ctx)
            if fb.request_id == cmd.request_id and fb.concluded:
                break
        return events, fb, plant.GetPositions(plant_ctx, arm)

    sim.Initialize()
    return run


# The shipped plant step, and the 0.01 s the gains were first checked at.
@pytest.fixture(scope="module", params=sorted({0.01, Scenario.time_step}))
def closed_loop(request):
    return _closed_loop(gravity=False, time_step=request.param)


def test_closed_loop_pick_succeeds_and_reaches_the_grasp_point(closed_loop):
    events, fb, q = closed_loop(itf.PickCommand(1, FRONT, 0), success=True)
    assert [e.kind for e, _ in events] == [ad.GRASP_AT, ad.RELEASE_TO_SLOT]
    assert fb.status == itf.SUCCEEDED and fb.action == "pick"
    assert np.linalg.norm(events[0][1] - FRONT[:3]) < 0.01
    assert np.linalg.norm(events[1][1] - geo.slot_pose_in_base(0)) < 0.01
    assert np.abs(q - kin.Q_HOME).max() < 0.01


def test_closed_loop_pick_fails_and_returns_home(closed_loop):
    events, fb, q = closed_loop(itf.PickCommand(2, FRONT, 1), success=False)
    assert [e.kind for e, _ in events] == [ad.GRASP_AT]
    assert (fb.status, fb.reason) == (itf.FAILED, "no package within 3 cm")
    assert np.abs(q - kin.Q_HOME).max() < 0.01


def test_closed_loop_rejects_out_of_reach_and_occupied(closed_loop):
    far = itf.PickCommand(3, itf.pose7_from_xyz_yaw(1.6, 0.0, 0.5, 0.0), 0)
    events, fb, q = closed_loop(far, success=True, t_max=0.5)
    assert events == [] and (fb.status, fb.reason) == (itf.FAILED, "pose out of reach")
    events, fb, q = closed_loop(itf.PickCommand(4, FRONT, 1), success=True, t_max=0.5,
                                occupancy=(0, 1, 0, 0))
    assert events == [] and (fb.status, fb.reason) == (itf.FAILED, "slot 1 occupied")
    assert np.abs(q - kin.Q_HOME).max() < 0.01


def test_closed_loop_with_gravity_still_completes_after_the_settle_timeout():
    # Without gravity compensation the PD sags ~1.6 cm at the grasp, so the arm
    # never settles within SETTLE_TOLERANCE; the timeout lets the pick go on.
    run = _closed_loop(gravity=True)
    events, fb, _ = run(itf.PickCommand(5, FRONT, 2), success=True)
    assert [e.kind for e, _ in events] == [ad.GRASP_AT, ad.RELEASE_TO_SLOT]
    assert fb.status == itf.SUCCEEDED
    assert np.linalg.norm(events[0][1] - FRONT[:3]) < 0.03


def test_pick_reachable_answers_as_plan_pick_does_for_every_paper_factory_location():
    from troca_drake import paths, simulation
    from troca_drake.scenario import locations
    from troca_drake.systems.baseline import pose_in_robot
    scenario = simulation.load(paths.scenario("paper_factory"))
    answers = []
    for loc in locations(scenario)[::4]:        # a quarter of them: each check plans 4 picks
        # The location's own grasp, and the same raised or pushed out of the arm's reach.
        for dz, dx in ((0.0, 0.0), (0.35, 0.0), (0.7, 0.0), (0.0, 0.6)):
            grasp = (loc.grasp[0] + dx, loc.grasp[1], loc.grasp[2] + dz, loc.grasp[3])
            pose = pose_in_robot(tuple(loc.approach), grasp)
            planned = not ad.plan_pick(itf.PickCommand(1, pose, 0), kin.Q_HOME, (0.0,), kin.Q_HOME)[1]
            assert ad.pick_reachable(pose, kin.Q_HOME) == planned, (loc.name, dz, dx)
            answers.append(planned)
    assert any(answers) and not all(answers)
