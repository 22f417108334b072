"""The cost of the TROCA mind per robot per simulated second, beside physics and sensing, in one run.

    python benchmarks/mind_cost.py [--scenario paper_factory one_cell] [--duration 60]
                                   [--top 10] [--out benchmarks/results/mind_cost.md]

For each scenario (a name under scenarios/ or a path; geometric cameras, every
robot on the same controller, the scenario's seed, ``duration`` overridden to
--duration) it runs, one after the other in this process:

  (1) physics + drivers   factory.build(controller="scripted", senses=False)
  (2) + sensing           factory.build(controller="scripted", senses=True)
  (3) + TROCA mind        factory.build(controller="troca", senses=True)
  (P) (3) again under cProfile (deterministic profiler, same process, same seed)

Wall time covers Simulator.Initialize and AdvanceTo in 0.5 s chunks
(rtf._advance), not the diagram build (reported separately).

Part 2, unprofiled: RTF of (1)-(3), their ratios, and marginal costs in ms of
wall time per robot per simulated second, (k) - (k-1).  (3) - (2) is the
mind's marginal cost: it *replaces* the scripted controller, so it is the mind
minus the (cheap) scripted tour.

Part 1, from (P): wall time attributed to four groups by the *own time*
(tottime) of every profiled function, grouped by its file, so nothing is
counted twice:

  mind      troca_drake/mind/*.py
  sensing   troca_drake/systems/laser.py, camera.py, slam.py
  drivers   every other troca_drake/systems/*.py (drivers, battery, custody,
            humans, safety, metrics, network, GM, scripted controller...)
  rest      Drake's C++ (plant, SceneGraph, simulator, framework): the own
            time of Simulator.Initialize / AdvanceTo, which is everything not
            spent inside a Python callback, plus the harness.

Functions with no group of their own (C builtins such as port.Eval,
context.get_abstract_state, numpy and gtsam calls; Python helpers outside those
files: troca_drake/navigation.py, interfaces.py, dataclasses, numpy's Python
code) are charged to whoever called them: cProfile keeps each callee's own
time per calling function, so one level is exact; deeper chains are split by
the callers' cumulative-time shares.  The table shows, per group, the Python
own time in its files and the time of what it called that way.  Profiling
overhead: (P) wall / (3) wall; cProfile's per-call cost inflates the Python
groups more than Drake's C++, so the shares under the profiler overstate the
Python side -- the unprofiled marginal costs of part 2 are the figures to quote.

Per-codelet breakdown: before the build, every Codelet subclass gets its own
copy of the shell's ``_update``, and every MemoryContainer of its slots' calc (the same code,
renamed ``_update<Class>``, so the profiler keys them apart; behaviour is
unchanged and no source file is touched).  A codelet's time is the cumulative
time of its update: read_inputs, the skip check, activation, proc and state
writes, including any upstream *Python* output calc its input Evals trigger
(those are computed once and cached for every reader).  Run one benchmark
process at a time.
"""

from __future__ import annotations

import argparse
import cProfile
import math
import os
import pstats
import sys
import time
import types
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from pydrake.systems.analysis import Simulator

from troca_drake import factory as factory_mod
from troca_drake import paths, simulation

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_header import header  # noqa: E402
from rtf import Measurement, _advance, machine  # noqa: E402

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "mind_cost.md"
GROUPS = ("mind", "sensing", "drivers", "rest")
SENSING_FILES = ("laser.py", "camera.py", "slam.py")
CONFIGS = (("(1) physics + drivers", "scripted", False),
           ("(2) + sensing", "scripted", True),
           ("(3) + TROCA mind", "troca", True))


# ---- per-codelet update copies ---------------------------------------------------------


def _renamed(function, label: str):
    """`function` with its code renamed `<name><label>`: same behaviour, its own profiler key."""
    code = function.__code__.replace(co_name=f"{function.__name__}<{label}>",
                                     co_qualname=f"{function.__qualname__}<{label}>")
    copy = types.FunctionType(code, function.__globals__, code.co_name, function.__defaults__,
                              function.__closure__)
    copy.__kwdefaults__ = function.__kwdefaults__
    return copy


def _subclasses(cls):
    for sub in cls.__subclasses__():
        yield sub
        yield from _subclasses(sub)


def instrument_codelets() -> dict[str, type]:
    """Give every codelet class its own `_update` copy, every memory container its own `_calc_slots`;
    {label: class}."""
    from troca_drake.mind import agent
    from troca_drake.mind import actions, motivation, motor, multistep, perception, plans, sensory  # noqa: F401
    from troca_drake.mind.codelet import Codelet
    from troca_drake.mind.memory import MemoryContainer

    shell = Codelet.__dict__["_update"]
    labels = {}
    for sub in _subclasses(Codelet):
        own = sub.__dict__.get("_update")
        if own is not None and not own.__name__.startswith("_update<"):
            continue    # a subclass with an update of its own: its functions are keyed apart already
        sub._update = _renamed(shell, sub.__name__)
        labels[sub.__name__] = sub

    container_calc = MemoryContainer.__dict__["_calc_slots"]
    container_classes: dict[str, type] = {}
    original = agent.MemoryContainer

    def named_container(name, *args, **kwargs):
        cls = container_classes.get(name)
        if cls is None:
            label = f"MemoryContainer[{name}]"
            cls = type(label, (original,), {"_calc_slots": _renamed(container_calc, label)})
            container_classes[name] = cls
            labels[label] = cls
        return cls(name, *args, **kwargs)

    agent.MemoryContainer = named_container
    return labels


# ---- Drake's copies of Python abstract states ---------------------------------------------


class CopyCensus:
    """Times the copy.deepcopy calls the simulator itself makes (Value[object] clones of abstract
    state around unrestricted updates), by the group owning the copied value's type.

    Only top-level calls made straight from the simulator (their Python caller is rtf._advance)
    are timed; copies made inside a port Eval or HasValue are already charged to the Python
    caller by the profile.  Values of shared interface types (troca_drake/interfaces.py,
    messages.py), None and builtins are 'unassigned'."""

    def __init__(self):
        self.seconds = defaultdict(float)
        self.calls = defaultdict(int)
        self.by_type = defaultdict(float)
        self._original = None

    @staticmethod
    def group_of(value) -> tuple[str, str]:
        probe = value
        if isinstance(value, (tuple, list)):
            probe = next((v for v in value if v is not None), None)
            name = f"tuple[{type(probe).__name__}]"
        else:
            name = type(value).__name__
        module = type(probe).__module__ or ""
        if module.startswith("troca_drake.mind"):
            return "mind", name
        if module.startswith("troca_drake.systems."):
            leaf = module.rsplit(".", 1)[-1] + ".py"
            return ("sensing" if leaf in SENSING_FILES else "drivers"), name
        return "unassigned", name

    def __enter__(self):
        import copy
        original = self._original = copy.deepcopy
        advance = _advance.__code__
        clock, frame = time.perf_counter, sys._getframe
        seconds, calls, by_type, group_of = self.seconds, self.calls, self.by_type, self.group_of

        def deepcopy(x, memo=None, _nil=[]):   # noqa: B006 (copy.deepcopy's own signature)
            if memo is not None or frame(1).f_code is not advance:
                return original(x, memo, _nil)
            t0 = clock()
            result = original(x)
            dt = clock() - t0
            group, name = group_of(x)
            seconds[group] += dt
            calls[group] += 1
            by_type[name] += dt
            return result

        copy.deepcopy = deepcopy
        return self

    def __exit__(self, *exc):
        import copy
        copy.deepcopy = self._original
        return False


# ---- measurement -----------------------------------------------------------------------


@dataclass
class Run:
    scenario: str
    case: str
    controller: str
    senses: bool
    m: Measurement
    load: float = math.nan
    profiled: bool = False
    stats: pstats.Stats | None = None
    census: CopyCensus | None = None
    cpu_s: float = math.nan     # process CPU time over the same span: below wall = the cores were shared
    notes: list[str] = field(default_factory=list)

    def ms_per_robot_s(self, seconds: float | None = None) -> float:
        s = self.m.wall_s if seconds is None else seconds
        return 1e3 * s / max(self.m.robots, 1) / self.m.sim_reached if self.m.sim_reached > 0 else math.nan


def load_scenario(name: str, duration: float):
    return simulation.load(paths.scenario(name), overrides=[f"duration={duration}", "sensing.camera=geometric"])


def measure(scenario_name: str, case: str, controller: str, senses: bool, duration: float,
            profile: bool = False) -> Run:
    scenario = load_scenario(scenario_name, duration)
    m = Measurement(case + (" under cProfile" if profile else ""), len(scenario.robots), duration)
    run = Run(scenario.name, case, controller, senses, m, load=os.getloadavg()[0], profiled=profile)
    t0 = time.perf_counter()
    fac = factory_mod.build(scenario, controller=controller, senses=senses)
    simulator = Simulator(fac.diagram)
    m.build_s = time.perf_counter() - t0
    cpu0 = time.process_time()
    if profile:
        profiler = cProfile.Profile()
        with CopyCensus() as run.census:
            profiler.enable()
            _advance(simulator, m, duration)
            profiler.disable()
        run.stats = pstats.Stats(profiler)
    else:
        _advance(simulator, m, duration)
    run.cpu_s = time.process_time() - cpu0
    try:
        metrics = simulation.collect_metrics(fac, simulator.get_context())
        run.notes.append(f"{metrics['deliveries']} deliveries, {metrics['packages']['picks']} picks")
    except Exception as error:  # a side note; never lose the timing for it
        run.notes.append(f"metrics unavailable: {type(error).__name__}")
    if m.failure:
        run.notes.append(f"FAILED at t={m.sim_reached:.2f}: {m.failure}")
    print(f"{run.scenario:<14} {m.case:<36} n={m.robots} {m.sim_reached:6.1f} s sim in {m.wall_s:7.2f} s "
          f"wall (build {m.build_s:.1f} s, CPU {run.cpu_s:.2f} s): RTF {m.rtf:6.2f}, load {run.load:.2f}", flush=True)
    return run


# ---- attribution -----------------------------------------------------------------------


def own_group(key) -> str | None:
    """The group of a function by its file, or None when its caller's group applies."""
    filename = key[0].replace("\\", "/")
    if "/troca_drake/mind/" in filename:
        return "mind"
    if "/troca_drake/systems/" in filename:
        return "sensing" if Path(filename).name in SENSING_FILES else "drivers"
    if filename == "~" and ("pydrake.systems.analysis.AdvanceTo" in key[2]
                            or "pydrake.systems.analysis.Initialize" in key[2]):
        return "rest"
    if filename.endswith("benchmarks/mind_cost.py") and key[2] == "deepcopy":
        return None     # the copy census wrapper: charged to whoever called it, like copy.deepcopy
    if filename.endswith(("benchmarks/mind_cost.py", "benchmarks/rtf.py")):
        return "rest"
    return None


def attribute(stats: pstats.Stats) -> tuple[dict, dict, dict]:
    """(group -> own s in its files, group -> s of unowned callees charged to it, function weights)."""
    table = stats.stats
    weights: dict = {}

    def weight(key, depth=0) -> dict:
        if key in weights:
            return weights[key]
        group = own_group(key)
        if group is not None:
            weights[key] = {group: 1.0}
            return weights[key]
        if depth > 50 or key not in table:
            return {"rest": 1.0}
        weights[key] = {"rest": 1.0}      # cycle guard while resolving
        callers = table[key][4]
        total = sum(edge[3] for edge in callers.values())
        w = defaultdict(float)
        for caller, edge in callers.items():
            share = edge[3] / total if total > 0 else 1.0 / len(callers)
            for g, x in weight(caller, depth + 1).items():
                w[g] += share * x
        if not callers:
            w["rest"] = 1.0
        weights[key] = dict(w)
        return weights[key]

    own = defaultdict(float)
    charged = defaultdict(float)
    for key, (cc, nc, tt, ct, callers) in table.items():
        group = own_group(key)
        if group is not None:
            own[group] += tt
            continue
        if not callers:
            charged["rest"] += tt
            continue
        for caller, edge in callers.items():   # edge = (cc, nc, tt, ct) of key when called from caller
            for g, x in weight(caller).items():
                charged[g] += edge[2] * x
    return own, charged, weights


def codelet_rows(stats: pstats.Stats, labels: dict[str, type]) -> list[tuple]:
    """(cumulative s, updates, proc runs or None, label) per codelet class / container."""
    by_name = defaultdict(lambda: [0.0, 0])
    for key, (cc, nc, tt, ct, callers) in stats.stats.items():
        name = key[2]
        prefix = next((p for p in ("_update<", "_calc_slots<") if name.startswith(p)), None)
        if prefix and name.endswith(">"):
            label = name[len(prefix):-1]
            by_name[label][0] += ct
            by_name[label][1] += nc
        elif "/troca_drake/mind/agent.py" in key[0].replace("\\", "/") and name in ("_drives", "_winner"):
            by_name["MindMonitor (output calcs)"][0] += ct
            by_name["MindMonitor (output calcs)"][1] += nc
    proc_owners = defaultdict(list)
    for label, cls in labels.items():
        proc = getattr(cls, "proc", None)
        code = getattr(proc, "__code__", None)
        if code is not None:
            proc_owners[(code.co_filename, code.co_firstlineno, code.co_name)].append(label)
    proc_calls = {}
    for key, owners in proc_owners.items():
        if len(owners) == 1 and key in stats.stats:
            proc_calls[owners[0]] = stats.stats[key][1]
    return sorted(((ct, nc, proc_calls.get(label), label) for label, (ct, nc) in by_name.items()), reverse=True)


def top_functions(stats: pstats.Stats, group: str, n: int) -> list[tuple]:
    rows = []
    for key, (cc, nc, tt, ct, callers) in stats.stats.items():
        if own_group(key) == group:
            rows.append((tt, ct, nc, f"{Path(key[0]).parent.name}/{Path(key[0]).name}:{key[1]}:{key[2]}"))
    return sorted(rows, reverse=True)[:n]


def top_charged(stats: pstats.Stats, weights: dict, group: str, n: int) -> list[tuple]:
    """Unowned callees (builtins, helpers) by the own time charged to `group`."""
    rows = []
    for key, (cc, nc, tt, ct, callers) in stats.stats.items():
        if own_group(key) is not None:
            continue
        s = sum(edge[2] * weights.get(caller, {}).get(group, 0.0) for caller, edge in callers.items())
        if s > 0:
            where = key[2] if key[0] == "~" else f"{Path(key[0]).name}:{key[1]}:{key[2]}"
            rows.append((s, where))
    return sorted(rows, reverse=True)[:n]


# ---- report ----------------------------------------------------------------------------


def _f(x: float, digits: int = 2) -> str:
    return "" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def part2_table(runs: list[Run]) -> str:
    rows = ["| scenario | configuration | robots | sim s | build s | wall s | RTF | RTF / RTF(1) | "
            "wall ms per robot per sim s | marginal ms per robot per sim s | CPU s / wall s | load | notes |",
            "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    first = prev = None
    for r in runs:
        if r.profiled:
            continue
        if r.case.startswith("(1)"):
            first = prev = None
        ratio = r.m.rtf / first.m.rtf if first else 1.0
        marginal = r.ms_per_robot_s() - prev.ms_per_robot_s() if prev else r.ms_per_robot_s()
        rows.append(f"| {r.scenario} | {r.case} ({r.controller}, senses={r.senses}) | {r.m.robots} "
                    f"| {r.m.sim_reached:.1f} | {r.m.build_s:.1f} | {r.m.wall_s:.2f} | {r.m.rtf:.2f} "
                    f"| {ratio:.2f} | {r.ms_per_robot_s():.1f} | {marginal:+.1f} | {r.cpu_s / r.m.wall_s:.2f} | {r.load:.2f} "
                    f"| {'; '.join(r.notes)} |")
        first = first or r
        prev = r
    return "\n".join(rows)


def group_times(run: Run) -> tuple[dict, dict, dict, dict, dict]:
    """(own, charged, copies, total, weights) per group: the simulator's state copies of a
    group's values (CopyCensus) move from 'rest' to that group."""
    own, charged, weights = attribute(run.stats)
    copies = {g: run.census.seconds.get(g, 0.0) if run.census else 0.0 for g in GROUPS[:-1]}
    copies["rest"] = -sum(copies.values())
    total = {g: own[g] + charged[g] + copies[g] for g in GROUPS}
    return own, charged, copies, total, weights


def part1_tables(profiled: Run, unprofiled: Run | None, labels: dict, top: int) -> list[str]:
    own, charged, copies, totals, weights = group_times(profiled)
    total = sum(totals.values())
    wall = profiled.m.wall_s
    scale = unprofiled.m.wall_s / wall if unprofiled and wall > 0 else math.nan
    lines = [f"### {profiled.scenario}: {profiled.m.robots} robots, {profiled.m.sim_reached:.1f} s simulated, "
             f"troca, geometric cameras",
             "",
             f"Profiled wall {wall:.2f} s (RTF {profiled.m.rtf:.2f}); unprofiled (3) "
             + (f"{unprofiled.m.wall_s:.2f} s (RTF {unprofiled.m.rtf:.2f}): profiling overhead "
                f"x{wall / unprofiled.m.wall_s:.2f}." if unprofiled else "not measured.")
             + f" Profiled time attributed: {total:.2f} s; CPU/wall {profiled.cpu_s / wall:.2f}; "
               f"load {profiled.load:.2f}.",
             "",
             "| group | own Python s | + callees charged s | + Drake's copies of its states s | total s | share "
             "| ms per robot per sim s (profiled) | x (3)/(P) wall: unprofiled estimate |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for g in GROUPS:
        s = totals[g]
        lines.append(f"| {g} | {own[g]:.2f} | {charged[g]:.2f} | {copies[g]:+.2f} | {s:.2f} | {100 * s / total:.1f} % "
                     f"| {profiled.ms_per_robot_s(s):.2f} | {profiled.ms_per_robot_s(s * scale):.2f} |")
    lines.append(f"| all | {sum(own.values()):.2f} | {sum(charged.values()):.2f} | 0 | {total:.2f} | 100 % "
                 f"| {profiled.ms_per_robot_s(total):.2f} | {profiled.ms_per_robot_s(total * scale):.2f} |")
    lines += ["", "The last column scales every group by the same factor; cProfile slows Python more than C++,",
              "so it still overstates the Python groups (see part 2 for unprofiled marginal costs).", ""]
    if profiled.census:
        c = profiled.census
        kinds = ", ".join(f"{g} {c.seconds[g]:.2f} s ({c.calls[g]} copies)" for g in sorted(c.seconds))
        types_ = ", ".join(f"`{name}` {sec:.2f}" for name, sec in sorted(c.by_type.items(), key=lambda kv: -kv[1])[:6])
        lines += [f"The simulator's own deep copies of Python abstract states (Value[object] clones around",
                  f"unrestricted updates), {sum(c.seconds.values()):.2f} s in all: {kinds}; by value type: {types_}.",
                  "'unassigned' (interface/message types, None, builtins) stays in rest.", ""]

    sim, n = profiled.m.sim_reached, max(profiled.m.robots, 1)
    mind_total = totals["mind"]
    lines += [f"Top {top} codelet classes by cumulative update time (profiled; share of the mind's {mind_total:.2f} s;",
              "the simulator's copies of a codelet's states are outside its update, so not in these rows):",
              "",
              "| codelet | cumulative s | share of mind | ms per robot per sim s | updates per robot per sim s "
              "| us per update | proc runs per robot per sim s |",
              "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for ct, nc, procs, label in codelet_rows(profiled.stats, labels)[:top]:
        lines.append(f"| {label} | {ct:.2f} | {100 * ct / mind_total:.1f} % | {profiled.ms_per_robot_s(ct):.2f} "
                     f"| {nc / n / sim:.1f} | {1e6 * ct / max(nc, 1):.0f} "
                     f"| {'' if procs is None else f'{procs / n / sim:.1f}'} |")
    lines += ["", f"Mind functions by own time (top {top}):", "",
              "| function | own s | cumulative s | calls per robot per sim s |", "| --- | ---: | ---: | ---: |"]
    for tt, ct, nc, where in top_functions(profiled.stats, "mind", top):
        lines.append(f"| {where} | {tt:.2f} | {ct:.2f} | {nc / n / sim:.0f} |")
    lines += ["", f"Builtins and helpers charged to the mind (top {top}):", "",
              "| callee | s charged to mind |", "| --- | ---: |"]
    for s, where in top_charged(profiled.stats, weights, "mind", top):
        lines.append(f"| `{where}` | {s:.2f} |")
    lines.append("")
    return lines


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", nargs="+", default=["paper_factory", "one_cell"],
                        help="scenario names under scenarios/ or paths")
    parser.add_argument("--duration", type=float, default=60.0, help="simulated s per run")
    parser.add_argument("--top", type=int, default=10, help="rows of the codelet and function tables")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)

    labels = instrument_codelets()
    load_before = os.getloadavg()
    runs: list[Run] = []
    for name in args.scenario:
        for case, controller, senses in CONFIGS:
            runs.append(measure(name, case, controller, senses, args.duration))
        runs.append(measure(name, CONFIGS[-1][0], "troca", True, args.duration, profile=True))
    load_after = os.getloadavg()

    part2 = part2_table(runs)
    part1: list[str] = []
    summary = ["| scenario | robots | RTF (1) | RTF (2) | RTF (3) | (2)/(1) | (3)/(2) | (3)/(1) | physics + drivers "
               "ms | sensing ms | mind ms (marginal) | profiled shares mind / sensing / drivers / rest |",
               "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for name in dict.fromkeys(r.scenario for r in runs):
        group = [r for r in runs if r.scenario == name]
        plain = {r.case[:3]: r for r in group if not r.profiled}
        prof = next((r for r in group if r.profiled), None)
        part1 += part1_tables(prof, plain.get("(3)"), labels, args.top)
        r1, r2, r3 = plain["(1)"], plain["(2)"], plain["(3)"]
        totals = group_times(prof)[3]
        tot = sum(totals.values())
        shares = " / ".join(f"{100 * totals[g] / tot:.0f} %" for g in GROUPS)
        summary.append(f"| {name} | {r1.m.robots} | {r1.m.rtf:.2f} | {r2.m.rtf:.2f} | {r3.m.rtf:.2f} "
                       f"| {r2.m.rtf / r1.m.rtf:.2f} | {r3.m.rtf / r2.m.rtf:.2f} | {r3.m.rtf / r1.m.rtf:.2f} "
                       f"| {r1.ms_per_robot_s():.1f} | {r2.ms_per_robot_s() - r1.ms_per_robot_s():.1f} "
                       f"| {r3.ms_per_robot_s() - r2.ms_per_robot_s():.1f} | {shares} |")

    info = machine()
    lines = header("The cost of the TROCA mind per robot per simulated second", "mind_cost.py", argv) + [
        f"- cpu: {info['cpu']}; python {info['python']}, drake {info['drake']}",
        f"- load average (1, 5, 15 min) before: {', '.join(f'{x:.2f}' for x in load_before)}; "
        f"after: {', '.join(f'{x:.2f}' for x in load_after)} (this run adds about 1 on 2 shared cores;",
        "  the 1-min load at the start of each run is in the table; above ~2 another process shared the cores,",
        "  expect +-15 % noise or more)",
        "",
        "RTF = simulated s / wall s of Simulator.Initialize + AdvanceTo (build excluded).  ms figures are wall",
        "ms per robot per simulated second.  Configurations: (1) scripted, senses=False; (2) scripted,",
        "senses=True (S300 lasers, geometric cameras, SLAM); (3) troca, senses=True; (P) = (3) under cProfile.",
        "CPU s / wall s well below 1 means another process took the core: those rows are slowed.",
        "Marginal = this row's ms - the previous row's; (3)'s marginal is the mind *replacing* the scripted tour.",
        "The module doc of benchmarks/mind_cost.py says how profiled time is grouped.",
        "",
        "## Summary",
        "",
        "\n".join(summary),
        "",
        "## Part 2: side by side, unprofiled",
        "",
        part2,
        "",
        "## Part 1: one instrumented TROCA run (cProfile, tottime grouped by file)",
        "",
        *part1,
    ]
    text = "\n".join(lines)
    print()
    print("\n".join(summary))
    print()
    print(part2)
    print()
    print("\n".join(part1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
