"""Slots an inventory pass checks, per shelf level, for shelf geometries side by side.

    python benchmarks/shelf_checks.py [--scenario paper_factory] [--levels 0.12,0.39,0.66 ...] [--out FILE]

For each `--levels` (slot surface heights of every shelf; default: the
scenario's own), `troca_drake.shelf_checks.pass_checks` places the first robot
along each shelf's inventory pass and counts the slots the cameras and the
Perception codelet's close-view test check there.  The scenario validator is
skipped for the comparison only (a geometry it now rejects can still be
measured).  No simulation runs.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from troca_drake import paths
from troca_drake.scenario import load_scenario
from troca_drake.shelf_checks import pass_checks

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_header import emit, header  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper_factory", help="a name under scenarios/ or a path")
    ap.add_argument("--levels", nargs="*", default=[], help="comma-separated slot heights, m")
    ap.add_argument("--out", type=Path, help="also write the table here (markdown)")
    args = ap.parse_args()
    path = paths.scenario(args.scenario)
    scenario = load_scenario(str(path))
    lines = header(f"Slots checked on an inventory pass: {path.stem}", "shelf_checks.py", sys.argv[1:])
    lines += ["", "| levels (m) | checked, all shelves | by level (lowest first) |", "| --- | ---: | --- |"]
    for spec in args.levels or [",".join(str(h) for h in scenario.warehouse.shelves[0].levels)]:
        levels = [float(h) for h in spec.split(",")]
        shelves = [replace(s, levels=list(levels)) for s in scenario.warehouse.shelves]
        checks = pass_checks(replace(scenario, warehouse=replace(scenario.warehouse, shelves=shelves)))
        checked = set().union(*(c for c, _ in checks.values()))
        slots = set().union(*(s for _, s in checks.values()))
        by_level = [f"L{k}: {sum(1 for n in checked if f'.L{k}S' in n)} / {sum(1 for n in slots if f'.L{k}S' in n)}"
                    for k in range(len(levels))]
        lines.append(f"| {', '.join(f'{h:g}' for h in levels)} | {len(checked)} / {len(slots)} | {', '.join(by_level)} |")
    emit(lines, args.out)


if __name__ == "__main__":
    main()
