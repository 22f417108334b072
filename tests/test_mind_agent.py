"""One TROCA agent Diagram (paper Fig. 3): it talks to its robot through the robot interface only."""

from __future__ import annotations

import pytest

from troca_drake import factory
from troca_drake.interfaces import COMMAND_PORTS, SENSOR_PORTS, DisplayText
from troca_drake.mind.agent import MONITOR_PORTS, STAGE_STEP, troca_agent
from troca_drake.mind.codelet import Codelet

# Names that would mean the mind reads the simulator's truth instead of its senses.
GROUND_TRUTH_WORDS = ("state", "pose", "position", "velocit", "body", "query", "custody", "contact", "truth")


def names(system, kind):
    count = system.num_input_ports() if kind == "input" else system.num_output_ports()
    get = system.get_input_port if kind == "input" else system.get_output_port
    return [get(k).get_name() for k in range(count)]


@pytest.fixture(scope="module")
def agent(one_cell):
    return troca_agent(one_cell, 0, factory.known_map(one_cell), factory.static_map(one_cell))


def test_agent_ports_are_the_robot_interface(agent, one_cell):
    assert agent.get_name() == one_cell.robots[0].name
    inputs = names(agent, "input")
    assert len(inputs) == len(set(inputs))
    assert set(inputs) <= set(SENSOR_PORTS)
    # the SLAM pose is the robot's estimate, an interface output; nothing else pose-like is read
    assert [n for n in inputs if any(w in n for w in GROUND_TRUTH_WORDS) and n != "slam_pose"] == []
    assert {"aruco_json", "scan_front", "scan_back", "inbox", "battery", "slam_pose"} <= set(inputs)
    outputs = names(agent, "output")
    assert sorted(outputs) == sorted(COMMAND_PORTS + MONITOR_PORTS)
    assert set(MONITOR_PORTS) == {"mind.drives", "mind.plan"}


def test_agent_runs_one_cycle_on_fixed_sensor_values(agent):
    import numpy as np
    from troca_drake.interfaces import ActionFeedback, LaserScan

    ctx = agent.CreateDefaultContext()
    values = {"aruco_json": "[[],[]]", "scan_front": LaserScan(ranges=(np.inf,) * 541),
              "scan_back": LaserScan(ranges=(np.inf,) * 541), "inbox": (), "battery": [0.8],
              "slam_pose": [6.0, 5.0, 0.0], "slam_degraded": [0.0], "move_feedback": ActionFeedback("move"),
              "arm_feedback": ActionFeedback("pick"), "slot_occupancy": [0.0, 0.0, 0.0, 0.0]}
    for name in names(agent, "input"):
        agent.GetInputPort(name).FixValue(ctx, values[name])
    agent.ExecuteForcedEvents(ctx, publish=False)
    assert agent.GetOutputPort("mind.drives").Eval(ctx).shape == (8,)
    assert agent.GetOutputPort("mind.plan").Eval(ctx).shape == (2,)
    assert isinstance(agent.GetOutputPort("display_text").Eval(ctx), DisplayText)


def test_in_the_factory_every_agent_input_is_fed_by_a_robot_interface_output(one_cell):
    f = factory.build(one_cell, controller="troca")
    robot = one_cell.robots[0].name
    agent = f.controllers[robot]
    assert agent.get_name() == robot
    assert set(f.robots[robot].outputs) <= set(SENSOR_PORTS)
    connections = f.diagram.connection_map()
    interface = {(port.get_system().get_name(), int(port.get_index())): name
                 for name, port in f.robots[robot].outputs.items()}
    plant_name = f.plant.get_name()
    fed = {}
    for k in range(agent.num_input_ports()):
        port = agent.get_input_port(k)
        key = (agent, port.get_index())
        assert key in connections, f"agent input {port.get_name()!r} is not connected"
        source, index = connections[key]
        assert source.get_name() != plant_name, f"{port.get_name()!r} reads the plant"
        where = (source.get_name(), int(index))
        assert where in interface, f"{port.get_name()!r} is fed by {where}, not a robot interface output"
        fed[port.get_name()] = interface[where]
    # each input reads the interface output of its own name
    assert fed == {n: n for n in fed}
    assert len(fed) == agent.num_input_ports()
    # and the agent's commands drive the robot's command inputs
    for name in ("move_to_position", "arm_command", "outbox", "display_text"):
        assert f.robots[robot].command_sources[name].get_system() is agent


def test_the_stages_keep_their_offsets_whatever_the_plant_step(one_cell):
    """A coarser plant step must not slow the lasers-to-motors path the human-care look-ahead counts on."""
    from dataclasses import replace

    def timing(time_step):
        scenario = replace(one_cell, time_step=time_step)
        agent = troca_agent(scenario, 0, factory.known_map(scenario), factory.static_map(scenario))
        return {s.get_name(): (s.period, s.offset) for s in agent.GetSystems() if isinstance(s, Codelet)}

    fine, coarse = timing(0.01), timing(0.05)
    assert fine == coarse
    robot = one_cell.robots[0].name
    assert fine[f"{robot}.PerceptionCodelet"][1] == pytest.approx(STAGE_STEP)
    motors = [offset for name, (_, offset) in fine.items() if name.endswith("MotorCodelet")]
    assert motors and max(motors) == pytest.approx(8 * STAGE_STEP)
