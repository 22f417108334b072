"""The codelet shell: ports and state from declarations, CST gating, outputs from state, the period."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from troca_drake.interfaces import value_type
from troca_drake.mind.codelet import Codelet, codelet_cycle
from troca_drake.mind.memory import MemoryObject


@value_type
class Level:
    x: float = 0.0


def double_proc(inputs, memory, params):
    level = inputs["level"]
    if level is None:
        return {}, memory
    return {"doubled": level.x * params}, memory


def gate_activation(inputs, memory, params):
    return inputs["gate"][0]


class Doubler(Codelet):
    """A codelet declared as the STYLE sketch does: inputs, outputs, params, proc, activation."""

    inputs = {"level": Level, "gate": 1}
    outputs = {"doubled": -1.0}
    params = 2.0
    threshold = 0.5
    proc = staticmethod(double_proc)
    activation = staticmethod(gate_activation)


def counter_proc(inputs, memory, params):
    """Counts its own runs: the memory changes every cycle, so no cycle is ever skipped."""
    return {"count": memory + 1}, memory + 1


def relay_proc(inputs, memory, params):
    return {"out": inputs["x"]}, memory


def step(system, ctx, t=None):
    if t is not None:
        ctx.SetTime(t)
    system.ExecuteForcedEvents(ctx, publish=False)


def test_pure_cycle_gates_proc_on_activation_and_threshold():
    ran = []

    def proc(inputs, memory, params):
        ran.append(inputs)
        return {"y": 1}, memory + 1

    a, out, memory = codelet_cycle(proc, lambda i, m, p: 0.3, 0.5, {"u": 1}, 7, None)
    assert (a, out, memory, ran) == (0.3, None, 7, [])
    a, out, memory = codelet_cycle(proc, lambda i, m, p: 0.5, 0.5, {"u": 1}, 7, None)   # >= runs
    assert (a, out, memory) == (0.5, {"y": 1}, 8)
    a, out, _ = codelet_cycle(proc, lambda i, m, p: 0.0, 0.0, {}, 0, None)   # CST: threshold 0 runs at 0
    assert out == {"y": 1}
    assert codelet_cycle(proc, lambda i, m, p: 7.0, 0.0, {}, 0, None)[0] == 1.0   # clamped to [0, 1]


def test_shell_declares_ports_state_and_name():
    c = Doubler("robot1")
    assert c.get_name() == "robot1.Doubler"
    assert c.GetInputPort("gate").size() == 1
    assert [c.get_output_port(i).get_name() for i in range(c.num_output_ports())] == ["doubled", "activation"]
    assert c.period == 0.3 and c.threshold == 0.5
    ctx = c.CreateDefaultContext()
    assert c.GetOutputPort("doubled").Eval(ctx) == -1.0   # the declared initial value
    assert Codelet("r", name="Relay", inputs={"x": None}, outputs={"out": None}, proc=relay_proc,
                   period=0.1).get_name() == "r.Relay"
    with pytest.raises(ValueError):
        Doubler("r", threshold=1.5)
    with pytest.raises(ValueError):
        Codelet("r", name="Bad", outputs={"activation": 0}, proc=relay_proc)
    with pytest.raises(TypeError):
        Codelet("r", name="NoProc")


def test_gating_below_threshold_leaves_outputs_unchanged():
    c = Doubler("robot1")
    ctx = c.CreateDefaultContext()
    c.GetInputPort("level").FixValue(ctx, Level(3.0))
    c.GetInputPort("gate").FixValue(ctx, [0.2])
    step(c, ctx)
    assert c.GetOutputPort("doubled").Eval(ctx) == -1.0
    assert c.GetOutputPort("activation").Eval(ctx)[0] == pytest.approx(0.2)
    c.GetInputPort("gate").FixValue(ctx, [0.5])
    step(c, ctx)
    assert c.GetOutputPort("doubled").Eval(ctx) == 6.0
    c.GetInputPort("level").FixValue(ctx, Level(10.0))
    c.GetInputPort("gate").FixValue(ctx, [0.0])
    step(c, ctx)
    assert c.GetOutputPort("doubled").Eval(ctx) == 6.0   # gated off again: the old value stays


def test_default_threshold_and_activation_always_run():
    c = Codelet("r", name="Counter", outputs={"count": 0}, memory=0, proc=counter_proc)
    ctx = c.CreateDefaultContext()
    for _ in range(3):
        step(c, ctx)
    assert c.GetOutputPort("count").Eval(ctx) == 3
    assert c.memory_value(ctx) == 3


def test_vector_inputs_arrive_read_only_and_missing_inputs_read_none():
    seen = []

    def proc(inputs, memory, params):
        seen.append(inputs)
        return {}, memory

    c = Codelet("r", name="Reader", inputs={"battery": 1, "note": None}, outputs={}, proc=proc)
    ctx = c.CreateDefaultContext()
    c.GetInputPort("battery").FixValue(ctx, [0.7])
    step(c, ctx)
    battery = seen[-1]["battery"]
    assert isinstance(battery, np.ndarray) and battery.tolist() == [0.7]
    assert not battery.flags.writeable
    assert seen[-1]["note"] is None


def test_unchanged_inputs_at_a_fixpoint_skip_the_cycle():
    calls = []

    def proc(inputs, memory, params):
        calls.append(1)
        return {"out": inputs["x"]}, memory

    c = Codelet("r", name="Relay", inputs={"x": None}, outputs={"out": None}, proc=proc)
    ctx = c.CreateDefaultContext()
    c.GetInputPort("x").FixValue(ctx, Level(1.0))
    for _ in range(4):
        step(c, ctx)
    assert c.GetOutputPort("out").Eval(ctx) == Level(1.0)
    assert len(calls) == 2          # the write, then one cycle that found nothing to change
    c.GetInputPort("x").FixValue(ctx, Level(2.0))
    step(c, ctx)
    assert c.GetOutputPort("out").Eval(ctx) == Level(2.0) and len(calls) == 3

    calls.clear()
    eager = Codelet("r", name="Eager", inputs={"x": None}, outputs={"out": None}, proc=proc,
                    skip_unchanged=False)
    ctx = eager.CreateDefaultContext()
    eager.GetInputPort("x").FixValue(ctx, Level(1.0))
    for _ in range(4):
        step(eager, ctx)
    assert len(calls) == 4


def test_memory_object_outputs_are_stamped_when_they_change():
    def proc(inputs, memory, params):
        return {"mo": MemoryObject("Plan", inputs["x"], 0.5)}, memory

    c = Codelet("r", name="Writer", inputs={"x": None}, outputs={"mo": None}, proc=proc,
                skip_unchanged=False)
    ctx = c.CreateDefaultContext()
    c.GetInputPort("x").FixValue(ctx, "a")
    step(c, ctx, t=0.3)
    assert c.GetOutputPort("mo").Eval(ctx) == MemoryObject("Plan", "a", 0.5, 0.3)
    step(c, ctx, t=0.6)                      # the same value again keeps its stamp
    assert c.GetOutputPort("mo").Eval(ctx).timestamp == 0.3
    c.GetInputPort("x").FixValue(ctx, "b")
    step(c, ctx, t=0.9)
    assert c.GetOutputPort("mo").Eval(ctx) == MemoryObject("Plan", "b", 0.5, 0.9)


def test_clock_input():
    c = Codelet("r", name="Clock", outputs={"t": 0.0}, proc=lambda i, m, p: ({"t": i["time"]}, m),
                clock=True)
    ctx = c.CreateDefaultContext()
    step(c, ctx, t=1.5)
    assert c.GetOutputPort("t").Eval(ctx) == 1.5


def build_chain(period=0.3):
    builder = DiagramBuilder()
    counter = builder.AddSystem(Codelet("r", name="Counter", outputs={"count": 0}, memory=0,
                                        proc=counter_proc, period=period))
    relay = builder.AddSystem(Codelet("r", name="Relay", inputs={"x": None}, outputs={"out": None},
                                      proc=relay_proc, period=period))
    builder.Connect(counter.GetOutputPort("count"), relay.GetInputPort("x"))
    return builder.Build(), counter, relay


def test_outputs_come_from_state_one_period_of_latency():
    diagram, counter, relay = build_chain()
    sim = Simulator(diagram)
    sim.AdvanceTo(0.7)                        # events at 0.0, 0.3, 0.6
    ctx = sim.get_context()
    count = counter.GetOutputPort("count").Eval(counter.GetMyContextFromRoot(ctx))
    relayed = relay.GetOutputPort("out").Eval(relay.GetMyContextFromRoot(ctx))
    assert (count, relayed) == (3, 2)


@pytest.mark.parametrize("period, t_end, runs", [(0.3, 1.0, 4), (0.1, 1.05, 11), (0.25, 0.99, 4)])
def test_period_is_honoured_in_a_simulator(period, t_end, runs):
    c = Codelet("r", name="Counter", outputs={"count": 0}, memory=0, proc=counter_proc, period=period)
    sim = Simulator(c)
    sim.AdvanceTo(t_end)
    assert c.GetOutputPort("count").Eval(sim.get_context()) == runs


def test_two_runs_are_identical():
    def run():
        diagram, counter, relay = build_chain(period=0.1)
        sim = Simulator(diagram)
        sim.AdvanceTo(2.05)                   # events at 0.0, 0.1, ..., 2.0
        ctx = sim.get_context()
        return (counter.memory_value(counter.GetMyContextFromRoot(ctx)),
                relay.GetOutputPort("out").Eval(relay.GetMyContextFromRoot(ctx)))

    assert run() == run() == (21, 20)
