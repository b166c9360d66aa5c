"""The seeded room generator: deterministic, held-out instances only, the layout constraints."""

from __future__ import annotations

import json
import math
import re
import tomllib
from pathlib import Path

import pytest

from firmware_bridge.errors import WorldFileError
from firmware_bridge.sim import generate as gen
from firmware_bridge.sim.contact import bumper, obstacles
from firmware_bridge.sim.meshes import get_class
from firmware_bridge.sim.truth import truth_document
from firmware_bridge.sim.world import load_world

ROOT = Path(__file__).resolve().parents[2]
SEEDS = range(12)


def _ranges(spec: str) -> set[int]:
    out: set[int] = set()
    for part in spec.split(","):
        a, _, b = part.partition("-")
        out |= set(range(int(a), int(b or a) + 1))
    return out


def test_same_seed_same_file_other_seed_other_room() -> None:
    a, b = gen.generate_text(3), gen.generate_text(3)
    assert a == b
    assert gen.generate_text(4) != a
    assert "[survey]" not in a


def test_instances_are_held_out_by_both_recognisers() -> None:
    card = json.loads((ROOT / "models/recognition/model_card.json").read_text())
    held = card["data"]["split"]["held_out"]["instances"]
    train = card["data"]["split"]["train"]["instances"]
    sim = json.loads((ROOT / "models/cloud_sim_recogniser.json").read_text())
    sim_train = {k: _ranges(v) for k, v in sim["training"]["train_instances"].items()}
    for cls, insts in gen.HELD_OUT.items():
        assert get_class(cls).kind == "known"
        assert set(insts) <= set(held[cls]), cls
        assert not set(insts) & set(train[cls]), cls
        assert not set(insts) & sim_train[cls], cls
    for cls, insts in gen.UNFAMILIAR.items():
        assert get_class(cls).kind == "unfamiliar" and cls not in held
        assert not set(insts) & sim_train[cls], cls
    assert set(gen.OTHER) <= set(held["other"])
    assert not {i % 1000 for i in gen.OTHER} & (set(train["other"]) | sim_train["other"])


def _gap_rect(x: float, y: float, r: float, rx: float, ry: float, hl: float, hd: float) -> float:
    dx, dy = max(abs(x - rx) - hl, 0.0), max(abs(y - ry) - hd, 0.0)
    return math.hypot(dx, dy) - r if dx or dy else -r


@pytest.mark.parametrize("seed", SEEDS)
def test_layout_constraints(seed: int, tmp_path: Path) -> None:
    path = gen.write_world(seed, tmp_path / f"w{seed}.toml")
    text = path.read_text()
    w = load_world(path)  # the world file format, through the ordinary loader
    assert w.survey == ()
    assert 5.0 <= w.size_x <= 9.0 and 5.0 <= w.size_y <= 9.0
    assert len(w.walls) <= 1 and 0 <= len(w.tables) <= 3
    assert 6 <= len(w.objects) <= 15
    kinds = [get_class(p.cls).kind for p in w.objects]
    assert {"known", "unfamiliar", "other"} <= set(kinds)
    for p in w.objects:
        allowed = {**gen.HELD_OUT, **gen.UNFAMILIAR, "other": gen.OTHER}[p.cls]
        assert p.instance in allowed
    doc = tomllib.loads(text)
    tight_ids = {
        int(m.group(1)) for m in re.finditer(r"id = (\d+)\n(?:[^\n]*\n){4,5}# tight", text)
    }
    assert len(tight_ids) == round(0.2 * len(w.objects)) == len(re.findall("# tight", text))
    hx, hy = w.size_x / 2, w.size_y / 2
    rects = [(t.x, t.y, *((t.length, t.depth) if abs(t.yaw_rad) < 0.1 else (t.depth, t.length)))
             for t in w.tables] + [(b.x, b.y, b.length, b.thickness) for b in w.walls]  # fmt: skip
    floor = [(p.id, p.x, p.y, gen.footprint_radius(p.cls, p.instance))
             for p in w.objects if p.on == "floor"]  # fmt: skip
    for oid, x, y, r in floor:
        gaps = [hx - abs(x) - r, hy - abs(y) - r]
        gaps += [_gap_rect(x, y, r, rx, ry, sl / 2, sd / 2) for rx, ry, sl, sd in rects]
        near_tight = False
        for oid2, x2, y2, r2 in floor:
            if oid2 != oid:
                g = math.hypot(x - x2, y - y2) - r - r2
                gaps.append(g)
                near_tight |= oid2 in tight_ids and g < gen.CLEAR_M
        g = min(gaps)
        if oid in tight_ids:
            assert gen.TIGHT_M[0] - 1e-3 <= g <= gen.TIGHT_M[1] + 1e-3, (oid, g)
        elif not near_tight:  # an ordinary object keeps its clearance
            assert g >= gen.CLEAR_M - 1e-3, (oid, g)
        else:
            assert g >= gen.TIGHT_M[0] - 1e-3, (oid, g)
    for p in w.objects:  # objects on tables lie on their (low) table top
        if p.on != "floor":
            t = next(t for t in w.tables if t.name == p.on)
            assert t.height <= gen.LOW_TABLE_M
            (rx, ry, sl, sd) = next(q for q in rects if q[:2] == (t.x, t.y))
            assert abs(p.x - rx) < sl / 2 and abs(p.y - ry) < sd / 2
    # the start pose is free: the emulated bumper is not pressed there
    assert bumper(obstacles(w), w.start) is None
    assert len(doc["objects"]) == len(w.objects)
    assert truth_document(w)["walls"] == [
        {"position_m": [b.x, b.y], "yaw_rad": 0.0, "size_m": [b.length, b.thickness]}
        for b in w.walls
    ]


def test_l_shaped_rooms_and_tables_occur() -> None:
    worlds = [gen.generate(s) for s in range(20)]
    assert sum(bool(w.walls) for w in worlds) >= 3
    assert {len(w.tables) for w in worlds} >= {0, 1, 2, 3} - {0} and any(
        p.on != "floor" for w in worlds for p in w.objects
    )


def test_bad_seed_is_a_world_file_error() -> None:
    with pytest.raises(WorldFileError):
        gen.generate_text(-1)


def test_cli_writes_a_world(tmp_path: Path) -> None:
    out = tmp_path / "room.toml"
    assert gen.main(["5", "-o", str(out)]) == 0
    assert out.read_text().strip() == gen.generate_text(5).strip()
    assert gen.main(["-3"]) == 2
