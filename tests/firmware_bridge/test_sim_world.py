"""World files: shipped worlds load, the demo world keeps its layout rules, bad files raise."""

from __future__ import annotations

import contextlib
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge.errors import WorldFileError
from firmware_bridge.sim.world import load_world, parse_world, shipped_worlds

ROBOT_RADIUS = 0.18  # Create 2: 0.34 m diameter
VIEW_RADIUS = 1.3


def test_shipped_worlds_load() -> None:
    names = shipped_worlds()
    assert "demo" in names and len(names) >= 2
    for n in names:
        w = load_world(n)
        assert w.objects


def _footprint_radius(extents: list[float]) -> float:
    return math.hypot(extents[0], extents[1]) / 2


@pytest.mark.parametrize("name", ["demo", "learning"])
def test_demo_world_layout(name: str) -> None:
    w = load_world(name)
    truth = w.truth()
    assert len(truth) >= 6
    assert sum(t["kind"] == "unfamiliar" for t in truth) >= 2
    assert sum(not t["known"] for t in truth) >= 2
    pos = {t["id"]: np.array(t["footprint_m"]) for t in truth}
    rad = {t["id"]: _footprint_radius(t["extents_m"]) for t in truth}
    for a, b in itertools.permutations(pos, 2):
        d = float(np.linalg.norm(pos[a] - pos[b]))
        # b must stay clear of the robot driving on a's viewpoint circle
        assert abs(d - VIEW_RADIUS) > rad[b] + ROBOT_RADIUS + 0.2, (a, b, d)
    for i, p in pos.items():
        # the whole circle, plus the robot, inside the walls
        assert abs(p[0]) + VIEW_RADIUS + ROBOT_RADIUS < w.size_x / 2, i
        assert abs(p[1]) + VIEW_RADIUS + ROBOT_RADIUS < w.size_y / 2, i
        for t in w.tables:
            # distance from the object to the table rectangle (axis-aligned tables here)
            dx = max(abs(p[0] - t.x) - t.length / 2, 0.0)
            dy = max(abs(p[1] - t.y) - t.depth / 2, 0.0)
            assert math.hypot(dx, dy) > VIEW_RADIUS + ROBOT_RADIUS + 0.1, (i, t.name)
    sx, sy, _ = w.start
    for i, p in pos.items():
        assert math.hypot(p[0] - sx, p[1] - sy) > 0.5 + rad[i], i


def _doc() -> dict:  # type: ignore[type-arg]
    return {
        "name": "t",
        "room": {"size_m": [4.0, 4.0]},
        "tables": [{"name": "tb", "position_m": [1.0, 1.0], "size_m": [0.5, 0.5, 0.4]}],
        "objects": [
            {"id": 1, "class": "can", "position_m": [0.0, 0.0]},
            {"id": 2, "class": "mug", "position_m": [1.0, 1.0], "on": "tb"},
        ],
    }


def test_parse_world_and_support_height() -> None:
    w = parse_world(_doc())
    t = {d["id"]: d for d in w.truth()}
    assert t[2]["position_m"][2] > 0.4  # on the table
    assert t[1]["position_m"][2] < 0.1


@pytest.mark.parametrize(
    "patch",
    [
        {"room": {"size_m": [4.0]}},
        {"room": {"size_m": [0.1, 4.0]}},
        {"objects": [{"id": 1, "class": "spaceship", "position_m": [0.0, 0.0]}]},
        {"objects": [{"id": 0, "class": "can", "position_m": [0.0, 0.0]}]},
        {"objects": [{"id": 1, "class": "can", "position_m": [9.0, 0.0]}]},
        {"objects": [{"id": 1, "class": "can", "position_m": [0.0, float("nan")]}]},
        {"objects": [{"id": 1, "class": "can"}]},
        {"objects": [{"id": 1, "class": "can", "position_m": [0, 0], "on": "nowhere"}]},
        {"objects": [{"id": 1, "class": "can", "position_m": [0, 0], "instance": -2}]},
        {
            "objects": [
                {"id": 1, "class": "can", "position_m": [0, 0]},
                {"id": 1, "class": "mug", "position_m": [1, 0]},
            ]
        },
        {"tables": [{"name": "x", "position_m": [0, 0], "size_m": [9, 9, 9]}]},
        {"tables": [{"position_m": [0, 0], "size_m": [1, 1, 1]}]},
    ],
)
def test_bad_world_documents_raise(patch: dict) -> None:  # type: ignore[type-arg]
    doc = _doc()
    doc.update(patch)
    with pytest.raises(WorldFileError):
        parse_world(doc)


def test_bad_world_files_raise(tmp_path: Path) -> None:
    with pytest.raises(WorldFileError):
        load_world(tmp_path / "missing.toml")
    p = tmp_path / "w.toml"
    p.write_text("name = [unclosed\n")
    with pytest.raises(WorldFileError):
        load_world(p)
    j = tmp_path / "w.json"
    j.write_text("[1, 2]")
    with pytest.raises(WorldFileError):
        load_world(j)
    j.write_text(json.dumps(_doc()))
    assert len(load_world(j).objects) == 2


def test_demo_world_is_visible_from_its_survey() -> None:
    from firmware_bridge.camera.base import Intrinsics, Mount
    from firmware_bridge.sim.render import Renderer
    from firmware_bridge.sim.scenes import camera_pose
    from firmware_bridge.sim.sensor import SensorModel
    from firmware_bridge.sim.world import bodies

    w = load_world("demo")
    assert len(w.survey) >= 1
    for sx, sy in w.survey:  # survey spots are free
        for o in w.objects:
            assert math.hypot(sx - o.x, sy - o.y) > 0.8
    # a quarter-resolution camera with the same field of view: 16x fewer rays, same visibility
    small = Intrinsics(width=160, height=120, fx=131.25, fy=131.25, cx=79.5, cy=59.5)
    r = Renderer(bodies(w), SensorModel(intrinsics=small))
    seen: set[int] = set()
    rng = np.random.default_rng(0)
    for sx, sy in w.survey:
        for k in range(8):
            f, ids = r.render(camera_pose((sx, sy, k * math.pi / 4), Mount()), rng)
            counts = np.bincount(ids[f.depth > 0].ravel())
            seen |= {int(i) for i in np.nonzero(counts >= 4)[0] if i > 0}
    assert seen == {o.id for o in w.objects}


def test_world_cli(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from firmware_bridge.sim.truth import main

    assert main(["demo"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["name"] == "demo" and len(doc["objects"]) == len(load_world("demo").objects)
    assert {"id", "label", "kind", "position_m"} <= set(doc["objects"][0])
    assert main([str(tmp_path / "none.toml")]) == 2
    assert main(["--list"]) == 0 and "demo" in capsys.readouterr().out


_json = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-5, 5)
    | st.floats(allow_nan=True)
    | st.text(max_size=6),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)
_keys = st.sampled_from(["room", "tables", "objects", "start", "survey", "name", "seed"])


@settings(max_examples=60, deadline=None)
@given(st.dictionaries(_keys, _json, max_size=5))
def test_random_world_documents_give_typed_errors_only(doc: dict) -> None:  # type: ignore[type-arg]
    with contextlib.suppress(WorldFileError):
        parse_world(doc)
