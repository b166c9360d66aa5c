"""Figure 4 of the RoboCloud paper on the project's 3D path (CORE-CloudSight analogue), measured.

    OMP_NUM_THREADS=1 .venv/bin/python bench/phase_transition_3d.py --model-dir models/recognition \
        [--data out/recognition_data | --openset-cache /work/cache/openset] [--psi openset|votes] \
        [--views-per-set 1] [--json] [--plot docs/cloud_figure4_3d.png]

Mission cloud: the shipped 3D recogniser (`edge_server.recognition.Recognizer`: ESF + the
one-vs-one SVM voter in ONNX, the other/background class) with the daemon's local confidence
`--psi` — "openset" (the default: the model card's open-set confidence and Ψthr,
`edge_server.recognition.openset`) or "votes" (Ψ = votes(winner)/(K−1), Ψthr 1, plus the
view-agreement rule) — fed the held-out views of `robocloud train`'s data set (`eval.npz`:
held-out instances, 16 planar views each, rendered, segmented by the agent's code, ESF), or,
when that data set is not there, the same 33 held-out instances' views from the open-set
evaluation's cache (`robocloud eval openset`, group `held_out`: the same viewpoints, rendered
with a later agent). A 16-view ring holds 4 orthogonal
viewpoint sets (starting at 0°, 22.5°, 45°, 67.5°); each set is one observation, with its own
public-cloud crop. Per set the daemon's rule: `Confidence.fuse` (the most confident view's
label; open-set: the p-values of the agreeing views; votes: the fused Ψ, then
`view_agreement_psi`), then the gate (`decide`, the card's Ψthr for --psi). Unfamiliar objects
(teddy, bunny — never in the mission's training) are rendered here through the same
`edge_server.training.dataset.run_job`: instances 6, 7, ... (--unfamiliar-instances per class;
0-5 trained the public simulator's recogniser; from 8 on they are seeded variants — size and
±10 % stretch — of the same two meshes). Public cloud: the simulator (own process, Google API,
latency scale --scale), asked with a crop of the same instance rendered by the simulated camera
(random viewpoint and appearance).

Reports accuracy and mean latency versus the number of unfamiliar objects for mission only,
public only and RoboCloud (the daemon's gate, t_tol = --t-tol), the ablation over the three
doubt signals — (a) vote Ψ < Ψthr, (b) view agreement, (c) the background class — alone and
combined, and the Theorem 4/5 rates of the full gate at each point. The daemon's knowledge loop
(learned answers) is not part of this figure.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path
from typing import Any

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.append(str(ROOT / "bench"))  # after the packages: bench/agent.py must not shadow agent/

from deadline import simulator  # noqa: E402
from phase_transition import Obj, evaluate, public_pass  # noqa: E402

from edge_server.cloud.gate import LocalAnswer  # noqa: E402
from edge_server.cloud.simulator.recogniser import crop_features  # noqa: E402
from edge_server.cloud.simulator.train import render_crops, split_instances  # noqa: E402
from edge_server.daemon.config import WorkConfig  # noqa: E402
from edge_server.daemon.service import view_agreement_psi  # noqa: E402
from edge_server.eval.openset_data import DEFAULT_CACHE  # noqa: E402

VIEWS_PER_SET = 4  # --views-per-set: 4 orthogonal views fused, or 1 (single views, like CORE)

UNFAMILIAR = ("teddy", "bunny")

#: the doubt signals of the ablation: a = vote Ψ, b = view agreement, c = background class
SIGNALS = ("a", "b", "c")
VARIANTS = ["".join(c) for n in (1, 2, 3) for c in combinations(SIGNALS, n)]


PSI = "openset"  # --psi


@dataclass(frozen=True)
class Observation:
    """One fused viewpoint set: truth, instance, the fused label and Ψ, every view's label."""

    truth: str
    instance: int
    label: str
    psi: float
    view_labels: tuple[str, ...]


def unfamiliar_views(per_class: int, seed: int) -> dict[str, np.ndarray]:
    """Held-out-style views (16 planar, ESF) of `per_class` instances of each unfamiliar class,
    from the first instance the public simulator did not train on."""
    from edge_server.training.dataset import Job, run_job
    from firmware_bridge.sim.meshes import get_class

    raws, labels, insts, views, npts = [], [], [], [], []
    for name in UNFAMILIAR:
        _, test = split_instances(name, get_class(name).instances)
        for inst in range(test[0], test[0] + per_class):
            r = run_job(Job(name, inst, "held_out", "catalog", 16, seed + inst))
            raws.append(r["raw"])
            labels += [name] * len(r["view"])
            insts += [inst] * len(r["view"])
            views.append(r["view"])
            npts.append(r["n_points"])
    raw = np.concatenate(raws).astype(np.float64)
    full = raw.sum(axis=1)
    return {
        "esf": (full / full.sum(axis=1, keepdims=True)).astype(np.float32),
        "sets": (raw / raw.sum(axis=2, keepdims=True)).astype(np.float32),
        "label": np.array(labels),
        "instance": np.array(insts),
        "view": np.concatenate(views),
        "n_points": np.concatenate(npts),
    }


def observations(
    rec: Any,
    conf: Any,
    esf: np.ndarray,
    sets: np.ndarray,
    names: np.ndarray,
    insts: np.ndarray,
    views: np.ndarray,
    npts: np.ndarray,
) -> tuple[list[Observation], float]:
    """Fused observations per viewpoint set, and the mission latency in ms per object (voter,
    the open-set inputs, fusion and the confidence; ESF is precomputed in the data set)."""
    from edge_server.recognition.fusion import ViewAnswer, fuse
    from edge_server.recognition.onnx_voter import voter_features

    out = []
    t0 = time.perf_counter()
    votes = rec.voter.vote(voter_features(esf))
    k_other = rec.classes.index(rec.other_class)
    groups: dict[tuple[str, int, int], list[Any]] = {}
    for n in range(esf.shape[0]):
        v = int(views[n])
        w = int(votes.winner[n])
        extra: dict[str, float] = {}
        if PSI == "openset" and rec.matcher is not None:
            dist = rec.matcher.class_distances(sets[n])
            extra["novelty"] = float(dist[w])
            if rec.negatives is not None:
                extra["ref_distance"] = min(
                    float(dist[k_other]), rec.negatives.min_distance(sets[n])
                )
        a = ViewAnswer(
            label=rec.classes[w],
            psi=float(votes.psi[n]),
            votes=tuple(int(x) for x in votes.votes[n]),
            margin=float(votes.margin[n]),
            n_points=int(npts[n]),
            view=v,
            decision_margin=float(votes.min_decision[n]) if votes.min_decision is not None else 0.0,
            **extra,
        )
        # 4 views: view v belongs to the orthogonal set starting at v mod 4; 1 view: its own
        group = v % 4 if VIEWS_PER_SET == 4 else v
        groups.setdefault((str(names[n]), int(insts[n]), group), []).append(a)
    for (name, inst, _start), answers in sorted(groups.items()):
        # open-set: the daemon's confidence; votes: the plain fused Ψ (the ablation adds the
        # agreement rule as its own signal b)
        f = conf.fuse(answers) if PSI == "openset" else fuse(answers)
        labels = tuple(a.label for a in answers)
        out.append(Observation(name, inst, f.label, f.psi, labels))
    ms = (time.perf_counter() - t0) * 1000.0 / max(1, len(out))
    return out, ms


def local_answer(
    o: Observation, signals: str, min_agreement: float, other_class: str
) -> LocalAnswer:
    """What the gate sees with only `signals` of the daemon's doubt signals switched on:
    a = the fused confidence (votes Ψ, or the open-set confidence, which has the agreement
    share built in), b = the view-agreement rule (the daemon's `view_agreement_psi`), c = the
    background flag. "abc" is exactly the daemon's local answer."""
    psi = o.psi if "a" in signals else 1.0
    if "b" in signals:
        psi = view_agreement_psi(o.label, psi, list(o.view_labels), min_agreement)
    return LocalAnswer(o.label, psi, "c" in signals and o.label == other_class)


async def bench(args: argparse.Namespace) -> dict[str, Any]:
    from edge_server.recognition import Recognizer
    from edge_server.recognition.openset import Confidence
    from edge_server.training.dataset import load

    rec = Recognizer.from_model_dir(args.model_dir, with_matcher=PSI == "openset")
    mv = args.min_view_agreement
    conf = Confidence.from_model_dir(args.model_dir, PSI, mv)
    if args.psi_thr is None:
        args.psi_thr = conf.threshold
    if (args.data / "eval.npz").is_file():
        d = load(args.data / "eval.npz")
        cls = [str(c) for c in d["classes"]]
        if tuple(cls) != tuple(rec.classes):
            raise SystemExit(f"data classes {cls} differ from the model's {list(rec.classes)}")
        names = np.array([cls[int(i)] for i in d["label"]])
        held_source = str(args.data / "eval.npz")
    else:
        d = openset_held_out(args.openset_cache)
        names = d["label"]
        held_source = f"{args.openset_cache} (robocloud eval openset, group held_out)"
    keep = names != rec.other_class  # ground truth of a test object is a real class
    known, l_m = observations(
        rec,
        conf,
        d["esf"][keep],
        d["sets"][keep],
        names[keep],
        d["instance"][keep],
        d["view"][keep],
        d["n_points"][keep],
    )
    t0 = time.perf_counter()
    u = unfamiliar_views(args.unfamiliar_instances, args.seed)
    render_s = time.perf_counter() - t0
    unf, _ = observations(
        rec, conf, u["esf"], u["sets"], u["label"], u["instance"], u["view"], u["n_points"]
    )
    items = known + unf
    objs: list[Obj] = []
    for i, o in enumerate(items):
        crop = next(iter(render_crops(o.truth, [o.instance], 1, args.seed + i)))
        ok, jpg = cv2.imencode(".jpg", crop, [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert ok
        objs.append(Obj(o.truth, o.truth in UNFAMILIAR, jpg.tobytes(), crop_features(crop)))
    local = {v: [local_answer(o, v, mv, rec.other_class) for o in items] for v in VARIANTS}
    none = [LocalAnswer(o.label, 1.0, False) for o in items]  # nothing doubtful: mission only
    out: dict[str, Any] = {
        "views_per_set": VIEWS_PER_SET,
        "n_known": len(known),
        "n_unfamiliar": len(unf),
        "unfamiliar_instances_per_class": args.unfamiliar_instances,
        "known_instances": len({(o.truth, o.instance) for o in known}),
        "l_m_ms": l_m,
        "unfamiliar_render_s": round(render_s, 1),
        "psi": PSI,
        "psi_thr": args.psi_thr,
        "held_out_views": held_source,
        "min_view_agreement": mv,
        "t_tol_ms": args.t_tol,
        "model": str(args.model_dir),
        "psi_below_1_views": _psi_below_1(rec, d["esf"][keep]),
    }
    async with simulator("--scale", str(args.scale), "--seed", "5") as url:
        pub = await public_pass(url, objs, args.t_tol, "google", args.scale)
    t_est = 0.0  # t_tol is far above the simulator's p90 here (see phase_transition.py)
    idx_known = [i for i, o in enumerate(objs) if not o.unfamiliar]
    idx_unf = [i for i, o in enumerate(objs) if o.unfamiliar]
    rng = np.random.default_rng(2)
    rng.shuffle(idx_unf)
    rows = []
    for k in sorted({int(x) for x in np.linspace(0, len(idx_unf), 7)}):
        ids = idx_known + idx_unf[:k]

        def sub(xs: list[Any], ids: list[int] = ids) -> list[Any]:
            return [xs[i] for i in ids]

        def run(answers: list[LocalAnswer], ids: list[int] = ids) -> dict[str, float]:
            return evaluate(
                [objs[i] for i in ids],
                [answers[i] for i in ids],
                [pub[i] for i in ids],
                args.psi_thr,
                args.t_tol,
                t_est,
                l_m,
            )

        full = run(local["abc"])
        base = run(none)
        pub_ok = float(
            np.mean(
                [
                    s == "public" and lab == objs[i].truth
                    for i, (s, lab, _) in zip(ids, sub(pub), strict=True)
                ]
            )
        )
        row: dict[str, Any] = {
            "unfamiliar": k,
            "n": len(ids),
            "acc_mission": base["H"],
            "acc_public": pub_ok,
            "acc_robocloud": full["H"],
        }
        for v in VARIANTS:
            r = run(local[v])
            row[f"acc_{v}"] = r["H"]
            row[f"sent_{v}"] = r["sent"]
        row.update(
            {
                "sent": full["sent"],
                "rho": full["rho"],
                "varrho": full["varrho"],
                "P_sent": full["P_sent"],
                "H_pred": full["H_pred"],
                "P_star": full["P_star"],
                "thm4_agrees": full["thm4_pred_H_ge_M"] == full["thm4_meas_H_ge_M"],
                "lat_mission_ms": l_m,
                "lat_public_ms": full["l_p_ms"],
                "lat_robocloud_ms": full["mean_latency_ms"],
                "l_correct_meas_ms": full["l_correct_meas_ms"],
                "l_correct_pred_ms": full["l_correct_pred_ms"],
            }
        )
        rows.append(row)
    out["figure4_3d"] = rows
    out["note"] = (
        f"mission = shipped 3D recogniser (ESF + SVM voter, {VIEWS_PER_SET} view(s) per set, "
        f"fused, confidence psi = {PSI}); l_m covers the voter, the open-set inputs, fusion "
        "and the confidence (ESF is precomputed); ablation by the gate's doubt signals: a = "
        "fused confidence < Ψthr, b = fewer than min_view_agreement of the views name the "
        "fused label, c = background class; abc = the daemon; 2 shared cores"
    )
    return out


def openset_held_out(cache: Path) -> dict[str, np.ndarray]:
    """The 33 held-out known instances' views from the open-set evaluation's cache."""
    from edge_server.eval.openset_data import load_cache, plan

    meshes = load_cache(cache, [j for j in plan() if j.group == "held_out"])
    meshes = [m for m in meshes if m.esf.shape[0]]
    return {
        "esf": np.concatenate([m.esf for m in meshes]),
        "sets": np.concatenate([m.sets for m in meshes]),
        "label": np.concatenate([[m.job.cls] * m.esf.shape[0] for m in meshes]),
        "instance": np.concatenate([[m.job.instance] * m.esf.shape[0] for m in meshes]),
        "view": np.concatenate([m.view for m in meshes]),
        "n_points": np.concatenate([m.n_points for m in meshes]),
    }


def _psi_below_1(rec: Any, esf: np.ndarray) -> float:
    """Share of single known-class views whose vote Ψ is below 1."""
    from edge_server.recognition.onnx_voter import voter_features

    return float(np.mean(rec.voter.vote(voter_features(esf)).psi < 1.0))


def plot(out: dict[str, Any], path: Path) -> None:
    """Accuracy and latency vs unfamiliar objects, and the ablation's accuracy curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = out["figure4_3d"]
    k = [r["unfamiliar"] for r in rows]
    f, (a, b, c) = plt.subplots(1, 3, figsize=(15, 4))
    series = (("mission", "mission only"), ("public", "public cloud only"))
    for key, lab in (*series, ("robocloud", "RoboCloud")):
        a.plot(k, [r[f"acc_{key}"] for r in rows], marker="o", label=lab)
        b.plot(k, [r[f"lat_{key}_ms"] for r in rows], marker="o", label=lab)
    names = {"a": "vote Ψ", "b": "view agreement", "c": "background class"}
    c.plot(k, [r["acc_mission"] for r in rows], "k-", lw=6, alpha=0.3, label="none (mission only)")
    # thick to thin, so that variants with identical curves stay visible under each other
    for v, lw, style in (("a", 3.5, "o-"), ("ab", 2, "s--"), ("c", 3.5, "^-"), ("abc", 2, "v--")):
        lab = " + ".join(names[s] for s in v)
        c.plot(k, [r[f"acc_{v}"] for r in rows], style, lw=lw, ms=4, label=lab)
    for ax, ylab in ((a, "accuracy"), (b, "mean latency (ms, simulator scaled)"), (c, "accuracy")):
        ax.set_xlabel("unfamiliar objects in the test set")
        ax.set_ylabel(ylab)
        ax.legend(fontsize=7)
    a.set_title(f"{out['views_per_set']} view(s) per object")
    c.set_title("ablation: doubt signals of the gate")
    f.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    f.savefig(path, dpi=90)


def table(out: dict[str, Any]) -> str:
    """The Figure 4 table and the ablation table of a run, as Markdown."""
    rows = out["figure4_3d"]
    lines = [
        "| unfamiliar | n | mission only | public only | RoboCloud | sent | "
        "latency mission / public / RoboCloud (ms) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['unfamiliar']} | {r['n']} | {r['acc_mission']:.3f} | {r['acc_public']:.3f} | "
            f"{r['acc_robocloud']:.3f} | {r['sent']:.3f} | {r['lat_mission_ms']:.1f} / "
            f"{r['lat_public_ms']:.0f} / {r['lat_robocloud_ms']:.0f} |"
        )
    lines += ["", "| unfamiliar | none | " + " | ".join(VARIANTS) + " |"]
    lines.append("|---" * (len(VARIANTS) + 2) + "|")
    for r in rows:
        cells = [f"{r[f'acc_{v}']:.3f} ({r[f'sent_{v}']:.2f})" for v in VARIANTS]
        lines.append(f"| {r['unfamiliar']} | {r['acc_mission']:.3f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--model-dir", type=Path, default=Path("models/recognition"))
    ap.add_argument("--data", type=Path, default=Path("out/recognition_data"))
    ap.add_argument("--scale", type=float, default=0.05)
    ap.add_argument("--t-tol", type=float, default=4000.0)
    ap.add_argument("--psi", choices=("openset", "votes"), default="openset")
    ap.add_argument(
        "--psi-thr", type=float, default=None, help="default: the model card's for --psi"
    )
    ap.add_argument("--openset-cache", type=Path, default=DEFAULT_CACHE,
                    help="held-out views when --data has no eval.npz")  # fmt: skip
    ap.add_argument(
        "--min-view-agreement", type=float, default=WorkConfig().min_view_agreement,
        help="the daemon's work.min_view_agreement (0 = off)",
    )  # fmt: skip
    ap.add_argument("--unfamiliar-instances", type=int, default=16, help="per unfamiliar class")
    ap.add_argument("--seed", type=int, default=60)
    ap.add_argument("--plot", type=Path, default=None)
    ap.add_argument("--views-per-set", type=int, choices=[1, 4], default=4)
    ap.add_argument("--from-json", type=Path, default=None, help="print the tables of a saved run")
    args = ap.parse_args()
    global VIEWS_PER_SET, PSI
    VIEWS_PER_SET = args.views_per_set
    PSI = args.psi
    out = json.loads(args.from_json.read_text()) if args.from_json else asyncio.run(bench(args))
    if args.plot:
        plot(out, args.plot)
    if args.json:
        print(json.dumps(out))
        return 0
    print({k: v for k, v in out.items() if k != "figure4_3d"})
    print(table(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
