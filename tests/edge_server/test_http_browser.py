"""The live map page in headless Chromium (Debian's `chromium`), served from 127.0.0.1.

The page must load, fetch /map, draw the grid and the objects coloured by source, and list the
objects in its table. Checked on a screenshot (colours present) and on the DOM (--dump-dom).
Chromium comes from scripts/install_system_deps.sh; set ROBOCLOUD_SKIP_BROWSER=1 to skip
explicitly on a machine without it (CI must not).
"""

from __future__ import annotations

import asyncio
import math
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from aiohttp import web

from edge_server.http import Registry, make_http_app
from edge_server.map.localisation import Pose2D
from edge_server.map.occupancy import Scan
from edge_server.map.render import SOURCE_RGB
from edge_server.map.service import MapService

HOSTILE = "<img src=x onerror=alert(1)>"


def chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        if os.environ.get("ROBOCLOUD_SKIP_BROWSER") == "1":
            pytest.skip("ROBOCLOUD_SKIP_BROWSER=1 and no chromium")
        pytest.fail("chromium not installed: run scripts/install_system_deps.sh as root")
    return exe


async def run_chromium(tmp: Path, url: str, *mode: str) -> bytes:
    args = [
        chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
        "--no-first-run", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--disable-dev-shm-usage", "--hide-scrollbars",
        f"--user-data-dir={tmp}", "--window-size=1280,800",
        # let the page's fetch + image decode + draw finish before the shot / dump
        "--virtual-time-budget=4000", *mode, url,
    ]  # fmt: skip
    proc = await asyncio.create_subprocess_exec(
        *args, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE
    )
    try:
        out, err = await asyncio.wait_for(proc.communicate(), timeout=120)
    except TimeoutError:
        proc.kill()
        await proc.wait()
        raise
    assert proc.returncode == 0, err.decode(errors="replace")[-2000:]
    return out


def fill_map(m: MapService) -> None:
    objs = [("mug", 0, (1.0, 0.2)), ("teddy bear", 1, (-1.0, 1.0)), ("unknown", 2, (0.2, -1.2)),
            ("duck", 3, (-0.8, -0.6)), (HOSTILE, 1, (1.2, 1.3))]  # fmt: skip
    for k, (label, src, (x, y)) in enumerate(objs):
        for v in range(2):
            m.add_observation("r1", "r1", label, src, 0.8, (x, y, 0.2), v, f"q{k}", float(k))
    m.add_observation("r2", "r2", "can", 0, 0.9, (0.0, 0.0, 0.1), 0, "other-robot", 9.0)
    n = 360
    for _ in range(3):
        scan = Scan(Pose2D(0, 0, 0.5), 0, 0, -math.pi, 2 * math.pi / n, 0.1, 5.0, (2.2,) * n)
        m.add_scan(scan, "r1", robot_id="r1")


def colour_pixels(img_bgr: np.ndarray, rgb: tuple[int, int, int], tol: int = 3) -> int:
    r, g, b = rgb
    return int(np.all(np.abs(img_bgr.astype(int) - (b, g, r)) <= tol, axis=2).sum())


@pytest.mark.asyncio
async def test_live_page_renders_the_map_in_headless_chromium(tmp_path: Path) -> None:
    exe = chromium()
    assert exe
    m = MapService(tmp_path / "map.db")
    fill_map(m)
    runner = web.AppRunner(make_http_app(m, Registry(), "tok"))
    await runner.setup()
    await web.TCPSite(runner, "127.0.0.1", 0).start()
    url = f"http://127.0.0.1:{runner.addresses[0][1]}/"
    try:
        shot = tmp_path / "page.png"
        await run_chromium(tmp_path / "profile1", url, f"--screenshot={shot}")
        dom = (await run_chromium(tmp_path / "profile2", url, "--dump-dom")).decode()
    finally:
        await runner.cleanup()
        m.close()

    img = cv2.imread(str(shot), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[:2] == (800, 1280)
    canvas = img[60:660, 16:776]  # where the page puts its 760x600 canvas
    for name, rgb in SOURCE_RGB.items():
        # on the canvas only (not the legend): a disc of radius >= 7 px is ~150 px
        assert colour_pixels(canvas, rgb) > 100, f"no {name} objects drawn"
    assert (canvas > 240).all(axis=2).sum() > 5000, "free space of the grid not drawn"
    assert (canvas < 40).all(axis=2).sum() > 200, "walls of the grid not drawn"

    # the DOM: one table row per object, class by source, label as text only
    assert dom.count('class="object src-') == 5
    for src in ("mission", "public", "unknown", "learned"):
        assert f'class="object src-{src}"' in dom
    assert ">teddy bear<" in dom and ">mug<" in dom
    assert "&lt;img src=x onerror=alert(1)&gt;" in dom and HOSTILE not in dom
    assert "revision " in dom and "cannot load" not in dom
    assert '<option value="r1">r1</option>' in dom and '<option value="r2">r2</option>' in dom
    assert ">can<" not in dom  # the other robot's frame is not the one shown


@pytest.mark.asyncio
async def test_object_detail_shows_each_view_and_route_and_no_score_for_cloudsight(
    tmp_path: Path,
) -> None:
    """/#object=ID (what a click on a disc or a row does): the detail panel lists each stored
    view with its answer and route; a public answer without a score (CloudSight's, stored as 0)
    shows no score, a scored one shows it."""
    m = MapService(tmp_path / "map.db")
    for v in range(3):
        m.add_observation("r1", "r1", "teddy bear", 1, 0.0, (1.0, 0.5, 0.2), v, "cs-1", 1.0)
    m.add_observation("r1", "r1", "mug", 0, 0.87, (-1.0, 0.3, 0.1), 0, "m-1", 2.0)
    ids = {i.label: i.instance_id for i in m.instances()}
    teddy, mug = ids["teddy bear"], ids["mug"]
    runner = web.AppRunner(make_http_app(m, Registry(), None))  # no token: reads still work
    await runner.setup()
    await web.TCPSite(runner, "127.0.0.1", 0).start()
    base = f"http://127.0.0.1:{runner.addresses[0][1]}/"
    try:
        dom_t = (
            await run_chromium(tmp_path / "p1", f"{base}#object={teddy}", "--dump-dom")
        ).decode()
        dom_m = (await run_chromium(tmp_path / "p2", f"{base}#object={mug}", "--dump-dom")).decode()
    finally:
        await runner.cleanup()
        m.close()
    assert f'id="detail" data-id="{teddy}"' in dom_t and f"object {teddy}: teddy bear" in dom_t
    assert dom_t.count('class="view src-public"') == 3
    assert dom_t.count('<td class="route">public cloud</td>') == 3
    assert "no score" in dom_t and "0.00" not in dom_t  # neither in the panel nor in the table
    assert '<td class="num score"></td>' in dom_t
    assert f'id="detail" data-id="{mug}"' in dom_m
    assert dom_m.count('<td class="route">edge: mission cloud</td>') == 1
    assert "score 0.87" in dom_m and '<td class="num score">0.87</td>' in dom_m


@pytest.mark.asyncio
async def test_object_detail_shows_its_crop_with_the_token(tmp_path: Path) -> None:
    """The panel shows the object's latest crop only with the bearer token (passed once in the
    fragment, then kept in sessionStorage and removed from the address bar); without it, the
    panel asks for the token and shows no picture."""
    from edge_server.map.crops import Crop

    m = MapService(tmp_path / "map.db")
    inst, _ = m.add_observation("r1", "r1", "mug", 0, 0.87, (-1.0, 0.3, 0.1), 2, "m-1", 2.0)
    bgr = np.zeros((40, 40, 3), np.uint8)
    bgr[:, :] = (0, 0, 255)  # a red crop
    jpeg = bytes(cv2.imencode(".jpg", bgr)[1])
    assert m.set_crop(Crop(inst.instance_id, jpeg, "m-1", 2, 2.0, 0))
    runner = web.AppRunner(make_http_app(m, Registry(), "tok-3"))
    await runner.setup()
    await web.TCPSite(runner, "127.0.0.1", 0).start()
    base = f"http://127.0.0.1:{runner.addresses[0][1]}/"
    oid = inst.instance_id
    try:
        with_token = (
            await run_chromium(tmp_path / "c1", f"{base}#object={oid}&token=tok-3", "--dump-dom")
        ).decode()
        without = (
            await run_chromium(tmp_path / "c2", f"{base}#object={oid}", "--dump-dom")
        ).decode()
        wrong = (
            await run_chromium(tmp_path / "c3", f"{base}#object={oid}&token=nope", "--dump-dom")
        ).decode()
    finally:
        await runner.cleanup()
        m.close()
    assert 'src="data:image/jpeg;base64,' in with_token
    assert "crop: request m-1, view 2" in with_token
    assert 'src="data:image/jpeg' not in without and "needs the bearer token" in without
    assert 'src="data:image/jpeg' not in wrong and "token refused (HTTP 401)" in wrong
