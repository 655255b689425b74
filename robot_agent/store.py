"""The robot's durable demonstration store: one SQLite file per robot, in WAL mode.

A demonstration is committed (``synchronous=FULL``) before the robot acknowledges it, so
an acknowledged demonstration survives a SIGKILL or power loss. Adding the same
``demo_id`` twice is a no-op (the hub may resend when an acknowledgement is lost).

Forgetting and relabelling (:meth:`DemoStore.edit`) keep history: a forgotten row stays,
marked with the edit that forgot it; a relabel rewrites the row's action and records the
old one in ``edits``. Each edit is one transaction (the edit's row and the change to the
demonstration commit together or not at all), and applying the same ``edit_id`` twice
changes nothing. :meth:`DemoStore.all` is what the robot learns from: the rows not
forgotten, with their current actions.
"""

from __future__ import annotations

import json
import os
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from protocol.errors import StoreError

SCHEMA_VERSION = 3  # 3: who gave each one, its episode, forgotten rows, the edits table
EDIT_OPS = ("forget", "relabel")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS demos (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    demo_id TEXT NOT NULL UNIQUE,
    kind TEXT NOT NULL CHECK (kind IN ('request', 'correction', 'pooled')),
    action TEXT NOT NULL,
    state TEXT NOT NULL,
    sim_time REAL NOT NULL,
    wall_time REAL NOT NULL,
    decision_id INTEGER NOT NULL,
    teacher TEXT NOT NULL DEFAULT '',
    episode INTEGER NOT NULL DEFAULT -1,
    forgotten_by TEXT
);
CREATE TABLE IF NOT EXISTS edits (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    edit_id TEXT NOT NULL UNIQUE,
    op TEXT NOT NULL CHECK (op IN ('forget', 'relabel')),
    demo_id TEXT NOT NULL REFERENCES demos (demo_id),
    old_action TEXT NOT NULL,
    new_action TEXT NOT NULL,
    sim_time REAL NOT NULL,
    wall_time REAL NOT NULL,
    sender TEXT NOT NULL
);
"""

# columns added since schema 2, with their defaults for the rows already stored
_ADDED_COLUMNS = {
    "teacher": "TEXT NOT NULL DEFAULT ''",
    "episode": "INTEGER NOT NULL DEFAULT -1",
    "forgotten_by": "TEXT",
}


@dataclass(frozen=True)
class StoredDemo:
    demo_id: str
    kind: str
    action: str
    state: tuple[float, ...]
    sim_time: float
    decision_id: int
    seq: int = 0
    teacher: str = ""
    edited: str = ""  # "", "forgotten" or "relabelled from <action>"
    episode: int = -1  # -1: not known (a store of schema 2)
    wall_time: float = 0.0


@dataclass(frozen=True)
class EditResult:
    """What :meth:`DemoStore.edit` did: ``applied`` now or before (same ``edit_id``), or
    refused with ``error``; ``action`` is the demonstration's action after it."""

    applied: bool
    new: bool
    error: str
    action: str


class DemoStore:
    """Demonstrations of one robot, in insertion order."""

    def __init__(self, path: str | Path, features: tuple[str, ...]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            if not self.path.exists():
                self._create()
            self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._migrate()
            self._db.executescript(_SCHEMA)
            self._check_meta(features)
        except sqlite3.Error as exc:
            raise StoreError(f"cannot open demonstration store {self.path}: {exc}") from exc

    def _create(self) -> None:
        """Create the store beside its path and move it in: whoever finds the file (a
        ``demos list`` of a robot just starting) finds its tables."""
        draft = self.path.with_name(self.path.name + ".new")
        draft.unlink(missing_ok=True)  # a draft left by a crash holds nothing
        db = sqlite3.connect(draft, isolation_level=None)
        try:
            db.execute("PRAGMA journal_mode=WAL")
            db.executescript(_SCHEMA)
        finally:
            db.close()
        os.replace(draft, self.path)

    def _migrate(self) -> None:
        """Bring an older store to this schema in place (one transaction): add the
        columns it lacks; its rows are kept as they are."""
        tables = {r[0] for r in self._db.execute("SELECT name FROM sqlite_master")}
        if "demos" not in tables:
            return
        have = {r[1] for r in self._db.execute("PRAGMA table_info(demos)")}
        missing = [(c, decl) for c, decl in _ADDED_COLUMNS.items() if c not in have]
        if not missing:
            return
        self._db.execute("BEGIN IMMEDIATE")
        for column, declaration in missing:
            self._db.execute(f"ALTER TABLE demos ADD COLUMN {column} {declaration}")
        self._db.execute("UPDATE meta SET value = ? WHERE key = 'schema'", (str(SCHEMA_VERSION),))
        self._db.execute("COMMIT")

    def _check_meta(self, features: tuple[str, ...]) -> None:
        rows = dict(self._db.execute("SELECT key, value FROM meta").fetchall())
        wanted = {"schema": str(SCHEMA_VERSION), "features": json.dumps(list(features))}
        if not rows:
            self._db.executemany("INSERT INTO meta VALUES (?, ?)", list(wanted.items()))
            return
        for key, value in wanted.items():
            if rows.get(key) != value:
                raise StoreError(
                    f"{self.path}: stored {key} {rows.get(key)} does not match this robot's {value}"
                    " (use another data directory or delete the file)"
                )

    def add(
        self,
        demo_id: str,
        kind: str,
        action: str,
        state: np.ndarray | tuple[float, ...],
        sim_time: float,
        decision_id: int,
        teacher: str = "",
        episode: int = -1,
    ) -> bool:
        """Store durably; True if new, False if ``demo_id`` was already stored (also when
        it was forgotten since: a resend never brings a forgotten demonstration back)."""
        try:
            cur = self._db.execute(
                "INSERT OR IGNORE INTO demos (demo_id, kind, action, state, sim_time, wall_time,"
                " decision_id, teacher, episode) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    demo_id,
                    kind,
                    action,
                    json.dumps([float(v) for v in state]),
                    sim_time,
                    time.time(),
                    decision_id,
                    teacher,
                    episode,
                ),
            )
        except sqlite3.Error as exc:
            raise StoreError(f"cannot store demonstration {demo_id}: {exc}") from exc
        return cur.rowcount == 1

    def begin_run(self) -> int:
        """Count one more run of the robot on this store and return it (1 when fresh).

        A restarted robot numbers its decisions and requests above the last run's, so an
        answer or a correction meant for one of the old ones never matches a new one."""
        try:
            self._db.execute(
                "INSERT INTO meta VALUES ('runs', '1') ON CONFLICT(key)"
                " DO UPDATE SET value = CAST(value AS INTEGER) + 1"
            )
            (value,) = self._db.execute("SELECT value FROM meta WHERE key = 'runs'").fetchone()
        except sqlite3.Error as exc:
            raise StoreError(f"cannot count the run in {self.path}: {exc}") from exc
        return int(value)

    def __contains__(self, demo_id: str) -> bool:
        row = self._db.execute("SELECT 1 FROM demos WHERE demo_id = ?", (demo_id,)).fetchone()
        return row is not None

    def edit(
        self, edit_id: str, op: str, demo_id: str, action: str, sim_time: float, sender: str
    ) -> EditResult:
        """Forget or relabel one demonstration, durably, in one transaction."""
        try:
            done = self._db.execute(
                "SELECT op, demo_id, new_action FROM edits WHERE edit_id = ?", (edit_id,)
            ).fetchone()
            if done is not None:
                if (done[0], done[1]) != (op, demo_id):
                    return EditResult(False, False, f"edit {edit_id} was {done[0]} {done[1]}", "")
                return EditResult(True, False, "", done[2])
            if op not in EDIT_OPS:
                return EditResult(False, False, f"unknown edit {op!r}", "")
            row = self._db.execute(
                "SELECT action, forgotten_by FROM demos WHERE demo_id = ?", (demo_id,)
            ).fetchone()
            if row is None:
                return EditResult(False, False, f"no demonstration {demo_id}", "")
            old, forgotten_by = row
            if forgotten_by is not None:
                return EditResult(False, False, f"demonstration {demo_id} is forgotten", old)
            if op == "relabel" and action == old:
                return EditResult(False, False, f"demonstration {demo_id} is {old} already", old)
            new = old if op == "forget" else action
            self._db.execute("BEGIN IMMEDIATE")
            try:
                self._db.execute(
                    "INSERT INTO edits (edit_id, op, demo_id, old_action, new_action, sim_time,"
                    " wall_time, sender) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                    (edit_id, op, demo_id, old, new, sim_time, time.time(), sender),
                )
                if op == "forget":
                    self._db.execute(
                        "UPDATE demos SET forgotten_by = ? WHERE demo_id = ?", (edit_id, demo_id)
                    )
                else:
                    self._db.execute(
                        "UPDATE demos SET action = ? WHERE demo_id = ?", (new, demo_id)
                    )
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
        except sqlite3.Error as exc:
            raise StoreError(f"cannot {op} demonstration {demo_id}: {exc}") from exc
        return EditResult(True, True, "", new)

    def all(self) -> list[StoredDemo]:
        """The demonstrations the robot learns from: not forgotten, current actions."""
        return [d for d in self.history() if d.edited != "forgotten"]

    def history(self, after: int = 0, limit: int = -1) -> list[StoredDemo]:
        """Every stored demonstration, forgotten ones too, with what edited it."""
        return _history(self._db, after, limit)

    def counts(self) -> dict[str, int]:
        rows = self._db.execute(
            "SELECT kind, COUNT(*) FROM demos WHERE forgotten_by IS NULL GROUP BY kind"
        ).fetchall()
        return {"request": 0, "correction": 0, **dict(rows)}

    def close(self) -> None:
        self._db.close()


def _history(db: sqlite3.Connection, after: int, limit: int) -> list[StoredDemo]:
    rows = db.execute(
        "SELECT d.seq, demo_id, kind, action, state, d.sim_time, decision_id, teacher,"
        " forgotten_by IS NOT NULL, (SELECT old_action FROM edits e WHERE e.demo_id ="
        " d.demo_id AND e.op = 'relabel' ORDER BY e.seq LIMIT 1), episode, d.wall_time"
        " FROM demos d WHERE d.seq > ? ORDER BY d.seq LIMIT ?",
        (after, limit),
    ).fetchall()
    out = []
    for r in rows:
        edited = "forgotten" if r[8] else (f"relabelled from {r[9]}" if r[9] else "")
        state = tuple(json.loads(r[4]))
        out.append(
            StoredDemo(r[1], r[2], r[3], state, r[5], r[6], r[0], r[7], edited, r[10], r[11])
        )
    return out


def read_history(path: str | Path, after: int = 0, limit: int = -1) -> list[StoredDemo]:
    """Read a store's history on a connection of its own, read-only: safe from another
    thread than the robot's (its queryable) or another process, while the robot writes."""
    try:
        db = sqlite3.connect(f"file:{Path(path)}?mode=ro", uri=True, check_same_thread=False)
        try:
            return _history(db, after, limit)
        finally:
            db.close()
    except sqlite3.Error as exc:
        raise StoreError(f"cannot read demonstration store {path}: {exc}") from exc
