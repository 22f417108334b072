"""UR5 model and kinematics: DH FK against Drake and an independent DH table, IK, reach."""

import math
from pathlib import Path

import numpy as np
import pytest

from troca_drake import robot_geometry as geo
from troca_drake.systems import ur5_kinematics as k

URDF = str(Path(__file__).resolve().parents[1] / "models" / "ur5" / "ur5.urdf")

CONFIGS = [
    np.zeros(6),
    k.Q_HOME,
    np.array([0.3, -1.0, 1.2, -0.4, 0.7, 2.0]),
    np.array([-2.5, -2.0, -1.5, 3.0, -1.0, -4.0]),
    np.array([1.0, 0.5, 2.8, 1.0, 2.0, 0.5]),
    np.array([math.pi, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0]),
    np.array([5.0, -5.5, 0.1, 6.0, -6.0, 1.0]),
]


def _independent_fk(q):
    """Standard DH evaluated from the UR5 table, written out separately from the module."""
    table = [  # (d, a, alpha)
        (0.089159, 0.0, math.pi / 2), (0.0, -0.425, 0.0), (0.0, -0.39225, 0.0),
        (0.10915, 0.0, math.pi / 2), (0.09465, 0.0, -math.pi / 2), (0.0823, 0.0, 0.0)]
    T = np.eye(4)
    for qi, (d, a, al) in zip(q, table):
        Rz = np.eye(4)
        Rz[:2, :2] = [[math.cos(qi), -math.sin(qi)], [math.sin(qi), math.cos(qi)]]
        Tz = np.eye(4)
        Tz[2, 3] = d
        Tx = np.eye(4)
        Tx[0, 3] = a
        Rx = np.eye(4)
        Rx[1:3, 1:3] = [[math.cos(al), -math.sin(al)], [math.sin(al), math.cos(al)]]
        T = T @ Rz @ Tz @ Tx @ Rx
    return T


@pytest.fixture(scope="module")
def drake_plant():
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant
    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    parser.SetAutoRenaming(True)
    first = parser.AddModels(URDF)[0]
    second = parser.AddModels(URDF)[0]
    for mi in (first, second):
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", mi))
    plant.Finalize()
    return plant, first, second


def test_two_copies_load_with_distinct_names_and_actuators(drake_plant):
    plant, first, second = drake_plant
    assert plant.GetModelInstanceName(first) != plant.GetModelInstanceName(second)
    for mi in (first, second):
        assert plant.num_positions(mi) == 6
        acts = [plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices(mi)]
        assert [a.joint().name() for a in acts] == list(k.JOINT_NAMES)
        assert [a.name() for a in acts] == list(k.ACTUATOR_NAMES)
        assert [a.effort_limit() for a in acts] == list(k.EFFORT)
        for name, lo, hi in zip(k.JOINT_NAMES, k.Q_LOWER, k.Q_UPPER):
            j = plant.GetJointByName(name, mi)
            assert j.position_lower_limits()[0] == pytest.approx(lo)
            assert j.position_upper_limits()[0] == pytest.approx(hi)
            assert j.velocity_upper_limits()[0] == pytest.approx(math.pi)


@pytest.mark.parametrize("q", CONFIGS)
def test_fk_matches_drake_and_independent_dh(drake_plant, q):
    plant, first, _ = drake_plant
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, first, q)
    X_tool0 = plant.GetFrameByName("tool0", first).CalcPoseInWorld(ctx).GetAsMatrix4()
    X_tcp = plant.GetFrameByName("tcp", first).CalcPoseInWorld(ctx).GetAsMatrix4()
    assert np.abs(k.fk(q)[:3, 3] - X_tool0[:3, 3]).max() < 1e-3
    assert np.abs(k.fk(q)[:3, :3] - X_tool0[:3, :3]).max() < 1e-6
    assert np.abs(k.fk_tcp(q) - X_tcp).max() < 1e-6
    assert np.abs(k.fk(q) - _independent_fk(q)).max() < 1e-9
    # tcp sits GRIPPER_LENGTH along tool0's z.
    assert np.allclose(X_tcp[:3, 3], X_tool0[:3, 3] + geo.GRIPPER_LENGTH * X_tool0[:3, 2])


def test_jacobian_matches_finite_differences():
    q = CONFIGS[2]
    J = k.jacobian(q)
    h = 1e-6
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        dp = (k.fk(q + dq)[:3, 3] - k.fk(q - dq)[:3, 3]) / (2 * h)
        assert np.allclose(J[:3, i], dp, atol=1e-6)


def test_ik_round_trips_on_random_poses_within_limits():
    rng = np.random.default_rng(7)
    for _ in range(200):
        q = rng.uniform(k.Q_LOWER / 2, k.Q_UPPER / 2)
        T = k.fk(q)
        seed = q + rng.normal(0, 0.01, 6)
        sol = k.ik(T, seed)
        assert sol is not None
        assert np.abs(k.fk(sol) - T).max() < 1e-6
        assert np.all(sol >= k.Q_LOWER) and np.all(sol <= k.Q_UPPER)
        # The branch nearest a close seed is the original configuration
        # (unless the elbow is so straight that both elbow branches are close).
        if abs(q[2]) > 0.05:
            assert np.abs(sol - q).max() < 1e-5


def test_ik_tcp_top_down_points_tool_down_with_the_asked_yaw():
    for yaw in (0.0, 0.7, -2.0):
        q = k.ik_tcp([0.5, 0.1, -0.1], "top-down", k.Q_HOME, yaw=yaw)
        T = k.fk_tcp(q)
        assert np.allclose(T[:3, 3], [0.5, 0.1, -0.1], atol=1e-6)
        assert np.allclose(T[:3, 2], [0, 0, -1], atol=1e-6)
        assert math.atan2(T[1, 0], T[0, 0]) == pytest.approx(yaw, abs=1e-6)


def test_ik_out_of_reach_is_none():
    assert k.ik_tcp([1.2, 0.0, 0.0]) is None
    assert k.ik_tcp([0.0, 0.0, 2.0]) is None


def test_tcp_reachable_cases():
    mount = np.array(geo.ARM_MOUNT)
    for slot in range(geo.DEFAULT_SLOTS):
        assert k.tcp_reachable(np.array(geo.slot_pose_in_base(slot)) - mount)
    # A package on the floor or a table, standing in front of the robot.
    standoff = geo.APPROACH_STANDOFF - geo.ARM_MOUNT[0]
    assert k.tcp_reachable([standoff, 0.0, geo.PACKAGE_SIZE[2] - geo.DECK_HEIGHT])
    assert k.tcp_reachable([standoff, 0.0, 0.75 - geo.DECK_HEIGHT])
    assert not k.tcp_reachable([1.0, 0.0, 0.0])          # too far
    assert not k.tcp_reachable([0.05, 0.0, 0.2])         # on the pan axis
    assert not k.tcp_reachable([0.3, 0.0, 1.0])          # too high


def test_home_is_tucked_over_the_deck_clear_of_the_slots():
    mount = np.array(geo.ARM_MOUNT)
    frames = [T[:3, 3] + mount for T in k._frames(k.Q_HOME)] + [k.fk_tcp(k.Q_HOME)[:3, 3] + mount]
    slot_top = geo.DECK_HEIGHT + geo.PACKAGE_SIZE[2]
    for p in frames:
        assert abs(p[0]) < geo.BASE_LENGTH / 2 and abs(p[1]) < geo.BASE_WIDTH / 2
        assert p[2] >= geo.DECK_HEIGHT - 1e-9
    # Elbow, wrist and tcp stay above a package standing in any slot, with margin.
    for p in frames[2:]:
        assert p[2] > slot_top + 0.1
    # Tool points down, the tcp between the arm and the slots.
    assert k.fk_tcp(k.Q_HOME)[2, 2] == pytest.approx(-1.0, abs=1e-3)
    assert np.all(k.Q_HOME >= k.Q_LOWER) and np.all(k.Q_HOME <= k.Q_UPPER)
