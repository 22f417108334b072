"""build(scenario): the exported robot interface, controllers, and the ground-truth boundary."""

import math

import numpy as np
import pytest
import yaml
from pydrake.systems.analysis import Simulator

from troca_drake import interfaces as itf
from troca_drake.factory import build
from troca_drake.scenario import load_scenario
from troca_drake.systems.arm_driver import ArmDriver
from troca_drake.systems.base_driver import BaseDriver
from troca_drake.systems.metrics import FleetMetrics
from troca_drake.systems.packages import PackageCustody
from troca_drake.systems.scripted import ScriptedController


def _two_robots(one_cell_text, **extra):
    raw = yaml.safe_load(one_cell_text)
    second = dict(raw["robots"][0], name="troca_2", tag=41, pose=[6.0, 7.0, 180.0])
    raw["robots"].append(second)
    raw.update(extra)
    return load_scenario(data=yaml.safe_dump(raw))


def _ports(diagram):
    inputs = {diagram.get_input_port(i).get_name() for i in range(diagram.num_input_ports())}
    outputs = {diagram.get_output_port(i).get_name() for i in range(diagram.num_output_ports())}
    return inputs, outputs


def _expected_outputs(names):
    return {f"{r}.{p}" for r in names for p in itf.SENSOR_PORTS} | {"package_custody"}


def test_exports_exactly_the_interface(one_cell_factory):
    inputs, outputs = _ports(one_cell_factory.diagram)
    assert outputs == _expected_outputs(["troca_1"])
    # The scripted controller drives the motion commands; the display and socket are left open.
    assert inputs == {"troca_1.display_text", "troca_1.outbox"}
    assert set(one_cell_factory.controllers) == {"troca_1"}


def test_without_controller_commands_are_exported(one_cell):
    factory = build(one_cell, controller="none")
    inputs, outputs = _ports(factory.diagram)
    assert inputs == {f"troca_1.{p}" for p in itf.COMMAND_PORTS}
    assert outputs == _expected_outputs(["troca_1"])
    assert factory.controllers == {}
    assert not any(isinstance(s, ScriptedController) for s in factory.diagram.GetSystems())


def test_two_robots(one_cell_text):
    scenario = _two_robots(one_cell_text)
    factory = build(scenario)
    inputs, outputs = _ports(factory.diagram)
    assert outputs == _expected_outputs(["troca_1", "troca_2"])
    assert inputs == {f"{r}.{p}" for r in ("troca_1", "troca_2") for p in ("display_text", "outbox")}
    assert set(factory.controllers) == {"troca_1", "troca_2"}
    names = {s.get_name() for s in factory.diagram.GetSystems()}
    for r in ("troca_1", "troca_2"):
        assert {f"{r}.base_driver", f"{r}.arm_driver", f"{r}.battery", f"{r}.display",
                f"{r}.scripted_controller"} <= names
    factory = build(scenario, controller="none")
    inputs, _ = _ports(factory.diagram)
    assert inputs == {f"{r}.{p}" for r in ("troca_1", "troca_2") for p in itf.COMMAND_PORTS}


def test_unknown_controllers_are_refused(one_cell):
    with pytest.raises(ValueError, match="unknown controller"):
        build(one_cell, controller="magic")


def test_no_controller_input_is_connected_to_ground_truth(one_cell_text):
    factory = build(_two_robots(one_cell_text))
    plant, custody = factory.plant, factory.custody
    connections = factory.diagram.connection_map()
    checked = 0
    allowed = {(BaseDriver, "move_feedback"), (ArmDriver, "arm_feedback")}
    for (dst, dst_index), (src, src_index) in connections.items():
        if not isinstance(dst, ScriptedController):
            continue
        checked += 1
        src_port = src.get_output_port(src_index).get_name()
        assert src is not plant and src is not custody and not isinstance(src, (PackageCustody, FleetMetrics)), \
            f"{dst.get_name()}.{dst.get_input_port(dst_index).get_name()} <- {src.get_name()}.{src_port}"
        assert (type(src), src_port) in allowed
        # ...and from its own robot's driver.
        assert src.get_name().split(".")[0] == dst.get_name().split(".")[0]
    assert checked == 2 * 2     # two feedback inputs per controller, all connected
    # The controllers' outputs go only to their own robot's command inputs (and loggers).
    for (dst, dst_index), (src, src_index) in connections.items():
        if isinstance(src, ScriptedController) and isinstance(dst, (BaseDriver, ArmDriver)):
            assert src.get_name().split(".")[0] == dst.get_name().split(".")[0]
            assert dst.get_input_port(dst_index).get_name() in ("move_to_position", "arm_command")


def test_interface_outputs_come_from_the_hardware(one_cell_factory):
    f = one_cell_factory
    hw = f.robots["troca_1"]
    assert hw.outputs["move_feedback"].get_system() is hw.base_driver
    assert hw.outputs["odometry"].get_system() is hw.base_driver
    assert hw.outputs["arm_feedback"].get_system() is hw.arm_driver
    assert hw.outputs["battery"].get_system() is hw.battery
    assert hw.outputs["slot_occupancy"].get_system() is f.custody
    assert hw.outputs["slot_occupancy"].get_name() == "troca_1.slot_occupancy"
    assert hw.outputs["protective_stop"].get_name() == "troca_1.protective_stop"
    assert set(hw.outputs) == set(itf.SENSOR_PORTS)


def test_default_context_reads_the_interface(one_cell_factory, one_cell):
    d = one_cell_factory.diagram
    ctx = d.CreateDefaultContext()
    d.GetInputPort("troca_1.display_text").FixValue(ctx, itf.DisplayText())
    x, y, yaw_deg = one_cell.robots[0].pose
    assert d.GetOutputPort("troca_1.odometry").Eval(ctx) == pytest.approx([x, y, math.radians(yaw_deg)])
    assert d.GetOutputPort("troca_1.battery").Eval(ctx)[0] == pytest.approx(one_cell.robots[0].battery.initial)
    assert d.GetOutputPort("troca_1.slot_occupancy").Eval(ctx) == pytest.approx(np.zeros(4))
    assert d.GetOutputPort("troca_1.protective_stop").Eval(ctx) == pytest.approx([0.0])
    fb = d.GetOutputPort("troca_1.move_feedback").Eval(ctx)
    assert isinstance(fb, itf.ActionFeedback) and fb.request_id == 0
    custody = d.GetOutputPort("package_custody").Eval(ctx)
    assert [c.holder for c in custody.packages] == [p.location for p in one_cell.packages]


def test_commanding_through_the_exported_interface(one_cell):
    factory = build(one_cell, controller="none")
    d = factory.diagram
    sim = Simulator(d)
    ctx = sim.get_mutable_context()
    d.GetInputPort("troca_1.move_to_position").FixValue(ctx, itf.MoveToPosition(1, 7.0, 5.0, math.pi / 2))
    d.GetInputPort("troca_1.arm_command").FixValue(ctx, None)
    d.GetInputPort("troca_1.display_text").FixValue(ctx, itf.DisplayText(("hello",)))
    sim.Initialize()
    while ctx.get_time() < 12.0:
        sim.AdvanceTo(ctx.get_time() + 0.5)
        fb = d.GetOutputPort("troca_1.move_feedback").Eval(ctx)
        if fb.request_id == 1 and fb.concluded:
            break
    assert (fb.status, fb.request_id) == (itf.SUCCEEDED, 1), fb.reason
    odo = d.GetOutputPort("troca_1.odometry").Eval(ctx)
    assert math.hypot(odo[0] - 7.0, odo[1] - 5.0) < 0.05    # drifting odometry, but close after 1 m
    hw = factory.robots["troca_1"]
    shown = hw.display.GetOutputPort("shown_text").Eval(hw.display.GetMyContextFromRoot(ctx))
    assert shown.lines == ("hello",)
    assert d.GetOutputPort("troca_1.battery").Eval(ctx)[0] < one_cell.robots[0].battery.initial
