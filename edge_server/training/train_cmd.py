"""`robocloud train`: build the training views (if needed), fit the voter and the matcher, export.

    robocloud train [--data out/recognition_data] [--out models/recognition] [--rebuild]
                    [--ray ADDRESS]   # render the data set as Ray tasks on that cluster
    robocloud train --meshes DIR --model-dir OUT [--units mm|cm|m] [--replace] [--views N]
                    [--base models/recognition] [--knowledge EDGE.sqlite] [--cache DIR]
    robocloud train --rollback --model-dir OUT

With `--meshes` (docs/byo.md): one sub-folder per class of the user's meshes is added to a base
model incrementally (edge_server/training/byo.py) — only those meshes are rendered (cached by
content hash), the shipped classes come from the base's descriptor cache — and OUT, a symlink
into OUT.versions/, is swapped atomically if the old classes' held-out accuracy holds.

Hyper-parameters (SVC C, γ) and the matcher's rejection threshold R are chosen on a validation
split by instance (a third of each class's training instances), then both are refitted on all
training views. The held-out evaluation goes into the model card.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

GRID_C = (10.0, 100.0)
GRID_GAMMA_FACTOR = (1.0, 3.0)  # × scikit-learn's "scale" γ = 1 / (F · Var(X))
PRECISION_FOR_R = 0.9  # R: smallest S threshold whose accepted views are ≥ 90 % right


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=Path, default=Path("out/recognition_data"))
    p.add_argument("--out", type=Path, default=Path("models/recognition"))
    p.add_argument("--rebuild", action="store_true", help="re-render the data set")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument(
        "--ray",
        metavar="ADDRESS",
        default="",
        help="build the data set with Ray tasks on the cluster at ADDRESS (host:port of its head; "
        "this machine a node of it) instead of --workers local processes; same data for the "
        "same plan "
        "(needs the scale extra; docs/scale.md)",
    )
    p.add_argument("--views", type=int, default=80, help="training views per mesh")
    p.add_argument("--check-samples", type=int, default=240)
    p.add_argument("--meshes", type=Path, help="a folder of class folders of meshes (docs/byo.md)")
    p.add_argument("--model-dir", type=Path, help="--meshes/--rollback: the model link OUT")
    p.add_argument("--base", type=Path, default=None,
                   help="--meshes: the model to extend (default: OUT if it exists, else "
                   "models/recognition)")  # fmt: skip
    p.add_argument(
        "--units",
        choices=("mm", "cm", "m"),
        default=None,
        help="--meshes: the files' unit (default: per class.toml, else detected)",
    )
    p.add_argument(
        "--replace",
        action="store_true",
        help="--meshes: drop the base's classes (the background class stays)",
    )
    p.add_argument("--knowledge", type=Path, default=None,
                   help="--meshes: the edge's knowledge store; learned exemplars of a folder's "
                   "label are merged into the class")  # fmt: skip
    p.add_argument("--cache", type=Path, default=None, help="--meshes: the view cache")
    p.add_argument(
        "--tolerance",
        type=float,
        default=0.01,
        help="allowed drop of the old classes' held-out accuracy (0.01: one point)",
    )
    p.add_argument("--force", action="store_true", help="swap in even if the check fails")
    p.add_argument("--rollback", action="store_true",
                   help="point --model-dir at the previous version")  # fmt: skip
    p.add_argument(
        "--matcher-every",
        type=int,
        default=4,
        help="the matcher keeps every n-th training view of each mesh (4: 20 of 80; measured "
        "no loss on the held-out views, and the shipped file stays ~2 MB)",
    )


def _validation_split(d: dict[str, np.ndarray]) -> np.ndarray:
    """Boolean mask of validation views: every third training instance of each class."""
    val = np.zeros(d["label"].shape[0], dtype=bool)
    for c in np.unique(d["label"]):
        insts = np.unique(d["instance"][d["label"] == c])
        for i in insts[2::3]:
            val |= (d["label"] == c) & (d["instance"] == i)
    return val


def _choose(d: dict[str, np.ndarray], classes: tuple[str, ...]) -> dict[str, Any]:
    from edge_server.recognition.matcher import ViewMatcher
    from edge_server.recognition.onnx_voter import voter_features
    from edge_server.recognition.voter import train_svc
    from edge_server.training.export import fit_matcher

    val = _validation_split(d)
    x = voter_features(d["esf"])
    scale = 1.0 / (x.shape[1] * float(x[~val].var()))
    trials = []
    for c in GRID_C:
        for g in GRID_GAMMA_FACTOR:
            svc = train_svc(x[~val], d["label"][~val], c=c, gamma=g * scale)
            acc = float((svc.predict(x[val]) == d["label"][val]).mean())
            trials.append({"C": c, "gamma": g * scale, "val_accuracy": acc})
            log.info("SVC C=%g gamma=%.4g: validation accuracy %.3f", c, g * scale, acc)
    best = max(trials, key=lambda t: t["val_accuracy"])
    m: ViewMatcher = fit_matcher(d["sets"][~val], d["label"][~val], classes, r=0.0)
    res = [m.match(s) for s in d["sets"][val]]
    s = np.array([r.psi for r in res])
    right = np.array([r.winner for r in res]) == d["label"][val]
    r_thr = 0.0
    for t in np.sort(s):
        accepted = s > t
        if accepted.any() and right[accepted].mean() >= PRECISION_FOR_R:
            r_thr = float(t)
            break
    return {
        "svc_trials": trials,
        "C": best["C"],
        "gamma": best["gamma"],
        "matcher_val_accuracy": float(right.mean()),
        "R": r_thr,
        "R_rule": f"smallest S with >= {PRECISION_FOR_R:.0%} of accepted validation views right",
        "validation_views": int(val.sum()),
    }


ROOT = Path(__file__).resolve().parents[2]


def default_base(out: Path, base: Path | None) -> Path:
    if base is not None:
        return base
    return out if out.is_symlink() else ROOT / "models" / "recognition"


def run_meshes(args: argparse.Namespace) -> int:
    """`--meshes` / `--rollback`: one line per problem on stderr, exit 2; a rejected candidate
    exits 1."""

    from edge_server.errors import EdgeError, TrainingError
    from edge_server.training import byo, install
    from edge_server.training.view_cache import DEFAULT_CACHE

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.model_dir is None:
        print("robocloud train: --meshes and --rollback need --model-dir OUT", file=sys.stderr)
        return 2
    out: Path = args.model_dir
    try:
        if args.rollback:
            print(f"{out} -> {install.rollback(out)}")
            return 0
        base = default_base(out, args.base)
        t0 = time.time()
        sources = byo.sources_from_meshes(
            args.meshes, args.cache or DEFAULT_CACHE, args.units, args.views, args.workers
        )
        if args.knowledge is not None:
            sources += byo.sources_from_knowledge(
                args.knowledge, {s.label for s in sources}, base.resolve()
            )
        report = byo.run(base.resolve(), out, sources, args.replace, args.tolerance,
                         args.force, "robocloud train " + " ".join(sys.argv[2:]))  # fmt: skip
    except TrainingError as exc:
        for line in str(exc).splitlines():
            print(f"robocloud train: {line}", file=sys.stderr)
        return 1 if "rejected" in str(exc) else 2
    except EdgeError as exc:
        print(f"robocloud train: {exc}", file=sys.stderr)
        return 2
    old = report["old_classes_accuracy"]
    print(f"{out} -> {report['path']} ({time.time() - t0:.0f} s): classes {report['classes']}")
    print(f"old classes held-out accuracy {old['before']:.3f} -> {old['after']:.3f} "
          f"({old['views']} views)")  # fmt: skip
    for c, d in sorted(report["per_class"].items()):
        if d.get("method", "").startswith("leave") or d.get("after") is None:
            acc = "-" if d.get("after") is None else f"{d['after']:.3f}"
            print(f"  {c}: held-out {acc} ({d['method']})")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.meshes is not None or args.rollback:
        if args.ray:  # never ignored silently
            print("robocloud train: --ray builds the full data set; --meshes/--rollback run "
                  "locally", file=sys.stderr)  # fmt: skip
            return 2
        return run_meshes(args)
    from edge_server.recognition.onnx_voter import voter_features
    from edge_server.training import dataset
    from edge_server.training.evaluate import evaluate
    from edge_server.training.export import fit_matcher, fit_voter, write_model_dir

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    t0 = time.time()
    if args.rebuild or not (args.data / "manifest.json").is_file():
        dataset.build(
            args.data, workers=args.workers, views_per_mesh=args.views, ray_address=args.ray or None
        )
    elif args.ray:
        log.info(
            "--ray: the data set in %s exists, not rebuilt (--rebuild to rebuild it)", args.data
        )
    manifest = json.loads((args.data / "manifest.json").read_text())
    d = dataset.load(args.data / "train.npz")
    classes = tuple(str(c) for c in d["classes"])
    choice = _choose(d, classes)
    log.info("chosen: C=%g gamma=%.4g R=%.3f", choice["C"], choice["gamma"], choice["R"])
    svc = fit_voter(d["esf"], d["label"], c=choice["C"], gamma=choice["gamma"])
    keep = d["view"] % args.matcher_every == 0
    matcher = fit_matcher(d["sets"][keep], d["label"][keep], classes, r=choice["R"])
    choice["matcher_views"] = int(keep.sum())
    ev = dataset.load(args.data / "eval.npz")
    rng = np.random.default_rng(0)
    pick = np.sort(
        rng.choice(ev["esf"].shape[0], min(args.check_samples, ev["esf"].shape[0]), replace=False)
    )
    info = {
        "data": {
            "manifest": str(args.data / "manifest.json"),
            "segmentation": manifest["segmentation"],
            "split": {
                k: {kk: v[kk] for kk in ("meshes", "views", "segmentation_misses", "instances")}
                for k, v in manifest["split"].items()
            },
            "views": manifest["views"],
            "versions": manifest["versions"],
        },
        "selection": choice,
        "command": "robocloud train --data out/recognition_data --out models/recognition",
    }
    write_model_dir(
        args.out, svc, matcher, classes, dataset.OTHER, dataset.ESF_SEED,
        (voter_features(ev["esf"][pick]), ev["label"][pick]), info,
    )  # fmt: skip
    result = evaluate(args.out, args.data)
    card_path = args.out / "model_card.json"
    card = json.loads(card_path.read_text())
    card["accuracy"] = {
        "held_out_instances": result["held_out_instances"],
        "four_orthogonal": {
            k: (r["four_orthogonal_accuracy"] if r else None)
            for k, r in result["recognisers"].items()
        },
        "single_view_mean": {
            k: (r["single_view_mean"] if r else None) for k, r in result["recognisers"].items()
        },
        "note": "held-out instances of the known classes; robocloud eval views --json for all",
    }
    card["train_seconds"] = round(time.time() - t0, 1)
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    log.info("wrote %s: four orthogonal views %s", args.out, card["accuracy"]["four_orthogonal"])
    return 0
