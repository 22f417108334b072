"""The baseline controller under transport demand: deliveries per robot-hour and attend times.

    python benchmarks/baseline_demand.py [--rates 15 30 60] [--duration 900]

Runs scenarios/paper_factory.yaml with every robot on the baseline controller,
the four cell operators and the supervisor logged in, and a Poisson demand at
each rate, one run after another (2 cores: one simulation at a time).  Writes
benchmarks/results/baseline_demand.md.  Every figure is simulated and
deterministic for a seed; only the wall seconds depend on the machine.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from report_header import cpu_name  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OPERATORS = ("operators=[{user: ana, cell: cell_a}, {user: ben, cell: cell_b}, {user: cat, cell: cell_c}, "
             "{user: dan, cell: cell_d}, {user: sue, role: supervisor}]")
EARLY_S = 600.0   # requests created in the first 10 minutes


def one_run(rate: float, duration: float, seed: int | None) -> dict:
    from troca_drake.gm_store import read_table
    from troca_drake.simulation import load, run
    overrides = [OPERATORS, "demand.pattern=poisson", f"demand.rate_per_hour={rate}", "demand.first_tag=300",
                 f"duration={duration}"] + ([f"seed={seed}"] if seed is not None else [])
    scenario = load(ROOT / "scenarios" / "paper_factory.yaml", overrides=overrides)
    with tempfile.TemporaryDirectory() as out:
        wall = time.perf_counter()
        result = run(scenario, out_dir=out, controller="baseline", progress=False, replay=False)
        wall = time.perf_counter() - wall
        rows = read_table(out, "requests")
    m = result.metrics
    robots = len(scenario.robots)
    demand_rows = [r for r in rows if r["created_by"] != "gm" and r["created_at"] > 0.0]
    early = [r for r in demand_rows if r["created_at"] < EARLY_S]
    early_done = [r for r in early if r["status"] == "delivered"]
    early_all = [r for r in rows if r["created_at"] < EARLY_S]
    early_all_done = [r for r in early_all if r["status"] == "delivered"]
    req = m["requests"]
    return {
        "rate": rate, "duration": duration, "robots": robots, "wall_s": wall,
        "created": req["created"], "delivered": req["delivered"], "open": req["open"],
        "failed": req["failed"],
        "per_robot_hour": req["delivered"] / (robots * duration / 3600.0),
        "attend": req["attend_time_s"], "delivery": req["delivery_time_s"],
        "demand_created": len(demand_rows), "early": len(early), "early_delivered": len(early_done),
        "early_all": len(early_all), "early_all_delivered": len(early_all_done),
        "unaccounted": m["packages"]["unaccounted"], "collisions": m["safety"]["collisions"],
        "protective_stops": m["safety"].get("protective_stops"),
    }


def _t(stats: dict, key: str) -> str:
    v = (stats or {}).get(key)
    return "-" if v is None else f"{v:.0f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[15.0, 30.0, 60.0])
    ap.add_argument("--duration", type=float, default=900.0)
    ap.add_argument("--seed", type=int, default=None, help="scenario seed override (default: the file's)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "baseline_demand.md"))
    args = ap.parse_args(argv)
    load0 = os.getloadavg()[0]
    results = []
    for rate in args.rates:
        r = one_run(rate, args.duration, args.seed)
        print(f"rate {rate:g}/h: {r['delivered']}/{r['created']} delivered, "
              f"{r['per_robot_hour']:.2f} per robot-hour, wall {r['wall_s']:.0f} s", flush=True)
        results.append(r)
    cpu = cpu_name()
    import pydrake
    lines = [
        "# Baseline controller under Poisson transport demand", "",
        f"- date: {datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')}",
        f"- machine: {os.cpu_count()} cores, {cpu}, {platform.platform()}",
        f"- python {platform.python_version()}, drake {getattr(pydrake, '__version__', '?')}",
        f"- command: `python benchmarks/baseline_demand.py {' '.join(argv if argv is not None else sys.argv[1:])}`"
        .rstrip() + "`" * 0,
        f"- scenario: scenarios/paper_factory.yaml (3 robots), controller baseline, 4 operators + supervisor, "
        f"demand.pattern=poisson, first_tag=300, {args.duration:g} simulated s per run",
        f"- 1-min load average before / after: {load0:.2f} / {os.getloadavg()[0]:.2f}", "",
        "Deliveries per robot-hour = delivered requests (the initial registry requests included) / "
        "(robots x simulated hours).  Attend = creation -> pickup, delivery = creation -> delivered "
        "(GM metrics, s).  Early = demand requests created in the first 600 s, and how many of them "
        "were delivered by the end (in brackets: all requests, the 14 initial registry ones included).", "",
        "| rate /h | created | delivered | open | failures | per robot-hour | attend min / mean / max s "
        "| delivery mean / max s | early delivered | unaccounted | collisions | wall s |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | --- | --- | ---: | ---: | ---: | ---: |",
    ]
    for r in results:
        early = f"{r['early_delivered']}/{r['early']} ({r['early_all_delivered']}/{r['early_all']} all)"
        lines.append(
            f"| {r['rate']:g} | {r['created']} | {r['delivered']} | {r['open']} | {r['failed']} "
            f"| {r['per_robot_hour']:.2f} | {_t(r['attend'], 'min')} / {_t(r['attend'], 'mean')} / "
            f"{_t(r['attend'], 'max')} | {_t(r['delivery'], 'mean')} / {_t(r['delivery'], 'max')} | {early} "
            f"| {r['unaccounted']} | {r['collisions']} | {r['wall_s']:.0f} |")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
