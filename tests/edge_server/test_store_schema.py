"""Schema versions: files written by the session-2 code (today's CREATE statements, kept here as
fixtures) open with this code and migrate forward; a file from a newer robocloud is refused with
one clear line."""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path

import numpy as np
import pytest

from edge_server.errors import StorageError
from edge_server.knowledge.learner import KnowledgeBase, KnowledgeConfig
from edge_server.knowledge.store import SCHEMA_VERSION as KB_VERSION
from edge_server.knowledge.store import KnowledgeStore
from edge_server.map.store import SCHEMA_VERSION as MAP_VERSION
from edge_server.map.store import MapStore
from tests.edge_server import knowledge_support as ks

ROOT = Path(__file__).resolve().parents[2]

# ---- fixtures: the CREATE statements of the code before schema versions were migrated -------
KB_V1 = """
CREATE TABLE IF NOT EXISTS kb_meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS kb_exemplars(
    id INTEGER PRIMARY KEY, label TEXT NOT NULL, service TEXT NOT NULL, score REAL,
    text TEXT NOT NULL, robot_id TEXT NOT NULL, request_id TEXT NOT NULL UNIQUE,
    stamp REAL NOT NULL, version INTEGER NOT NULL, deleted INTEGER NOT NULL DEFAULT 0);
CREATE TABLE IF NOT EXISTS kb_views(
    exemplar_id INTEGER NOT NULL REFERENCES kb_exemplars(id), idx INTEGER NOT NULL,
    groups INTEGER NOT NULL, descriptors BLOB NOT NULL, n_points INTEGER NOT NULL, points BLOB,
    PRIMARY KEY (exemplar_id, idx));
CREATE TABLE IF NOT EXISTS kb_events(
    version INTEGER PRIMARY KEY, stamp REAL NOT NULL, kind TEXT NOT NULL, label TEXT NOT NULL,
    detail TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS kb_models(
    version INTEGER PRIMARY KEY, path TEXT NOT NULL, stamp REAL NOT NULL, report TEXT NOT NULL,
    active INTEGER NOT NULL DEFAULT 0);
"""

MAP_V1 = """
CREATE TABLE IF NOT EXISTS instances(
    id INTEGER PRIMARY KEY, map_frame TEXT NOT NULL, created REAL NOT NULL,
    removed INTEGER NOT NULL DEFAULT 0);
CREATE TABLE IF NOT EXISTS observations(
    id INTEGER PRIMARY KEY, instance_id INTEGER NOT NULL REFERENCES instances(id),
    robot_id TEXT NOT NULL, map_frame TEXT NOT NULL, label TEXT NOT NULL, source INTEGER NOT NULL,
    confidence REAL NOT NULL, x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL,
    view_index INTEGER NOT NULL, request_id TEXT NOT NULL, stamp REAL NOT NULL);
CREATE INDEX IF NOT EXISTS observations_instance ON observations(instance_id);
CREATE TABLE IF NOT EXISTS grids(
    map_frame TEXT PRIMARY KEY, resolution_m REAL NOT NULL, origin_x REAL NOT NULL,
    origin_y REAL NOT NULL, width INTEGER NOT NULL, height INTEGER NOT NULL,
    logodds BLOB NOT NULL, n_scans INTEGER NOT NULL, updated REAL NOT NULL);
"""


def kb_v1_file(path: Path, n: int = 3) -> None:
    """A knowledge store as the schema-1 code wrote it: n torus answers, a delete, a rename."""
    con = sqlite3.connect(path)
    con.executescript(KB_V1)
    con.execute("INSERT INTO kb_meta(key, value) VALUES ('schema', '1')")
    for i in range(n):
        version = i + 1
        con.execute("INSERT INTO kb_events VALUES (?, ?, 'teach', 'torus', ?)",
                    (version, time.time(), json.dumps({"request": f"t{i}"})))  # fmt: skip
        cur = con.execute(
            "INSERT INTO kb_exemplars(label, service, score, text, robot_id, request_id, stamp,"
            " version) VALUES ('torus', 'google', 0.9, 'Torus', 'r1', ?, ?, ?)",
            (f"t{i}", float(i), version),
        )
        for j, d in enumerate(ks.views("torus", 500 + i)):
            con.execute("INSERT INTO kb_views VALUES (?, ?, ?, ?, 0, NULL)",
                        (cur.lastrowid, j, d.shape[0], d.astype("<f4").tobytes()))  # fmt: skip
    con.execute("INSERT INTO kb_exemplars(label, service, score, text, robot_id, request_id,"
                " stamp, version, deleted) VALUES ('cone', 'google', 0.9, 'c', 'r1', 'c0', 9, 9,"
                " 1)")  # fmt: skip
    con.commit()
    con.close()


def test_knowledge_store_migrates_from_schema_1(tmp_path: Path) -> None:
    db = tmp_path / "kb.sqlite"
    kb_v1_file(db)
    kb = KnowledgeBase(KnowledgeStore(db), KnowledgeConfig(), ks.KNOWN, ks.matcher(), "other")
    assert kb.store.migrated == [2] and kb.store.schema_version() == KB_VERSION == 2
    assert kb.label_status() == {"torus": "learned"}  # the old exemplars, indexed on migration
    hit = kb.lookup(ks.views("torus", 400))
    assert hit is not None and hit.label == "torus"
    assert kb.teach("cone", "google", 0.9, ks.views("cone", 1), "r1", "c0", 0).status == (
        "duplicate"  # a tombstoned request id stays taken across the migration
    )
    kb.close()
    con = sqlite3.connect(db)
    assert con.execute("SELECT COUNT(*) FROM kb_index").fetchone()[0] == 3
    con.close()
    kb = KnowledgeBase(KnowledgeStore(db), KnowledgeConfig(), ks.KNOWN, ks.matcher(), "other")
    assert kb.store.migrated == [] and kb.label_status() == {"torus": "learned"}
    kb.close()


def test_a_fresh_knowledge_store_is_created_at_the_current_version(tmp_path: Path) -> None:
    st = KnowledgeStore(tmp_path / "new.sqlite")
    assert st.migrated == [1, 2] and st.schema_version() == KB_VERSION
    st.close()


def test_map_store_opens_todays_schema_and_keeps_its_data(tmp_path: Path) -> None:
    db = tmp_path / "map.sqlite"
    con = sqlite3.connect(db)
    con.executescript(MAP_V1)
    con.execute("PRAGMA user_version=1")
    con.execute("INSERT INTO instances VALUES (1, 'odom', 0.0, 0)")
    con.execute("INSERT INTO observations VALUES (1, 1, 'r1', 'odom', 'mug', 0, 0.9, 1, 2, 0, 0,"
                " 'q1', 0.0)")  # fmt: skip
    con.commit()
    con.close()
    st = MapStore(db)
    assert [o.observation.label for o in st.observations()] == ["mug"]
    st.close()
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA user_version").fetchone()[0] == MAP_VERSION == 2
    indexes = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'index'")}
    assert "observations_request" in indexes  # version 2: one fused request is stored once
    con.close()


@pytest.mark.parametrize("which", ["map", "knowledge"])
def test_a_newer_schema_is_refused_with_one_line(tmp_path: Path, which: str) -> None:
    db = tmp_path / "x.sqlite"
    if which == "map":
        MapStore(db).close()
        con = sqlite3.connect(db)
        con.execute(f"PRAGMA user_version={MAP_VERSION + 1}")
    else:
        KnowledgeStore(db).close()
        con = sqlite3.connect(db)
        con.execute("UPDATE kb_meta SET value = ? WHERE key = 'schema'", (str(KB_VERSION + 1),))
    con.commit()
    con.close()
    opener = MapStore if which == "map" else KnowledgeStore
    with pytest.raises(StorageError) as err:
        opener(db)
    msg = str(err.value)
    assert "\n" not in msg and "newer than this robocloud's" in msg and str(db) in msg


def test_daemon_refuses_a_newer_map_with_one_line(tmp_path: Path) -> None:
    import subprocess
    import sys

    db = tmp_path / "map.sqlite"
    MapStore(db).close()
    con = sqlite3.connect(db)
    con.execute(f"PRAGMA user_version={MAP_VERSION + 5}")
    con.commit()
    con.close()
    cfg = tmp_path / "edge.toml"
    cfg.write_text(
        f'[link]\nlcm_url = "memq://"\nstart_hub = false\n[http]\nport = 0\n'
        f'[work]\nmodel_dir = "{ROOT / "models" / "recognition"}"\nworkers = 1\n'
        f'[map]\ndb_path = "{db}"\n'
        '[learn]\nenabled = false\n[cloud.latency]\ndb_path = ""\n'
    )
    out = subprocess.run(
        [sys.executable, "-m", "edge_server.daemon", "--config", str(cfg)],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )  # fmt: skip
    assert out.returncode != 0
    lines = [ln for ln in out.stderr.splitlines() if "newer than this robocloud" in ln]
    assert len(lines) == 1, out.stderr[-2000:]


def test_migration_steps_are_atomic(tmp_path: Path) -> None:
    """A failing step leaves the file at its old version (nothing half-migrated)."""
    from edge_server.sqlite_schema import migrate, set_user_version, user_version

    db = sqlite3.connect(tmp_path / "m.sqlite", isolation_level=None)

    def bad(c: sqlite3.Connection) -> None:
        c.execute("CREATE TABLE t(x)")
        c.execute("INSERT INTO nowhere VALUES (1)")

    with pytest.raises(StorageError, match="migration 0 -> 1 failed"):
        migrate(db, "test", 0, 1, {0: bad}, set_user_version)
    assert user_version(db) == 0
    assert db.execute("SELECT name FROM sqlite_master WHERE name = 't'").fetchone() is None
    np.testing.assert_equal(user_version(db), 0)
    db.close()
