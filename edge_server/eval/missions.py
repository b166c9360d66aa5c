"""Scoring missions over generated rooms (issue 18): pure functions over the demo's outputs.

One room = one `python -m edge_server.demo --generate SEED --variant V` run: its truth.json (the
world's objects, world frame) and summary.json (the map's objects and the results in the robot's
odometry frame, the agent's mission summary, bumps). Per room:

- **recall**: true objects with a map object within `PLACE_M` = 0.2 m (one-to-one, nearest pairs
  first); **precision**: map objects so matched / all map objects (a map object farther than
  0.2 m from every true object, or a second one near the same object, is false);
- **map_error_m**: mean position error of the matched pairs;
- **accuracy_with_cloud** / **accuracy_mission_only**: the demo's own rule (docs/map.md): each
  true object's nearest map instance within 0.5 m carries the right label / the mission cloud's
  own label of the results near it is right; a missed object counts as wrong;
- **views_per_object**: views the agent sent / true objects; **public_calls**: results whose
  public-cloud stage ran; **bumps**: presses of the emulated bumper (truth, from the robot's log);
  **docking_trips**: returns to the dock on a low battery (the agent's mission summary);
- **mission_s**: robot seconds from the agent's mission start to its end (wall × time scale:
  waiting on the edge counts at the same scale), split into survey (turns + exploration),
  drive, wait (acks, interims, results) as the agent measured them.

`aggregate` sums rooms into the issue's per-variant JSON (ratios over all objects of all rooms).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from edge_server.demo.score import world_to_odom

PLACE_M = 0.2


def match(
    truth_xy: Sequence[tuple[float, float]], map_xy: Sequence[tuple[float, float]], radius: float
) -> list[tuple[int, int, float]]:
    """One-to-one pairs (truth index, map index, distance) within `radius`, nearest first."""
    pairs = sorted(
        (math.dist(t, m), i, j)
        for i, t in enumerate(truth_xy)
        for j, m in enumerate(map_xy)
        if math.dist(t, m) <= radius
    )
    used_t: set[int] = set()
    used_m: set[int] = set()
    out = []
    for d, i, j in pairs:
        if i not in used_t and j not in used_m:
            used_t.add(i)
            used_m.add(j)
            out.append((i, j, d))
    return out


def score_room(truth: Mapping[str, Any], summary: Mapping[str, Any]) -> dict[str, Any]:
    """One room's numbers (see the module doc)."""
    start = truth["start_pose"]
    t_xy = [world_to_odom(o["position_m"], start) for o in truth["objects"]]
    m_objs = summary.get("map_objects", [])
    m_xy = [(float(o["xyz"][0]), float(o["xyz"][1])) for o in m_objs]
    pairs = match(t_xy, m_xy, PLACE_M)
    n_true, n_map = len(t_xy), len(m_xy)
    rows = summary.get("objects", [])
    agent = summary.get("agent_mission", {})
    results = summary.get("results", [])
    times = agent.get("times_s", {})
    return {
        "objects": n_true,
        "found": len(pairs),
        "map_objects": n_map,
        "false_objects": n_map - len(pairs),
        "recall": len(pairs) / n_true if n_true else 0.0,
        "precision": len(pairs) / n_map if n_map else 0.0,
        "map_error_m": (round(sum(d for _, _, d in pairs) / len(pairs), 4) if pairs else None),
        "correct_with_cloud": sum(r["map_label"] == r["true_label"] for r in rows),
        "correct_mission_only": sum(r["mission_label"] == r["true_label"] for r in rows),
        "views": int(agent.get("views_sent", 0)),
        "views_planned": int(agent.get("views_planned", 0)),
        "results": len(results),
        "public_calls": sum(bool(r.get("public_called")) for r in results),
        "bumps": int(summary.get("bumps", 0)),
        "docking_trips": int(agent.get("docking_trips", 0)),
        "mission_s": float(agent.get("mission_s", 0.0)),
        "survey_s": float(times.get("survey", 0.0)),
        "drive_s": float(times.get("drive", 0.0)),
        "wait_s": float(times.get("wait", 0.0)),
        "agent_exit": summary.get("agent_exit"),
        "labels": [r["map_label"] for r in rows],
    }


def aggregate(rooms: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The issue's per-variant summary over scored rooms (ratios over all objects)."""
    n = sum(r["objects"] for r in rooms)
    n_map = sum(r["map_objects"] for r in rooms)
    found = sum(r["found"] for r in rooms)

    def ratio(a: float, b: float) -> float:
        return round(a / b, 4) if b else 0.0

    return {
        "worlds": len(rooms),
        "objects": n,
        "recall": ratio(found, n),
        "precision": ratio(found, n_map),
        "accuracy_with_cloud": ratio(sum(r["correct_with_cloud"] for r in rooms), n),
        "accuracy_mission_only": ratio(sum(r["correct_mission_only"] for r in rooms), n),
        "mission_s_per_object": ratio(sum(r["mission_s"] for r in rooms), n),
        "views_per_object": ratio(sum(r["views"] for r in rooms), n),
        "public_calls": sum(r["public_calls"] for r in rooms),
    }


def extras(rooms: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Totals the table shows beside the issue's JSON: map error, bumps, docking, time split."""
    errs = [r["map_error_m"] for r in rooms if r["map_error_m"] is not None]
    n = sum(r["objects"] for r in rooms) or 1
    return {
        "map_error_m": round(sum(errs) / len(errs), 4) if errs else None,
        "bumps": sum(r["bumps"] for r in rooms),
        "docking_trips": sum(r["docking_trips"] for r in rooms),
        "false_objects": sum(r["false_objects"] for r in rooms),
        "survey_s_per_object": round(sum(r["survey_s"] for r in rooms) / n, 1),
        "drive_s_per_object": round(sum(r["drive_s"] for r in rooms) / n, 1),
        "wait_s_per_object": round(sum(r["wait_s"] for r in rooms) / n, 1),
    }


def table(variants: Mapping[str, Mapping[str, Any]], more: Mapping[str, Mapping[str, Any]]) -> str:
    """A Markdown table of the variants."""
    cols = [
        "worlds",
        "objects",
        "recall",
        "precision",
        "accuracy_with_cloud",
        "accuracy_mission_only",
        "mission_s_per_object",
        "views_per_object",
        "public_calls",
    ]
    xcols = ["map_error_m", "bumps", "docking_trips", "survey_s_per_object",
             "drive_s_per_object", "wait_s_per_object"]  # fmt: skip
    head = "| variant | " + " | ".join(c.replace("_", " ") for c in cols + xcols) + " |"
    lines = [head, "|" + "---|" * (len(cols) + len(xcols) + 1)]
    for name, v in variants.items():
        vals = [v[c] for c in cols] + [more.get(name, {}).get(c) for c in xcols]
        lines.append(f"| {name} | " + " | ".join("-" if x is None else str(x) for x in vals) + " |")
    return "\n".join(lines)
