"""What Drake charges for a Python LeafSystem's periodic update, and how many the mind asks for.

    python benchmarks/event_cost.py [--systems 150] [--duration 20] [--out FILE]

(a) A toy diagram: a C++ DiscreteTimeDelay stepping at the plant's 0.01 s, beside
`--systems` Python LeafSystems whose 10 Hz update does almost nothing (one
abstract or discrete state value incremented), staged over eight offsets as the
mind's are.  CPU ms per simulated s with no events, with unrestricted updates and
with discrete updates; the difference over the update count is Drake's cost of one
update (dispatch, pybind, state copies, cache invalidation), body aside.
(b) The paper factory's codelet systems and their updates per simulated s, from
each one's period (no simulation).  Memory containers are passive: no events.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from pydrake.common.value import Value
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, DiscreteTimeDelay

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_header import emit, header  # noqa: E402

PERIOD = 0.1
STAGES = 8


class Unrestricted(LeafSystem):
    def __init__(self, offset: float):
        super().__init__()
        self._s = self.DeclareAbstractState(Value[object](0))
        self.DeclarePeriodicUnrestrictedUpdateEvent(PERIOD, offset, self._update)

    def _update(self, context, state):
        value = context.get_abstract_state(int(self._s)).get_value()
        state.get_mutable_abstract_state(int(self._s)).set_value(value + 1)


class Discrete(LeafSystem):
    def __init__(self, offset: float):
        super().__init__()
        self._s = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(PERIOD, offset, self._update)

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._s).GetAtIndex(0)
        discrete_state.get_mutable_vector(self._s).SetAtIndex(0, x + 1.0)
        return EventStatus.Succeeded()


class Quiet(LeafSystem):
    def __init__(self, offset: float):
        super().__init__()
        self.DeclareAbstractState(Value[object](0))


def cpu_ms_per_sim_s(kind, n: int, duration: float) -> tuple[float, float]:
    """(CPU ms per simulated s, simulator steps per simulated s) of the toy diagram."""
    b = DiagramBuilder()
    source = b.AddSystem(ConstantVectorSource([1.0]))
    delay = b.AddSystem(DiscreteTimeDelay(0.01, 1, 1))
    b.Connect(source.get_output_port(), delay.get_input_port())
    for i in range(n):
        b.AddSystem(kind((i % STAGES) * 0.01))
    simulator = Simulator(b.Build())
    simulator.Initialize()
    c0 = time.process_time()
    simulator.AdvanceTo(duration)
    cpu = time.process_time() - c0
    return 1e3 * cpu / duration, simulator.get_num_steps_taken() / duration


def factory_update_rates() -> tuple[int, float]:
    """(codelet systems, their periodic updates per simulated s) in the paper factory."""
    from troca_drake import paths, simulation
    from troca_drake.factory import build
    from troca_drake.mind.codelet import Codelet

    def leaves(diagram):
        for s in diagram.GetSystems():
            if hasattr(s, "GetSystems"):
                yield from leaves(s)
            else:
                yield s

    factory = build(simulation.load(paths.SCENARIOS / "paper_factory.yaml", overrides=["duration=1"]))
    mind = [s for s in leaves(factory.diagram) if isinstance(s, Codelet)]
    return len(mind), sum(1.0 / s.period for s in mind)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", type=int, default=150)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    load = os.getloadavg()[0]
    quiet, _ = cpu_ms_per_sim_s(Quiet, args.systems, args.duration)
    unrestricted, steps_u = cpu_ms_per_sim_s(Unrestricted, args.systems, args.duration)
    discrete, steps_d = cpu_ms_per_sim_s(Discrete, args.systems, args.duration)
    updates = args.systems / PERIOD
    systems, rate = factory_update_rates()
    lines = header("Drake's cost of a Python LeafSystem's periodic update", "event_cost.py", sys.argv[1:])
    lines += [f"- load average at the start: {load:.2f} (2 cores: above 1 the run shared them)",
              "", f"(a) {args.systems} Python systems at {1 / PERIOD:g} Hz over {STAGES} offsets "
              f"({updates:.0f} updates per simulated s), beside a C++ system at 100 Hz:", "",
              "| updates | CPU ms per simulated s | steps per simulated s | us per update (over no events) |",
              "| --- | ---: | ---: | ---: |",
              f"| none (state only) | {quiet:.1f} | | |",
              f"| unrestricted | {unrestricted:.1f} | {steps_u:.0f} | {1e3 * (unrestricted - quiet) / updates:.1f} |",
              f"| discrete | {discrete:.1f} | {steps_d:.0f} | {1e3 * (discrete - quiet) / updates:.1f} |",
              "", f"(b) paper_factory: {systems} codelet systems, {rate:.0f} periodic "
              f"unrestricted updates per simulated s: about {rate * (unrestricted - quiet) / updates:.0f} "
              "ms of Drake's per simulated s at the cost in (a), before any codelet's work."]
    emit(lines, args.out)


if __name__ == "__main__":
    main()
