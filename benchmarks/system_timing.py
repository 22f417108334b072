"""Where a run's wall time goes, per system and per codelet, without a profiler's inflation.

    python benchmarks/system_timing.py [--scenario paper_factory] [--duration 60]
                                       [--controller troca] [--top 40] [--out FILE]

Before the build, every Python method of every troca_drake LeafSystem class
(and the codelet shell's `_update`, keyed by the codelet's class) is wrapped
with a perf_counter timer that keeps *exclusive* time: a wrapped method called
inside another is subtracted from its caller, so nothing is counted twice.
What no wrapper covers -- Drake's C++ (plant, SceneGraph, the simulator and
its event dispatch), pybind's crossing into Python callbacks and lambdas -- is
the remainder of the wall time.  A timer costs about a microsecond a call, two
orders of magnitude less than cProfile's per-call cost (benchmarks/mind_cost.py),
so the shares here are the ones to quote.  The run itself is unchanged
(deterministic, the scenario's seed, geometric cameras).
"""

from __future__ import annotations

import argparse
import functools
import importlib
import inspect
import os
import pkgutil
import sys
import time
from collections import Counter
from pathlib import Path

from pydrake.systems.framework import LeafSystem

import troca_drake
from troca_drake import paths, simulation

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_header import emit, header  # noqa: E402

# The shell methods whose time belongs to the codelet (or container) class they run for.
PER_INSTANCE = ("_update", "read_inputs", "read_slots", "_calc_slots", "_calc_winner")


class Timers:
    """Exclusive perf_counter time and call counts per key."""

    def __init__(self):
        self.own, self.calls = Counter(), Counter()
        self._stack = [0.0]

    def wrap(self, key: str, function, per_instance: bool):
        clock, stack, own, calls = time.perf_counter, self._stack, self.own, self.calls

        @functools.wraps(function)
        def timed(*args, **kwargs):
            k = f"{type(args[0]).__name__}.{function.__name__}" if per_instance else key
            stack.append(0.0)
            t0 = clock()
            try:
                return function(*args, **kwargs)
            finally:
                dt = clock() - t0
                own[k] += dt - stack.pop()
                calls[k] += 1
                stack[-1] += dt
        return timed


def instrument(timers: Timers) -> int:
    """Wrap the methods of every LeafSystem class defined in troca_drake; the count wrapped."""
    from troca_drake.mind.codelet import Codelet
    from troca_drake.mind.memory import MemoryContainer
    shells = (Codelet, MemoryContainer)
    classes = []
    for info in pkgutil.walk_packages(troca_drake.__path__, "troca_drake."):
        module = importlib.import_module(info.name)
        for obj in vars(module).values():
            if inspect.isclass(obj) and issubclass(obj, LeafSystem) and obj.__module__ == module.__name__ \
                    and obj not in classes:
                classes.append(obj)
    n = 0
    for cls in classes:
        for name, attr in list(vars(cls).items()):
            if inspect.isfunction(attr) and not name.startswith("__"):
                per_instance = cls in shells and name in PER_INSTANCE
                setattr(cls, name, timers.wrap(f"{cls.__name__}.{name}", attr, per_instance))
                n += 1
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper_factory", help="a name under scenarios/ or a path")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--controller", default="troca")
    ap.add_argument("--top", type=int, default=40)
    ap.add_argument("--out", type=Path, help="also write the table here (markdown)")
    args = ap.parse_args()
    path = paths.scenario(args.scenario)
    scenario = simulation.load(path, overrides=[f"duration={args.duration}", "sensing.camera=geometric"])
    timers = Timers()
    wrapped = instrument(timers)
    load = os.getloadavg()[0]
    result = simulation.run(scenario, controller=args.controller, out_dir=None, replay=False, progress=False)
    wall = result.timing["simulate_s"]      # Initialize and AdvanceTo: the build is not timed
    robots = max(len(scenario.robots), 1)
    python = sum(timers.own.values())
    mind = sum(v for k, v in timers.own.items() if k.endswith(("Codelet._update", "Codelet.read_inputs"))
               or k.startswith(("MemoryContainer", "Codelet.", "MindMonitor")))
    lines = header(f"Wall time per system: {scenario.name}, {args.controller}, {args.duration:g} s",
                   "system_timing.py", sys.argv[1:])
    lines += [f"- load average at the start: {load:.2f} (2 cores: above 1 the run shared them)",
              f"- {wrapped} methods timed; simulating took {wall:.1f} s wall for {args.duration:g} s "
              f"simulated (RTF {args.duration / wall:.2f}), {robots} robots",
              f"- Python in troca_drake systems: {python:.1f} s ({python / wall:.0%}); of it the mind "
              f"(codelets, containers, monitor): {mind:.1f} s ({mind / wall:.0%}), "
              f"{1e3 * mind / robots / args.duration:.0f} ms per robot per simulated s; the rest "
              f"(Drake's C++, pybind): {wall - python:.1f} s ({(wall - python) / wall:.0%})", "",
              "| exclusive s | share of wall | calls | us per call | ms per robot per sim s | method |",
              "| ---: | ---: | ---: | ---: | ---: | --- |"]
    for key, s in timers.own.most_common(args.top):
        lines.append(f"| {s:.2f} | {s / wall:.1%} | {timers.calls[key]} | {1e6 * s / timers.calls[key]:.0f} "
                     f"| {1e3 * s / robots / args.duration:.1f} | {key} |")
    emit(lines, args.out)


if __name__ == "__main__":
    main()
