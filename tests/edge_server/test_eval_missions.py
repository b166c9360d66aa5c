"""`robocloud eval missions` scoring: one-to-one matching, per-room numbers, the issue's JSON."""

from __future__ import annotations

import json
import math
from pathlib import Path

from edge_server.eval.missions import PLACE_M, aggregate, match, score_room, table
from edge_server.eval.missions_cmd import load_results

KEYS = {
    "worlds",
    "objects",
    "recall",
    "precision",
    "accuracy_with_cloud",
    "accuracy_mission_only",
    "mission_s_per_object",
    "views_per_object",
    "public_calls",
}


def test_match_is_one_to_one_nearest_first() -> None:
    truth = [(0.0, 0.0), (1.0, 0.0)]
    found = [(0.05, 0.0), (0.1, 0.0), (1.3, 0.0)]
    assert match(truth, found, PLACE_M) == [(0, 0, 0.05)]  # (1.3, 0) is 0.3 m off: not placed


def _room() -> tuple[dict[str, object], dict[str, object]]:
    start = [1.0, 0.0, math.pi / 2]  # odometry frame: x = world y, y = 1 - world x
    truth = {
        "start_pose": start,
        "objects": [
            {"position_m": [1.0, 2.0, 0.1], "label": "mug"},
            {"position_m": [3.0, 0.0, 0.1], "label": "teddy"},
        ],
    }
    summary = {
        "map_objects": [
            {"xyz": [2.0, 0.05, 0.1], "label": "mug"},
            {"xyz": [-5.0, 5.0, 0.1], "label": "box"},
        ],
        "objects": [
            {"true_label": "mug", "map_label": "mug", "mission_label": "mug"},
            {"true_label": "teddy", "map_label": "(not on map)", "mission_label": "(no result)"},
        ],
        "results": [{"public_called": True}, {"public_called": False}],
        "agent_mission": {
            "mission_s": 300.0,
            "views_sent": 6,
            "views_planned": 8,
            "times_s": {"survey": 200.0, "drive": 60.0, "wait": 20.0},
        },
        "bumps": 2,
    }
    return truth, summary


def test_score_room_and_aggregate_give_the_issue_json(tmp_path: Path) -> None:
    truth, summary = _room()
    r = score_room(truth, summary)
    assert (r["found"], r["false_objects"], r["recall"], r["precision"]) == (1, 1, 0.5, 0.5)
    assert r["map_error_m"] == 0.05 and r["public_calls"] == 1 and r["bumps"] == 2
    assert (r["correct_with_cloud"], r["views"], r["mission_s"]) == (1, 6, 300.0)
    agg = aggregate([r, r])
    assert set(agg) == KEYS
    assert agg["worlds"] == 2 and agg["objects"] == 4 and agg["mission_s_per_object"] == 150.0
    assert agg["views_per_object"] == 3.0 and agg["public_calls"] == 2
    assert "| v |" in table({"v": agg}, {})
    # resumable: a torn last line (killed mid-write) is ignored
    f = tmp_path / "rooms.jsonl"
    f.write_text(json.dumps({"variant": "v", "seed": 1}) + '\n{"variant": ')
    assert load_results(f) == [{"variant": "v", "seed": 1}]


def test_serial_link_losses_are_counted_from_the_agent_log(tmp_path: Path) -> None:
    from edge_server.eval.missions_cmd import serial_losses

    log = tmp_path / "agent.log"
    assert serial_losses(log) == 0
    log.write_text(
        "x WARNING firmware_bridge.oi.driver: link to /tmp/a/ttyCreate2 lost: read failed\n"
        "x INFO agent.mission: survey: 3 candidates\n"
        "x WARNING firmware_bridge.oi.driver: link to /tmp/a/ttyCreate2 lost: no sensor frame\n"
    )
    assert serial_losses(log) == 2
