"""troca_drake.leaf: the witness-function lookup cached, and NOTHING for updates that change no state."""

import pytest
from pydrake.common.value import Value
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import LeafSystem as DrakeLeafSystem, PublishEvent, WitnessFunctionDirection

from troca_drake.leaf import NOTHING, LeafSystem, eval_or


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


class Holder(LeafSystem):
    """An unrestricted update that returns NOTHING on even ticks and writes on odd ones."""

    def __init__(self, write_on_nothing: bool = False):
        super().__init__()
        self.calcs = 0
        self.write_on_nothing = write_on_nothing
        self._tick = self.DeclareDiscreteState(1)
        self._value = self.DeclareAbstractState(Value[object](0))
        self.DeclareAbstractOutputPort("value", lambda: Value[object](0), self._calc,
                                       prerequisites_of_calc={self.abstract_state_ticket(self._value)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(0.1, 0.0, self._update)

    def _calc(self, context, out):
        self.calcs += 1
        out.set_value(context.get_abstract_state(int(self._value)).get_value())

    def _update(self, context, state):
        k = int(round(context.get_time() / 0.1))
        if k % 2 == 0:
            if self.write_on_nothing:
                state.get_mutable_abstract_state(int(self._value)).set_value(-1)
            return NOTHING
        state.get_mutable_abstract_state(int(self._value)).set_value(k)
        return None


def _run_holder(holder):
    sim = Simulator(holder)
    sim.Initialize()
    context = sim.get_mutable_context()
    seen = []
    for k in range(1, 11):
        sim.AdvanceTo(k * 0.1 + 0.05)
        seen.append(holder.get_output_port(0).Eval(context))
    return seen


def test_an_update_that_returns_nothing_keeps_the_context_and_its_caches():
    holder = Holder()
    seen = _run_holder(holder)
    assert seen == [1, 1, 3, 3, 5, 5, 7, 7, 9, 9]
    assert holder.calcs == 5       # once after each of the 5 writing ticks: never after a NOTHING


def test_writes_made_by_an_update_that_returns_nothing_are_dropped():
    assert _run_holder(Holder(write_on_nothing=True)) == [1, 1, 3, 3, 5, 5, 7, 7, 9, 9]


class Reader(LeafSystem):
    def __init__(self):
        super().__init__()
        self.a = self.DeclareAbstractInputPort("a", Value[object](None))
        self.v = self.DeclareVectorInputPort("v", 2)


class Failing(LeafSystem):
    def __init__(self):
        super().__init__()
        self.DeclareVectorOutputPort("y", 2, self._calc)

    def _calc(self, context, out):
        raise RuntimeError("upstream failed")


def test_eval_or_reads_a_value_gives_the_default_for_none_and_raises_upstream_errors():
    from pydrake.systems.framework import DiagramBuilder
    reader = Reader()
    context = reader.CreateDefaultContext()
    assert eval_or(reader.a, context) is None and eval_or(reader.v, context, ()) == ()
    reader.a.FixValue(context, Value[object]("x"))
    reader.v.FixValue(context, [1.0, 2.0])
    assert eval_or(reader.a, context) == "x" and eval_or(reader.v, context).tolist() == [1.0, 2.0]
    # The abstract path reads the very object Eval does, and the default for no value.
    assert eval_or(reader.a, context, abstract=True) is eval_or(reader.a, context)
    empty = Reader()
    assert eval_or(empty.a, empty.CreateDefaultContext(), "none", abstract=True) == "none"
    builder = DiagramBuilder()
    failing, reader = builder.AddSystem(Failing()), builder.AddSystem(Reader())
    builder.Connect(failing.get_output_port(0), reader.v)
    diagram = builder.Build()
    context = reader.GetMyContextFromRoot(diagram.CreateDefaultContext())
    with pytest.raises(RuntimeError, match="upstream failed"):
        eval_or(reader.v, context)
