"""The S300 protective field: its shape per motion phase, violations, and the LeafSystem."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from troca_drake import robot_geometry as geo
from troca_drake.systems import safety as sf
from troca_drake.systems.metrics import overlap_area

IDLE = np.array([sf.IDLE, 0.0, 0.0])


def driving(heading=0.0, speed=1.0):
    return np.array([sf.DRIVING, heading, speed])


def turning(end=math.pi, angle=None):
    """A turn in place to the yaw `end` (from yaw 0 unless a test says otherwise)."""
    return np.array([sf.TURNING, end, abs(end) if angle is None else angle])


def state(x, y, yaw=0.0):
    return np.array([x, y, yaw, 0.0, 0.0, 0.0])


def test_field_length_is_stopping_distance_plus_supplement():
    assert sf.field_length(0.0) == pytest.approx(sf.FIELD_SUPPLEMENT)
    v = 1.5
    assert sf.field_length(v) == pytest.approx(v * sf.RESPONSE_TIME + v * v / (2 * sf.BRAKE_DECEL)
                                               + sf.FIELD_SUPPLEMENT)
    assert sf.field_length(1.0) < sf.field_length(1.5)


def test_idle_has_no_field():
    assert len(sf.protective_field(5.0, 5.0, IDLE)) == 0


def test_driving_field_is_a_rectangle_ahead_in_the_direction_of_travel():
    for heading in (0.0, math.pi / 2, -2.0):
        [field] = sf.protective_field(5.0, 5.0, driving(heading, 1.0))
        assert field.shape == (4, 2)
        c, s = math.cos(heading), math.sin(heading)
        along = (field - [5.0, 5.0]) @ [c, s]
        across = (field - [5.0, 5.0]) @ [-s, c]
        assert along.min() == pytest.approx(geo.BASE_LENGTH / 2)
        assert along.max() == pytest.approx(geo.BASE_LENGTH / 2 + sf.field_length(1.0))
        assert across.max() == pytest.approx(geo.BASE_WIDTH / 2 + sf.FIELD_MARGIN)
        assert across.min() == pytest.approx(-geo.BASE_WIDTH / 2 - sf.FIELD_MARGIN)


def test_driving_field_never_shrinks_below_creep_speed():
    [slow] = sf.protective_field(0.0, 0.0, driving(0.0, 0.0))
    assert slow[:, 0].max() == pytest.approx(geo.BASE_LENGTH / 2 + sf.field_length(sf.CREEP_SPEED))
    [fast] = sf.protective_field(0.0, 0.0, driving(0.0, 1.5))
    assert fast[:, 0].max() > slow[:, 0].max()


def _covered(pieces, points) -> np.ndarray:
    """For each point, whether it lies in one of the convex CCW pieces (or on its boundary)."""
    points = np.asarray(points, dtype=float)
    inside = np.zeros(len(points), dtype=bool)
    for polygon in pieces:
        edges = np.roll(polygon, -1, axis=0) - polygon
        rel = points[:, None, :] - polygon[None]
        inside |= np.all(edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0] >= -1e-9, axis=1)
    return inside


def _outline(polygon, step=0.01) -> np.ndarray:
    """Points every `step` along a polygon's boundary."""
    out = []
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0)):
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / step)))
        out += [a + (b - a) * k / n for k in range(n)]
    return np.array(out)


def test_a_half_turns_field_is_the_circle_of_the_corners_grown_by_the_margin():
    pieces = sf.protective_field(2.0, 3.0, turning(math.pi))
    angles = np.linspace(0, 2 * math.pi, 360, endpoint=False)
    ring = np.c_[np.cos(angles), np.sin(angles)] * (geo.FOOTPRINT_RADIUS + sf.TURN_MARGIN) + [2.0, 3.0]
    assert _covered(pieces, ring).all()
    assert sf.TURN_REACH <= geo.FOOTPRINT_RADIUS + sf.TURN_MARGIN + 0.04
    assert all(np.hypot(p[:, 0] - 2.0, p[:, 1] - 3.0).max() <= sf.TURN_REACH for p in pieces)


def test_a_turns_field_covers_what_the_rest_of_the_turn_sweeps_and_little_more():
    """From the base's yaw to the turn's end: every footprint on the way, grown by the
    margin, is inside; what the turn does not sweep is not (the union, not its hull:
    the hull of a 70 deg turn is nearly the whole circle)."""
    yaw, end = math.radians(30), math.radians(-40)
    pieces = sf.protective_field(1.0, 2.0, turning(end), yaw=yaw)
    for a in np.linspace(yaw, end, 57):
        for grown in (sf.rectangle(1.0, 2.0, a, geo.BASE_LENGTH + 2 * sf.TURN_MARGIN, geo.BASE_WIDTH),
                      sf.rectangle(1.0, 2.0, a, geo.BASE_LENGTH, geo.BASE_WIDTH + 2 * sf.TURN_MARGIN)):
            assert _covered(pieces, _outline(grown)).all()
    # Square to the middle of the turn, just inside the footprint's corner circle (0.24 m
    # beyond the base's side), nothing is swept; the sweep's hull would field it.
    mid, off = (yaw + end) / 2 + math.pi / 2, geo.FOOTPRINT_RADIUS - 0.001
    assert not _covered(pieces, [[1.0 + off * math.cos(mid), 2.0 + off * math.sin(mid)]]).any()
    # As the turn goes on, the field shrinks to what is left of it.
    later = sf.protective_field(1.0, 2.0, turning(end), yaw=math.radians(-30))
    assert len(later) < len(pieces)


def test_a_small_turn_fields_only_what_its_corners_sweep():
    """A 1 deg turn is fielded by the footprint grown by the margin, not by the whole circle
    a half turn sweeps: a robot standing 0.15 m beside the base leaves it free to make the
    small turn and stops the half turn."""
    beside = [state(0.0, 0.0), state(0.0, -(geo.BASE_WIDTH + 0.15))]
    assert sf.field_violations(beside, [turning(math.radians(1)), IDLE]) == [False, False]
    assert sf.field_violations(beside, [turning(math.pi), IDLE]) == [True, False]


def test_a_turn_that_clears_a_neighbour_is_not_stopped_by_it():
    """paper_factory seed 19, 873 s: troca_3 at (7.28, 21.43), yaw 45 deg, was to turn to
    -1 deg with troca_1 standing at (6.81, 22.50), yaw 180 deg, its outline 0.78 m from
    troca_3's centre, beyond anything a turn sweeps.  A bound of the sweep, the footprint
    grown by the corners' arc on every side, held the turn for 900 s.  0.2 m nearer,
    troca_1 stops the turn either way."""
    for end in (-1.0, 135.0):
        robots = [state(7.28, 21.43, math.radians(45)), state(6.81, 22.50, math.pi)]
        assert sf.field_violations(robots, [turning(math.radians(end)), IDLE]) == [False, False]
        nearer = [robots[0], state(6.81 + 0.2 * 0.40, 22.50 - 0.2 * 0.91, math.pi)]
        assert sf.field_violations(nearer, [turning(math.radians(end)), IDLE]) == [True, False]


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
    apart = [state(5.0, 5.0), state(5.0, 5.0 + sf.TURN_REACH + geo.BASE_WIDTH / 2 + 0.01)]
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
