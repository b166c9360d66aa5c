"""Does a knowledge-loop retrain stall the edge daemon's event loop? (issue 11 × issue 8)

    OMP_NUM_THREADS=1 .venv/bin/python bench/retrain_lag.py [--json] [--no-base-train]

The daemon runs `Retrainer.retrain_now` on a background thread while its event loop answers
public-cloud deadlines (t_tol + 50 ms). This bench teaches a knowledge base 8 public answers
(teddy / bunny encounters of `robocloud eval learning`'s test split, rendered if not cached),
then, with an asyncio loop probing its own lag (how late a 5 ms sleep wakes up), runs the same
fit + ONNX export + held-out check two ways:

- `thread`: `_fit_export_check` directly on an executor thread (how the daemon did it at first);
- `child`: `Retrainer.retrain_now`, which runs it in a spawned child process at nice +10
  (`retrain._in_child`; the arrays go through .npy files, not the pipe).

Prints a table, or with --json {"rows": [{"mode", "retrain_s", "max_lag_ms", "p99_lag_ms",
"probes"}], "lag_ratio_thread_over_child", "base_train", "loadavg"}.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import asyncio
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from edge_server.knowledge import retrain as rt_mod  # noqa: E402
from edge_server.knowledge.encounters import build  # noqa: E402
from edge_server.knowledge.eval_sim import UNFAMILIAR  # noqa: E402
from edge_server.knowledge.learner import KnowledgeBase, KnowledgeConfig  # noqa: E402
from edge_server.knowledge.retrain import RetrainConfig, Retrainer  # noqa: E402
from edge_server.recognition import Recognizer  # noqa: E402

DATA = ROOT / "out" / "recognition_data"
CACHE = ROOT / "out" / "learning" / "encounters_test.npz"


async def with_probe(work: Callable[[], Any]) -> tuple[float, list[float]]:
    """Run `work` on an executor thread while probing the loop's lag; (seconds, lags ms)."""
    loop = asyncio.get_running_loop()
    lags: list[float] = []
    running = True

    async def probe() -> None:
        while running:
            t = loop.time()
            await asyncio.sleep(0.005)
            lags.append((loop.time() - t - 0.005) * 1000.0)

    task = loop.create_task(probe())
    await asyncio.sleep(0.3)
    lags.clear()
    t0 = time.perf_counter()
    await loop.run_in_executor(None, work)
    seconds = time.perf_counter() - t0
    running = False
    await task
    return seconds, lags


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-base-train", action="store_true", help="fit on the matcher's views")
    args = ap.parse_args()
    model_dir = ROOT / "models" / "recognition"
    jobs = [(c, 20 + i, 7500 + 100 * k + i) for k, c in enumerate(UNFAMILIAR) for i in range(4)]
    encs = [e for e in build(jobs, CACHE, 1) if e.cls in UNFAMILIAR][:8]
    rec = Recognizer.from_model_dir(model_dir)
    base_train = None
    held_out = None
    if (DATA / "eval.npz").is_file():
        held_out = rt_mod.held_out_from_dataset(DATA / "eval.npz")
    if not args.no_base_train and (DATA / "train.npz").is_file():
        base_train = rt_mod.held_out_from_dataset(DATA / "train.npz", sets=True)
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        kb = KnowledgeBase.open(Path(tmp) / "kb.sqlite", KnowledgeConfig(synchronous="NORMAL"), rec)
        for i, e in enumerate(encs):
            kb.teach(e.cls, "google", 0.9, list(e.sets), "bench", f"q{i}", float(i))
        rt = Retrainer(kb, model_dir, Path(tmp) / "models", RetrainConfig(),
                       held_out=held_out, base_train=base_train)  # fmt: skip

        card = rec.card.raw.get("voter", {})
        accepted = len(kb.accepted())

        def in_thread() -> None:  # the same job, fitted in this process
            esf, std, cent, y, classes = rt._training_set()
            ho_esf, ho_names = rt.held_out
            job = rt_mod._FitJob(
                esf, std, cent, y, classes, rec.other_class, rec.card.esf_seed,
                rec.matcher.r if rec.matcher else 0.0, float(card.get("C", 10.0)),
                card.get("gamma", "scale"),
                str(Path(tmp) / "thread-model"), {}, ho_esf, ho_names,
            )  # fmt: skip
            job_dir = Path(tmp) / "thread-job"
            rt_mod._fit_export_check(job.save(job_dir))

        for mode, work in (("thread", in_thread), ("child", rt.retrain_now)):
            seconds, lags = asyncio.run(with_probe(work))
            rows.append({
                "mode": mode, "retrain_s": round(seconds, 2),
                "max_lag_ms": round(max(lags), 1),
                "p99_lag_ms": round(float(np.percentile(lags, 99)), 1), "probes": len(lags),
            })  # fmt: skip
        kb.close()
    out = {
        "rows": rows,
        "lag_ratio_thread_over_child": round(
            rows[0]["max_lag_ms"] / max(rows[1]["max_lag_ms"], 0.1), 1
        ),
        "base_train": base_train is not None,
        "accepted_exemplars": accepted,
        "loadavg": [round(x, 2) for x in os.getloadavg()],
    }  # fmt: skip
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{'mode':8s} {'retrain s':>10s} {'max lag ms':>11s} {'p99 lag ms':>11s} {'probes':>7s}")
    for r in rows:
        print(f"{r['mode']:8s} {r['retrain_s']:10.2f} {r['max_lag_ms']:11.1f} "
              f"{r['p99_lag_ms']:11.1f} {r['probes']:7d}")  # fmt: skip
    print(json.dumps({k: v for k, v in out.items() if k != "rows"}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
