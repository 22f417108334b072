"""Two versions of the code on the same scenario, run by turns: how much faster, and is it the same run?

    python benchmarks/ab_speed.py --old REV [--new REV] [--pairs 3] [--duration 60]
                                  [--together] [--scenario paper_factory] [--seed N] [--out FILE]

This machine's speed drifts by 10-40 % over minutes, so two versions timed at different
moments say little.  Each pair runs the old version, then the new one, as separate
processes (`troca run ... --no-replay`), and the ratio is taken within the pair; the
table gives every pair and their median.  Each version runs from a git worktree made for
it under a temporary folder (``--new`` defaults to the working tree as it is).  Each pair
also compares the two runs' ``metrics.json`` and ``log.mcap`` byte for byte: a speed change
that should not change behaviour shows as "identical".

``--together`` runs the two of a pair at the same time, one on each of the two cores, so
that a slow spell of the machine slows both.  Their ratio is steadier; the absolute times are
those of a loaded machine.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_header import emit, header  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(REPO), *args], check=True, capture_output=True, text=True).stdout.strip()


def checkout(rev: str, where: Path) -> Path:
    """A worktree of `rev` at `where` (detached)."""
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "-f", str(where), rev],
                   check=True, capture_output=True)
    return where


@contextmanager
def worktrees(old: str, new: str | None, prefix: str):
    """(a temporary folder, {"old": tree, "new": tree}): worktrees of `old` and `new` (None: the
    working tree itself), removed on leaving."""
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        tmp = Path(tmp)
        trees = {"old": checkout(old, tmp / "old"), "new": checkout(new, tmp / "new") if new else REPO}
        try:
            yield tmp, trees
        finally:
            for tree in trees.values():
                if tree != REPO:
                    subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)],
                                   capture_output=True)


def start(tree: Path, scenario: str, duration: float, seed: int | None, out: Path) -> subprocess.Popen:
    """Start one `troca run` from the code in `tree`, writing to `out`."""
    cmd = [sys.executable, "-m", "troca_drake.cli", "run", scenario, "--duration", str(duration),
           "--out", str(out), "--quiet", "--no-replay"]
    if seed is not None:
        cmd += ["--seed", str(seed)]
    return subprocess.Popen(cmd, cwd=tree, env={**os.environ, "PYTHONPATH": str(tree)}, stdout=subprocess.DEVNULL)


def finish(process: subprocess.Popen, out: Path) -> float:
    """Wait for a run from `start`; its simulate_s."""
    if process.wait() != 0:
        raise subprocess.CalledProcessError(process.returncode, process.args)
    return float(json.loads((out / "timing.json").read_text())["simulate_s"])


def run_once(tree: Path, scenario: str, duration: float, seed: int | None, out: Path) -> float:
    """One `troca run` from the code in `tree`; its simulate_s."""
    return finish(start(tree, scenario, duration, seed, out), out)


def same_files(a: Path, b: Path, names=("metrics.json", "log.mcap")) -> bool:
    return all((a / n).read_bytes() == (b / n).read_bytes() for n in names)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", required=True, help="git revision of the old version")
    ap.add_argument("--new", help="git revision of the new version (default: the working tree)")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--scenario", default="scenarios/paper_factory.yaml")
    ap.add_argument("--seed", type=int)
    ap.add_argument("--together", action="store_true", help="run each pair's two at the same time")
    ap.add_argument("--out", type=Path, help="also write the table here (markdown)")
    args = ap.parse_args()
    if args.pairs < 1 or not args.duration > 0:
        ap.error("--pairs must be at least 1 and --duration positive")
    old_name = _git("rev-parse", "--short", args.old)
    new_name = _git("rev-parse", "--short", args.new) if args.new else "working tree"
    rows = []
    with worktrees(args.old, args.new, "ab_speed_") as (tmp, trees):
        for k in range(args.pairs):
            outs = {side: tmp / f"{side}{k}" for side in ("old", "new")}
            if args.together:
                running = {side: start(trees[side], args.scenario, args.duration, args.seed, outs[side])
                           for side in ("old", "new")}
                times = {side: finish(running[side], outs[side]) for side in ("old", "new")}
            else:
                times = {side: run_once(trees[side], args.scenario, args.duration, args.seed, outs[side])
                         for side in ("old", "new")}
            rows.append((times["old"], times["new"], same_files(outs["old"], outs["new"])))
            print(f"pair {k + 1}: old {times['old']:.2f} s, new {times['new']:.2f} s", file=sys.stderr)
    how = "at the same time" if args.together else "by turns"
    lines = header(f"Old against new, {how}: {Path(args.scenario).stem}, {args.duration:g} s",
                   "ab_speed.py", sys.argv[1:])
    lines += [f"- old: {old_name}; new: {new_name}", "",
              "| pair | old simulate s | new simulate s | old / new | metrics.json and log.mcap |",
              "| ---: | ---: | ---: | ---: | --- |"]
    for k, (old, new, same) in enumerate(rows, 1):
        lines.append(f"| {k} | {old:.2f} | {new:.2f} | {old / new:.3f} | {'identical' if same else 'differ'} |")
    ratio = statistics.median(o / n for o, n, _ in rows)
    lines += ["", f"Median old / new: **{ratio:.3f}** (above 1: the new version is faster). "
              f"RTF of the new version: {args.duration / statistics.median(n for _, n, _ in rows):.2f}."]
    emit(lines, args.out)


if __name__ == "__main__":
    main()
