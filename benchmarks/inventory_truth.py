"""Every inventory discrepancy of a run, judged against where the package really was.

    python benchmarks/inventory_truth.py OUT_DIR [OUT_DIR ...]

Reads the GM's discrepancies from gm.sqlite and the true custody of every
package from log.mcap (`/packages/custody`, at the log rate), and prints each
discrepancy with its verdict:

- `missing P at L` is true when P did not stand at L at that time;
- `misplaced P at L` is true when P stood at L then;
- `unknown_tag` discrepancies are listed without a verdict.

Then the totals: true / false reports, and the people's perturbations (the
custody moves into and out of a person's hands) with the first report about
each package after it.  `inventory.reported` in metrics.json counts the same
perturbations (simulation.inventory_metrics); this adds what the metric
cannot see, the false reports.
"""

from __future__ import annotations

import argparse
import bisect
import json
import sqlite3
from pathlib import Path

from mcap.reader import make_reader


def custody_track(log: Path) -> tuple[list[float], list[dict[int, str]]]:
    """Times and, at each, {tag: where}: a location name, a robot or person, or "offstage"."""
    times, states = [], []
    with open(log, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=["/packages/custody"]):
            where = {p["tag"]: (p["holder"] if p["kind"] != "offstage" else "offstage")
                     for p in json.loads(message.data)["packages"]}
            times.append(message.log_time * 1e-9)
            states.append(where)
    return times, states


def where_at(track, tag: int, t: float) -> str:
    times, states = track
    k = max(0, bisect.bisect_right(times, t + 1e-6) - 1)
    return states[k].get(tag, "?") if states else "?"


def perturbations(track) -> list[tuple[float, int, str, str]]:
    """(time, tag, from, to) of every custody move by a person: the pick-up and the put-down."""
    times, states = track
    out = []
    for k in range(1, len(states)):
        for tag, now in states[k].items():
            was = states[k - 1].get(tag)
            if was != now and (str(now).startswith("person") or str(was).startswith("person")):
                out.append((times[k], tag, was, now))
    return out


def judge(run: Path) -> dict:
    track = custody_track(run / "log.mcap")
    with sqlite3.connect(run / "gm.sqlite") as db:
        rows = db.execute("SELECT time, robot, kind, location, tag FROM discrepancies ORDER BY discrepancy_id").fetchall()
    verdicts = []
    for t, robot, kind, location, tag in rows:
        truth = where_at(track, tag, t)
        ok = None if kind == "unknown_tag" else (truth != location if kind == "missing" else truth == location)
        verdicts.append((t, robot, kind, location, tag, truth, ok))
    moves = perturbations(track)
    taken = [(t, tag, src) for t, tag, src, dst in moves if str(dst).startswith("person")]
    first = []
    for t, tag, src in taken:
        later = [v[0] for v in verdicts if v[4] == tag and v[0] >= t and v[6]]
        first.append((t, tag, src, min(later) - t if later else None))
    return {"verdicts": verdicts, "taken": first}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    args = ap.parse_args()
    for run in args.runs:
        result = judge(run)
        print(f"# {run}")
        for t, robot, kind, location, tag, truth, ok in result["verdicts"]:
            verdict = "-" if ok is None else ("true" if ok else "FALSE")
            print(f"{t:8.1f} {robot:8s} {kind:10s} {tag:5d} at {location:16s} really at {truth:16s} {verdict}")
        judged = [v for v in result["verdicts"] if v[6] is not None]
        true = sum(1 for v in judged if v[6])
        print(f"reports: {len(judged)} judged, {true} true, {len(judged) - true} false")
        found = [d for *_, d in result["taken"] if d is not None]
        print(f"packages taken by people: {len(result['taken'])}; reported after: "
              + ", ".join(f"{d:.0f} s" if d is not None else "never"
                          for *_, d in result["taken"]))
        if found:
            print(f"  reported {len(found)} of {len(result['taken'])}, mean {sum(found) / len(found):.0f} s, "
                  f"max {max(found):.0f} s")


if __name__ == "__main__":
    main()
