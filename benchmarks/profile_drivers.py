"""Where the wall time of the "(b) drivers" benchmark goes, by system and by function.

    python benchmarks/profile_drivers.py [--robots 10] [--duration 20] [--top 25]

Runs rtf.measure_drivers under cProfile and prints (1) the cumulative time of
each LeafSystem event callback and output calc, grouped by module (one module
is one system class), with calls per simulated second, and (2) the top
functions by their own time.  Everything not in a Python callback (the plant,
the C++ framework, SceneGraph) is the remainder of the wall time.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fleet import fleet_scenario  # noqa: E402
from rtf import measure_drivers  # noqa: E402

# Entry points Drake calls into Python: (module suffix, function name).
CALLBACKS = {
    ("base_driver.py", "_update"), ("base_driver.py", "_calc_feedback"),
    ("arm_driver.py", "_Update"), ("arm_driver.py", "_Initialize"),
    ("battery.py", "_update"), ("battery.py", "_initialize"),
    ("display.py", "_update"),
    ("packages.py", "_update"),
    ("safety.py", "_update"),
    ("metrics.py", "_update"),
}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, default=10)
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--top", type=int, default=25)
    args = parser.parse_args(argv)

    scenario = fleet_scenario(args.robots, duration=args.duration)
    profiler = cProfile.Profile()
    profiler.enable()
    m = measure_drivers(scenario, args.duration)
    profiler.disable()
    print(f"drivers, {args.robots} robots: {m.sim_reached:.1f} s simulated in {m.wall_s:.2f} s "
          f"wall under cProfile (RTF {m.rtf:.1f}); {'; '.join(m.notes)}"
          f"{'; FAILED: ' + m.failure if m.failure else ''}")

    stats = pstats.Stats(profiler)
    per_system = defaultdict(float)
    rows = []
    # Also every output-port calc and callback not listed, found by name.
    for (filename, _, func), (cc, nc, tt, ct, _) in stats.stats.items():
        module = Path(filename).name
        if (module, func) in CALLBACKS or (func.startswith("_calc") and "troca_drake" in filename) \
                or (func.startswith("_Calc") and "troca_drake" in filename):
            per_system[module] += ct
            rows.append((ct, nc, module, func))
    print("\nPython callbacks (cumulative s, calls per simulated s, us per call):")
    for ct, nc, module, func in sorted(rows, reverse=True):
        print(f"  {ct:7.3f} s  {nc / m.sim_reached:8.1f}/sim s  {1e6 * ct / max(nc, 1):8.1f} us  {module}:{func}")
    total = sum(per_system.values())
    print(f"\nby module (sum {total:.2f} s of {m.wall_s:.2f} s wall):")
    for module, ct in sorted(per_system.items(), key=lambda kv: -kv[1]):
        print(f"  {ct:7.3f} s  {100 * ct / m.wall_s:5.1f} %  {module}")

    out = io.StringIO()
    pstats.Stats(profiler, stream=out).sort_stats("tottime").print_stats(args.top)
    print("\ntop functions by own time:")
    print("\n".join(line for line in out.getvalue().splitlines() if line.strip())[:6000])
    return 0


if __name__ == "__main__":
    sys.exit(main())
