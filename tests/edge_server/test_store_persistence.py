"""The SQLite store: WAL + FULL, reopen keeps everything, soft removal, bad files, threads."""

from __future__ import annotations

import math
import sqlite3
import threading
from pathlib import Path

import pytest

from edge_server.errors import MapError, StorageError
from edge_server.http.metrics import Registry
from edge_server.map.localisation import Pose2D
from edge_server.map.occupancy import Scan
from edge_server.map.service import MapService
from edge_server.map.store import MapStore


def add(m: MapService, label: str, xyz: tuple[float, float, float], robot: str = "r1",
        source: int = 0, req: str = "q") -> tuple[int, bool]:  # fmt: skip
    i, changed = m.add_observation(robot, m.frame_for(robot), label, source, 0.9, xyz, 0, req, 1.0)
    return i.instance_id, changed


def ring(n: int = 180) -> Scan:
    return Scan(Pose2D(0, 0, 0), 0, 0, -math.pi, 2 * math.pi / n, 0.1, 4.0, (2.0,) * n)


def test_store_uses_wal_and_full_sync(tmp_path: Path) -> None:
    s = MapStore(tmp_path / "m.db")
    assert s._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert s._db.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
    s.close()
    n = MapStore(tmp_path / "m.db", synchronous="normal")
    assert n._db.execute("PRAGMA synchronous").fetchone()[0] == 1
    n.close()
    with pytest.raises(StorageError):
        MapStore(tmp_path / "x.db", synchronous="OFF")


def test_reopen_restores_instances_observations_grids_and_ids(tmp_path: Path) -> None:
    path = tmp_path / "map.db"
    m = MapService(path)
    assert add(m, "mug", (0, 0, 0)) == (1, True)
    assert add(m, "mug", (0.2, 0, 0)) == (1, False)
    assert add(m, "bowl", (0.1, 0, 0))[1] is False  # mug still leads: unchanged
    assert add(m, "bowl", (0.1, 0.1, 0), source=1) == (
        1,
        False,
    )  # 2:2 tie, equal confidence and time: mug stays
    assert add(m, "duck", (3, 0, 0)) == (2, True)
    assert add(m, "duck", (0, 0, 0), robot="r2") == (3, True)  # another robot, another frame
    m.add_scan(ring(), "r1")
    before = {i.instance_id: (i.label, i.source, i.n_observations, i.xyz) for i in m.instances()}
    grid_before = m.to_json("r1")["frames"][0]["grid"]
    m.close()

    m2 = MapService(path)
    after = {i.instance_id: (i.label, i.source, i.n_observations, i.xyz) for i in m2.instances()}
    assert after == before
    assert m2.frames() == ["r1", "r2"]
    assert m2.to_json("r1")["frames"][0]["grid"] == grid_before
    assert len(m2.observations()) == 6 and len(m2.observations(1)) == 4
    assert add(m2, "can", (9, 9, 0)) == (4, True)  # ids continue
    m2.close()


def test_removal_and_reset_are_soft_and_persist(tmp_path: Path) -> None:
    path = tmp_path / "map.db"
    m = MapService(path)
    add(m, "mug", (0, 0, 0))
    add(m, "duck", (2, 0, 0))
    add(m, "can", (0, 0, 0), robot="r2")
    m.add_scan(ring(), "r1")
    assert m.remove(1) and not m.remove(1) and not m.remove(99)
    # a new observation where a removed instance was starts a new instance
    assert add(m, "mug", (0, 0, 0)) == (4, True)
    assert m.reset("r1") == 2
    assert [i.instance_id for i in m.instances()] == [3]
    assert m.to_json("r1")["frames"][0] == {"name": "r1", "grid": None, "objects": [], "robots": []}
    m.close()
    m2 = MapService(path)
    assert [i.instance_id for i in m2.instances()] == [3]
    assert len(m2.instances(include_removed=True)) == 4
    assert len(m2.observations()) == 4  # nothing deleted
    m2.close()


def test_corrupt_future_and_unreachable_files_raise_storage_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.db"
    bad.write_bytes(b"this is not a database" * 200)
    with pytest.raises(StorageError):
        MapService(bad)
    future = tmp_path / "future.db"
    con = sqlite3.connect(future)
    con.execute("PRAGMA user_version=99")
    con.close()
    with pytest.raises(StorageError):
        MapStore(future)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(StorageError):
        MapStore(blocker / "sub" / "map.db")


def test_failed_commit_leaves_memory_unchanged(tmp_path: Path) -> None:
    m = MapService(tmp_path / "m.db")
    add(m, "mug", (0, 0, 0))
    m._store.close()
    with pytest.raises(StorageError):
        add(m, "mug", (0, 0, 0))
    (i,) = m.instances()
    assert i.n_observations == 1 and m.revision == 1


def test_bad_observations_and_scans_are_counted_not_stored(tmp_path: Path) -> None:
    reg = Registry()
    m = MapService(tmp_path / "m.db", metrics=reg)
    with pytest.raises(MapError):
        add(m, "mug", (math.nan, 0, 0))
    with pytest.raises(MapError):
        m.add_observation("r1", "r1", "mug", 9, 0.5, (0, 0, 0), 0, "q", 0.0)
    with pytest.raises(MapError):
        m.add_observation("r1", "r1", "mug", 0, 0.5, (0, 0), 0, "q", 0.0)
    with pytest.raises(MapError):
        m.add_scan(object())
    with pytest.raises(MapError):
        m.add_scan(ring())  # a Scan needs a frame
    rej = reg.counter("robocloud_map_rejected_total", "", ("kind",))
    assert rej.value(kind="observation") == 3 and rej.value(kind="scan") == 2
    assert m.instances() == [] and m._store.count_observations() == 0
    m.close()


def test_concurrent_writers_lose_nothing(tmp_path: Path) -> None:
    m = MapService(tmp_path / "m.db", synchronous="NORMAL")

    def writer(k: int) -> None:
        for j in range(25):
            add(m, f"l{k}", (k * 2.0, 0.01 * j, 0), req=f"{k}-{j}")

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(i.n_observations for i in m.instances()) == [25] * 4
    assert m._store.count_observations() == 100
    m.close()
    m2 = MapService(tmp_path / "m.db")
    assert sorted(i.n_observations for i in m2.instances()) == [25] * 4
    m2.close()


def test_long_free_text_labels_are_shortened_long_ids_refused(tmp_path: Path) -> None:
    m = MapService(tmp_path / "m.db")
    inst, _ = m.add_observation("r1", "r1", "x" * 5000, 1, 0.5, (0, 0, 0), 0, "q", 0.0)
    assert inst.label == "x" * 256
    with pytest.raises(MapError):
        m.add_observation("r" * 300, "r1", "mug", 1, 0.5, (0, 0, 0), 0, "q", 0.0)
    m.close()
    assert MapService(tmp_path / "m.db").instances()[0].label == "x" * 256


def test_listeners_hear_every_committed_change(tmp_path: Path) -> None:
    m = MapService(tmp_path / "m.db")
    heard: list[tuple[int, str, str]] = []
    m.subscribe(lambda i, ev: heard.append((i.instance_id, ev, i.label)))

    def broken(i: object, ev: str) -> None:
        raise RuntimeError("listener bug")

    m.subscribe(broken)  # must not break the map
    add(m, "mug", (0, 0, 0))
    add(m, "mug", (0, 0, 0))
    add(m, "bowl", (0, 0, 0))
    add(m, "bowl", (0, 0, 0))  # 2:2 with equal confidence and stamp: mug stays
    add(m, "duck", (5, 0, 0))
    m.remove(1)
    m.reset()
    assert [(i, ev) for i, ev, _ in heard] == [
        (1, "added"), (1, "updated"), (1, "updated"), (1, "updated"), (2, "added"),
        (1, "removed"), (2, "removed"),
    ]  # fmt: skip
    m.close()


@pytest.mark.asyncio
async def test_async_writes_run_on_the_writer_thread_in_order(tmp_path: Path) -> None:
    import asyncio

    m = MapService(tmp_path / "m.db")
    threads: set[str] = set()
    m.subscribe(lambda i, ev: threads.add(threading.current_thread().name))
    results = await asyncio.gather(*(
        m.aadd_observation("r1", "r1", "mug", 0, 0.5, (0.01 * k, 0, 0), 0, f"q{k}", float(k))
        for k in range(30)
    ))  # fmt: skip
    assert [inst.n_observations for inst, _ in results] == list(range(1, 31))
    assert [s.observation.request_id for s in m.observations()] == [f"q{k}" for k in range(30)]
    assert len(threads) == 1 and threads.pop().startswith("map-writer")
    await m.aadd_views("r1", "r1", "mug", 0, 0.5, [(0, (0, 0, 0))], "v")
    n = await m.aadd_scan(Scan(Pose2D(0, 0, 0), 0, 0, 0.0, 0.1, 0.1, 4.0, (1.0,) * 10), "r1")
    assert n == 10
    m.close()


def test_a_foreign_bad_row_is_skipped_on_load_not_fatal(tmp_path: Path) -> None:
    path = tmp_path / "m.db"
    m = MapService(path)
    add(m, "mug", (0, 0, 0))
    m.close()
    con = sqlite3.connect(path)
    con.execute(
        "INSERT INTO observations(instance_id, robot_id, map_frame, label, source, confidence,"
        " x, y, z, view_index, request_id, stamp) VALUES (1, 'r1', 'r1', 'mug', 9, 0.5,"
        " 0, 0, 0, 0, 'bad', 0)"
    )
    con.commit()
    con.close()
    m2 = MapService(path)
    (i,) = m2.instances()
    assert i.n_observations == 1 and m2._store.count_observations() == 2
    assert [o.observation.request_id for o in m2.observations()] == ["q"]
    m2.close()


def test_an_unusable_stored_grid_starts_empty_not_fatal(tmp_path: Path) -> None:
    path = tmp_path / "m.db"
    m = MapService(path)
    add(m, "mug", (0, 0, 0))
    m.add_scan(ring(), "r1")
    m.close()
    con = sqlite3.connect(path)
    con.execute("UPDATE grids SET logodds = x'00010203'")  # truncated blob
    con.commit()
    con.close()
    m2 = MapService(path)
    assert m2.to_json("r1")["frames"][0]["grid"] is None
    assert len(m2.instances()) == 1
    m2.add_scan(ring(), "r1")  # and it rebuilds
    assert m2.to_json("r1")["frames"][0]["grid"] is not None
    m2.close()


def test_robot_poses_from_scans_and_pose_messages_show_in_json(tmp_path: Path) -> None:
    from lcmtypes.robocloud import pose2d_t, scan_t

    m = MapService(tmp_path / "m.db")
    msg = scan_t()
    msg.header.robot_id = "r1"
    msg.pose.x, msg.pose.y, msg.pose.theta = 0.5, -0.25, 1.0
    msg.angle_min, msg.angle_increment, msg.range_min, msg.range_max = -0.5, 0.01, 0.3, 4.0
    msg.ranges, msg.n_ranges = [2.0] * 101, 101
    msg.heights = msg.extents = [0.0] * 101
    assert m.add_scan(msg) == 101
    p = pose2d_t()
    p.x, p.y, p.theta = 3.0, 4.0, 0.0
    m.update_pose("r2", "r2", p)
    with pytest.raises(MapError):
        p.theta = math.nan
        m.update_pose("r2", "r2", p)
    frames = {f["name"]: f for f in m.to_json(with_grid=False)["frames"]}
    assert frames["r1"]["robots"] == [{"robot_id": "r1", "x": 0.5, "y": -0.25, "theta": 1.0}]
    assert frames["r2"]["robots"][0]["x"] == 3.0 and frames["r2"]["objects"] == []
    m.close()


def test_export_writes_json_with_observations_and_png(tmp_path: Path) -> None:
    import json

    import cv2
    import numpy as np

    m = MapService(tmp_path / "m.db")
    add(m, "mug", (0, 0, 0))
    add(m, "mug", (0.1, 0, 0), req="q2")
    m.add_scan(ring(), "r1", robot_id="r1")
    js, png = m.export(tmp_path / "out")
    doc = json.loads(js.read_text())
    (obj,) = doc["frames"][0]["objects"]
    assert [o["request_id"] for o in obj["observations"]] == ["q", "q2"]
    assert doc["frames"][0]["robots"][0]["robot_id"] == "r1"
    img = cv2.imdecode(np.frombuffer(png.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and (img < 20).all(axis=2).sum() > 50  # walls + the robot triangle
    assert not list((tmp_path / "out").glob("*.tmp"))
    m.close()
