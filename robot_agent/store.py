"""The robot's durable demonstration store: one SQLite file per robot, in WAL mode.

A demonstration is committed (``synchronous=FULL``) before the robot acknowledges it, so
an acknowledged demonstration survives a SIGKILL or power loss. Adding the same
``demo_id`` twice is a no-op (the hub may resend when an acknowledgement is lost).
"""

from __future__ import annotations

import json
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from protocol.errors import StoreError

SCHEMA_VERSION = 2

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
    decision_id INTEGER NOT NULL
);
"""


@dataclass(frozen=True)
class StoredDemo:
    demo_id: str
    kind: str
    action: str
    state: tuple[float, ...]
    sim_time: float
    decision_id: int


class DemoStore:
    """Demonstrations of one robot, in insertion order."""

    def __init__(self, path: str | Path, features: tuple[str, ...]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.executescript(_SCHEMA)
            self._check_meta(features)
        except sqlite3.Error as exc:
            raise StoreError(f"cannot open demonstration store {self.path}: {exc}") from exc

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
    ) -> bool:
        """Store durably; True if new, False if ``demo_id`` was already stored."""
        try:
            cur = self._db.execute(
                "INSERT OR IGNORE INTO demos (demo_id, kind, action, state, sim_time, wall_time,"
                " decision_id) VALUES (?, ?, ?, ?, ?, ?, ?)",
                (
                    demo_id,
                    kind,
                    action,
                    json.dumps([float(v) for v in state]),
                    sim_time,
                    time.time(),
                    decision_id,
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

    def all(self) -> list[StoredDemo]:
        rows = self._db.execute(
            "SELECT demo_id, kind, action, state, sim_time, decision_id FROM demos ORDER BY seq"
        ).fetchall()
        return [StoredDemo(r[0], r[1], r[2], tuple(json.loads(r[3])), r[4], r[5]) for r in rows]

    def counts(self) -> dict[str, int]:
        rows = self._db.execute("SELECT kind, COUNT(*) FROM demos GROUP BY kind").fetchall()
        return {"request": 0, "correction": 0, **dict(rows)}

    def close(self) -> None:
        self._db.close()
