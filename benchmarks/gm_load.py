"""A load run of the operations: 10 robots on the baseline controller under an
offered demand of 1000 new packages an hour, in the paper factory.

    python benchmarks/gm_load.py [--duration 600] [--rate 1000]

The pickup spots can hold only so many waiting packages, so arrivals beyond that
wait off the floor (counted as deferred).  What must hold: no request is lost
(the GM's invariants), every package is accounted for, nothing collides.
Writes benchmarks/results/gm_load.md.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_header import header  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def robots_override(n: int) -> str:
    """n robots in the open middle of paper_factory, two rows."""
    entries = []
    for k in range(n):
        x = 9.0 + 4.5 * (k % 5)
        y = 10.0 if k < 5 else 14.5
        entries.append(f"{{name: troca_{k + 1}, tag: {30 + k}, pose: [{x}, {y}, 0.0], battery: {{initial: 0.9}}}}")
    return "robots=[" + ", ".join(entries) + "]"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "gm_load.md"))
    args = ap.parse_args(argv)
    from troca_drake.simulation import load, run
    scenario = load(ROOT / "scenarios" / "paper_factory.yaml", overrides=[
        robots_override(args.robots), f"duration={args.duration}", "demand.pattern=poisson",
        f"demand.rate_per_hour={args.rate}", "demand.pool=120", "demand.first_tag=300"])
    with tempfile.TemporaryDirectory() as out:
        wall = time.perf_counter()
        result = run(scenario, out_dir=out, controller="baseline", progress=False, replay=False)
        wall = time.perf_counter() - wall
    m = result.metrics
    lines = header("Operations under load: 10 robots, 1000 packages an hour offered", "gm_load.py", argv) + [
        f"- simulated {args.duration:.0f} s, wall {wall:.0f} s (real-time factor {args.duration / wall:.1f})",
        "",
        "| figure | value |",
        "| --- | ---: |",
        f"| arrivals planned (offered) | {m['demand']['planned']} |",
        f"| arrivals brought in | {m['demand']['arrived']} |",
        f"| arrival attempts deferred (no free pickup spot or pool package) | {m['demand']['deferred']} |",
        f"| requests created | {m['requests']['created']} |",
        f"| requests delivered | {m['requests']['delivered']} |",
        f"| requests open / claimed / picked at the end | {m['requests']['open']} / {m['requests']['claimed']} / {m['requests']['picked']} |",
        f"| requests failed (reported or timed out) | {m['requests']['failed']} |",
        f"| deliveries per robot-hour | {m.get('deliveries_per_robot_hour', 0):.1f} |",
        f"| messages sent / delivered / dropped / malformed | {m['messages']['sent']} / {m['messages']['delivered']} / {m['messages']['dropped']} / {m['messages']['malformed']} |",
        f"| GM messages rejected | {m['gm']['rejected']} |",
        f"| packages unaccounted | {m['packages']['unaccounted']} |",
        f"| collisions | {m['safety']['collisions']} |",
        f"| GM invariant violations (lost requests) | {m['gm_invariants']} |",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    return 0 if m["gm_invariants"] == 0 and m["packages"]["unaccounted"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
