"""Real-time factors of the factory simulation, measured in one run.

    python benchmarks/rtf.py [--robots 1 10 50] [--duration 20] [--long-fleet-duration 10]
                             [--factory-duration 60] [--repeat 1] [--out benchmarks/results/rtf.md]

For each fleet size n (a generated scenario, benchmarks/fleet.py) it measures

  (a) plant     the bare MultibodyPlant the factory builds (factory.add_plant,
                the world, robot.add_robot with its PD gains, Finalize, all
                contact filtered as the factory does), every model instance's
                desired state from a ConstantVectorSource holding its initial pose;
  (b) drivers   factory.build(scenario, controller="none"): plant plus every
                robot's drivers, battery, display, package custody, protective
                fields, metrics and traces; each robot's exported
                move_to_position input is fixed to a MoveToPosition that shuttles
                it SHUTTLE_DISTANCE ahead and back (the next leg is fixed, between
                AdvanceTo chunks, once the driver reports the current one
                concluded), arm_command None, display_text DisplayText();

and then (c) the full scripted controller on scenarios/paper_factory.yaml.

Fleets of more than LONG_FLEET robots are simulated for --long-fleet-duration.
A RuntimeError from the simulator (a SAP solver failure, say) is caught and
reported with the simulated time it happened at.  It prints a markdown table
and writes it, with the date, the machine and the command, to --out.
Wall time covers Simulator.Initialize and AdvanceTo, not the diagram build
(reported separately).  Run one benchmark process at a time.  With --repeat N
each case runs N times and the fastest run is reported (the runs are
deterministic, so only the wall time differs: on a shared machine the fastest
is the least disturbed).
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from report_header import cpu_name  # noqa: E402

import numpy as np
import pydrake
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from troca_drake import factory as factory_mod
from troca_drake import paths, simulation
from troca_drake.interfaces import RUNNING, SUCCEEDED, DisplayText, MoveToPosition, abstract_value
from troca_drake.scenario import Scenario
from troca_drake.systems.robot import add_robot_footprint, add_robot, set_arm_default
from troca_drake.systems.ur5_kinematics import Q_HOME
from troca_drake.systems.world import add_world

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fleet import fleet_scenario, shuttle_goals  # noqa: E402

LONG_FLEET = 20           # fleets larger than this run for --long-fleet-duration
CHUNK = 0.5               # s of simulated time between command checks
DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "rtf.md"


@dataclass
class Measurement:
    case: str
    robots: int
    sim_target: float
    sim_reached: float = 0.0
    build_s: float = 0.0
    wall_s: float = 0.0
    cpu_s: float = 0.0     # this process's CPU time over the same span
    failure: str = ""
    notes: list[str] = field(default_factory=list)

    @property
    def rtf(self) -> float:
        return self.sim_reached / self.wall_s if self.wall_s > 0 else math.nan

    @property
    def cpu_rtf(self) -> float:
        """Simulated s per CPU s: what the wall RTF would be alone on a core."""
        return self.sim_reached / self.cpu_s if self.cpu_s > 0 else math.nan


def _advance(simulator: Simulator, m: Measurement, until: float, between=None) -> None:
    """Initialize and advance in CHUNK steps, timing it; record a RuntimeError."""
    context = simulator.get_context()
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        simulator.Initialize()
        t = 0.0
        while t < until - 1e-9:
            t = min(until, t + CHUNK)
            simulator.AdvanceTo(t)
            if between is not None:
                between(simulator.get_mutable_context())
    except RuntimeError as error:
        m.failure = " ".join(str(error).split())[:300]
    m.wall_s = time.perf_counter() - t0
    m.cpu_s = time.process_time() - c0
    m.sim_reached = context.get_time()


# ---- (a) the bare plant -----------------------------------------------------------


def bare_plant(scenario: Scenario):
    """The factory's plant alone, each model instance held at its initial pose."""
    builder = DiagramBuilder()
    plant, scene_graph = factory_mod.add_plant(builder, scenario)
    # The same geometry as the factory: proximity under SceneGraph sources, not the plant's.
    add_world(plant, scenario, scene_graph=scene_graph)
    handles = [add_robot(plant, r.name, (r.pose[0], r.pose[1], math.radians(r.pose[2])))
               for r in scenario.robots]
    plant.Finalize()
    for h in handles:
        add_robot_footprint(plant, scene_graph, h)
    for h, r in zip(handles, scenario.robots):
        set_arm_default(plant, h, Q_HOME)
        base = np.array([r.pose[0], r.pose[1], math.radians(r.pose[2]), 0.0, 0.0, 0.0])
        arm = np.concatenate([np.asarray(Q_HOME, dtype=float), np.zeros(6)])
        for instance, xd in ((h.base, base), (h.arm, arm)):
            source = builder.AddSystem(ConstantVectorSource(xd))
            source.set_name(f"{plant.GetModelInstanceName(instance)}.desired_state")
            builder.Connect(source.get_output_port(), plant.get_desired_state_input_port(instance))
    return builder.Build()


def measure_plant(scenario: Scenario, duration: float) -> Measurement:
    m = Measurement("(a) plant", len(scenario.robots), duration)
    t0 = time.perf_counter()
    diagram = bare_plant(scenario)
    simulator = Simulator(diagram)
    m.build_s = time.perf_counter() - t0
    _advance(simulator, m, duration)
    return m


# ---- (b) plant and drivers ----------------------------------------------------------


class Shuttle:
    """Fixes each robot's move_to_position, and the next leg once the last one concluded."""

    def __init__(self, fac: factory_mod.Factory):
        self.fac = fac
        scenario = fac.scenario
        self.names = [r.name for r in scenario.robots]
        self.goals = [shuttle_goals(scenario, i) for i in range(len(self.names))]
        self.request = [0] * len(self.names)
        self.succeeded = 0
        self.failed: list[str] = []
        d = fac.diagram
        self.move_in = [d.GetInputPort(f"{n}.move_to_position") for n in self.names]
        self.feedback = [d.GetOutputPort(f"{n}.move_feedback") for n in self.names]

    def fix_all(self, context) -> None:
        d = self.fac.diagram
        for name in self.names:
            d.GetInputPort(f"{name}.arm_command").FixValue(context, abstract_value(None))
            d.GetInputPort(f"{name}.display_text").FixValue(context, abstract_value(DisplayText()))
        for i in range(len(self.names)):
            self._send(context, i)

    def _send(self, context, i: int) -> None:
        self.request[i] += 1
        x, y, theta = self.goals[i][(self.request[i] - 1) % 2]
        self.move_in[i].FixValue(context, abstract_value(MoveToPosition(self.request[i], x, y, theta)))

    def __call__(self, context) -> None:
        for i in range(len(self.names)):
            fb = self.feedback[i].Eval(context)
            if fb.request_id == self.request[i] and fb.status != RUNNING:
                if fb.status == SUCCEEDED:
                    self.succeeded += 1
                else:
                    self.failed.append(f"{self.names[i]}#{fb.request_id}: {fb.reason}")
                self._send(context, i)


def measure_drivers(scenario: Scenario, duration: float, senses: bool = False) -> Measurement:
    """(b) physics plus drivers; with senses, (d) plus the S300s, geometric cameras and SLAM."""
    m = Measurement("(d) drivers + senses" if senses else "(b) drivers", len(scenario.robots), duration)
    t0 = time.perf_counter()
    fac = factory_mod.build(scenario, controller="none", senses=senses)
    simulator = Simulator(fac.diagram)
    shuttle = Shuttle(fac)
    shuttle.fix_all(simulator.get_mutable_context())
    m.build_s = time.perf_counter() - t0
    _advance(simulator, m, duration, shuttle)
    m.notes.append(f"{shuttle.succeeded} legs done, {len(shuttle.failed)} failed")
    if shuttle.failed:
        m.notes.append("first failure: " + shuttle.failed[0])
    return m


# ---- (c) the full scripted factory --------------------------------------------------


def measure_factory(duration: float) -> Measurement:
    scenario = simulation.load(paths.SCENARIOS / "paper_factory.yaml")
    m = Measurement("(c) scripted paper_factory", len(scenario.robots), duration)
    t0 = time.perf_counter()
    fac = factory_mod.build(scenario)
    simulator = Simulator(fac.diagram)
    m.build_s = time.perf_counter() - t0
    _advance(simulator, m, duration)
    try:
        metrics = simulation.collect_metrics(fac, simulator.get_context())
        m.notes.append(f"{metrics['deliveries']} deliveries, {metrics['packages']['picks']} picks")
    except Exception as error:  # metrics are a side note; never lose the timing for them
        m.notes.append(f"metrics unavailable: {type(error).__name__}")
    return m


# ---- report -------------------------------------------------------------------------


def machine() -> dict:
    return {"nproc": os.cpu_count(), "cpu": cpu_name(), "python": platform.python_version(),
            "drake": pydrake.__version__ if hasattr(pydrake, "__version__") else _drake_version(),
            "platform": platform.platform()}


def _drake_version() -> str:
    from importlib.metadata import version
    return version("drake")


def table(results: list[Measurement]) -> str:
    plant_rtf = {m.robots: m.rtf for m in results if m.case.startswith("(a)")}
    rows = ["| case | robots | simulated s | build s | wall s | RTF | CPU s | RTF (CPU) | (b)/(a) "
            "| solver failure | notes |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- |"]
    for m in results:
        ratio = ""
        if m.case.startswith("(b)") and m.robots in plant_rtf:
            ratio = f"{m.rtf / plant_rtf[m.robots]:.2f}"
        failure = f"yes, at t={m.sim_reached:.2f} s: {m.failure}" if m.failure else "no"
        sim = f"{m.sim_reached:.1f}" + ("" if m.failure else "")
        rows.append(f"| {m.case} | {m.robots} | {sim} | {m.build_s:.2f} | {m.wall_s:.2f} | {m.rtf:.1f} "
                    f"| {m.cpu_s:.2f} | {m.cpu_rtf:.1f} | {ratio} | {failure} | {'; '.join(m.notes)} |")
    return "\n".join(rows)


def report(results: list[Measurement], argv: list[str], load: tuple[float, float]) -> str:
    info = machine()
    command = "python benchmarks/rtf.py" + ("" if not argv else " " + " ".join(argv))
    return "\n".join([
        "# Real-time factors",
        "",
        f"- date: {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}",
        f"- machine: {info['nproc']} cores (nproc), {info['cpu']}, {info['platform']}",
        f"- python {info['python']}, drake {info['drake']}",
        f"- command: `{command}`",
        f"- 1-min load average before / after: {load[0]:.2f} / {load[1]:.2f} (this run adds about 1;",
        "  well above that, another process shared the 2 cores: rerun on a quiet machine)",
        "",
        "RTF = simulated seconds / wall seconds of Simulator.Initialize + AdvanceTo (build excluded);",
        "RTF (CPU) the same over this process's CPU seconds, which other processes on a shared",
        "machine inflate far less than the wall time (they still slow it through shared caches).",
        "(a) bare plant with constant desired states; (b) factory.build(controller=\"none\") with every",
        "robot shuttling 3 m ahead and back through its move_to_position input; (c) the scripted",
        "controller on scenarios/paper_factory.yaml.  Fleets: benchmarks/fleet.py.",
        "",
        table(results),
        "",
    ])


def fastest(measure, repeat: int, *args) -> Measurement:
    """The fastest of `repeat` runs of one case (a failed run only if every run failed)."""
    runs = [measure(*args) for _ in range(max(1, repeat))]
    ok = [m for m in runs if not m.failure] or runs
    best = min(ok, key=lambda m: m.wall_s)
    if repeat > 1:
        best.notes.append(f"fastest of {len(runs)} (wall {', '.join(f'{m.wall_s:.2f}' for m in runs)} s)")
    return best


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[1, 10, 50])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated s per fleet run")
    parser.add_argument("--long-fleet-duration", type=float, default=10.0,
                        help=f"simulated s for fleets of more than {LONG_FLEET} robots")
    parser.add_argument("--factory-duration", type=float, default=60.0,
                        help="simulated s of (c); 0 skips it")
    parser.add_argument("--repeat", type=int, default=1,
                        help="runs per case; the fastest is reported (for a shared machine)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)

    load_before = os.getloadavg()[0]
    results: list[Measurement] = []
    for n in args.robots:
        duration = args.duration if n <= LONG_FLEET else min(args.duration, args.long_fleet_duration)
        scenario = fleet_scenario(n, duration=duration)
        for measure in (measure_plant, measure_drivers,
                        lambda sc, d: measure_drivers(sc, d, senses=True)):
            m = fastest(measure, args.repeat, scenario, duration)
            print(f"{m.case:<28} n={n:<3} {m.sim_reached:6.1f} s sim in {m.wall_s:7.2f} s wall: "
                  f"RTF {m.rtf:6.1f} (CPU {m.cpu_rtf:6.1f}){'  FAILED: ' + m.failure if m.failure else ''}",
                  flush=True)
            results.append(m)
    if args.factory_duration > 0:
        m = fastest(measure_factory, args.repeat, args.factory_duration)
        print(f"{m.case:<28} n={m.robots:<3} {m.sim_reached:6.1f} s sim in {m.wall_s:7.2f} s wall: "
              f"RTF {m.rtf:6.1f}{'  FAILED: ' + m.failure if m.failure else ''}", flush=True)
        results.append(m)

    text = report(results, argv, (load_before, os.getloadavg()[0]))
    print()
    print(table(results))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
