"""The GM registry mirrored to SQLite: DIR/gm.sqlite (stdlib sqlite3, WAL).

The GeneralManager's update handlers have no side effects; its publish events
call `GmStore.write(state)`, which appends the journal events not yet written
and upserts the registry rows that changed since the last write.  Everything
written comes from the registry, so the content is a function of the scenario
and seed (simulated timestamps only).  `troca report DIR` (report.py) reads
this file alone.  docs/protocol.md documents the schema.
"""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path

SCHEMA_VERSION = 1
FILENAME = "gm.sqlite"

SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT);
CREATE TABLE counters (name TEXT PRIMARY KEY, value INTEGER NOT NULL);
CREATE TABLE locations (name TEXT PRIMARY KEY, kind TEXT NOT NULL, tag INTEGER NOT NULL, owner TEXT NOT NULL,
                        x REAL NOT NULL, y REAL NOT NULL);
CREATE TABLE tags (tag INTEGER PRIMARY KEY, object_kind TEXT NOT NULL, name TEXT NOT NULL, location TEXT NOT NULL);
CREATE TABLE packages (tag INTEGER PRIMARY KEY, contents TEXT NOT NULL, location TEXT NOT NULL,
                       destination TEXT NOT NULL, registered_by TEXT NOT NULL, registered_at REAL NOT NULL,
                       request_id INTEGER NOT NULL, located_at REAL NOT NULL);
CREATE TABLE persons (user TEXT PRIMARY KEY, role TEXT NOT NULL, contact TEXT NOT NULL, cell TEXT NOT NULL,
                      password_hash TEXT NOT NULL, salt TEXT NOT NULL, presence TEXT NOT NULL,
                      session TEXT NOT NULL, last_ping REAL, logins INTEGER NOT NULL,
                      failed_logins INTEGER NOT NULL, failed_streak INTEGER NOT NULL, locked_until REAL NOT NULL);
CREATE TABLE requests (request_id INTEGER PRIMARY KEY, tag INTEGER NOT NULL, pickup TEXT NOT NULL,
                       destination TEXT NOT NULL, status TEXT NOT NULL, created_at REAL NOT NULL,
                       created_by TEXT NOT NULL, robot TEXT NOT NULL, last_robot TEXT NOT NULL, claimed_at REAL,
                       picked_at REAL, delivered_at REAL, failed_at REAL, failures INTEGER NOT NULL,
                       reason TEXT NOT NULL, on_hold INTEGER NOT NULL, acknowledged_by TEXT NOT NULL,
                       acknowledged_at REAL);
CREATE TABLE robots (name TEXT PRIMARY KEY, tag INTEGER NOT NULL, x REAL, y REAL, theta REAL, battery REAL,
                     task INTEGER NOT NULL, last_heard REAL, silent INTEGER NOT NULL, reports INTEGER NOT NULL);
CREATE TABLE advice (advice_id INTEGER PRIMARY KEY, request_id INTEGER NOT NULL, question TEXT NOT NULL,
                     options TEXT NOT NULL, created_at REAL NOT NULL, asked_user TEXT NOT NULL, asked_at REAL,
                     choice TEXT NOT NULL, answered_by TEXT NOT NULL, answered_at REAL);
CREATE TABLE discrepancies (discrepancy_id INTEGER PRIMARY KEY, time REAL NOT NULL, robot TEXT NOT NULL,
                            kind TEXT NOT NULL, location TEXT NOT NULL, tag INTEGER NOT NULL, detail TEXT NOT NULL);
CREATE TABLE journal (seq INTEGER PRIMARY KEY, time REAL NOT NULL, kind TEXT NOT NULL, actor TEXT NOT NULL,
                      subject TEXT NOT NULL, detail TEXT NOT NULL);
CREATE INDEX journal_kind ON journal (kind);
"""

# Registry map -> (table, columns in order).  Rows are the record's fields in this order.
TABLES = {
    "packages": ("packages", ("tag", "contents", "location", "destination", "registered_by", "registered_at",
                              "request_id", "located_at")),
    "persons": ("persons", ("user", "role", "contact", "cell", "password_hash", "salt", "presence", "session",
                            "last_ping", "logins", "failed_logins", "failed_streak", "locked_until")),
    "requests": ("requests", ("request_id", "tag", "pickup", "destination", "status", "created_at", "created_by",
                              "robot", "last_robot", "claimed_at", "picked_at", "delivered_at", "failed_at",
                              "failures", "reason", "on_hold", "acknowledged_by", "acknowledged_at")),
    "robots": ("robots", ("name", "tag", "x", "y", "theta", "battery", "task", "last_heard", "silent", "reports")),
    "advice": ("advice", ("advice_id", "request_id", "question", "options", "created_at", "asked_user", "asked_at",
                          "choice", "answered_by", "answered_at")),
    "locations": ("locations", ("name", "kind", "tag", "owner", "x", "y")),
}
KEYS = {"packages": "tag", "persons": "user", "requests": "request_id", "robots": "name", "advice": "advice_id",
        "locations": "name"}


def store_path(out_dir: str | os.PathLike) -> Path:
    return Path(out_dir) / FILENAME


def _cell(value):
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value)
    return value


def _row(record, columns) -> tuple:
    return tuple(_cell(getattr(record, c)) for c in columns)


def tag_relation(state) -> dict:
    """The AR-tag -> object relation: tag -> (object kind, name, location)."""
    rows = {tag: (kind, name, name if kind != "robot" else "") for tag, (kind, name) in state.static_tags.items()}
    for tag, location in state.unknown_tags.items():
        rows[tag] = ("unknown", "", location)
    for tag, package in state.packages.items():
        rows[tag] = ("package", package.contents, package.location)
    return rows


class GmStore:
    """Writes GMStates to one SQLite file, incrementally."""

    def __init__(self, path: str | os.PathLike, fresh: bool = True):
        self.path = Path(path)
        if self.path.is_dir():
            self.path = self.path / FILENAME
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if fresh:
            for suffix in ("", "-wal", "-shm", "-journal"):
                Path(str(self.path) + suffix).unlink(missing_ok=True)
        self.db = sqlite3.connect(str(self.path))
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=NORMAL")
        if fresh:
            self.db.executescript(SCHEMA)
        self._last: dict[str, dict] = {name: {} for name in TABLES}
        self._last_tags: dict = {}
        self.events_written = 0
        self.discrepancies_written = 0
        self.journal_gaps = 0
        self.writes = 0

    def write(self, state) -> None:
        """Append the new journal events and discrepancies; upsert the changed rows."""
        db = self.db
        with db:
            for name, (table, columns) in TABLES.items():
                current = getattr(state, name)
                last = self._last[name]
                changed = [rec for key, rec in current.items()
                           if (old := last.get(key)) is not rec and old != rec]
                if changed:
                    db.executemany(f"INSERT OR REPLACE INTO {table} ({', '.join(columns)}) VALUES "
                                   f"({', '.join('?' * len(columns))})", [_row(r, columns) for r in changed])
                gone = [k for k in last if k not in current]
                if gone:
                    db.executemany(f"DELETE FROM {table} WHERE {KEYS[name]} = ?", [(k,) for k in gone])
                if changed or gone:
                    self._last[name] = dict(current.items())
            tags = tag_relation(state)
            changed_tags = [(tag,) + row for tag, row in tags.items() if self._last_tags.get(tag) != row]
            if changed_tags:
                db.executemany("INSERT OR REPLACE INTO tags (tag, object_kind, name, location) VALUES (?, ?, ?, ?)",
                               changed_tags)
            gone_tags = [tag for tag in self._last_tags if tag not in tags]
            if gone_tags:
                db.executemany("DELETE FROM tags WHERE tag = ?", [(t,) for t in gone_tags])
            self._last_tags = tags
            new_d = [d for d in state.discrepancies if d.discrepancy_id > self.discrepancies_written]
            if new_d:
                db.executemany("INSERT INTO discrepancies VALUES (?, ?, ?, ?, ?, ?, ?)",
                               [(d.discrepancy_id, d.time, d.robot, d.kind, d.location, d.tag, d.detail)
                                for d in new_d])
                self.discrepancies_written = new_d[-1].discrepancy_id
            new_events = [e for e in state.journal if e.seq > self.events_written]
            if new_events:
                if new_events[0].seq != self.events_written + 1:
                    self.journal_gaps += new_events[0].seq - self.events_written - 1
                db.executemany("INSERT INTO journal VALUES (?, ?, ?, ?, ?, ?)",
                               [(e.seq, e.time, e.kind, e.actor, e.subject, e.detail) for e in new_events])
                self.events_written = new_events[-1].seq
            db.executemany("INSERT OR REPLACE INTO counters (name, value) VALUES (?, ?)",
                           list(state.counters.items()))
            db.executemany("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)",
                           [("schema_version", str(SCHEMA_VERSION)), ("time", repr(float(state.time))),
                            ("events", str(self.events_written)), ("journal_gaps", str(self.journal_gaps))])
        self.writes += 1

    def close(self) -> None:
        if self.db is None:
            return
        self.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        self.db.close()
        self.db = None


def read_table(path: str | os.PathLike, table: str) -> list[dict]:
    """Every row of `table` as dicts, in primary-key order (for tests and reports)."""
    path = Path(path)
    if path.is_dir():
        path = path / FILENAME
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        db.row_factory = sqlite3.Row
        key = {"meta": "key", "counters": "name", "tags": "tag", "discrepancies": "discrepancy_id",
               "journal": "seq"}.get(table) or dict((t, KEYS[n]) for n, (t, _) in TABLES.items())[table]
        return [dict(r) for r in db.execute(f"SELECT * FROM {table} ORDER BY {key}")]
    finally:
        db.close()
