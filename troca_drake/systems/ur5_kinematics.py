"""UR5 kinematics from the published DH table, in plain numpy (no Drake).

Frames: ``base_link`` is DH frame 0 (z up along the shoulder-pan axis, the
same axes as the robot base frame B once mounted at robot_geometry.ARM_MOUNT);
``tool0`` is DH frame 6 (the usual UR convention); ``tcp`` is tool0 moved
robot_geometry.GRIPPER_LENGTH along tool0's +z.  models/ur5/ur5.urdf is built
on the same frames, so `fk` matches the Drake model exactly.

Public API:
  fk(q) -> 4x4 base_link->tool0;  fk_tcp(q) -> 4x4 base_link->tcp
  jacobian(q) -> 6x6 geometric Jacobian of tool0 ([v; w] in base_link)
  ik(T_tool0, q_seed) / ik_tcp(p_tcp, R_tcp | 'top-down', q_seed, yaw=0.0)
  tcp_reachable(p_tcp_in_arm_base) -> bool   (top-down grasp)
  top_down_rotation(yaw), Q_HOME, Q_LOWER, Q_UPPER
"""

from __future__ import annotations

import math

import numpy as np

from troca_drake.robot_geometry import GRIPPER_LENGTH

# UR5 DH parameters (Universal Robots, "DH parameters for calculations of
# kinematics and dynamics"): T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i).
D = np.array([0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823])
A = np.array([0.0, -0.425, -0.39225, 0.0, 0.0, 0.0])
ALPHA = np.array([math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0])

JOINT_NAMES = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
               "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
# Actuator names in models/ur5/ur5.urdf (one SimpleTransmission per joint).
ACTUATOR_NAMES = ("shoulder_pan_motor", "shoulder_lift_motor", "elbow_motor",
                  "wrist_1_motor", "wrist_2_motor", "wrist_3_motor")
Q_LOWER = np.array([-2 * math.pi, -2 * math.pi, -math.pi,
                    -2 * math.pi, -2 * math.pi, -2 * math.pi])
Q_UPPER = -Q_LOWER
V_MAX = math.pi                                # rad/s, UR5 datasheet 180 deg/s
EFFORT = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)   # N.m

# Tucked home: upper arm leaning back over the deck, forearm folded forward
# and up, tool pointing down with the tcp about 0.35 m above the arm base,
# between the arm and the deck slots.  Every joint origin stays inside the
# MiR100 footprint and above the packages in the slots (checked in the tests).
Q_HOME = np.array([0.0, -0.55, -1.95, 2.5 - math.pi / 2, -math.pi / 2, 0.0])

# Top-down workspace used by tcp_reachable: the wrist must stay a little
# inside the fully stretched elbow and away from the shoulder-pan axis, where
# the analytic solution degenerates.
REACH_MARGIN = 0.02      # m short of the stretched arm
MIN_RADIUS = 0.15        # m, horizontal distance of the tcp from the pan axis


def _dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct],
                     [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def _frames(q) -> list[np.ndarray]:
    """T_0i for i = 0..6."""
    T = np.eye(4)
    out = [T]
    for i in range(6):
        T = T @ _dh(q[i], D[i], A[i], ALPHA[i])
        out.append(T)
    return out


def fk(q) -> np.ndarray:
    """Pose of tool0 (DH frame 6) in base_link, 4x4."""
    return _frames(q)[6]


def tool0_to_tcp() -> np.ndarray:
    T = np.eye(4)
    T[2, 3] = GRIPPER_LENGTH
    return T


def fk_tcp(q) -> np.ndarray:
    """Pose of the gripper's tool centre point in base_link, 4x4."""
    return fk(q) @ tool0_to_tcp()


def jacobian(q) -> np.ndarray:
    """Geometric Jacobian of tool0's origin: rows [v; w] in base_link."""
    Ts = _frames(q)
    p = Ts[6][:3, 3]
    J = np.zeros((6, 6))
    for i in range(6):
        z = Ts[i][:3, 2]
        J[:3, i] = np.cross(z, p - Ts[i][:3, 3])
        J[3:, i] = z
    return J


def top_down_rotation(yaw: float) -> np.ndarray:
    """Rotation of a tcp pointing straight down (-z) with its x axis at `yaw`."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, s, 0.0],
                     [s, -c, 0.0],
                     [0.0, 0.0, -1.0]])


def _wrap_near(angle: float, ref: float, lo: float, hi: float) -> float | None:
    """The 2*pi-equivalent of `angle` nearest `ref` within [lo, hi], or None."""
    best = None
    base = angle + 2 * math.pi * round((ref - angle) / (2 * math.pi))
    for k in (0, -1, 1, -2, 2):
        a = base + 2 * math.pi * k
        if lo - 1e-9 <= a <= hi + 1e-9 and (best is None or abs(a - ref) < abs(best - ref)):
            best = a
    return best


def _analytic(T06: np.ndarray, q6_default: float) -> list[np.ndarray]:
    """All (up to 8) closed-form UR solutions for tool0 pose T06, angles in (-pi, pi]."""
    d1, d4, d5, d6 = D[0], D[3], D[4], D[5]
    a2, a3 = A[1], A[2]
    p06 = T06[:3, 3]
    p05 = p06 - d6 * T06[:3, 2]
    r = math.hypot(p05[0], p05[1])
    if r < abs(d4) + 1e-9:
        return []
    psi = math.atan2(p05[1], p05[0])
    phi = math.acos(d4 / r)
    sols = []
    for t1 in (psi + phi + math.pi / 2, psi - phi + math.pi / 2):
        s1, c1 = math.sin(t1), math.cos(t1)
        c5 = (p06[0] * s1 - p06[1] * c1 - d4) / d6
        if abs(c5) > 1.0 + 1e-9:
            continue
        c5 = max(-1.0, min(1.0, c5))
        for t5 in (math.acos(c5), -math.acos(c5)):
            s5 = math.sin(t5)
            # Rows of R06 are the base axes seen from tool0 (X60 = R06[0], Y60 = R06[1]).
            X60, Y60 = T06[0, :3], T06[1, :3]
            if abs(s5) < 1e-8:
                t6 = q6_default   # wrist singular: any wrist_3 angle works
            else:
                t6 = math.atan2((-X60[1] * s1 + Y60[1] * c1) / s5,
                                (X60[0] * s1 - Y60[0] * c1) / s5)
            T01 = _dh(t1, d1, 0.0, ALPHA[0])
            T45 = _dh(t5, d5, 0.0, ALPHA[4])
            T56 = _dh(t6, d6, 0.0, ALPHA[5])
            T14 = np.linalg.inv(T01) @ T06 @ np.linalg.inv(T45 @ T56)
            # p13: the wrist_1 origin seen from frame 1 (back off d4 along y of frame 4's parent).
            p13 = (T14 @ np.array([0.0, -d4, 0.0, 1.0]))[:3]
            n = np.linalg.norm(p13)
            c3 = (n * n - a2 * a2 - a3 * a3) / (2 * a2 * a3)
            if abs(c3) > 1.0 + 1e-9:
                continue
            c3 = max(-1.0, min(1.0, c3))
            for t3 in (math.acos(c3), -math.acos(c3)):
                t2 = -math.atan2(p13[1], -p13[0]) + math.asin(
                    max(-1.0, min(1.0, a3 * math.sin(t3) / n)))
                T12 = _dh(t2, 0.0, a2, 0.0)
                T23 = _dh(t3, 0.0, a3, 0.0)
                T34 = np.linalg.inv(T12 @ T23) @ T14
                t4 = math.atan2(T34[1, 0], T34[0, 0])
                sols.append(np.array([t1, t2, t3, t4, t5, t6]))
    return sols


def _pose_error(T: np.ndarray, T_goal: np.ndarray) -> np.ndarray:
    dp = T_goal[:3, 3] - T[:3, 3]
    Re = T_goal[:3, :3] @ T[:3, :3].T
    w = 0.5 * np.array([Re[2, 1] - Re[1, 2], Re[0, 2] - Re[2, 0], Re[1, 0] - Re[0, 1]])
    return np.concatenate([dp, w])


def _span(q) -> float:
    """Shoulder (frame 1) to wrist_1 (frame 3) distance: how stretched the arm is."""
    Ts = _frames(q)
    return float(np.linalg.norm(Ts[3][:3, 3] - Ts[1][:3, 3]))


def ik(T_tool0: np.ndarray, q_seed, tol: float = 1e-6,
       reach_margin: float = 0.0) -> np.ndarray | None:
    """Joint angles placing tool0 at `T_tool0`, within limits, nearest `q_seed`.

    Closed-form UR solution (8 branches), each branch's angles shifted by 2*pi
    towards the seed inside the joint limits, then the branch nearest the seed
    (2-norm) is polished by two Newton steps.  Branches stretched to within
    `reach_margin` of the full arm length are refused.  None when out of reach.
    """
    q_seed = np.asarray(q_seed, dtype=float)
    best, best_cost = None, math.inf
    for sol in _analytic(np.asarray(T_tool0, dtype=float), float(q_seed[5])):
        q = []
        for i in range(6):
            a = _wrap_near(sol[i], q_seed[i], Q_LOWER[i], Q_UPPER[i])
            if a is None:
                break
            q.append(a)
        if len(q) < 6:
            continue
        q = np.array(q)
        if reach_margin > 0.0 and _span(q) > abs(A[1]) + abs(A[2]) - reach_margin:
            continue
        cost = float(np.sum((q - q_seed) ** 2))
        if cost < best_cost:
            best, best_cost = q, cost
    if best is None:
        return None
    for _ in range(2):
        e = _pose_error(fk(best), T_tool0)
        if np.linalg.norm(e) < tol * 1e-3:
            break
        J = jacobian(best)
        best = best + np.linalg.lstsq(J, e, rcond=1e-6)[0]
    if np.linalg.norm(_pose_error(fk(best), T_tool0)) > tol or np.any(best < Q_LOWER) \
            or np.any(best > Q_UPPER):
        return None
    return best


def ik_tcp(p_tcp, R_tcp="top-down", q_seed=None, yaw: float = 0.0,
           reach_margin: float = 0.0) -> np.ndarray | None:
    """Joint angles putting the tcp at `p_tcp` (base_link) with rotation `R_tcp`.

    `R_tcp` = 'top-down' means tcp z pointing down with its x axis at `yaw`.
    """
    R = top_down_rotation(yaw) if isinstance(R_tcp, str) else np.asarray(R_tcp, dtype=float)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p_tcp
    T_tool0 = T @ np.linalg.inv(tool0_to_tcp())
    return ik(T_tool0, Q_HOME if q_seed is None else q_seed, reach_margin=reach_margin)


def tcp_reachable(p_tcp_in_arm_base) -> bool:
    """Whether a top-down grasp (tool z pointing down) can put the tcp at this point.

    The point is in the arm base frame (base_link, z up).  Requires an IK
    solution within the joint limits, the tcp at least MIN_RADIUS from the
    pan axis and the wrist centre REACH_MARGIN short of the stretched arm.
    """
    p = np.asarray(p_tcp_in_arm_base, dtype=float)
    if math.hypot(p[0], p[1]) < MIN_RADIUS:
        return False
    return ik_tcp(p, "top-down", Q_HOME, reach_margin=REACH_MARGIN) is not None
