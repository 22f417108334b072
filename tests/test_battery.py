"""Battery: the pure power-sink step, then the LeafSystem shell once, then a short run."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from troca_drake import robot_geometry as geo
from troca_drake.scenario import Battery as BatteryConfig
from troca_drake.systems.battery import (
    Battery, BatteryParams, YAW_INERTIA, battery_step, is_docked, power_draw)

PARAMS = BatteryParams()
STILL = (0.0, 0.0, 0.0)
DT = 0.1


def drain_over(seconds, base_v, arm_speed=0.0, soc=1.0, docked=False, params=PARAMS):
    prev = base_v  # cruising: no acceleration after the first step
    used = 0.0
    for _ in range(round(seconds / DT)):
        soc, e = battery_step(soc, base_v, prev, arm_speed, docked, DT, params)
        used += e
    return soc, used


def test_yaw_inertia_is_box_plus_arm():
    box = 67.0 * (0.89 ** 2 + 0.58 ** 2) / 12.0
    assert box < YAW_INERTIA < box + 2.0


def test_idle_drain_over_one_hour_matches_idle_power():
    soc, used = drain_over(3600.0, STILL)
    assert used == pytest.approx(PARAMS.idle_power_w * 3600.0, rel=1e-9)
    assert soc == pytest.approx(1.0 - PARAMS.idle_power_w / PARAMS.capacity_wh, rel=1e-9)


def test_moving_drains_faster_than_idle():
    idle, _ = drain_over(60.0, STILL)
    driving, _ = drain_over(60.0, (1.0, 0.0, 0.0))
    turning, _ = drain_over(60.0, (0.0, 0.0, 1.0))
    arm, _ = drain_over(60.0, STILL, arm_speed=0.5)
    assert driving < idle and turning < idle and arm < idle
    # Rolling resistance at 1 m/s: mu m g v / efficiency.
    rolling_w = PARAMS.friction_coeff * PARAMS.mass_kg * 9.81 / PARAMS.drive_efficiency
    assert (idle - driving) * PARAMS.capacity_j == pytest.approx(rolling_w * 60.0, rel=1e-6)
    assert (idle - arm) * PARAMS.capacity_j == pytest.approx(PARAMS.arm_power_w * 60.0, rel=1e-6)


def test_acceleration_costs_kinetic_energy_over_efficiency():
    p = power_draw((1.0, 0.0, 0.0), STILL, 0.0, DT, PARAMS)
    rolling_w = PARAMS.friction_coeff * PARAMS.mass_kg * 9.81
    kinetic_w = 0.5 * PARAMS.mass_kg * 1.0 / DT
    assert p.drive_w == pytest.approx((kinetic_w + rolling_w) / PARAMS.drive_efficiency)
    # Braking is not regenerative, and frame rotation of v does not matter.
    brake = power_draw(STILL, (0.0, 1.0, 0.0), 0.0, DT, PARAMS)
    assert brake.drive_w == pytest.approx(0.5 * PARAMS.mass_kg / DT / PARAMS.drive_efficiency)
    # A parked arm's jitter does not draw arm power.
    assert power_draw(STILL, STILL, 0.001, DT, PARAMS).arm_w == 0.0


def test_charging_when_docked_rises_to_full_and_stops():
    soc, _ = drain_over(60.0, STILL, soc=0.5, docked=True)
    net_w = PARAMS.charge_power_w - PARAMS.idle_power_w
    assert soc == pytest.approx(0.5 + net_w * 60.0 / PARAMS.capacity_j, rel=1e-9)
    soc, _ = drain_over(60.0, STILL, soc=0.999, docked=True)
    assert soc == 1.0
    soc, used = drain_over(10.0, STILL, soc=1.0, docked=True)
    assert soc == 1.0 and used > 0.0


def test_empty_stays_empty_away_from_a_dock():
    soc, used = drain_over(10.0, (1.0, 0.0, 0.5), soc=0.0)
    assert soc == 0.0 and used == 0.0
    soc, _ = drain_over(10.0, STILL, soc=0.0, docked=True)
    assert soc > 0.0


def test_is_docked_tolerances_and_yaw_wrap():
    docks = [(5.0, 5.0, math.pi)]
    assert is_docked(5.05, 5.0, -math.pi + 0.05, docks)
    assert not is_docked(5.0 + geo.DOCK_TOLERANCE + 0.01, 5.0, math.pi, docks)
    assert not is_docked(5.0, 5.0, math.pi - geo.DOCK_YAW_TOLERANCE - 0.01, docks)
    assert not is_docked(5.0, 5.0, math.pi, [])


def test_params_from_scenario():
    cfg = BatteryConfig(capacity_wh=500.0, idle_power_w=40.0, arm_power_w=100.0)
    p = BatteryParams.from_scenario(cfg, charge_power_w=200.0)
    assert (p.capacity_wh, p.idle_power_w, p.arm_power_w, p.charge_power_w) == (500.0, 40.0, 100.0, 200.0)


def make_context(system, base, arm=np.zeros(12)):
    ctx = system.CreateDefaultContext()
    system.get_input_port(0).FixValue(ctx, np.asarray(base, float))
    system.get_input_port(1).FixValue(ctx, np.asarray(arm, float))
    return ctx


def test_leaf_system_ports_update_and_outputs():
    system = Battery(PARAMS, initial_soc=0.8, docks=[(2.0, 3.0, 0.0)], period=DT)
    assert [system.get_input_port(i).get_name() for i in range(2)] == ["base_state", "arm_state"]
    assert [system.get_input_port(i).size() for i in range(2)] == [6, 12]
    names = [system.get_output_port(i).get_name() for i in range(system.num_output_ports())]
    assert names == ["battery", "docked", "energy_used"]
    assert all(system.get_output_port(i).size() == 1 for i in range(3))

    arm = np.zeros(12)
    arm[0] = 0.5 * DT  # the shoulder pan turned at 0.5 rad/s since the last update (at q = 0)
    ctx = make_context(system, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0], arm)
    assert system.GetOutputPort("battery").Eval(ctx)[0] == pytest.approx(0.8)
    update = system.EvalUniquePeriodicDiscreteUpdate(ctx)
    ctx.SetDiscreteState(update)
    used = (PARAMS.idle_power_w + PARAMS.arm_power_w) * DT
    assert system.GetOutputPort("energy_used").Eval(ctx)[0] == pytest.approx(used)
    assert system.GetOutputPort("battery").Eval(ctx)[0] == pytest.approx(0.8 - used / PARAMS.capacity_j)
    assert system.GetOutputPort("docked").Eval(ctx)[0] == 0.0

    # At the dock (within tolerance), the next update charges and reports docked.
    system.get_input_port(0).FixValue(ctx, np.array([2.05, 3.0, 0.1, 0.0, 0.0, 0.0]))
    soc_before = system.GetOutputPort("battery").Eval(ctx)[0]
    ctx.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(ctx))
    assert system.GetOutputPort("docked").Eval(ctx)[0] == 1.0
    assert system.GetOutputPort("battery").Eval(ctx)[0] > soc_before


def test_the_arm_draws_by_how_far_it_moved_not_by_its_velocity_at_the_sample():
    """The 10 Hz set-points make the arm surge and settle within each tenth of a second:
    the velocity at the sample says little about the period behind it."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    def arm_energy(q_of_t, v_at_samples):
        builder = DiagramBuilder()
        battery = builder.AddSystem(Battery(PARAMS, initial_soc=0.9, docks=[], period=DT))
        times = np.arange(0.0, 10.0 + DT / 2, DT)
        # Positions follow q_of_t; the velocity half of the state is v_at_samples, whatever q does.
        values = np.array([np.concatenate([np.full(6, q_of_t(t)), np.full(6, v_at_samples)]) for t in times]).T
        source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(times, values)))
        builder.Connect(source.get_output_port(), battery.get_input_port(1))
        builder.ExportInput(battery.get_input_port(0), "base")
        diagram = builder.Build()
        ctx = diagram.CreateDefaultContext()
        diagram.get_input_port(0).FixValue(ctx, np.zeros(6))
        sim = Simulator(diagram, ctx)
        sim.Initialize()
        sim.AdvanceTo(10.0)
        used = battery.GetOutputPort("energy_used").Eval(battery.GetMyContextFromRoot(ctx))[0]
        return used - PARAMS.idle_power_w * DT * 100

    # Parked, with a velocity reading at every sample: no arm power.
    assert arm_energy(lambda t: 1.0, 0.5) == pytest.approx(0.0, abs=1e-6)
    # Turning at 0.1 rad/s per joint, read at rest: arm power for the 99 periods after the first update.
    assert arm_energy(lambda t: 0.1 * t, 0.0) == pytest.approx(PARAMS.arm_power_w * DT * 99, rel=1e-6)


def test_simulator_run_with_constant_inputs_drains_as_predicted():
    system = Battery(PARAMS, initial_soc=0.9, docks=[], period=DT)
    ctx = system.CreateDefaultContext()
    system.get_input_port(0).FixValue(ctx, np.array([1.0, 1.0, 0.0, 0.5, 0.0, 0.0]))
    system.get_input_port(1).FixValue(ctx, np.zeros(12))
    sim = Simulator(system, ctx)
    sim.Initialize()
    sim.AdvanceTo(10.0)
    steps = 100  # updates at t = 0.0 .. 9.9
    rolling_w = PARAMS.friction_coeff * PARAMS.mass_kg * 9.81 * 0.5 / PARAMS.drive_efficiency
    used = (PARAMS.idle_power_w + rolling_w) * DT * steps
    assert system.GetOutputPort("energy_used").Eval(ctx)[0] == pytest.approx(used, rel=1e-6)
    assert system.GetOutputPort("battery").Eval(ctx)[0] == pytest.approx(
        0.9 - used / PARAMS.capacity_j, rel=1e-9)
