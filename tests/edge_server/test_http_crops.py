"""Crops on the map page: the latest crop per object, memory only and bounded, served behind the
bearer token over real HTTP on 127.0.0.1 (port 0)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from edge_server.map.crops import Crop, CropCache
from edge_server.map.service import MapService
from tests.edge_server.test_http_api import TOKEN, auth, start


def jpeg(seed: int, side: int = 32) -> bytes:
    rng = np.random.default_rng(seed)
    ok, buf = cv2.imencode(".jpg", rng.integers(0, 255, (side, side, 3), dtype=np.uint8))
    assert ok
    return bytes(buf)


def test_cache_keeps_the_latest_per_object_within_its_bounds() -> None:
    c = CropCache(max_objects=2, max_total_bytes=10_000, max_crop_bytes=6_000)
    a, b = jpeg(1), jpeg(2)
    assert c.put(Crop(1, a, "q1", 0, 1.0, 0)) and c.put(Crop(1, b, "q2", 3, 2.0, 0))
    got = c.get(1)
    assert got is not None and got.jpeg == b and got.request_id == "q2"  # the latest wins
    assert len(c) == 1 and c.total_bytes == len(b)
    c.put(Crop(2, a, "q3", 0, 3.0, 0))
    c.put(Crop(3, a, "q4", 0, 4.0, 0))  # a third object evicts the oldest stored
    assert c.get(1) is None and c.get(2) is not None and c.evicted == 1
    assert not c.put(Crop(4, b"<svg onload=x>", "q5", 0, 5.0, 0))  # not a JPEG
    assert not c.put(Crop(4, b"\xff\xd8\xff" + bytes(7000), "q6", 0, 6.0, 0))  # too large
    assert c.refused == 2 and c.get(4) is None
    big = CropCache(max_objects=100, max_total_bytes=3 * len(a), max_crop_bytes=10_000)
    for i in range(10):
        big.put(Crop(i, a, f"q{i}", 0, float(i), 0))
    assert big.total_bytes <= 3 * len(a) and len(big) == 3  # the byte cap holds too
    c.drop()
    assert len(c) == 0 and c.total_bytes == 0


@pytest.mark.asyncio
async def test_crop_is_served_behind_the_token_and_goes_with_its_object(tmp_path: Path) -> None:
    runner, srv = await start(tmp_path, TOKEN)
    try:
        (mug,) = [i for i in srv.map.instances() if i.label == "mug"]
        url = f"{srv.url}/map/objects/{mug.instance_id}/crop"
        async with srv.session.get(url, headers=auth()) as r:
            assert r.status == 404  # nothing kept yet
        async with srv.session.get(f"{srv.url}/map/objects/{mug.instance_id}") as r:
            assert (await r.json())["crop"] is None
        rev = srv.map.revision
        data = jpeg(7)
        assert srv.map.set_crop(Crop(mug.instance_id, data, "a", 1, 2.0, 1))
        assert srv.map.revision > rev  # the page reloads the panel
        async with srv.session.get(url) as r:
            assert r.status == 401 and "Bearer" in r.headers["WWW-Authenticate"]
        async with srv.session.get(url, headers=auth("wrong")) as r:
            assert r.status == 401
        async with srv.session.get(url, headers=auth()) as r:
            assert r.status == 200 and r.content_type == "image/jpeg"
            assert r.headers["Cache-Control"] == "no-store"
            assert await r.read() == data
        async with srv.session.get(f"{srv.url}/map/objects/{mug.instance_id}") as r:
            meta = (await r.json())["crop"]
        assert meta == {"request_id": "a", "view_index": 1, "bytes": len(data),
                        "faces_blurred": 1, "stamp": 2.0}  # fmt: skip
        async with srv.session.get(f"{srv.url}/map/objects/abc/crop", headers=auth()) as r:
            assert r.status == 400
        assert not srv.map.set_crop(Crop(999, data, "z", 0, 1.0, 0))  # no such instance
        async with srv.session.delete(
            f"{srv.url}/map/objects/{mug.instance_id}", headers=auth()
        ) as r:
            assert r.status == 200
        async with srv.session.get(url, headers=auth()) as r:
            assert r.status == 404  # removed with its object
        assert srv.map.crops.get(mug.instance_id) is None
    finally:
        await srv.session.close()
        await runner.cleanup()
        srv.map.close()


@pytest.mark.asyncio
async def test_without_a_token_crops_are_not_served(tmp_path: Path) -> None:
    runner, srv = await start(tmp_path, None)
    try:
        (mug,) = [i for i in srv.map.instances() if i.label == "mug"]
        assert srv.map.set_crop(Crop(mug.instance_id, jpeg(3), "a", 0, 1.0, 0))
        async with srv.session.get(f"{srv.url}/map/objects/{mug.instance_id}/crop") as r:
            assert r.status == 403  # disabled, never open
    finally:
        await srv.session.close()
        await runner.cleanup()
        srv.map.close()


def test_crops_are_never_stored(tmp_path: Path) -> None:
    m = MapService(tmp_path / "m.db")
    inst, _ = m.add_observation("r1", "r1", "mug", 0, 0.9, (1.0, 0.0, 0.2), 0, "a", 1.0)
    data = jpeg(5)
    assert m.set_crop(Crop(inst.instance_id, data, "a", 0, 1.0, 0))
    m.close()
    assert data not in (tmp_path / "m.db").read_bytes()
    m2 = MapService(tmp_path / "m.db")
    try:
        assert m2.crops.get(inst.instance_id) is None  # memory only: a restart forgets it
    finally:
        m2.close()
