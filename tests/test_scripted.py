"""The scripted controller: pose_in_robot, route_moves, tour_script, advance and the LeafSystem."""

import math

import pytest
from pydrake.systems.analysis import Simulator

from troca_drake import robot_geometry as geo
from troca_drake.factory import known_map
from troca_drake.interfaces import (FAILED, RUNNING, SUCCEEDED, ActionFeedback, MoveToPosition,
                                    PickCommand, PlaceCommand, yaw_of_pose7)
from troca_drake.scenario import location_by_name
from troca_drake.systems import scripted as sc
from troca_drake.systems.base_driver import plan_move
from troca_drake.systems.robot import wrap_angle


@pytest.fixture(scope="module")
def grid(one_cell):
    return known_map(one_cell)


@pytest.fixture(scope="module")
def script(one_cell, grid):
    return sc.tour_script(one_cell, 0, grid)


def test_pose_in_robot():
    p = sc.pose_in_robot((1.0, 2.0, math.pi / 2), (1.0, 3.0, 0.5, math.pi / 2))
    assert p[:3] == pytest.approx((1.0, 0.0, 0.5), abs=1e-12)
    assert yaw_of_pose7(p) == pytest.approx(0.0, abs=1e-12)
    p = sc.pose_in_robot((0.0, 0.0, 0.0), (0.3, -0.2, 0.4, 1.0))
    assert p[:3] == pytest.approx((0.3, -0.2, 0.4))
    assert yaw_of_pose7(p) == pytest.approx(1.0)
    p = sc.pose_in_robot((2.0, 2.0, math.pi), (1.0, 2.5, 0.0, 0.0))
    assert p[:3] == pytest.approx((1.0, -0.5, 0.0), abs=1e-12)
    assert abs(wrap_angle(yaw_of_pose7(p) - math.pi)) < 1e-12


def test_pose_in_robot_at_an_approach_pose_is_straight_ahead(one_cell):
    for loc in location_by_name(one_cell).values():
        p = sc.pose_in_robot(loc.approach, loc.grasp)
        assert p[:3] == pytest.approx((geo.APPROACH_STANDOFF, 0.0, loc.grasp[2]), abs=1e-9)
        # The package's front faces the robot.
        assert abs(wrap_angle(yaw_of_pose7(p) - math.pi)) < 1e-9


def _free(grid, x, y):
    return grid.is_free(grid.cell_of(x, y))


@pytest.mark.parametrize("start, goal_name", [((6.0, 5.0), "a_in"), ((6.0, 5.0), "shelf_1.L2S2"),
                                              ((2.0, 3.55), "a_out"), ((9.0, 2.0), "shelf_1.L0S0")])
def test_route_moves_end_at_the_goal_with_a_straight_final_approach(one_cell, grid, start, goal_name):
    goal = location_by_name(one_cell)[goal_name].approach
    moves = sc.route_moves(grid, start, goal)
    assert all(m.kind == "move" for m in moves) and len(moves) >= 2
    assert moves[-1].pose == pytest.approx(goal, abs=0)       # exactly the goal
    # The move before it stops FINAL_APPROACH behind the goal, on its axis.
    px, py, _ = moves[-2].pose
    gx, gy, gyaw = goal
    assert (gx - px, gy - py) == pytest.approx((sc.FINAL_APPROACH * math.cos(gyaw),
                                                sc.FINAL_APPROACH * math.sin(gyaw)), abs=1e-9)
    # So the driver's final move is a turn, then a straight drive with no final turn.
    plan = plan_move(MoveToPosition(1, *goal), moves[-2].pose, 0.0)
    assert plan.distance == pytest.approx(sc.FINAL_APPROACH)
    assert abs(plan.turn2) < 1e-9
    # Each intermediate move faces along its own leg (so the driver never turns before driving
    # more than needed) and every waypoint before the approach is in free space.
    prev = start
    for m in moves[:-1]:
        x, y, th = m.pose
        assert th == pytest.approx(math.atan2(y - prev[1], x - prev[0]))
        assert _free(grid, x, y)
        prev = (x, y)


def test_route_moves_without_a_route_raises(one_cell, grid):
    # Inside the cell, no free space near: no route.
    with pytest.raises(ValueError, match="no route"):
        sc.route_moves(grid, (6.0, 5.0), (1.0, 1.0, 0.0))


KIND_CODES = {"move": "m", "pick": "k", "place": "p", "wait": "w", "dwell": "d", "loop": "l"}


def _kinds(script):
    return "".join(KIND_CODES[s.kind] for s in script)


def test_tour_script_on_one_cell(one_cell, script):
    import re
    kinds = _kinds(script)
    # Drive, pick, drive, place, drive to the charger; then wait there (or dwell and patrol for ever).
    assert re.fullmatch(r"m+km+pm+(w|d(w|m+l))", kinds), kinds
    locs = location_by_name(one_cell)
    i_pick, i_place = kinds.index("k"), kinds.index("p")
    source, charger = locs["a_in"], one_cell.chargers[0]
    assert script[i_pick - 1].pose == pytest.approx(source.approach)
    pick = script[i_pick]
    assert pick.pose == pytest.approx(sc.pose_in_robot(source.approach, source.grasp))
    assert pick.slot == 0 and "200" in pick.note
    # A failed pick skips the drive to the shelf and the place: it jumps to the charger leg.
    assert pick.on_fail == i_place + 1
    place = script[i_place]
    target = locs[place.note.split()[-1]]
    assert target.kind == "shelf_slot" and target.name != "shelf_1.L0S0"   # a free slot
    assert script[i_place - 1].pose == pytest.approx(target.approach)
    assert place.pose == pytest.approx(sc.pose_in_robot(target.approach, target.grasp))
    assert place.slot == 0 and place.on_fail == -1
    # The charger leg ends docked, exactly at the dock pose.
    end_of_charger_leg = re.match(r"m+km+pm+", kinds).end() - 1
    cx, cy, cyaw = charger.pose
    assert script[end_of_charger_leg].pose == pytest.approx((cx, cy, math.radians(cyaw)))
    if script[-1].kind == "loop":
        # The patrol loops back to a move after the dwell, never into the tour.
        assert script[end_of_charger_leg + 1].kind == "dwell"
        assert end_of_charger_leg + 1 < script[-1].slot < len(script) - 1
        assert script[script[-1].slot].kind == "move"


def test_tour_script_without_work(one_cell, grid):
    import dataclasses
    import re
    no_packages = dataclasses.replace(one_cell, packages=[])
    kinds = _kinds(sc.tour_script(no_packages, 0, grid))
    assert re.fullmatch(r"m+(w|d(w|m+l))", kinds), kinds
    nothing = dataclasses.replace(one_cell, packages=[], chargers=[])
    kinds = _kinds(sc.tour_script(nothing, 0, grid))
    assert "k" not in kinds and "p" not in kinds and "d" not in kinds
    assert kinds[-1] in "wl"


# ---------------------------------------------------------------- advance

NO_FB = ActionFeedback("move")
NO_ARM = ActionFeedback("pick")

SCRIPT = (sc.Step("move", (1.0, 2.0, 0.0)),
          sc.Step("pick", (0.8, 0.0, 0.6, 0, 0, 0, 1), slot=1, on_fail=4),
          sc.Step("move", (3.0, 2.0, 0.0)),
          sc.Step("place", (0.8, 0.0, 0.3, 0, 0, 0, 1), slot=1),
          sc.Step("move", (5.0, 5.0, 0.0)),
          sc.Step("wait"))


def test_advance_issues_and_waits_for_its_own_feedback():
    s = sc.advance(sc.ScriptState(), SCRIPT, 0.0, NO_FB, NO_ARM)
    assert s.move == MoveToPosition(1, 1.0, 2.0, 0.0) and s.issued_step == 0 and s.next_request_id == 2
    # Old or running feedback: no change (the very same state).
    for fb in (NO_FB, ActionFeedback("move", 1, RUNNING), ActionFeedback("move", 7, SUCCEEDED)):
        assert sc.advance(s, SCRIPT, 0.1, fb, NO_ARM) is s
    # The arm's feedback does not conclude a move.
    assert sc.advance(s, SCRIPT, 0.1, NO_FB, ActionFeedback("pick", 1, SUCCEEDED)) is s
    s = sc.advance(s, SCRIPT, 0.2, ActionFeedback("move", 1, SUCCEEDED), NO_ARM)
    assert (s.step, s.succeeded, s.failed) == (1, 1, 0)
    s = sc.advance(s, SCRIPT, 0.3, ActionFeedback("move", 1, SUCCEEDED), NO_ARM)
    assert s.arm == PickCommand(2, SCRIPT[1].pose, 1) and s.issued_step == 1
    assert s.move == MoveToPosition(1, 1.0, 2.0, 0.0)    # the last move command stays out


def test_advance_through_success_to_wait():
    s = sc.ScriptState()
    for k in range(20):
        move_fb = ActionFeedback("move", s.move.request_id, SUCCEEDED) if s.move else NO_FB
        arm_fb = ActionFeedback("pick", s.arm.request_id, SUCCEEDED) if s.arm else NO_ARM
        s = sc.advance(s, SCRIPT, 0.1 * k, move_fb, arm_fb)
    assert SCRIPT[s.step].kind == "wait"
    assert (s.succeeded, s.failed) == (5, 0)
    assert s.move == MoveToPosition(5, 5.0, 5.0, 0.0)
    assert s.arm == PlaceCommand(4, 1, SCRIPT[3].pose)
    # Waiting is final.
    assert sc.advance(s, SCRIPT, 99.0, NO_FB, NO_ARM) is s


def _step_with(s, outcome_of):
    """One advance where the feedback of the current command is outcome_of(kind)."""
    step = SCRIPT[s.step]
    move_fb = ActionFeedback("move", s.move.request_id, outcome_of("move") if step.kind == "move" else SUCCEEDED) \
        if s.move else NO_FB
    arm_fb = ActionFeedback("pick", s.arm.request_id, outcome_of(step.kind)) if s.arm else NO_ARM
    return sc.advance(s, SCRIPT, 0.0, move_fb, arm_fb)


def test_a_failed_pick_jumps_past_its_place():
    s = sc.ScriptState()
    outcome = lambda kind: FAILED if kind == "pick" else SUCCEEDED
    visited = []
    for _ in range(20):
        s = _step_with(s, outcome)
        if not visited or visited[-1] != s.step:
            visited.append(s.step)
    assert visited == [0, 1, 4, 5]
    assert (s.succeeded, s.failed) == (2, 1)
    assert s.arm.request_id == 2 and isinstance(s.arm, PickCommand)   # no place was ever sent


def test_a_failed_move_goes_on_to_the_next_step():
    s = sc.ScriptState()
    outcome = lambda kind: FAILED if kind == "move" else SUCCEEDED
    visited = []
    for _ in range(30):
        s = _step_with(s, outcome)
        if not visited or visited[-1] != s.step:
            visited.append(s.step)
    assert visited == [0, 1, 2, 3, 4, 5]
    assert (s.succeeded, s.failed) == (2, 3)


def test_advance_dwell_and_loop():
    if not hasattr(sc.Step("dwell"), "seconds"):
        pytest.skip("no dwell/loop steps")
    script = (sc.Step("move", (1.0, 2.0, 0.0)), sc.Step("dwell", seconds=5.0),
              sc.Step("move", (3.0, 2.0, 0.0)), sc.Step("loop", slot=1))
    s = sc.advance(sc.ScriptState(), script, 0.0, NO_FB, NO_ARM)
    s = sc.advance(s, script, 1.0, ActionFeedback("move", 1, SUCCEEDED), NO_ARM)
    assert s.step == 1
    s = sc.advance(s, script, 2.0, NO_FB, NO_ARM)            # the dwell starts at t = 2
    for t in (2.5, 4.0, 6.9):
        assert sc.advance(s, script, t, NO_FB, NO_ARM).step == 1
    s = sc.advance(s, script, 7.0, NO_FB, NO_ARM)
    assert s.step == 2
    s = sc.advance(s, script, 7.1, NO_FB, NO_ARM)
    assert s.move == MoveToPosition(2, 3.0, 2.0, 0.0)
    s = sc.advance(s, script, 8.0, ActionFeedback("move", 2, SUCCEEDED), NO_ARM)
    s = sc.advance(s, script, 8.1, NO_FB, NO_ARM)            # the loop jumps back to the dwell
    assert s.step == 1
    s = sc.advance(s, script, 8.2, NO_FB, NO_ARM)
    s = sc.advance(s, script, 13.2, NO_FB, NO_ARM)
    s = sc.advance(s, script, 13.3, ActionFeedback("move", 2, SUCCEEDED), NO_ARM)
    # Round again: a fresh request id, not the old move's success.
    assert s.step == 2 and s.move == MoveToPosition(3, 3.0, 2.0, 0.0)


def test_advance_past_the_end_is_stable():
    s = sc.ScriptState(step=len(SCRIPT))
    assert sc.advance(s, SCRIPT, 0.0, NO_FB, NO_ARM) is s
    assert sc.advance(sc.ScriptState(), (), 0.0, NO_FB, NO_ARM) == sc.ScriptState()


# ---------------------------------------------------------------- the LeafSystem


def test_leaf_issues_commands_from_state():
    controller = sc.ScriptedController("r", SCRIPT, period=0.1)
    assert controller.get_name() == "r.scripted_controller"
    ctx = controller.CreateDefaultContext()
    controller.GetInputPort("move_feedback").FixValue(ctx, NO_FB)
    controller.GetInputPort("arm_feedback").FixValue(ctx, NO_ARM)
    assert controller.GetOutputPort("move_to_position").Eval(ctx) is None
    assert controller.GetOutputPort("arm_command").Eval(ctx) is None
    sim = Simulator(controller, ctx)
    sim.AdvanceTo(0.01)
    assert controller.GetOutputPort("move_to_position").Eval(ctx) == MoveToPosition(1, 1.0, 2.0, 0.0)
    controller.GetInputPort("move_feedback").FixValue(ctx, ActionFeedback("move", 1, RUNNING))
    sim.AdvanceTo(0.51)
    assert controller.progress(ctx).step == 0
    controller.GetInputPort("move_feedback").FixValue(ctx, ActionFeedback("move", 1, SUCCEEDED))
    sim.AdvanceTo(0.71)      # two ticks: conclude the move, issue the pick
    assert controller.progress(ctx).step == 1
    assert controller.GetOutputPort("arm_command").Eval(ctx) == PickCommand(2, SCRIPT[1].pose, 1)
    controller.GetInputPort("arm_feedback").FixValue(ctx, ActionFeedback("pick", 2, FAILED, "no package"))
    sim.AdvanceTo(0.91)
    progress = controller.progress(ctx)
    assert progress.step == 4 and progress.failed == 1
    assert controller.GetOutputPort("move_to_position").Eval(ctx) == MoveToPosition(3, 5.0, 5.0, 0.0)
