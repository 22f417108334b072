"""The robot's battery: an Open-RMF style power-sink model (paper 4.1.2, Battery Codelet's source).

The paper's Battery Codelet reads "the current level of the batteries, in terms
of a percentage value" from ROS.  This module is the hardware side of that
topic: it integrates the energy the robot draws and the energy a charger puts
back, and publishes the state of charge.

The drain follows Open-RMF's ``SimpleMotionPowerSink`` plus its ambient and tool
sinks (``shared/notes/fleet_anchors.md``): mechanical power ``m a v + I alpha
omega + mu m g v`` divided by a drive efficiency, plus a constant idle load,
plus the arm's load while it moves.  Units: SI throughout (W, J, m/s, rad/s),
state of charge in 0..1 of ``capacity_wh``.

Choices, and why:

- Acceleration terms are the change in kinetic energy over the step,
  ``|1/2 m (|v|^2 - |v_prev|^2)| / dt`` and the same for yaw; that is ``m a v``
  exactly for a step of constant acceleration, and it is frame-invariant, so
  world-frame planar-joint velocities can go in directly.  Braking counts as
  draw too (absolute value): the MiR100 does not regenerate.
- Rolling resistance uses the mean wheel ground speed of a differential drive,
  ``max(|v|, |omega| * track / 2)``, so turning in place costs friction as well.
- The arm draws ``arm_power_w`` whenever its mean joint speed over the battery's
  period, ``|q - q_prev| / dt``, exceeds ``arm_speed_threshold`` (rad/s): servo power
  of a UR5 barely depends on speed, and a threshold keeps parked-arm jitter from
  draining the battery.  The mean, not the velocity at the sample: the arm driver's
  10 Hz set-points make the arm surge and settle within each tenth of a second, so
  an instant's velocity said "parked" or "moving" by where the sample fell in that
  cycle, and that moved with the plant step (troca_1 in the first 120 s of the paper
  factory: 8 s of arm power at 0.01 s, 31 s at 0.02 s).
- Docked, the charger supplies the robot's load first and the rest, up to
  ``charge_power_w``, fills the battery until it is full (Open-RMF's linear,
  constant-current charge).  Away from a dock an empty battery stays empty.

Ports of ``Battery``:

===============  ======  ======  ===========================================
port             kind    size    value
===============  ======  ======  ===========================================
base_state       input   6       x, y, yaw, vx, vy, wz of the base joints
arm_state        input   12      6 UR5 joint positions, then 6 velocities
battery          output  1       state of charge, 0..1
docked           output  1       1.0 while the base stands at a dock pose
energy_used      output  1       J drawn by the robot's loads since t=0
===============  ======  ======  ===========================================

Outputs come from discrete state, so they lag the inputs by one period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from troca_drake import robot_geometry as geo
from troca_drake.leaf import LeafSystem

GRAVITY = 9.81                  # m/s^2
UR5_MASS = 18.4                 # kg, UR5 (CB3) datasheet
WHEEL_TRACK = 0.445             # m, MiR100 drive-wheel separation (DFKI mir_robot model)
SECONDS_PER_HOUR = 3600.0


def _base_yaw_inertia() -> float:
    """kg m^2 about the base centre: a uniform 67 kg 0.89 x 0.58 box plus the UR5 as a point mass at its mount."""
    box = geo.BASE_MASS * (geo.BASE_LENGTH ** 2 + geo.BASE_WIDTH ** 2) / 12.0
    arm = UR5_MASS * (geo.ARM_MOUNT[0] ** 2 + geo.ARM_MOUNT[1] ** 2)
    return box + arm


YAW_INERTIA = _base_yaw_inertia()


@dataclass(frozen=True)
class BatteryParams:
    """The battery and the loads that drain it.  Defaults: MiR100 (24 V, 40 Ah) carrying a UR5."""

    capacity_wh: float = 960.0              # Wh at state of charge 1.0
    idle_power_w: float = 60.0              # W, computer, scanners, display: always on
    arm_power_w: float = 150.0              # W, extra while the UR5 moves
    mass_kg: float = geo.BASE_MASS + UR5_MASS  # kg moved by the drive
    friction_coeff: float = 0.05            # rolling-resistance coefficient mu (rubber on concrete)
    yaw_inertia: float = YAW_INERTIA        # kg m^2 about the vertical axis through the base centre
    charge_power_w: float = 320.0           # W the dock delivers
    drive_efficiency: float = 0.8           # mechanical W out per electrical W in
    wheel_track: float = WHEEL_TRACK        # m, for the turning-in-place friction term
    arm_speed_threshold: float = 0.01       # rad/s, mean joint speed over a period above which the arm draws

    @property
    def capacity_j(self) -> float:
        return self.capacity_wh * SECONDS_PER_HOUR

    @classmethod
    def from_scenario(cls, battery, charge_power_w: float = 320.0) -> "BatteryParams":
        """From a ``scenario.Battery`` (capacity, idle and arm power) and the charger's power."""
        return cls(capacity_wh=battery.capacity_wh, idle_power_w=battery.idle_power_w,
                   arm_power_w=battery.arm_power_w, charge_power_w=charge_power_w)


class PowerDraw(NamedTuple):
    """The robot's electrical load over one step, W."""

    drive_w: float      # mechanical power over the drive efficiency
    idle_w: float
    arm_w: float

    @property
    def total_w(self) -> float:
        return self.drive_w + self.idle_w + self.arm_w


def power_draw(base_v: Sequence[float], base_v_prev: Sequence[float], arm_speed: float,
               dt: float, params: BatteryParams) -> PowerDraw:
    """Electrical load over a step of `dt` s that ends at base velocity `base_v` = (vx, vy, wz)."""
    vx, vy, wz = (float(c) for c in base_v)
    px, py, pz = (float(c) for c in base_v_prev)
    speed_sq, prev_sq = vx * vx + vy * vy, px * px + py * py
    linear_accel_w = 0.5 * params.mass_kg * abs(speed_sq - prev_sq) / dt
    yaw_accel_w = 0.5 * params.yaw_inertia * abs(wz * wz - pz * pz) / dt
    wheel_speed = max(math.sqrt(speed_sq), abs(wz) * params.wheel_track / 2.0)
    rolling_w = params.friction_coeff * params.mass_kg * GRAVITY * wheel_speed
    drive_w = (linear_accel_w + yaw_accel_w + rolling_w) / params.drive_efficiency
    arm_w = params.arm_power_w if arm_speed > params.arm_speed_threshold else 0.0
    return PowerDraw(drive_w, params.idle_power_w, arm_w)


def charge_accepted_j(soc: float, load_j: float, docked: bool, dt: float,
                      params: BatteryParams) -> float:
    """J the dock delivers this step: the load first, then what fits in the battery, at most charge_power * dt."""
    if not docked:
        return 0.0
    room_j = max(0.0, 1.0 - soc) * params.capacity_j
    return min(params.charge_power_w * dt, load_j + room_j)


def battery_step(soc: float, base_v: Sequence[float], base_v_prev: Sequence[float],
                 arm_speed: float, docked: bool, dt: float,
                 params: BatteryParams) -> tuple[float, float]:
    """Advance the state of charge by `dt` s; return (soc_new in 0..1, energy used by the loads, J).

    Undocked, the loads can draw no more than the battery holds, so an empty
    battery stays at 0 and reports no further use.
    """
    soc = min(1.0, max(0.0, float(soc)))
    load_j = power_draw(base_v, base_v_prev, arm_speed, dt, params).total_w * dt
    if not docked:
        load_j = min(load_j, soc * params.capacity_j)
    charged_j = charge_accepted_j(soc, load_j, docked, dt, params)
    soc_new = soc + (charged_j - load_j) / params.capacity_j
    return min(1.0, max(0.0, soc_new)), load_j


def _wrap_angle(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def is_docked(x: float, y: float, yaw: float,
              docks: Sequence[tuple[float, float, float]]) -> bool:
    """True when the base pose is within DOCK_TOLERANCE and DOCK_YAW_TOLERANCE of any dock (x, y, yaw rad)."""
    for dx, dy, dyaw in docks:
        if (math.hypot(x - dx, y - dy) <= geo.DOCK_TOLERANCE
                and abs(_wrap_angle(yaw - dyaw)) <= geo.DOCK_YAW_TOLERANCE):
            return True
    return False


# Layout of the auxiliary discrete state group.
_AUX_V_PREV = slice(0, 3)
_AUX_CHARGED = 3


class Battery(LeafSystem):
    """The robot's battery and its dock contact (the source of the paper's battery topic).

    `docks` are the robot-side dock poses (x, y, yaw in radians; a scenario
    charger's ``pose`` gives yaw in degrees).  Discrete state groups: ``soc``
    [1], ``energy_used`` [1] (J), ``docked`` [1] and ``aux`` [vx_prev, vy_prev,
    wz_prev, charged_j] (charged_j: J delivered by docks since t=0, for metrics) and
    ``arm_prev`` [6], the arm's joint positions at the last update.  An initialization
    event seeds the previous velocity, arm positions and dock contact from the inputs,
    so a robot that starts moving pays no phantom acceleration or arm motion.
    """

    def __init__(self, params: BatteryParams, initial_soc: float,
                 docks: Sequence[tuple[float, float, float]] = (), period: float = 0.1):
        super().__init__()
        if not 0.0 <= initial_soc <= 1.0:
            raise ValueError(f"initial_soc must be in 0..1, got {initial_soc}")
        self._params = params
        self._docks = tuple((float(x), float(y), float(yaw)) for x, y, yaw in docks)
        self._period = float(period)

        self._base_state = self.DeclareVectorInputPort("base_state", 6)
        self._arm_state = self.DeclareVectorInputPort("arm_state", 12)

        self._soc = self.DeclareDiscreteState(np.array([initial_soc]))
        self._energy = self.DeclareDiscreteState(np.zeros(1))
        self._docked = self.DeclareDiscreteState(np.zeros(1))
        self._aux = self.DeclareDiscreteState(np.zeros(4))
        self._arm_prev = self.DeclareDiscreteState(np.zeros(6))   # arm joint positions at the last update

        self.DeclareStateOutputPort("battery", self._soc)
        self.DeclareStateOutputPort("docked", self._docked)
        self.DeclareStateOutputPort("energy_used", self._energy)

        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)

    @property
    def params(self) -> BatteryParams:
        return self._params

    def _read_base(self, context) -> np.ndarray:
        return self._base_state.Eval(context)

    def _initialize(self, context, discrete_state) -> None:
        base = self._read_base(context)
        aux = np.array(context.get_discrete_state(self._aux).get_value())
        aux[_AUX_V_PREV] = base[3:6]
        discrete_state.get_mutable_vector(self._aux).SetFromVector(aux)
        discrete_state.get_mutable_vector(self._arm_prev).SetFromVector(self._arm_state.Eval(context)[:6])
        docked = is_docked(base[0], base[1], base[2], self._docks)
        discrete_state.get_mutable_vector(self._docked).SetFromVector([1.0 if docked else 0.0])

    def _update(self, context, discrete_state) -> None:
        base = self._read_base(context)
        arm = self._arm_state.Eval(context)
        soc = context.get_discrete_state(self._soc).get_value()[0]
        energy = context.get_discrete_state(self._energy).get_value()[0]
        aux = np.array(context.get_discrete_state(self._aux).get_value())

        docked = is_docked(base[0], base[1], base[2], self._docks)
        arm_prev = context.get_discrete_state(self._arm_prev).get_value()
        arm_speed = float(np.linalg.norm(arm[:6] - arm_prev)) / self._period
        soc_new, used_j = battery_step(soc, base[3:6], aux[_AUX_V_PREV], arm_speed,
                                       docked, self._period, self._params)
        charged_j = charge_accepted_j(soc, used_j, docked, self._period, self._params)

        aux[_AUX_V_PREV] = base[3:6]
        aux[_AUX_CHARGED] += charged_j
        discrete_state.get_mutable_vector(self._soc).SetFromVector([soc_new])
        discrete_state.get_mutable_vector(self._energy).SetFromVector([energy + used_j])
        discrete_state.get_mutable_vector(self._docked).SetFromVector([1.0 if docked else 0.0])
        discrete_state.get_mutable_vector(self._aux).SetFromVector(aux)
        discrete_state.get_mutable_vector(self._arm_prev).SetFromVector(arm[:6])
