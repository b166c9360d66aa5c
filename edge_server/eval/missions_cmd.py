"""`robocloud eval missions`: the demo's processes on N generated rooms, per mission variant.

    robocloud eval missions --worlds N --seed S --variants baseline,tour,tour+active \\
        [--time-scale X] [--results FILE] [--out DIR] [--json] [--table MD] [--plot PNG]

Room i is `firmware_bridge.sim.generate` seed S + i (no survey spots: the agent explores). Every
(variant, room) runs `python -m edge_server.demo --generate SEED --variant V` in its own process
group of processes (hub, logger, cloud simulator, emulated robot, edge, agent) into
OUT/V/SEED, is scored (`edge_server.eval.missions.score_room`) and appended as one JSON line to
`--results` (default OUT/rooms.jsonl); a (variant, seed) already there is not run again, so an
interrupted evaluation resumes where it stopped. Progress goes to stderr; `--json` prints
`{"variants": {name: {worlds, objects, recall, precision, accuracy_with_cloud,
accuracy_mission_only, mission_s_per_object, views_per_object, public_calls}}, "rooms": [...]}`
on stdout. A room whose serial link was lost (`serial_link_losses` > 0: another process on the
shared machine opened the emulator's pty) is reported as such; `--rerun-disturbed` runs it
again (the latest line of a room wins). `--table` writes a Markdown table (with map error,
bumps, docking trips and the time split), `--plot` a figure.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from edge_server.eval.missions import aggregate, extras, score_room, table

ROOT = Path(__file__).resolve().parents[2]
VARIANTS = ("baseline", "tour", "tour+active")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--worlds", type=int, default=20, help="generated rooms (seeds S..S+N-1)")
    p.add_argument("--seed", type=int, default=0, help="first room seed")
    p.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated")
    p.add_argument("--time-scale", type=float, default=4.0, help="emulated s per wall s")
    p.add_argument("--out", type=Path, default=Path("out/missions"))
    p.add_argument(
        "--results", type=Path, default=None, help="JSON lines (default OUT/rooms.jsonl)"
    )
    p.add_argument("--timeout-s", type=float, default=1500.0, help="wall s per room")
    p.add_argument("--explore-budget-s", type=float, default=900.0, help="robot s per room")
    p.add_argument("--json", action="store_true", help="print the summary JSON on stdout")
    p.add_argument(
        "--rerun-disturbed",
        action="store_true",
        help="run again the rooms whose serial link was lost (another process on the pty)",
    )
    p.add_argument("--table", type=Path, default=None, help="write a Markdown table here")
    p.add_argument("--plot", type=Path, default=None, help="write a PNG figure here")


def load_results(path: Path) -> list[dict[str, Any]]:
    """The rooms already evaluated (a torn last line from a kill is ignored)."""
    out = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return out


def serial_losses(agent_log: Path) -> int:
    """Times the agent's driver lost its serial link in a room. On the emulator nothing should
    lose it; on a shared machine another session's driver reconnecting to a stale pty symlink
    opens the recycled /dev/pts/N and steals or injects bytes (docs/missions.md)."""
    if not agent_log.exists():
        return 0
    text = agent_log.read_text(errors="replace")
    return sum("link to" in line and " lost" in line for line in text.splitlines())


def score_dir(out: Path, variant: str, seed: int, time_scale: float) -> dict[str, Any]:
    """One room's row from its output directory (truth.json, summary.json, agent.log)."""
    try:
        truth = json.loads((out / "truth.json").read_text())
        summary = json.loads((out / "summary.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        return {"variant": variant, "seed": seed, "error": f"no demo output: {exc}"}
    room = score_room(truth, summary)
    return {"variant": variant, "seed": seed, "world": summary.get("world"),
            "time_scale": time_scale, "serial_link_losses": serial_losses(out / "agent.log"),
            **room}  # fmt: skip


def run_room(args: argparse.Namespace, variant: str, seed: int) -> dict[str, Any]:
    out = (args.out / variant / str(seed)).resolve()
    cmd = [sys.executable, "-m", "edge_server.demo", "--out", str(out), "--generate", str(seed),
           "--variant", variant, "--time-scale", str(args.time_scale),
           "--timeout-s", str(args.timeout_s),
           "--explore-budget-s", str(args.explore_budget_s)]  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    with open(out / "demo.txt", "w") as log:
        code = subprocess.call(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    row = score_dir(out, variant, seed, args.time_scale)
    return row | {"wall_s": round(time.monotonic() - t0, 1), "demo_exit": code}


def run(args: argparse.Namespace) -> int:
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in variants if v not in VARIANTS]
    if bad or args.worlds < 1:
        print(f"eval missions: unknown variants {bad} or --worlds < 1", file=sys.stderr)
        return 2
    results = args.results or args.out / "rooms.jsonl"
    results.parent.mkdir(parents=True, exist_ok=True)
    done = {(r["variant"], r["seed"]): r for r in load_results(results) if "error" not in r}
    if args.rerun_disturbed:
        done = {k: r for k, r in done.items() if not r.get("serial_link_losses")}
    seeds = list(range(args.seed, args.seed + args.worlds))
    todo = [(v, s) for s in seeds for v in variants if (v, s) not in done]
    print(f"eval missions: {len(done)} room runs already in {results}, {len(todo)} to run "
          f"(x{args.time_scale})", file=sys.stderr, flush=True)  # fmt: skip
    for k, (v, s) in enumerate(todo, 1):
        row = run_room(args, v, s)
        with open(results, "a") as f:
            f.write(json.dumps(row) + "\n")
        if "error" in row:
            print(f"  [{k}/{len(todo)}] {v} room {s}: {row['error']}", file=sys.stderr, flush=True)
            continue
        done[(v, s)] = row
        print(f"  [{k}/{len(todo)}] {v:<12} room {s:>3}: {row['found']}/{row['objects']} found, "
              f"{row['correct_with_cloud']} right, {row['views']} views, "
              f"{row['mission_s']:.0f} s mission, {row['bumps']} bumps "
              f"({row['wall_s']:.0f} s wall)",
              file=sys.stderr, flush=True)  # fmt: skip
    rooms = [done[(v, s)] for v in variants for s in seeds if (v, s) in done]
    summary = {v: aggregate([r for r in rooms if r["variant"] == v]) for v in variants}
    more = {v: extras([r for r in rooms if r["variant"] == v]) for v in variants}
    doc = {"variants": summary, "rooms": rooms}
    print(table(summary, more), file=sys.stderr)
    if args.table is not None:
        args.table.write_text(table(summary, more) + "\n")
    if args.plot is not None:
        plot(summary, more, args.plot)
    if args.json:
        print(json.dumps(doc, indent=1))
    return 0


def plot(summary: dict[str, Any], more: dict[str, Any], path: Path) -> None:
    """Mission time per object (split) and recall / accuracy per variant (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(summary)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    bottom = [0.0] * len(names)
    for part in ("survey_s_per_object", "drive_s_per_object", "wait_s_per_object"):
        vals = [more[n][part] for n in names]
        a.bar(names, vals, bottom=bottom, label=part.split("_")[0])
        bottom = [x + y for x, y in zip(bottom, vals, strict=True)]
    rest = [
        max(summary[n]["mission_s_per_object"] - b, 0.0) for n, b in zip(names, bottom, strict=True)
    ]
    a.bar(names, rest, bottom=bottom, label="other (capture, segment, encode)", color="0.7")
    a.set_ylabel("robot seconds per object")
    a.legend(fontsize=8)
    a.set_title("mission time per object")
    w = 0.25
    for k, key in enumerate(("recall", "accuracy_with_cloud", "accuracy_mission_only")):
        b.bar([i + (k - 1) * w for i in range(len(names))],
              [summary[n][key] for n in names], w, label=key)  # fmt: skip
    b.set_xticks(range(len(names)), names)
    b.set_ylim(0, 1)
    b.legend(fontsize=8)
    b.set_title(f"{summary[names[0]]['worlds']} generated rooms")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
