"""Two versions of the code, counted in machine instructions: a speed comparison the machine's drift cannot blur.

    python benchmarks/ab_instructions.py --old REV [--new REV] [--duration 3] [--out FILE]
                                         [--old-set KEY=VALUE ...] [--new-set KEY=VALUE ...]

This machine's speed drifts by 10-40 % from run to run, even for two runs made at the same
time on its two cores (`ab_speed.py`), so a change worth a few per cent cannot be told from
noise by the clock.  Here each version runs the paper factory once (`simulation.run`, as
`troca run --no-replay`) under valgrind's callgrind, which counts the instructions executed
inside `Simulator::AdvanceTo` (build, I/O and interpreter start-up left out).  The count of the
same code repeats to about 0.03 % (``PYTHONHASHSEED=0`` fixes Python's hashing); it is not a
time, but for code that does the same kind of work it tracks time closely.  Both versions run
at once, one on each core; callgrind is about 60 times slower than the plain run, so 3
simulated seconds take some 4 minutes.  Needs valgrind (Debian: ``apt-get install valgrind``).

``--old-set`` / ``--new-set`` override scenario keys (as ``troca run --set``) for one side
only: with ``--old HEAD --new HEAD`` they compare two configurations of the same code, e.g.
``--new-set mind.period=0.2`` for System 1 at 5 Hz against 10 Hz.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ab_speed import _git, worktrees  # noqa: E402
from report_header import emit, header  # noqa: E402

RUN = """\
import sys
from troca_drake import simulation
scenario = simulation.load(sys.argv[1], ["duration=" + sys.argv[2]] + sys.argv[4:])
simulation.run(scenario, out_dir=sys.argv[3], progress=False, replay=False)
"""


def start(tree: Path, scenario: str, duration: float, where: Path, sets: list[str] = ()) -> subprocess.Popen:
    """One callgrind run of the code in `tree` (scenario overrides `sets`); its output goes under `where`."""
    where.mkdir(parents=True, exist_ok=True)
    script = where / "run.py"
    script.write_text(RUN)
    cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={where / 'callgrind.out'}",
           "--toggle-collect=*Simulator*AdvanceTo*", sys.executable, str(script), scenario, f"{duration:g}",
           str(where / "run"), *sets]
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONHASHSEED": "0"}
    return subprocess.Popen(cmd, cwd=tree, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def finish(process: subprocess.Popen) -> int:
    """The instruction count of a run from `start`."""
    _, err = process.communicate()
    found = re.search(r"Collected\s*:\s*(\d+)", err)
    if process.returncode != 0 or found is None:
        raise RuntimeError(f"callgrind run failed ({process.returncode}):\n{err[-2000:]}")
    return int(found.group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", required=True, help="git revision of the old version")
    ap.add_argument("--new", help="git revision of the new version (default: the working tree)")
    ap.add_argument("--duration", type=float, default=3.0, help="simulated s (default 3)")
    ap.add_argument("--scenario", default="scenarios/paper_factory.yaml")
    ap.add_argument("--out", type=Path, help="also write the table here (markdown)")
    ap.add_argument("--old-set", nargs="*", default=[], metavar="KEY=VALUE", help="scenario overrides, old side")
    ap.add_argument("--new-set", nargs="*", default=[], metavar="KEY=VALUE", help="scenario overrides, new side")
    args = ap.parse_args()
    if not args.duration > 0:
        ap.error("--duration must be positive")
    old_name = _git("rev-parse", "--short", args.old)
    new_name = _git("rev-parse", "--short", args.new) if args.new else "working tree"
    with worktrees(args.old, args.new, "ab_instructions_") as (tmp, trees):
        sets = {"old": args.old_set, "new": args.new_set}
        running = {side: start(trees[side], args.scenario, args.duration, tmp / f"{side}_out", sets[side])
                   for side in ("old", "new")}
        counts = {side: finish(running[side]) for side in ("old", "new")}
    lines = header(f"Old against new, in instructions: {Path(args.scenario).stem}, {args.duration:g} s",
                   "ab_instructions.py", sys.argv[1:])
    old, new = counts["old"], counts["new"]
    configs = "".join(f"; {side} with {' '.join(sets[side])}" for side in ("old", "new") if sets[side])
    lines += [f"- old: {old_name}; new: {new_name}{configs}", "",
              "| version | instructions in Simulator::AdvanceTo | per simulated s |",
              "| --- | ---: | ---: |",
              f"| old | {old:,} | {old / args.duration:,.0f} |",
              f"| new | {new:,} | {new / args.duration:,.0f} |", "",
              f"Old / new: **{old / new:.4f}** (above 1: the new version executes fewer instructions)."]
    emit(lines, args.out)


if __name__ == "__main__":
    main()
