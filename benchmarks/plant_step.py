"""The paper factory at several plant steps, side by side in one process: speed and what it changes.

    python benchmarks/plant_step.py [--steps 0.01 0.02 0.05] [--duration 300] [--seed 7]
                                    [--out benchmarks/results/plant_step.md]

For each plant step (`time_step`), one after the other in this process, the whole
paper factory (TROCA mind, lasers, geometric cameras, SLAM, people, GM) runs
`--duration` simulated s on the same seed.  Per step: the RTF of the
simulation alone (build excluded), simulator steps per simulated s, and what the
step could change in the run: deliveries, picks and failed picks, the closest
approach to a person, SLAM's error, and the distance from the tool centre point
to the package at every grasp (packages.nearest_package, as apply_event judges it, read
by a wrapper around apply_event; the run is otherwise unchanged).  Ratios are against the
first step listed.  Wall time shares the machine with whatever else runs: the
load average is in the header.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_header import cpu_name, emit, header  # noqa: E402

from troca_drake import paths, simulation  # noqa: E402
from troca_drake.systems import packages  # noqa: E402


def grasp_gaps(record: list[float]):
    """Wrap packages.apply_event so every grasp_at appends the TCP's distance to the nearest package."""
    original = packages.apply_event

    def wrapped(state, robot_index, robot, event, X_WB, p_tcp, *args, **kwargs):
        if event.kind == "grasp_at":
            body_poses_fn = args[2] if len(args) > 2 else kwargs["body_poses_fn"]
            best, gap = packages.nearest_package(state.packages, body_poses_fn(), p_tcp)
            if best >= 0:
                record.append(gap)
        return original(state, robot_index, robot, event, X_WB, p_tcp, *args, **kwargs)
    return original, wrapped


def measure(step: float, duration: float, seed: int) -> dict:
    scenario = simulation.load(paths.SCENARIOS / "paper_factory.yaml",
                               overrides=[f"duration={duration}", f"seed={seed}", f"time_step={step}"])
    gaps: list[float] = []
    original, wrapped = grasp_gaps(gaps)
    packages.apply_event = wrapped
    try:
        t0 = time.perf_counter()
        result = simulation.run(scenario, out_dir=None, progress=False, replay=False)
        total = time.perf_counter() - t0
    finally:
        packages.apply_event = original
    m, timing = result.metrics, result.timing
    return dict(step=step, rtf=duration / timing.get("simulate_s", total),
                steps=timing["simulator"]["steps"] / duration, deliveries=m["deliveries"],
                picks=m["packages"]["picks"], failed=m["packages"]["failed_picks"],
                human=m["safety"]["min_human_distance_m"], ate=m.get("slam", {}).get("ate_rmse_m"),
                gaps=gaps)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=float, nargs="+", default=[0.01, 0.02, 0.05])
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    load = os.getloadavg()
    rows = [measure(s, args.duration, args.seed) for s in args.steps]
    lines = header("The paper factory at several plant steps", "plant_step.py", argv if argv is not None else sys.argv[1:])
    lines += [f"- cpu: {cpu_name()}; load average (1, 5, 15 min) before: {load[0]:.2f}, {load[1]:.2f}, {load[2]:.2f}",
              "", f"Seed {args.seed}, {args.duration:g} simulated s, TROCA mind, geometric cameras, one run after the other.",
              "", "| plant step | RTF | RTF / first | simulator steps per sim s | deliveries | picks (failed) "
              "| grasp TCP-to-package mm: max (mean) | min distance to a person | SLAM ATE |",
              "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        g = r["gaps"]
        grasp = f"{1e3 * max(g):.2f} ({1e3 * sum(g) / len(g):.2f})" if g else "-"
        ate = f"{r['ate']:.3f} m" if isinstance(r["ate"], float) else "-"
        lines.append(f"| {r['step']:g} s | {r['rtf']:.2f} | {r['rtf'] / rows[0]['rtf']:.2f} | {r['steps']:.1f} "
                     f"| {r['deliveries']} | {r['picks']} ({r['failed']}) | {grasp} | {r['human']:.3f} m | {ate} |")
    emit(lines, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
