"""troca_drake.leaf.LeafSystem: pydrake's LeafSystem with the witness-function lookup cached."""

from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import LeafSystem as DrakeLeafSystem, PublishEvent, WitnessFunctionDirection

from troca_drake.leaf import LeafSystem


class Ticker(LeafSystem):
    def __init__(self):
        super().__init__()
        self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(0.1, 0.0, self._tick)

    def _tick(self, context, state):
        state.get_mutable_vector().SetAtIndex(0, context.get_discrete_state(0).GetAtIndex(0) + 1)


class Crossing(LeafSystem):
    """A Python witness function still works: a subclass's own DoGetWitnessFunctions wins."""

    def __init__(self):
        super().__init__()
        self.DeclareContinuousState(1)
        self.crossed = []
        self._witness = self.MakeWitnessFunction(
            "x = 0.25", WitnessFunctionDirection.kCrossesZero,
            lambda c: c.get_continuous_state_vector().GetAtIndex(0) - 0.25, PublishEvent(self._on_cross))

    def DoCalcTimeDerivatives(self, context, derivatives):
        derivatives.get_mutable_vector().SetAtIndex(0, 1.0)

    def DoGetWitnessFunctions(self, context):
        return [self._witness]

    def _on_cross(self, context, event):
        self.crossed.append(context.get_time())


def test_the_lookup_name_is_bound_to_the_cxx_implementation_so_pybind11_caches_it():
    assert LeafSystem.DoGetWitnessFunctions is DrakeLeafSystem.GetWitnessFunctions
    assert "DoGetWitnessFunctions" not in vars(DrakeLeafSystem)     # pydrake's own class is untouched
    ticker = Ticker()
    assert ticker.GetWitnessFunctions(ticker.CreateDefaultContext()) == []
    sim = Simulator(ticker)
    sim.AdvanceTo(1.0)
    assert sim.get_context().get_discrete_state(0).GetAtIndex(0) == 10      # t = 0, 0.1, ..., 0.9


def test_a_python_override_of_the_witness_functions_is_still_called():
    system = Crossing()
    sim = Simulator(system)
    sim.get_mutable_context().SetAccuracy(1e-6)
    sim.AdvanceTo(0.5)
    assert len(system.crossed) == 1 and abs(system.crossed[0] - 0.25) < 1e-6
