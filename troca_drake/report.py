"""`troca report DIR`: a plain-text report of a run, from DIR/gm.sqlite alone.

Paper 3, Self-Monitoring and Benchmarking: min / average / max time to attend
requests.  The report gives requests by status, attend time (creation ->
pickup) and delivery time (creation -> delivered), deliveries per robot,
logins and failed logins, and the inventory discrepancies.
"""

from __future__ import annotations

import math
import os
import sqlite3
from pathlib import Path

from troca_drake.gm_store import FILENAME

MAX_DISCREPANCY_LINES = 20


def _stats(values: list[float]) -> str:
    if not values:
        return "-"
    mean = math.fsum(values) / len(values)
    return f"min {min(values):.1f} s, mean {mean:.1f} s, max {max(values):.1f} s (n={len(values)})"


def report(out_dir: str | os.PathLike) -> str:
    """The report text for the run in `out_dir` (or a path to a gm.sqlite file)."""
    path = Path(out_dir)
    if path.is_dir():
        path = path / FILENAME
    if not path.exists():
        raise FileNotFoundError(f"no GM database at {path}; run with an output directory first")
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        return _report(db, path)
    finally:
        db.close()


def _report(db: sqlite3.Connection, path: Path) -> str:
    meta = dict(db.execute("SELECT key, value FROM meta"))
    counters = dict(db.execute("SELECT name, value FROM counters"))
    lines = [f"General Manager report: {path}",
             f"simulated time {float(meta.get('time', 0.0)):.1f} s, journal events {meta.get('events', 0)}", ""]

    statuses = db.execute("SELECT status, COUNT(*) FROM requests GROUP BY status ORDER BY status").fetchall()
    total = sum(n for _, n in statuses)
    lines.append(f"Requests: {total} created, {counters.get('failures', 0)} failures reported or timed out, "
                 f"{counters.get('reopened', 0)} reopened")
    for status, n in statuses:
        lines.append(f"  {status:<10} {n}")
    attend = [a for (a,) in db.execute("SELECT picked_at - created_at FROM requests WHERE picked_at IS NOT NULL "
                                       "ORDER BY request_id")]
    delivery = [d for (d,) in db.execute("SELECT delivered_at - created_at FROM requests "
                                         "WHERE delivered_at IS NOT NULL ORDER BY request_id")]
    lines.append(f"  attend time   (creation -> pickup):    {_stats(attend)}")
    lines.append(f"  delivery time (creation -> delivered): {_stats(delivery)}")
    acknowledged = db.execute("SELECT COUNT(*) FROM requests WHERE acknowledged_by != ''").fetchone()[0]
    lines.append(f"  acknowledged by operators: {acknowledged}")
    lines.append("")

    lines.append("Deliveries per robot:")
    per_robot = dict(db.execute("SELECT last_robot, COUNT(*) FROM requests WHERE status = 'delivered' "
                                "GROUP BY last_robot"))
    robots = [r for (r,) in db.execute("SELECT name FROM robots ORDER BY name")]
    for robot in robots + sorted(set(per_robot) - set(robots)):
        lines.append(f"  {robot:<12} {per_robot.get(robot, 0)}")
    if not robots and not per_robot:
        lines.append("  (no robots)")
    lines.append("")

    people = db.execute("SELECT user, role, presence, logins, failed_logins FROM persons ORDER BY user").fetchall()
    lines.append(f"Logins: {counters.get('logins', 0)} ok, {counters.get('failed_logins', 0)} failed")
    for user, role, presence, logins, failed in people:
        lines.append(f"  {user:<12} {role:<10} {presence:<11} logins {logins}, failed {failed}")
    lines.append("")

    kinds = db.execute("SELECT kind, COUNT(*) FROM discrepancies GROUP BY kind ORDER BY kind").fetchall()
    n_disc = sum(n for _, n in kinds)
    lines.append(f"Inventory discrepancies: {n_disc}" + (
        " (" + ", ".join(f"{k} {n}" for k, n in kinds) + ")" if kinds else ""))
    rows = db.execute("SELECT time, robot, kind, location, tag, detail FROM discrepancies "
                      "ORDER BY discrepancy_id LIMIT ?", (MAX_DISCREPANCY_LINES,)).fetchall()
    for time, robot, kind, location, tag, detail in rows:
        lines.append(f"  t={time:7.1f}  {robot:<10} {kind:<11} {location:<14} {detail}")
    if n_disc > len(rows):
        lines.append(f"  ... and {n_disc - len(rows)} more")
    lines.append("")
    rejected = counters.get("rejected", 0)
    lines.append(f"Messages: {counters.get('handled', 0)} handled, {counters.get('accepted', 0)} accepted, "
                 f"{rejected} rejected, {counters.get('sent', 0)} sent by the GM")
    return "\n".join(lines) + "\n"
