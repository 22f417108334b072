"""MECA's drive formula and the paper's 8 motivational codelets (4.1.4, Fig. 9)."""

from __future__ import annotations

import math

import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from troca_drake.mind import motivation as mv
from troca_drake.mind.memory import MemoryObject

# ---- the formula ----------------------------------------------------------------

def test_worked_example_from_the_meca_test():
    # (level 0, priority 0.45, urgency 0.9): a = 0.95 -> 0.95 urgent; a = 0.1 -> 0.05.
    assert mv.drive_activation(0.95, 0.45, 0.9) == (pytest.approx(0.95), True)
    assert mv.drive_activation(0.1, 0.45, 0.9) == (pytest.approx(0.05), False)


def test_both_branches_and_the_edge():
    assert mv.drive_activation(0.9, 0.3, 0.9) == (pytest.approx(0.8), True)        # >= is urgent
    assert mv.drive_activation(0.899, 0.3, 0.9) == (pytest.approx(0.4495), False)
    assert mv.drive_activation(1.0, 0.2, 1.0) == (pytest.approx(0.7), True)
    assert mv.drive_activation(1.0, 0.2, mv.NEVER_URGENT) == (pytest.approx(0.5), False)
    assert mv.drive_activation(0.0, 0.2, 0.9) == (0.0, False)


def test_emotional_distortion_and_clamping():
    assert mv.drive_activation(0.6, 0.4, 0.9, emotional_distortion=0.35) == (pytest.approx(0.9), True)
    assert mv.drive_activation(0.6, 0.4, 0.9, emotional_distortion=-0.2) == (pytest.approx(0.2), False)
    assert mv.drive_activation(1.0, 0.8, 0.9) == (1.0, True)                       # 0.5 + 0.8 clamped
    assert mv.drive_activation(0.1, 0.4, 0.9, emotional_distortion=-0.5) == (0.0, False)
    # Only min(1, a + e) meets the threshold; the non-urgent branch keeps a + e itself.
    assert mv.drive_activation(0.7, 0.1, 1.5, emotional_distortion=0.6) == (pytest.approx(0.65), False)


def test_drive_params_are_validated():
    with pytest.raises(ValueError):
        mv.DriveParams(0.0, 0.9)
    with pytest.raises(ValueError):
        mv.DriveParams(0.3, 0.0)


# ---- the 8 simple activations ------------------------------------------------------

# (function, input maker, inputs in increasing order, +1 if the need grows with the input else -1)
INF = math.inf
SWEEPS = {
    "Energy": (mv.energy_simple_activation, lambda v: mv.EnergyInput(v),
               [0.0, 0.1, 0.2, 0.3, 0.45, 0.6, 0.8, 1.0], -1),
    "DangerAvoidance": (mv.danger_simple_activation, lambda v: mv.DangerInput(v),
                        [0.0, 0.2, 0.4, 0.6, 1.0, 1.5, 3.0, INF], -1),
    "Transportation": (mv.transportation_simple_activation, lambda v: mv.TransportationInput(v),
                       [0, 1, 2, 3, 5, 10, 100], +1),
    "Curiosity (map)": (mv.curiosity_simple_activation, lambda v: mv.CuriosityInput(v, 120.0),
                        [0.0, 0.1, 0.5, 0.9, 1.0], +1),
    "Curiosity (age)": (mv.curiosity_simple_activation, lambda v: mv.CuriosityInput(0.2, v),
                        [0.0, 60.0, 300.0, 600.0, 6000.0], +1),
    "Consistency": (mv.consistency_simple_activation, lambda v: mv.ConsistencyInput(v, 1, 0),
                    [0, 1, 2, 5, 20], +1),
    "HumanCare": (mv.human_care_simple_activation, lambda v: mv.HumanCareInput(v),
                  [0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 10.0, INF], -1),
    "Communication": (mv.communication_simple_activation, lambda v: mv.CommunicationInput(v),
                      [0, 1, 2, 4, 50], +1),
    "SelfCriticism": (mv.self_criticism_simple_activation, lambda v: mv.SelfCriticismInput(v, 5),
                      [0.0, 60.0, 120.0, 150.0, 200.0, 240.0, 1000.0], +1),
}


@pytest.mark.parametrize("name", SWEEPS)
def test_simple_activation_is_monotonic_and_in_unit_interval(name):
    fn, make, xs, direction = SWEEPS[name]
    values = [fn(make(x)) for x in xs]
    assert all(0.0 <= v <= 1.0 for v in values)
    ordered = values if direction > 0 else values[::-1]
    assert all(a <= b for a, b in zip(ordered, ordered[1:])), values
    assert ordered[-1] > ordered[0]          # it does respond


def test_the_consistency_drive_counts_all_three_discrepancy_kinds():
    f = mv.consistency_simple_activation
    assert f(mv.ConsistencyInput()) == 0.0
    one = [f(mv.ConsistencyInput(1, 0, 0)), f(mv.ConsistencyInput(0, 1, 0)), f(mv.ConsistencyInput(0, 0, 1))]
    assert one == [0.5] * 3
    assert f(mv.ConsistencyInput(1, 1, 1)) > one[0]


def test_zero_need_reads_zero():
    assert mv.communication_simple_activation(mv.CommunicationInput(0)) == 0.0
    assert mv.transportation_simple_activation(mv.TransportationInput(0)) == 0.0
    assert mv.self_criticism_simple_activation(mv.SelfCriticismInput(500.0, attended=0)) == 0.0
    assert mv.curiosity_simple_activation(mv.CuriosityInput(0.0, 0.0)) == 0.0
    assert mv.danger_simple_activation(mv.DangerInput(math.nan)) == 0.0


def proc_of(cls, value):
    outputs, _ = cls.proc({cls.input_port: value}, None, cls.params)
    return outputs[cls.output_port].value


def test_default_urgency_crossings():
    E, H, D = mv.EnergyMotivationalCodelet, mv.HumanCareMotivationalCodelet, mv.DangerAvoidanceMotivationalCodelet
    assert proc_of(E, mv.EnergyInput(0.19)).urgent and proc_of(E, mv.EnergyInput(0.2)).urgent
    assert not proc_of(E, mv.EnergyInput(0.21)).urgent
    assert proc_of(E, mv.EnergyInput(0.1)).activation == pytest.approx(0.9)       # 0.5 + 0.4
    assert proc_of(H, mv.HumanCareInput(0.99)) == mv.Drive("HumanCare", 1.0, True)
    assert not proc_of(H, mv.HumanCareInput(1.01)).urgent
    assert proc_of(D, mv.DangerInput(0.3)).urgent and not proc_of(D, mv.DangerInput(0.5)).urgent
    # An open request makes Transportation urgent (0.5 + 0.3), still below the safety and energy drives.
    T = mv.TransportationMotivationalCodelet
    assert not proc_of(T, mv.TransportationInput(0)).urgent
    busy = proc_of(T, mv.TransportationInput(1))
    assert busy.urgent and busy.activation == pytest.approx(0.8)
    assert busy.activation < proc_of(E, mv.EnergyInput(0.1)).activation
    # Never-urgent drives stay below every urgent one.
    worst = proc_of(mv.CuriosityMotivationalCodelet, mv.CuriosityInput(1.0, 10 ** 6))
    assert not worst.urgent and worst.activation <= 0.5


def test_every_codelet_is_declared_consistently():
    priorities = [cls.params.drive.priority for cls in mv.MOTIVATIONAL_CODELETS]
    assert len(mv.MOTIVATIONAL_CODELETS) == 8 and priorities == sorted(priorities, reverse=True)
    assert mv.DRIVE_SLOTS == ("HumanCareDrive", "DangerAvoidanceDrive", "EnergyDrive",
                              "TransportationDrive", "CommunicationDrive", "ConsistencyDrive",
                              "CuriosityDrive", "SelfCriticismDrive")
    for cls in mv.MOTIVATIONAL_CODELETS:
        assert cls.__name__ == f"{cls.drive_name}MotivationalCodelet"
        assert list(cls.inputs) == [cls.input_port] and list(cls.outputs) == [cls.output_port]
        assert cls.outputs[cls.output_port] == MemoryObject(f"{cls.drive_name}Drive",
                                                             mv.Drive(cls.drive_name), 0.0)
        # A missing input leaves the drive as it was.
        assert cls.proc({cls.input_port: None}, None, cls.params) == ({}, None)


def test_the_drive_is_a_memory_object_whose_evaluation_is_the_activation():
    out, _ = mv.EnergyMotivationalCodelet.proc({"battery": mv.EnergyInput(0.4)}, None,
                                               mv.EnergyMotivationalCodelet.params)
    drive = out["energy_drive"]
    assert drive.name == "EnergyDrive" and drive.evaluation == drive.value.activation == pytest.approx(0.25)
    # An emotional distortion input (when a subclass declares one) enters the formula.
    out, _ = mv.EnergyMotivationalCodelet.proc({"battery": mv.EnergyInput(0.4), "emotional_distortion": 0.5},
                                               None, mv.EnergyMotivationalCodelet.params)
    assert out["energy_drive"].value.urgent


# ---- as LeafSystems --------------------------------------------------------------

def test_energy_codelet_as_a_leaf_system_with_a_fixed_input():
    c = mv.EnergyMotivationalCodelet("robot1")
    assert c.get_name() == "robot1.EnergyMotivationalCodelet" and c.period == 0.3
    ctx = c.CreateDefaultContext()
    c.GetInputPort("battery").FixValue(ctx, mv.EnergyInput(0.15))
    assert c.GetOutputPort("energy_drive").Eval(ctx).evaluation == 0.0     # initial state
    ctx.SetTime(0.3)
    c.ExecuteForcedEvents(ctx, publish=False)
    assert c.GetOutputPort("energy_drive").Eval(ctx) == MemoryObject(
        "EnergyDrive", mv.Drive("Energy", pytest.approx(0.9), True), pytest.approx(0.9), 0.3)


def test_drives_memory_picks_the_strongest_drive_in_a_simulation():
    builder = DiagramBuilder()
    codelets = [builder.AddSystem(c) for c in mv.motivational_codelets("robot1", period=0.1)]
    drives = builder.AddSystem(mv.drives_memory("robot1"))
    for c in codelets:
        builder.Connect(c.GetOutputPort(c.output_port), drives.GetInputPort(f"{c.drive_name}Drive"))
        builder.ExportInput(c.GetInputPort(c.input_port), c.input_port)
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    calm = {"humans": mv.HumanCareInput(INF), "obstacle": mv.DangerInput(INF),
            "battery": mv.EnergyInput(0.9), "transport_requests": mv.TransportationInput(2),
            "messages": mv.CommunicationInput(0), "inventory": mv.ConsistencyInput(),
            "exploration": mv.CuriosityInput(0.1, 30.0), "performance": mv.SelfCriticismInput(100.0)}
    for port, value in calm.items():
        diagram.GetInputPort(port).FixValue(ctx, value)
    winner = lambda: drives.GetOutputPort("winner").Eval(drives.GetMyContextFromRoot(ctx))
    sim.AdvanceTo(0.25)            # codelets at 0.0, 0.1 and 0.2; the container reads them at once
    assert winner().value == mv.Drive("Transportation", pytest.approx(0.8), True)
    diagram.GetInputPort("battery").FixValue(ctx, mv.EnergyInput(0.1))
    diagram.GetInputPort("humans").FixValue(ctx, mv.HumanCareInput(0.8))
    sim.AdvanceTo(0.45)
    assert winner().value == mv.Drive("HumanCare", 1.0, True)
    diagram.GetInputPort("humans").FixValue(ctx, mv.HumanCareInput(5.0))
    sim.AdvanceTo(0.65)
    assert winner().value.name == "Energy" and winner().value.urgent
