"""The S300 protective field: its shape per motion phase, violations, and the LeafSystem."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from troca_drake import robot_geometry as geo
from troca_drake.systems import safety as sf

IDLE = np.array([sf.IDLE, 0.0, 0.0])


def driving(heading=0.0, speed=1.0):
    return np.array([sf.DRIVING, heading, speed])


def turning(heading=0.0, angle=math.pi):
    return np.array([sf.TURNING, heading, angle])


def state(x, y, yaw=0.0):
    return np.array([x, y, yaw, 0.0, 0.0, 0.0])


def test_field_length_is_stopping_distance_plus_supplement():
    assert sf.field_length(0.0) == pytest.approx(sf.FIELD_SUPPLEMENT)
    v = 1.5
    assert sf.field_length(v) == pytest.approx(v * sf.RESPONSE_TIME + v * v / (2 * sf.BRAKE_DECEL)
                                               + sf.FIELD_SUPPLEMENT)
    assert sf.field_length(1.0) < sf.field_length(1.5)


def test_idle_has_no_field():
    assert sf.protective_field(5.0, 5.0, IDLE) is None


def test_driving_field_is_a_rectangle_ahead_in_the_direction_of_travel():
    for heading in (0.0, math.pi / 2, -2.0):
        field = sf.protective_field(5.0, 5.0, driving(heading, 1.0))
        assert field.shape == (4, 2)
        c, s = math.cos(heading), math.sin(heading)
        along = (field - [5.0, 5.0]) @ [c, s]
        across = (field - [5.0, 5.0]) @ [-s, c]
        assert along.min() == pytest.approx(geo.BASE_LENGTH / 2)
        assert along.max() == pytest.approx(geo.BASE_LENGTH / 2 + sf.field_length(1.0))
        assert across.max() == pytest.approx(geo.BASE_WIDTH / 2 + sf.FIELD_MARGIN)
        assert across.min() == pytest.approx(-geo.BASE_WIDTH / 2 - sf.FIELD_MARGIN)


def test_driving_field_never_shrinks_below_creep_speed():
    slow = sf.protective_field(0.0, 0.0, driving(0.0, 0.0))
    assert slow[:, 0].max() == pytest.approx(geo.BASE_LENGTH / 2 + sf.field_length(sf.CREEP_SPEED))
    fast = sf.protective_field(0.0, 0.0, driving(0.0, 1.5))
    assert fast[:, 0].max() > slow[:, 0].max()


def test_turning_field_is_the_swept_circle():
    field = sf.protective_field(2.0, 3.0, turning())
    r = np.hypot(field[:, 0] - 2.0, field[:, 1] - 3.0)
    assert r == pytest.approx(np.full(len(field), geo.FOOTPRINT_RADIUS + sf.TURN_MARGIN))
    assert len(field) >= 8


def test_a_small_turn_fields_only_what_its_corners_sweep():
    """A 1 deg turn is fielded by the footprint grown by the arc its corners travel, not by
    the whole circle a half turn sweeps: a robot standing 0.15 m beside the base leaves it
    free to make the small turn and stops the half turn."""
    small = sf.protective_field(0.0, 0.0, turning(angle=math.radians(1)), yaw=math.radians(30))
    grow = sf.TURN_MARGIN + geo.FOOTPRINT_RADIUS * math.radians(1)
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    along, across = small @ [c, s], small @ [-s, c]
    assert along.max() == pytest.approx(geo.BASE_LENGTH / 2 + grow)
    assert across.max() == pytest.approx(geo.BASE_WIDTH / 2 + grow)
    beside = [state(0.0, 0.0), state(0.0, -(geo.BASE_WIDTH + 0.15))]
    assert sf.field_violations(beside, [turning(0.0, math.radians(1)), IDLE]) == [False, False]
    assert sf.field_violations(beside, [turning(0.0, math.pi), IDLE]) == [True, False]
    wide = sf.protective_field(0.0, 0.0, turning(angle=sf.FULL_SWEEP))
    assert np.hypot(wide[:, 0], wide[:, 1]) == pytest.approx(np.full(len(wide), geo.FOOTPRINT_RADIUS + sf.TURN_MARGIN))


def test_robot_ahead_inside_the_field_stops_behind_does_not():
    # r0 drives east at 1 m/s; r1 stands 1.2 m ahead (gap 0.31 m < field length).
    ahead = [state(5.0, 5.0), state(6.2, 5.0, math.pi / 2)]
    assert sf.field_violations(ahead, [driving(0.0, 1.0), IDLE]) == [True, False]
    # Far ahead, beyond the field: no stop.
    far = [state(5.0, 5.0), state(5.0 + geo.BASE_LENGTH / 2 + sf.field_length(1.0) + 0.5, 5.0)]
    assert sf.field_violations(far, [driving(0.0, 1.0), IDLE]) == [False, False]
    # Same distance behind: no stop.
    behind = [state(5.0, 5.0), state(3.8, 5.0, math.pi / 2)]
    assert sf.field_violations(behind, [driving(0.0, 1.0), IDLE]) == [False, False]
    # Beside the lane, outside the field's width: no stop.
    beside = [state(5.0, 5.0), state(6.2, 5.0 + geo.BASE_WIDTH / 2 + sf.FIELD_MARGIN + 0.5)]
    assert sf.field_violations(beside, [driving(0.0, 1.0), IDLE]) == [False, False]


def test_field_follows_the_heading_not_the_yaw():
    # A robot yawed 90 degrees but driving east (heading 0) watches east.
    robots = [state(5.0, 5.0, math.pi / 2), state(6.2, 5.0)]
    assert sf.field_violations(robots, [driving(0.0, 1.0), IDLE])[0]
    assert not sf.field_violations(robots, [driving(math.pi, 1.0), IDLE])[0]


def test_faster_driving_sees_further():
    gap = geo.BASE_LENGTH / 2 + sf.field_length(sf.CREEP_SPEED) + 0.15 + geo.BASE_LENGTH / 2
    robots = [state(5.0, 5.0), state(5.0 + gap, 5.0)]
    assert sf.field_violations(robots, [driving(0.0, 0.3), IDLE]) == [False, False]
    assert sf.field_violations(robots, [driving(0.0, 1.5), IDLE]) == [True, False]


def test_turning_robot_with_a_neighbour_in_its_sweep_stops():
    # Side by side, 0.7 m apart: the long footprint sweeps into the neighbour.
    robots = [state(5.0, 5.0), state(5.0, 5.7)]
    assert sf.field_violations(robots, [turning(), IDLE]) == [True, False]
    assert sf.field_violations(robots, [IDLE, IDLE]) == [False, False]
    # Both turning: both stop.
    assert sf.field_violations(robots, [turning(), turning()]) == [True, True]
    # Out of reach of the sweep: no stop.
    apart = [state(5.0, 5.0), state(5.0, 5.0 + geo.FOOTPRINT_RADIUS + sf.TURN_MARGIN + geo.BASE_WIDTH / 2 + 0.05)]
    assert sf.field_violations(apart, [turning(), IDLE]) == [False, False]


def test_two_robots_driving_head_on_both_stop():
    robots = [state(5.0, 5.0), state(6.4, 5.0, math.pi)]   # fronts 0.51 m apart
    assert sf.field_violations(robots, [driving(0.0, 1.0), driving(math.pi, 1.0)]) == [True, True]


def test_single_robot_never_stops():
    assert sf.field_violations([state(1.0, 1.0)], [driving(0.0, 1.5)]) == [False]


# ---------------------------------------------------------------- the LeafSystem


def test_leaf_outputs_stop_from_state():
    system = sf.ProtectiveFields(["a", "b"], period=0.05)
    names = [system.get_output_port(i).get_name() for i in range(system.num_output_ports())]
    assert names == ["a.protective_stop", "b.protective_stop"]
    ctx = system.CreateDefaultContext()
    system.GetInputPort("a.base_state").FixValue(ctx, state(5.0, 5.0))
    system.GetInputPort("b.base_state").FixValue(ctx, state(6.2, 5.0))
    system.GetInputPort("a.motion_intent").FixValue(ctx, driving(0.0, 1.0))
    system.GetInputPort("b.motion_intent").FixValue(ctx, IDLE)
    # Outputs come from state: nothing before the first update.
    assert system.GetOutputPort("a.protective_stop").Eval(ctx)[0] == 0.0
    sim = Simulator(system, ctx)
    sim.AdvanceTo(0.01)
    assert system.GetOutputPort("a.protective_stop").Eval(ctx)[0] == 1.0
    assert system.GetOutputPort("b.protective_stop").Eval(ctx)[0] == 0.0
    # The field clears when b leaves; the stop clears at the next update.
    system.GetInputPort("b.base_state").FixValue(ctx, state(9.0, 5.0))
    assert system.GetOutputPort("a.protective_stop").Eval(ctx)[0] == 1.0
    sim.AdvanceTo(0.06)
    assert system.GetOutputPort("a.protective_stop").Eval(ctx)[0] == 0.0
