"""CPU seconds to build and simulate a scenario: the figure to compare two checkouts by.

    python benchmarks/cpu_time.py [--scenario paper_factory] [--duration 60] [--repeat 2]

Builds the diagram and runs `Simulator.AdvanceTo(duration)`, timing each with
`time.process_time` (CPU time, so another process on the other core weighs less
than in wall time).  No files are written, no replay is recorded.  To compare two
commits, run it from each checkout in turn (a worktree of the other), alternating,
and quote both: this machine's speed drifts over an afternoon.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from pydrake.systems.analysis import Simulator

from troca_drake import paths, simulation
from troca_drake.factory import build

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_header import emit, header  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper_factory", help="a name under scenarios/ or a path")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--out", type=Path, help="also write the table here (markdown)")
    args = ap.parse_args()
    path = paths.scenario(args.scenario)
    lines = header(f"CPU time: {path.stem}, {args.duration:g} s", "cpu_time.py", sys.argv[1:])
    lines += [f"- code: {Path(simulation.__file__).resolve().parent.parent}", "",
              "| run | load at start | build CPU s | simulate CPU s | CPU real-time factor |",
              "| ---: | ---: | ---: | ---: | ---: |"]
    for k in range(args.repeat):
        load = os.getloadavg()[0]
        scenario = simulation.load(path, overrides=[f"duration={args.duration}"])
        c0 = time.process_time()
        factory = build(scenario)
        c1 = time.process_time()
        simulator = Simulator(factory.diagram)
        simulator.Initialize()
        simulator.AdvanceTo(args.duration)
        c2 = time.process_time()
        lines.append(f"| {k + 1} | {load:.2f} | {c1 - c0:.2f} | {c2 - c1:.2f} | {args.duration / (c2 - c1):.2f} |")
    emit(lines, args.out)


if __name__ == "__main__":
    main()
