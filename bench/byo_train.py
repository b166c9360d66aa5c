"""Adding one class of 5 meshes to the shipped model (issue 19): wall time and the old classes'
held-out accuracy.

    .venv/bin/python bench/byo_train.py [--repeats 5] [--views 80] [--workers 2] [--json]

Each repeat: 5 freshly generated dumbbell meshes (tests/edge_server/byo_support.py: OBJ, STL in
mm, PLY, OFF, GLB y-up; a new seed per repeat, so nothing is cached), `robocloud train --meshes
DIR --model-dir OUT` as its own process (render 5 × (views + 16 planar) views on `--workers`
processes, SVC refit on the shipped support vectors + the new views, 5 leave-one-mesh-out
refits, ONNX export, calibration, atomic swap) — `wall_s` from exec to exit. Then the same
command again (`cached_wall_s`: nothing rendered, the incremental path alone). The old classes'
accuracy is on the shipped model's 240 held-out-instance views (voter_check.npz), before (the
shipped voter) and after (the new model). The load average before each run is recorded: on the
shared machine other jobs' load is part of every wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def one(seed: int, views: int, workers: int, tmp: Path) -> dict[str, object]:
    from tests.edge_server.byo_support import write_dumbbells

    meshes = tmp / f"meshes{seed}"
    write_dumbbells(meshes / "dumbbell", 5, seed=seed)
    out = tmp / f"model{seed}"
    cache = tmp / f"cache{seed}"
    cmd = [sys.executable, "-m", "edge_server.cli", "train", "--meshes", str(meshes),
           "--model-dir", str(out), "--views", str(views), "--workers", str(workers),
           "--cache", str(cache)]  # fmt: skip
    row: dict[str, object] = {"seed": seed, "load_before": os.getloadavg()[0]}
    t = time.monotonic()
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    row["wall_s"] = round(time.monotonic() - t, 1)
    if p.returncode != 0:
        raise SystemExit(p.stderr[-3000:])
    t = time.monotonic()
    subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=True)
    row["cached_wall_s"] = round(time.monotonic() - t, 1)
    row["load_after"] = os.getloadavg()[0]
    hist = json.loads((out.with_name(out.name + ".versions") / "history.json").read_text())
    rep = hist[0]["report"]
    row["old_before"] = rep["old_classes_accuracy"]["before"]
    row["old_after"] = rep["old_classes_accuracy"]["after"]
    row["old_views"] = rep["old_classes_accuracy"]["views"]
    d = rep["per_class"]["dumbbell"]
    row["new_lomo_single"] = d["after"]
    row["new_lomo_four_view"] = d.get("four_view_right")
    row["new_lomo_four_view_doubtful"] = d.get("four_view_doubtful")
    row["descriptors_bytes"] = (out / "descriptors.npz").stat().st_size
    return row


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--views", type=int, default=80)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="byo_bench_"))
    try:
        rows = [one(100 + i, args.views, args.workers, tmp) for i in range(args.repeats)]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    doc = {"views": args.views, "workers": args.workers, "cpus": os.cpu_count(), "rows": rows}
    if args.json:
        print(json.dumps(doc, indent=1))
    else:
        for r in rows:
            print(r)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
