"""Scoring the demo's map against the world's ground truth (pure functions over plain data).

Truth positions are in the world frame; the robot's map is in its odometry frame, whose origin is
the robot's start pose. `world_to_odom` converts, then every true object is matched to the map
instance nearest to it (within `match_m`).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True)
class ObjectScore:
    true_label: str
    known: bool
    map_label: str
    source: str
    position_error_m: float | None
    views: int
    mission_label: str
    latency_ms: float | None


def world_to_odom(xy: Sequence[float], start: Sequence[float]) -> tuple[float, float]:
    """World-frame (x, y) -> the odometry frame of a robot that started at `start` (x, y, th)."""
    dx, dy = xy[0] - start[0], xy[1] - start[1]
    c, s = math.cos(start[2]), math.sin(start[2])
    return (c * dx + s * dy, -s * dx + c * dy)


def _nearest(
    xy: tuple[float, float], items: Sequence[Mapping[str, Any]], key: str, match_m: float
) -> tuple[Mapping[str, Any] | None, float | None]:
    best, best_d = None, None
    for it in items:
        p = it[key]
        d = math.hypot(p[0] - xy[0], p[1] - xy[1])
        if d <= match_m and (best_d is None or d < best_d):
            best, best_d = it, d
    return best, best_d


def score(
    truth: Mapping[str, Any],
    objects: Sequence[Mapping[str, Any]],
    results: Sequence[Mapping[str, Any]],
    match_m: float = 0.5,
    known_labels: Sequence[str] | None = None,
) -> tuple[list[ObjectScore], dict[str, float]]:
    """Per true object: the map's label, source, position error, views, and the mission-only
    label (majority of the mission cloud's own labels in the results near it). known_labels:
    the model's classes (an object counts as known when its label is one; default: the world's
    catalog kind)."""
    start = truth["start_pose"]
    rows = []
    for obj in truth["objects"]:
        xy = world_to_odom(obj["position_m"], start)
        inst, err = _nearest(xy, objects, "xyz", match_m)
        near = [
            r for r in results if math.hypot(r["xyz"][0] - xy[0], r["xyz"][1] - xy[1]) <= match_m
        ]
        mission = Counter(r["mission_label"] for r in near).most_common(1)
        lat = [r["latency_ms"] for r in near]
        rows.append(
            ObjectScore(
                true_label=obj["label"],
                known=(obj["label"] in known_labels)
                if known_labels is not None
                else obj.get("kind", "known") == "known",
                map_label=str(inst["label"]) if inst else "(not on map)",
                source=str(inst["source"]) if inst else "-",
                position_error_m=round(err, 3) if err is not None else None,
                views=int(inst["n_observations"]) if inst else 0,
                mission_label=mission[0][0] if mission else "(no result)",
                latency_ms=round(sum(lat) / len(lat), 1) if lat else None,
            )
        )
    n = max(len(rows), 1)
    summary = {
        "accuracy_with_cloud": sum(r.map_label == r.true_label for r in rows) / n,
        "accuracy_mission_only": sum(r.mission_label == r.true_label for r in rows) / n,
    }
    return rows, summary


def table(rows: Sequence[ObjectScore]) -> str:
    head = f"{'object':>6}  {'true label':<12} {'map label':<14} {'source':<8} {'err m':>6} " \
           f"{'views':>5} {'mission said':<14} {'latency ms':>10}"  # fmt: skip
    lines = [head, "-" * len(head)]
    for i, r in enumerate(rows, 1):
        err = f"{r.position_error_m:.3f}" if r.position_error_m is not None else "-"
        lat = f"{r.latency_ms:.0f}" if r.latency_ms is not None else "-"
        tag = "" if r.known else " *"
        lines.append(
            f"{i:>6}  {r.true_label + tag:<12} {r.map_label:<14} {r.source:<8} {err:>6} "
            f"{r.views:>5} {r.mission_label:<14} {lat:>10}"
        )
    lines.append("(* a class the mission cloud was not trained on)")
    return "\n".join(lines)


def summary_json(rows: Sequence[ObjectScore], summary: Mapping[str, float]) -> dict[str, Any]:
    return {
        "objects": [
            {
                k: v
                for k, v in asdict(r).items()
                if k in ("true_label", "map_label", "source", "position_error_m", "views")
            }
            | {"mission_label": r.mission_label, "latency_ms": r.latency_ms, "known": r.known}
            for r in rows
        ],
        **summary,
    }
