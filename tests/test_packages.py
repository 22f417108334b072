"""Package custody: apply_event for every event kind, unaccounted, and the PackageCustody
LeafSystem with fixed body poses and gripper events."""

import math

import numpy as np
import pytest
from pydrake.geometry import SceneGraph
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from troca_drake import robot_geometry as geo
from troca_drake.scenario import locations
from troca_drake.systems import packages as pk
from troca_drake.systems.arm_driver import (GRASP_AT, RELEASE_AT, RELEASE_TO_SLOT, TAKE_FROM_SLOT,
                                            GripperEvent, GripperStatus)
from troca_drake.systems.robot import RobotHandles, X_world_base
from troca_drake.systems.scripted import pose_in_robot

ROBOT = "troca_1"


@pytest.fixture(scope="module")
def layout(one_cell):
    locs = {loc.name: loc for loc in locations(one_cell)}
    info = tuple(pk.PackageInfo(p.tag, p.destination) for p in one_cell.packages)
    # A stand-in for the plant's body poses: index 0 the base, index 1 the tool body.
    handles = RobotHandles(ROBOT, None, None, base_body_index=0, tcp_body_index=1, X_TcpBody=RigidTransform())
    return one_cell, locs, info, handles


def initial(one_cell):
    return pk.CustodyState(tuple(pk.Custody("location", p.location) for p in one_cell.packages),
                           (GripperStatus(),), destinations=tuple(p.destination for p in one_cell.packages))


def at_approach(locs, name, dx=0.0, dy=0.0):
    """(X_WB, tcp_in_base) of a robot at the approach pose of `name`, aiming at its grasp point."""
    loc = locs[name]
    X_WB = X_world_base(*loc.approach)
    tcp = list(pose_in_robot(loc.approach, loc.grasp)[:3])
    tcp[0] += dx
    tcp[1] += dy
    return X_WB, tuple(tcp)


def apply(layout, state, kind, seq, X_WB=RigidTransform(), tcp=(0.0, 0.0, 0.0), slot=0, commanded=None):
    """apply_event with the tool centre point really at `tcp` (base frame); the event may
    carry a different `commanded` point."""
    one_cell, locs, info, handles = layout
    p_tcp = X_WB.multiply(np.array(tcp, dtype=float))
    body = [X_WB, RigidTransform(p_tcp)]
    event = GripperEvent(seq, kind, slot, tuple(commanded) if commanded is not None else tcp)
    return pk.apply_event(state, 0, ROBOT, event, X_WB, p_tcp, locs, info,
                          lambda: pk.package_world_poses(state, locs, [handles], body))


def test_grasp_at_a_package_takes_it_into_the_gripper(layout):
    one_cell, locs, info, _ = layout
    state = initial(one_cell)
    X, tcp = at_approach(locs, "a_in", dx=0.02)     # 2 cm off: within tolerance
    new = apply(layout, state, GRASP_AT, 1, X, tcp)
    assert new.statuses[0] == GripperStatus(1, True, "")
    assert new.packages[0] == pk.Custody("gripper", ROBOT, origin="a_in")
    assert new.packages[1] == state.packages[1]
    assert (new.picks, new.failed_picks, new.places) == (0, 0, 0)   # a pick counts once in a slot
    assert state.packages[0].kind == "location"                     # input not mutated


def test_grasp_at_nothing_fails_and_leaves_the_package(layout):
    one_cell, locs, _, _ = layout
    state = initial(one_cell)
    X, tcp = at_approach(locs, "a_in", dx=0.05)
    new = apply(layout, state, GRASP_AT, 4, X, tcp)
    status = new.statuses[0]
    assert (status.seq, status.success) == (4, False)
    assert status.reason.startswith(f"no package within {geo.PICK_TOLERANCE * 100:.0f} cm")
    assert "package 200" in status.reason and "5.0 cm" in status.reason
    assert new.packages == state.packages
    assert new.failed_picks == 1 and new.picks == 0
    # At an empty spot (a_out): failed as well.
    X, tcp = at_approach(locs, "a_out")
    assert not apply(layout, state, GRASP_AT, 5, X, tcp).statuses[0].success


def test_custody_decides_at_the_real_tool_centre_point(layout):
    one_cell, locs, _, _ = layout
    X, tcp = at_approach(locs, "a_in")
    X_off, off = at_approach(locs, "a_in", dx=0.06)
    # Commanded at the package, but the gripper really is 6 cm short: no pick.
    missed = apply(layout, initial(one_cell), GRASP_AT, 1, X, off, commanded=tcp)
    assert not missed.statuses[0].success and missed.packages[0].kind == "location"
    # Commanded 6 cm off, but the gripper really is at the package: picked.
    got = apply(layout, initial(one_cell), GRASP_AT, 1, X, tcp, commanded=off)
    assert got.statuses[0].success and got.packages[0].kind == "gripper"


def test_grasp_with_a_full_gripper_fails(layout):
    one_cell, locs, _, _ = layout
    X, tcp = at_approach(locs, "a_in")
    held = apply(layout, initial(one_cell), GRASP_AT, 1, X, tcp)
    X2, tcp2 = at_approach(locs, "shelf_1.L0S0")
    new = apply(layout, held, GRASP_AT, 2, X2, tcp2)
    assert not new.statuses[0].success and "already holds package 200" in new.statuses[0].reason
    assert new.packages == held.packages


def test_release_to_slot_and_take_from_slot(layout):
    one_cell, locs, _, _ = layout
    state = initial(one_cell)
    empty = apply(layout, state, RELEASE_TO_SLOT, 1, slot=0)
    assert empty.statuses[0] == GripperStatus(1, False, "gripper is empty")
    X, tcp = at_approach(locs, "a_in")
    held = apply(layout, state, GRASP_AT, 2, X, tcp)
    stowed = apply(layout, held, RELEASE_TO_SLOT, 3, slot=2)
    assert stowed.statuses[0] == GripperStatus(3, True, "")
    assert stowed.packages[0] == pk.Custody("slot", ROBOT, slot=2, origin="a_in")
    assert stowed.picks == 1
    # Take it out again, then try to put it into... its own (now free) slot and an occupied one.
    none = apply(layout, stowed, TAKE_FROM_SLOT, 4, slot=1)
    assert none.statuses[0] == GripperStatus(4, False, "slot 1 is empty")
    taken = apply(layout, stowed, TAKE_FROM_SLOT, 5, slot=2)
    assert taken.statuses[0].success and taken.packages[0] == pk.Custody("gripper", ROBOT, origin="a_in")
    # Fill slot 1 with the other package, then a release into slot 1 is refused.
    X2, tcp2 = at_approach(locs, "shelf_1.L0S0")
    s = apply(layout, stowed, GRASP_AT, 6, X2, tcp2)
    s = apply(layout, s, RELEASE_TO_SLOT, 7, slot=1)
    assert s.packages[1] == pk.Custody("slot", ROBOT, slot=1, origin="shelf_1.L0S0") and s.picks == 2
    s = apply(layout, s, TAKE_FROM_SLOT, 8, slot=2)
    refused = apply(layout, s, RELEASE_TO_SLOT, 9, slot=1)
    assert refused.statuses[0] == GripperStatus(9, False, "slot 1 already holds package 201")
    assert refused.packages == s.packages
    # A full gripper cannot take from a slot.
    full = apply(layout, s, TAKE_FROM_SLOT, 10, slot=1)
    assert not full.statuses[0].success and "already holds package 200" in full.statuses[0].reason


def _holding(layout, package_location="a_in"):
    one_cell, locs, _, _ = layout
    X, tcp = at_approach(locs, package_location)
    s = apply(layout, initial(one_cell), GRASP_AT, 1, X, tcp)
    s = apply(layout, s, RELEASE_TO_SLOT, 2, slot=0)
    return apply(layout, s, TAKE_FROM_SLOT, 3, slot=0)


def test_release_at_a_free_destination_delivers(layout):
    _, locs, _, _ = layout
    s = _holding(layout)
    X, tcp = at_approach(locs, "shelf_1.L1S1", dy=0.01)
    placed = apply(layout, s, RELEASE_AT, 4, X, tcp)
    assert placed.statuses[0] == GripperStatus(4, True, "")
    assert placed.packages[0] == pk.Custody("location", "shelf_1.L1S1")
    assert (placed.places, placed.deliveries, placed.delivered_to_destination) == (1, 1, 1)


def test_release_at_another_free_location_delivers_but_not_to_destination(layout):
    _, locs, _, _ = layout
    s = _holding(layout)
    placed = apply(layout, s, RELEASE_AT, 4, *at_approach(locs, "a_out"))
    assert placed.packages[0] == pk.Custody("location", "a_out")
    assert (placed.places, placed.deliveries, placed.delivered_to_destination) == (1, 1, 0)


def test_release_back_at_the_origin_is_no_delivery(layout):
    _, locs, _, _ = layout
    s = _holding(layout)
    placed = apply(layout, s, RELEASE_AT, 4, *at_approach(locs, "a_in"))
    assert placed.packages[0] == pk.Custody("location", "a_in")
    assert (placed.places, placed.deliveries) == (1, 0)


def test_release_at_an_occupied_location_or_nowhere_leaves_it_loose(layout):
    _, locs, _, _ = layout
    s = _holding(layout)
    # shelf_1.L0S0 holds package 201: not a free location.
    X, tcp = at_approach(locs, "shelf_1.L0S0")
    loose = apply(layout, s, RELEASE_AT, 4, X, tcp)
    c = loose.packages[0]
    assert c.kind == "loose" and c.origin == "a_in" and len(c.pose) == 4
    p = X.multiply(np.array(tcp))
    assert c.pose[:3] == pytest.approx(list(p))
    assert c.pose[3] == pytest.approx(locs["shelf_1.L0S0"].approach[2])
    status = loose.statuses[0]
    assert status.success and status.reason == "placed away from any free location"
    assert (loose.places, loose.deliveries) == (1, 0)
    # Far from everything: also loose; and a loose package can be picked up again.
    X2 = X_world_base(6.0, 5.0, 0.0)
    loose2 = apply(layout, s, RELEASE_AT, 5, X2, (0.8, 0.0, 0.3))
    assert loose2.packages[0].kind == "loose"
    regrab = apply(layout, loose2, GRASP_AT, 6, X2, (0.8, 0.0, 0.3))
    assert regrab.statuses[0].success
    assert regrab.packages[0] == pk.Custody("gripper", ROBOT, origin="a_in")


def test_release_at_with_an_empty_gripper_and_unknown_kind_fail(layout):
    one_cell, locs, _, _ = layout
    s = initial(one_cell)
    new = apply(layout, s, RELEASE_AT, 1, *at_approach(locs, "a_out"))
    assert new.statuses[0] == GripperStatus(1, False, "gripper is empty") and new.places == 0
    odd = apply(layout, s, "teleport", 2)
    assert not odd.statuses[0].success and "teleport" in odd.statuses[0].reason
    assert odd.packages == s.packages


def test_unaccounted(layout):
    one_cell, locs, _, _ = layout
    robots, slots = [ROBOT], {ROBOT: 4}
    assert pk.unaccounted(initial(one_cell), locs, robots, slots) == 0
    assert pk.unaccounted(_holding(layout), locs, robots, slots) == 0

    def count(*custodies):
        return pk.unaccounted(pk.CustodyState(custodies, (GripperStatus(),)), locs, robots, slots)

    assert count(pk.Custody("location", "a_in"), pk.Custody("location", "a_in")) == 1        # duplicate
    assert count(pk.Custody("slot", ROBOT, 1), pk.Custody("slot", ROBOT, 1)) == 1
    assert count(pk.Custody("gripper", ROBOT), pk.Custody("gripper", ROBOT)) == 1
    assert count(pk.Custody("slot", ROBOT, 0), pk.Custody("slot", ROBOT, 1)) == 0
    assert count(pk.Custody("location", "nowhere")) == 1
    assert count(pk.Custody("slot", ROBOT, 4)) == 1 and count(pk.Custody("slot", ROBOT, -1)) == 1
    assert count(pk.Custody("slot", "ghost", 0)) == 1 and count(pk.Custody("gripper", "ghost")) == 1
    assert count(pk.Custody("loose", "", pose=(1.0, 2.0))) == 1
    assert count(pk.Custody("loose", "", pose=(1.0, 2.0, 0.3, 0.0))) == 0
    assert count(pk.Custody("floating", "")) == 1


def test_package_world_poses(layout):
    one_cell, locs, _, handles = layout
    X_WB = X_world_base(6.0, 5.0, math.pi / 2)
    X_tool = RigidTransform([1.0, 2.0, 0.7])
    state = pk.CustodyState((pk.Custody("location", "a_in"), pk.Custody("slot", ROBOT, 3)), (GripperStatus(),))
    poses = pk.package_world_poses(state, locs, [handles], [X_WB, X_tool])
    assert poses[0].translation() == pytest.approx(list(locs["a_in"].grasp[:3]))
    assert poses[1].translation() == pytest.approx(list(X_WB.multiply(np.array(geo.slot_pose_in_base(3)))))
    state = pk.CustodyState((pk.Custody("gripper", ROBOT), pk.Custody("loose", "", pose=(1, 1, 0.2, 0.5))),
                            (GripperStatus(),))
    poses = pk.package_world_poses(state, locs, [handles], [X_WB, X_tool])
    assert poses[0].translation() == pytest.approx([1.0, 2.0, 0.7])
    assert poses[1].translation() == pytest.approx([1.0, 1.0, 0.2])


# ---------------------------------------------------------------- the LeafSystem


@pytest.fixture()
def custody_system(layout, tmp_path):
    from troca_drake.systems import tags
    one_cell, locs, _, handles = layout
    _, dictionary = tags.dictionary_for(999)
    sg = SceneGraph()
    system = pk.PackageCustody(sg, one_cell.packages, tuple(locs.values()), [handles], {ROBOT: 4},
                               dictionary, str(tmp_path))
    ctx = system.CreateDefaultContext()
    X = X_world_base(*locs["a_in"].approach)
    # Body 0: the base at a_in's approach pose; body 1: the tool, at a_in's grasp point.
    system.GetInputPort("body_poses").FixValue(ctx, [X, RigidTransform(list(locs["a_in"].grasp[:3]))])
    system.GetInputPort(f"{ROBOT}.gripper_event").FixValue(ctx, None)
    return system, ctx, sg


def test_leaf_registers_package_geometry(custody_system):
    from troca_drake.systems import tags
    system, _, sg = custody_system
    inspector = sg.model_inspector()
    names = {inspector.GetName(g) for g in inspector.GetAllGeometryIds()}
    for tag in (200, 201):
        assert {f"package_{tag}", tags.tag_geometry_name(f"package_{tag}", tag, "top"),
                tags.tag_geometry_name(f"package_{tag}", tag, "front")} <= names
        assert tags.tag_id_of_geometry(tags.tag_geometry_name(f"package_{tag}", tag, "top")) == tag
    assert inspector.num_frames() == 1 + 2     # the world frame + one per package


def test_leaf_outputs_follow_events(custody_system, layout):
    system, ctx, _ = custody_system
    one_cell, locs, _, _ = layout
    sim = Simulator(system, ctx)
    sim.AdvanceTo(0.01)
    custody = system.GetOutputPort("custody").Eval(ctx)
    assert custody == initial(one_cell)
    assert system.GetOutputPort(f"{ROBOT}.gripper_status").Eval(ctx) == GripperStatus(0, True, "")
    assert system.GetOutputPort(f"{ROBOT}.slot_occupancy").Eval(ctx) == pytest.approx([0, 0, 0, 0])
    fpv = system.GetOutputPort("geometry_pose").Eval(ctx)
    assert len(fpv.ids()) == 2

    event_port = system.GetInputPort(f"{ROBOT}.gripper_event")
    _, tcp = at_approach(locs, "a_in")
    event_port.FixValue(ctx, GripperEvent(1, GRASP_AT, 1, tcp))
    sim.AdvanceTo(0.06)
    assert system.GetOutputPort(f"{ROBOT}.gripper_status").Eval(ctx) == GripperStatus(1, True, "")
    assert system.GetOutputPort("custody").Eval(ctx).packages[0].kind == "gripper"
    # The same seq again is not re-applied (a second grasp would fail: the gripper is full).
    sim.AdvanceTo(0.21)
    assert system.GetOutputPort(f"{ROBOT}.gripper_status").Eval(ctx) == GripperStatus(1, True, "")
    event_port.FixValue(ctx, GripperEvent(2, RELEASE_TO_SLOT, 3, (0.0, 0.0, 0.0)))
    sim.AdvanceTo(0.26)
    assert system.GetOutputPort(f"{ROBOT}.gripper_status").Eval(ctx) == GripperStatus(2, True, "")
    assert system.GetOutputPort(f"{ROBOT}.slot_occupancy").Eval(ctx) == pytest.approx([0, 0, 0, 1])
    custody = system.GetOutputPort("custody").Eval(ctx)
    assert custody.picks == 1 and system.unaccounted(custody) == 0
    # The package's geometry now rides in slot 3 of the base.
    fpv = system.GetOutputPort("geometry_pose").Eval(ctx)
    X = X_world_base(*locs["a_in"].approach)
    frame0 = sorted(fpv.ids(), key=lambda f: f.get_value())[0]
    assert fpv.value(frame0).translation() == pytest.approx(list(X.multiply(np.array(geo.slot_pose_in_base(3)))))
    # A failing event echoes its seq with the reason.
    event_port.FixValue(ctx, GripperEvent(3, RELEASE_TO_SLOT, 0, (0.0, 0.0, 0.0)))
    sim.AdvanceTo(0.31)
    assert system.GetOutputPort(f"{ROBOT}.gripper_status").Eval(ctx) == GripperStatus(3, False, "gripper is empty")


def test_release_to_a_slot_that_does_not_exist_is_refused(layout):
    one_cell, locs, _, _ = layout
    X, tcp = at_approach(locs, "a_in")
    held = apply(layout, initial(one_cell), GRASP_AT, 1, X, tcp)
    new = apply(layout, held, RELEASE_TO_SLOT, 2, slot=7)
    assert pk.unaccounted(new, locs, [ROBOT], {ROBOT: 4}) == 0
    assert not new.statuses[0].success and new.packages == held.packages
