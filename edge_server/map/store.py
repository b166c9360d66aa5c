"""SQLite persistence of the semantic map: instances, every observation, occupancy grids.

Durability: WAL journal with `synchronous=FULL` by default. In WAL mode a commit appends to the
-wal file; with FULL the WAL is fsync'ed before the commit returns, so a committed observation
survives kill -9 *and* power loss. `synchronous=NORMAL` (allowed, documented in docs/map.md) also
survives kill -9 — the WAL write() has reached the OS before the commit returns — but may lose the
last commits on power loss; the robot's edge box is a PC that can lose power, and observations
arrive at a few per second, so the fsync per commit is cheap insurance.

Nothing is ever deleted: removing an instance or resetting the map sets a flag, observations stay.
Thread-safety: one connection (`check_same_thread=False`) guarded by a lock; the map service calls
it from one dedicated writer thread, readers may call from any thread.
"""

from __future__ import annotations

import contextlib
import logging
import sqlite3
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from edge_server.errors import MapError, StorageError
from edge_server.map.semantic import Observation
from edge_server.sqlite_ops import OwnerLock
from edge_server.sqlite_schema import migrate, set_user_version, user_version
from edge_server.sqlite_tx import transaction

log = logging.getLogger(__name__)
SCHEMA_VERSION = 2
SYNC_MODES = ("FULL", "NORMAL", "EXTRA")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS instances(
    id INTEGER PRIMARY KEY,
    map_frame TEXT NOT NULL,
    created REAL NOT NULL,
    removed INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS observations(
    id INTEGER PRIMARY KEY,
    instance_id INTEGER NOT NULL REFERENCES instances(id),
    robot_id TEXT NOT NULL,
    map_frame TEXT NOT NULL,
    label TEXT NOT NULL,
    source INTEGER NOT NULL,
    confidence REAL NOT NULL,
    x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL,
    view_index INTEGER NOT NULL,
    request_id TEXT NOT NULL,
    stamp REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS observations_instance ON observations(instance_id);
CREATE TABLE IF NOT EXISTS grids(
    map_frame TEXT PRIMARY KEY,
    resolution_m REAL NOT NULL,
    origin_x REAL NOT NULL, origin_y REAL NOT NULL,
    width INTEGER NOT NULL, height INTEGER NOT NULL,
    logodds BLOB NOT NULL,
    n_scans INTEGER NOT NULL,
    updated REAL NOT NULL
);
"""


def _v0_to_v1(db: sqlite3.Connection) -> None:
    for stmt in _SCHEMA.split(";"):
        if stmt.strip():
            db.execute(stmt)


def _v1_to_v2(db: sqlite3.Connection) -> None:
    """Version 2: observations found by (robot, request): a request already stored (by this edge
    or by the site's other edge sharing the store) is not stored twice."""
    db.execute(
        "CREATE INDEX IF NOT EXISTS observations_request ON observations(robot_id, request_id)"
    )


_STEPS = {0: _v0_to_v1, 1: _v1_to_v2}
"""Forward migrations: _STEPS[v] takes a file from schema v to v + 1 (sqlite_schema.migrate);
version 1 is the schema above, version 2 adds the (robot_id, request_id) index. A new version
adds a step here and a test from the previous
version's CREATE statements (tests/edge_server/test_store_schema.py)."""

Loaded = tuple[list[tuple[int, Observation]], list[int], int]  # pairs, removed ids, largest id
_OBS_COLS = "robot_id, map_frame, label, source, confidence, x, y, z, view_index, request_id, stamp"


@dataclass(frozen=True)
class StoredObservation:
    """An observation as stored: its row id and instance id."""

    obs_id: int
    instance_id: int
    observation: Observation


@dataclass(frozen=True)
class StoredGrid:
    """An occupancy grid snapshot: log-odds float32, row-major (height, width), row 0 = min y."""

    map_frame: str
    resolution_m: float
    origin_x: float
    origin_y: float
    width: int
    height: int
    logodds: bytes
    n_scans: int = 0


def _row_to_obs(r: tuple[Any, ...]) -> Observation:
    return Observation(
        robot_id=str(r[0]),
        map_frame=str(r[1]),
        label=str(r[2]),
        source=int(r[3]),
        confidence=float(r[4]),
        xyz=(float(r[5]), float(r[6]), float(r[7])),
        view_index=int(r[8]),
        request_id=str(r[9]),
        stamp=float(r[10]),
    )


class MapStore:
    """The map's SQLite file. Raises StorageError for anything the database refuses."""

    def __init__(self, path: str | Path, synchronous: str = "FULL") -> None:
        sync = synchronous.upper()
        if sync not in SYNC_MODES:
            raise StorageError(f"synchronous must be one of {SYNC_MODES}, got {synchronous!r}")
        self.path = Path(path)
        self._lock = threading.Lock()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(
                str(self.path), isolation_level=None, check_same_thread=False, timeout=10.0
            )
            self._owner = OwnerLock(self.path)  # restore refuses while it is held
        except (OSError, sqlite3.Error) as e:
            raise StorageError(f"cannot open map store {self.path}: {e}") from e
        try:
            mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise StorageError(f"{self.path}: WAL journal refused (got {mode})")
            self._db.execute(f"PRAGMA synchronous={sync}")
            self._db.execute("PRAGMA foreign_keys=ON")
            migrate(
                self._db, f"map store {self.path}", user_version(self._db), SCHEMA_VERSION,
                _STEPS, set_user_version,
            )  # fmt: skip
        except sqlite3.Error as e:
            self._db.close()
            self._release_owner()
            raise StorageError(f"{self.path} is not a usable map store: {e}") from e
        except StorageError:
            self._db.close()
            self._release_owner()
            raise
        self.synchronous = sync
        # PRAGMA data_version changes when another connection (the site's other edge, or the
        # knowledge store in the same file) committed; the largest row ids say whether that
        # commit added to the map
        self._data_version = int(self._db.execute("PRAGMA data_version").fetchone()[0])
        self._known = self._top_ids(self._db)

    def _tx(self, what: str) -> contextlib.AbstractContextManager[sqlite3.Connection]:
        return transaction(self._db, self._lock, f"{self.path}: {what} failed")

    def _query(self, sql: str, args: Iterable[object] = ()) -> list[tuple[Any, ...]]:
        with self._lock:
            try:
                return list(self._db.execute(sql, tuple(args)).fetchall())
            except sqlite3.Error as e:
                raise StorageError(f"{self.path}: query failed: {e}") from e

    def add_observation(self, instance_id: int, new_instance: bool, obs: Observation) -> int:
        """Commit `obs` (and its instance if `new_instance`) in one transaction; returns the
        observation's row id. When this returns, the observation is durable."""
        return self.add_observations(instance_id, new_instance, [obs])[0]

    def add_observations(
        self, instance_id: int, new_instance: bool, observations: Sequence[Observation]
    ) -> list[int]:
        """Commit several observations of one instance atomically (all or none); row ids."""
        if not observations:
            raise StorageError("add_observations needs at least one observation")
        with self._tx("add observations") as db:
            if new_instance:
                db.execute(
                    "INSERT INTO instances(id, map_frame, created) VALUES (?, ?, ?)",
                    (instance_id, observations[0].map_frame, time.time()),
                )
            ids = []
            for o in observations:
                cur = db.execute(
                    f"INSERT INTO observations(instance_id, {_OBS_COLS}) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (instance_id, o.robot_id, o.map_frame, o.label, o.source, o.confidence,
                     *o.xyz, o.view_index, o.request_id, o.stamp),
                )  # fmt: skip
                ids.append(int(cur.lastrowid or 0))
            self._known = (max(self._known[0], *ids), max(self._known[1], instance_id))
            return ids

    def commit_group(
        self,
        observations: Sequence[Observation],
        choose: Callable[[Loaded | None, int | None], tuple[int, bool]],
        dedupe: bool,
    ) -> tuple[int, bool, bool]:
        """Store one fused request's observations in one write transaction, coherent with other
        writers of the same file (two edges of a site sharing it on one host):

        - `choose(loaded, existing)` decides the instance: `loaded` is the store's content
          re-read inside the transaction when another connection committed since this one last
          looked (else None), `existing` the instance already holding this robot's request
          (`dedupe`; else None). It returns (instance id, new instance?).
        - A request already stored is not stored again (nothing written).

        Returns (instance id, new instance, duplicate)."""
        if not observations:
            raise StorageError("commit_group needs at least one observation")
        o = observations[0]
        with self._tx("add observations") as db:
            version = int(db.execute("PRAGMA data_version").fetchone()[0])
            loaded = None
            if version != self._data_version:
                self._data_version = version
                top = self._top_ids(db)
                if top != self._known:  # the other edge added observations: re-read the map
                    loaded = self._load_from(db)
                    self._known = top
            existing = None
            if dedupe:
                row = db.execute(
                    "SELECT instance_id FROM observations WHERE robot_id = ? AND request_id = ?"
                    " LIMIT 1",
                    (o.robot_id, o.request_id),
                ).fetchone()
                existing = int(row[0]) if row else None
            instance_id, new = choose(loaded, existing)
            if existing is not None:
                return existing, False, True
            if new:
                db.execute(
                    "INSERT INTO instances(id, map_frame, created) VALUES (?, ?, ?)",
                    (instance_id, o.map_frame, time.time()),
                )
            last = 0
            for ob in observations:
                cur = db.execute(
                    f"INSERT INTO observations(instance_id, {_OBS_COLS}) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (instance_id, ob.robot_id, ob.map_frame, ob.label, ob.source, ob.confidence,
                     *ob.xyz, ob.view_index, ob.request_id, ob.stamp),
                )  # fmt: skip
                last = int(cur.lastrowid or 0)
            self._known = (max(self._known[0], last), max(self._known[1], instance_id))
            return instance_id, new, False

    @staticmethod
    def _top_ids(db: sqlite3.Connection) -> tuple[int, int]:
        """The largest observation and instance ids (index look-ups, not scans)."""
        row = db.execute(
            "SELECT (SELECT COALESCE(MAX(id), 0) FROM observations),"
            " (SELECT COALESCE(MAX(id), 0) FROM instances)"
        ).fetchone()
        return int(row[0]), int(row[1])

    def set_removed(self, instance_ids: Iterable[int]) -> int:
        """Flag instances as removed (observations stay); returns how many changed."""
        ids = [(int(i),) for i in instance_ids]
        with self._tx("remove instances") as db:
            before = db.total_changes
            db.executemany("UPDATE instances SET removed = 1 WHERE id = ? AND removed = 0", ids)
            return db.total_changes - before

    def delete_grids(self, map_frame: str | None = None) -> None:
        with self._tx("delete grids") as db:
            if map_frame is None:
                db.execute("DELETE FROM grids")
            else:
                db.execute("DELETE FROM grids WHERE map_frame = ?", (map_frame,))

    def load(self) -> Loaded:
        """(instance_id, observation) pairs in commit order, removed ids, the largest id (0)."""
        with self._lock:
            try:
                return self._load_from(self._db)
            except sqlite3.Error as e:
                raise StorageError(f"{self.path}: query failed: {e}") from e

    def _load_from(self, db: sqlite3.Connection) -> Loaded:
        rows = db.execute(f"SELECT id, instance_id, {_OBS_COLS} FROM observations ORDER BY id")
        pairs = [(s.instance_id, s.observation) for s in self._stored(list(rows.fetchall()))]
        removed = [int(r[0]) for r in db.execute("SELECT id FROM instances WHERE removed = 1")]
        top = db.execute("SELECT COALESCE(MAX(id), 0) FROM instances").fetchone()[0]
        return pairs, removed, int(top)

    def observations(self, instance_id: int | None = None) -> list[StoredObservation]:
        """Every stored observation (of one instance if given), in commit order."""
        sql = f"SELECT id, instance_id, {_OBS_COLS} FROM observations"
        args: tuple[object, ...] = ()
        if instance_id is not None:
            sql, args = sql + " WHERE instance_id = ?", (int(instance_id),)
        return self._stored(self._query(sql + " ORDER BY id", args))

    def _stored(self, rows: list[tuple[Any, ...]]) -> list[StoredObservation]:
        """Rows (id, instance_id, observation columns...) -> valid observations; a row that is
        not valid (written by something else, hand-edited) stays in the file, logged, skipped."""
        out = []
        for r in rows:
            try:
                out.append(StoredObservation(int(r[0]), int(r[1]), _row_to_obs(r[2:])))
            except (MapError, TypeError, ValueError) as e:
                log.error("%s: observation row %s skipped: %s", self.path, r[0], e)
        return out

    def count_observations(self) -> int:
        return int(self._query("SELECT COUNT(*) FROM observations")[0][0])

    def save_grid(self, g: StoredGrid) -> None:
        with self._tx("save grid") as db:
            db.execute(
                "INSERT OR REPLACE INTO grids VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    g.map_frame,
                    g.resolution_m,
                    g.origin_x,
                    g.origin_y,
                    g.width,
                    g.height,
                    sqlite3.Binary(g.logodds),
                    g.n_scans,
                    time.time(),
                ),
            )

    def load_grids(self) -> list[StoredGrid]:
        rows = self._query(
            "SELECT map_frame, resolution_m, origin_x, origin_y, width, height, logodds, n_scans"
            " FROM grids"
        )
        return [
            StoredGrid(
                str(r[0]),
                float(r[1]),
                float(r[2]),
                float(r[3]),
                int(r[4]),
                int(r[5]),
                bytes(r[6]),
                int(r[7]),
            )
            for r in rows
        ]

    def integrity_check(self) -> str:
        """SQLite's `PRAGMA integrity_check`: "ok" when the file is sound."""
        return "; ".join(str(r[0]) for r in self._query("PRAGMA integrity_check"))

    def _release_owner(self) -> None:
        owner = getattr(self, "_owner", None)
        if owner is not None:
            owner.release()

    def close(self) -> None:
        with self._lock:
            self._owner.release()
            try:
                self._db.close()
            except sqlite3.Error as e:
                raise StorageError(f"{self.path}: close failed: {e}") from e
