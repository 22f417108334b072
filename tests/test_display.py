"""RobotDisplay: shows the last DisplayText it was sent, from state."""

import pytest
from pydrake.systems.analysis import Simulator

from troca_drake.interfaces import DisplayText
from troca_drake.systems.display import RobotDisplay


@pytest.fixture()
def display():
    system = RobotDisplay("r", period=0.5)
    ctx = system.CreateDefaultContext()
    return system, ctx


def test_ports_and_name(display):
    system, _ = display
    assert system.get_name() == "r.display"
    assert system.num_input_ports() == 1 and system.get_input_port(0).get_name() == "display_text"
    assert system.num_output_ports() == 1 and system.get_output_port(0).get_name() == "shown_text"


def test_shows_the_last_text_after_the_next_update(display):
    system, ctx = display
    port = system.GetInputPort("display_text")
    port.FixValue(ctx, DisplayText(("Going to", "charger_1")))
    assert system.GetOutputPort("shown_text").Eval(ctx) == DisplayText()   # from state
    sim = Simulator(system, ctx)
    sim.AdvanceTo(0.01)
    assert system.GetOutputPort("shown_text").Eval(ctx) == DisplayText(("Going to", "charger_1"))
    port.FixValue(ctx, DisplayText(("Picking 200",)))
    sim.AdvanceTo(0.4)          # the next update is at 0.5 s
    assert system.GetOutputPort("shown_text").Eval(ctx).lines == ("Going to", "charger_1")
    sim.AdvanceTo(0.51)
    assert system.GetOutputPort("shown_text").Eval(ctx).lines == ("Picking 200",)


def test_unconnected_input_shows_nothing(display):
    system, ctx = display
    sim = Simulator(system, ctx)
    sim.AdvanceTo(1.1)
    assert system.GetOutputPort("shown_text").Eval(ctx) == DisplayText()


def test_unreadable_input_is_reported_on_screen(display):
    system, ctx = display
    system.GetInputPort("display_text").FixValue(ctx, ["not", "a", "DisplayText"])
    Simulator(system, ctx).AdvanceTo(0.01)
    shown = system.GetOutputPort("shown_text").Eval(ctx)
    assert isinstance(shown, DisplayText) and shown.lines == ("<unreadable display text: list>",)
