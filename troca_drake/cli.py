"""The `troca` command line: a thin layer over troca_drake.simulation.

    troca run SCENARIO [--duration S] [--seed N] [--out DIR] [--controller C]
                       [--set key=value ...] [--meshcat] [--no-replay] [--quiet]
    troca diagram SCENARIO [--depth N] [--out DIR]
    troca report DIR
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from troca_drake.scenario import ScenarioError


def _overrides(args) -> list[str]:
    overrides = list(args.set or [])
    if getattr(args, "duration", None) is not None:
        overrides.append(f"duration={args.duration}")
    if getattr(args, "seed", None) is not None:
        overrides.append(f"seed={args.seed}")
    return overrides


def _cmd_run(args) -> int:
    from troca_drake import simulation
    scenario = simulation.load(args.scenario, _overrides(args))
    out = Path(args.out) if args.out else Path("out") / scenario.name
    result = simulation.run(scenario, out_dir=out, controller=args.controller, progress=not args.quiet,
                            live_meshcat=args.meshcat, replay=not args.no_replay)
    print(simulation.summary_table(result))
    print(f"wrote {len(result.files)} files to {out}/: " + ", ".join(Path(f).name for f in result.files))
    return 0


def _cmd_diagram(args) -> int:
    from troca_drake import simulation
    from troca_drake.factory import build
    scenario = simulation.load(args.scenario, _overrides(args))
    factory = build(scenario, controller=args.controller)
    out = Path(args.out) if args.out else Path("out") / scenario.name
    out.mkdir(parents=True, exist_ok=True)
    files = simulation.write_diagram(factory, out / "diagram.dot", max_depth=args.depth)
    print("wrote " + ", ".join(files))
    return 0


def _cmd_report(args) -> int:
    from troca_drake.report import report
    print(report(args.dir))
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="troca", description="TROCA fleet simulation on Drake")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="simulate a scenario and write its outputs")
    run.add_argument("scenario", help="scenario YAML file")
    run.add_argument("--duration", type=float, help="simulated seconds (overrides the scenario)")
    run.add_argument("--seed", type=int, help="random seed (overrides the scenario)")
    run.add_argument("--out", help="output directory (default out/<scenario name>)")
    run.add_argument("--controller", choices=["scripted", "baseline", "troca"],
                     help="controller of every robot (default: the scenario's)")
    run.add_argument("--set", action="append", metavar="KEY=VALUE",
                     help="override a scenario key, e.g. --set robots.0.battery.initial=0.3")
    run.add_argument("--meshcat", action="store_true", help="serve a live Meshcat view on localhost")
    run.add_argument("--no-replay", action="store_true", help="do not record replay.html")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=_cmd_run)
    diagram = sub.add_parser("diagram", help="write the system diagram (Graphviz)")
    diagram.add_argument("scenario")
    diagram.add_argument("--depth", type=int, default=1, help="how many levels of subsystems to draw")
    diagram.add_argument("--out", help="output directory (default out/<scenario name>)")
    diagram.add_argument("--controller", choices=["scripted", "baseline", "troca"])
    diagram.add_argument("--set", action="append", metavar="KEY=VALUE")
    diagram.set_defaults(func=_cmd_diagram)
    rep = sub.add_parser("report", help="print the statistics of a run from its gm.sqlite alone")
    rep.add_argument("dir", help="a run's output directory (or a gm.sqlite file)")
    rep.set_defaults(func=_cmd_report)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as error:
        print(f"troca: scenario error: {error}", file=sys.stderr)
        return 2
    except NotImplementedError as error:
        print(f"troca: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
