"""`robocloud eval learning`: does the knowledge loop keep what the public cloud teaches?

    robocloud eval learning [--json] [--docs docs] [--split test|tune] [--runs 5]
        [--instances 20] [--poison 0.3]

Objects: `--instances` instances of each class the mission model was not trained on (teddy,
bunny) and `--known-instances` held-out instances of each known class, rendered once
(encounters.py, cached under out/). A run shuffles them into one encounter sequence and passes
each object through the edge server's decision path, in process:

  mission voter on every view (ESF already computed) → fusion → doubtful (Ψ < Ψthr or other)?
    confident: the mission label stands;
    doubtful, loop on: `KnowledgeBase.lookup` → a learned label (source "learned"), or
    ask the public cloud: the simulator's own recogniser (models/cloud_sim_recogniser.onnx) on
      the winning view's crop, its public name mapped by the synonym table, its latency drawn
      from the simulator's CloudSight-like latency model (paper: 12.26 s mean); then, loop on,
      `KnowledgeBase.teach` (guards decide). Poisoning: with probability `--poison` the answer
      is replaced by a wrong public name (uniform over the others) with the same score.

Latency of a local answer = the measured ESF time of the object's views + measured voter and
lookup time (one core); of a public one, that plus the drawn public latency. Every run of the
same seed sees the same objects, orders and cloud draws with the loop on and off.
Prints {"encounters": [{"index", "cloud_calls", "mean_latency_ms", "accuracy"}, …] (loop on;
means over runs), "encounters_off", "local_after_first", "known_class_accuracy_before",
"known_class_accuracy_after", "wrong_learned_rate", …}.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from edge_server.knowledge.encounters import build
from edge_server.knowledge.eval_sim import UNFAMILIAR, Mission, Step, run_sequence
from edge_server.knowledge.guards import GuardConfig

AUDIT_EVERY = 5


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model-dir", type=Path, default=Path("models/recognition"))
    p.add_argument(
        "--split",
        choices=("test", "tune"),
        default="test",
        help="test: unfamiliar instances 20-39 and fresh renders of the known ones (reported); "
        "tune: instances 0-19, on which the lookup thresholds were chosen",
    )
    p.add_argument(
        "--cache", type=Path, default=None, help="default out/learning/encounters_<split>.npz"
    )
    p.add_argument("--instances", type=int, default=20, help="per unfamiliar class")
    p.add_argument("--known-instances", type=int, default=2, help="per known class (held out)")
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--poison", type=float, default=0.3, help="share of wrong public answers")
    p.add_argument("--service", choices=("google", "cloudsight"), default="google")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument(
        "--held-out",
        type=Path,
        default=Path("out/recognition_data/eval.npz"),
        help="held-out views of the known classes for the retrain check",
    )
    p.add_argument("--no-retrain", action="store_true", help="skip the voter retraining step")
    p.add_argument("--min-view-share", type=float, default=None,
                   help="lookup threshold (default: KnowledgeConfig's, 0.75)")  # fmt: skip
    p.add_argument("--min-psi", type=float, default=None,
                   help="lookup threshold (default: KnowledgeConfig's, 0.0)")  # fmt: skip
    p.add_argument("--seed", type=int, default=1)
    p.add_argument(
        "--psi", choices=("openset", "votes"), default="openset",
        help="the gate's local confidence (work.psi; the what-if rows: votes)",
    )  # fmt: skip
    p.add_argument("--json", action="store_true")
    p.add_argument("--docs", type=Path, default=None, help="write knowledge_eval.json + PNG here")


def summarise(runs: list[list[Step]]) -> list[dict[str, Any]]:
    n = min(len(r) for r in runs)
    return [
        {"index": i,
         "cloud_calls": float(np.mean([r[i].cloud for r in runs])),
         "mean_latency_ms": float(np.mean([r[i].latency_ms for r in runs])),
         "accuracy": float(np.mean([r[i].label == r[i].cls for r in runs]))}
        for i in range(n)
    ]  # fmt: skip


def local_after_first(runs: list[list[Step]], doubtful_only: bool = False) -> tuple[float, int]:
    """Share of later unfamiliar instances labelled correctly without a cloud call, counted
    after the first public answer for their class; and how many such instances there were.
    doubtful_only: count only the instances the mission found doubtful (the others never
    reach the loop: the gate keeps a confident mission answer, right or wrong)."""
    good = total = 0
    for steps in runs:
        seen: set[str] = set()
        for s in steps:
            if s.cls not in UNFAMILIAR:
                continue
            if s.cls in seen and (s.doubtful or not doubtful_only):
                total += 1
                good += int(not s.cloud and s.label == s.cls)
            if s.cloud:
                seen.add(s.cls)
    return (good / total if total else math.nan), total


def local_after_learned(runs: list[list[Step]]) -> tuple[float, int]:
    """Like `local_after_first`, counted once the class has been answered locally (learned)
    once — i.e. after the guards accepted it; doubtful instances only."""
    good = total = 0
    for steps in runs:
        seen: set[str] = set()
        for s in steps:
            if s.cls not in UNFAMILIAR or not s.doubtful:
                continue
            if s.cls in seen:
                total += 1
                good += int(not s.cloud and s.label == s.cls)
            if s.source == "learned" and s.label == s.cls:
                seen.add(s.cls)
    return (good / total if total else math.nan), total


def evaluate(args: argparse.Namespace) -> dict[str, Any]:
    from firmware_bridge.sim.meshes import catalog

    t_start = time.perf_counter()
    # the split moves the unfamiliar instances (and every render seed): the lookup thresholds
    # (KnowledgeConfig) were chosen on "tune"; "test" is what the docs report
    first, seed0 = (20, 500) if args.split == "test" else (0, 0)
    jobs = [
        (c, first + i, 7000 + seed0 + 100 * k + i)
        for k, c in enumerate(UNFAMILIAR)
        for i in range(args.instances)
    ]
    for ci, (cname, c) in enumerate(sorted(catalog().items())):
        if c.kind == "known":
            jobs += [
                (cname, c.instances - 1 - j, 9000 + seed0 + 50 * ci + j)
                for j in range(args.known_instances)
            ]
    cache = args.cache or Path(f"out/learning/encounters_{args.split}.npz")
    encs = build(jobs, cache, args.workers)
    # the mission cloud as the edge daemon runs it: `--psi` (open-set confidence by default; with
    # votes an object is also doubtful when fewer than half of its views name the fused label,
    # work.min_view_agreement = 0.5); `m_plain` is the votes fusion alone, kept as a what-if
    m = Mission(args.model_dir, doubt_on_disagreement=True, psi=args.psi)
    m_plain = Mission(args.model_dir, psi="votes")
    guards = GuardConfig()
    loose = GuardConfig(min_agree=1.0, min_score=0.0)
    strict = GuardConfig(min_agree=3.0)
    variants: dict[str, tuple[Mission, bool, float, GuardConfig, str, int]] = {
        "on": (m, True, 0.0, guards, "uniform", 0),
        "off": (m, False, 0.0, guards, "uniform", 0),
        "poisoned": (m, True, args.poison, guards, "uniform", 0),
        "poisoned_unguarded": (m, True, args.poison, loose, "uniform", 0),
        "confusable": (m, True, args.poison, guards, "confusable", 0),
        "confusable_unguarded": (m, True, args.poison, loose, "confusable", 0),
        "confusable_strict": (m, True, args.poison, strict, "confusable", 0),
        "confusable_audit": (m, True, args.poison, guards, "confusable", AUDIT_EVERY),
        "audit": (m, True, 0.0, guards, "uniform", AUDIT_EVERY),
        "strict": (m, True, 0.0, strict, "uniform", 0),
        "plain_on": (m_plain, True, 0.0, guards, "uniform", 0),
        "plain_off": (m_plain, False, 0.0, guards, "uniform", 0),
    }
    from edge_server.knowledge.learner import KnowledgeConfig

    d = KnowledgeConfig()
    lookup = (
        d.min_view_share if args.min_view_share is None else float(args.min_view_share),
        d.min_psi if args.min_psi is None else float(args.min_psi),
    )
    steps: dict[str, list[list[Step]]] = {k: [] for k in variants}
    states: dict[str, list[dict[str, Any]]] = {k: [] for k in variants}
    for r in range(args.runs):
        order = np.random.default_rng(args.seed * 1000 + r).permutation(len(encs))
        seq = [encs[int(i)] for i in order]
        for name, (mm, loop, poison, g, mode, audit) in variants.items():
            rt = args.held_out if (name == "on" and r == 0 and not args.no_retrain) else None
            st_k, state = run_sequence(
                mm, seq, loop, poison, r, args.service, g, mode, rt, audit, lookup
            )
            steps[name].append(st_k)
            states[name].append(state)
    on, off, pois = steps["on"], steps["off"], steps["poisoned"]
    laf, n_laf = local_after_first(on)
    lafd, n_lafd = local_after_first(on, doubtful_only=True)
    lafl, n_lafl = local_after_learned(on)
    unf = [s for r in on for s in r if s.cls in UNFAMILIAR]

    def known_acc(runs: list[list[Step]]) -> float:
        return float(
            np.mean([s.label == s.cls for r in runs for s in r if s.cls not in UNFAMILIAR])
        )

    def wrong_rate(sts: list[dict[str, Any]]) -> float:
        acc = sum(s["accepted"] for s in sts)
        return sum(s["wrong_accepted"] for s in sts) / acc if acc else 0.0

    def share(runs: list[list[Step]], src: str) -> float:
        return float(np.mean([s.source == src for r in runs for s in r]))

    return {
        "encounters": summarise(on),
        "encounters_off": summarise(off),
        "encounters_poisoned": summarise(pois),
        "local_after_first": laf,
        "local_after_first_n": n_laf,
        "local_after_first_doubtful": lafd,
        "local_after_first_doubtful_n": n_lafd,
        "local_after_learned": lafl,
        "local_after_learned_n": n_lafl,
        "what_if_without_view_agreement_rule": {
            "local_after_first": local_after_first(steps["plain_on"])[0],
            "known_class_accuracy_loop_off": known_acc(steps["plain_off"]),
            "known_class_accuracy_loop_on": known_acc(steps["plain_on"]),
            "accuracy_on": _acc(steps["plain_on"]),
            "accuracy_off": _acc(steps["plain_off"]),
            "cloud_share_on": _share_cloud(steps["plain_on"]),
        },
        "unfamiliar_kept_confident_by_mission": float(np.mean([not s.doubtful for s in unf])),
        "known_class_accuracy_before": known_acc(off),
        "known_class_accuracy_after": float(
            np.mean([x for s in states["on"] for x in s["known_after"]])
        ),
        "known_class_accuracy_loop_on": known_acc(on),
        "wrong_learned_rate": wrong_rate(states["poisoned"]),
        "wrong_learned_rate_unguarded": wrong_rate(states["poisoned_unguarded"]),
        "wrong_learned_rate_confusable": wrong_rate(states["confusable"]),
        "wrong_learned_rate_confusable_unguarded": wrong_rate(states["confusable_unguarded"]),
        "audit_every_5": {
            "wrong_learned_rate_confusable": wrong_rate(states["confusable_audit"]),
            "wrong_learned_answers_confusable": _wrong_answers(steps["confusable_audit"]),
            "local_after_first_doubtful": local_after_first(steps["audit"], True)[0],
            "cloud_share": _share_cloud(steps["audit"]),
        },
        "min_agree_3": {
            "wrong_learned_rate_confusable": wrong_rate(states["confusable_strict"]),
            "wrong_learned_answers_confusable": _wrong_answers(steps["confusable_strict"]),
            "local_after_first_doubtful": local_after_first(steps["strict"], True)[0],
            "cloud_share": _share_cloud(steps["strict"]),
        },
        "wrong_learned_answers": {
            k: _wrong_answers(steps[k])
            for k in (
                "on",
                "poisoned",
                "poisoned_unguarded",
                "confusable",
                "confusable_unguarded",
                "confusable_strict",
            )
        },
        "poison_share": args.poison,
        "accuracy_on": float(np.mean([s.label == s.cls for r in on for s in r])),
        "accuracy_off": float(np.mean([s.label == s.cls for r in off for s in r])),
        "accuracy_poisoned": float(np.mean([s.label == s.cls for r in pois for s in r])),
        "cloud_share_on": float(np.mean([s.cloud for r in on for s in r])),
        "cloud_share_off": float(np.mean([s.cloud for r in off for s in r])),
        "learned_share_on": share(on, "learned"),
        "mean_latency_ms_on": float(np.mean([s.latency_ms for r in on for s in r])),
        "mean_latency_ms_off": float(np.mean([s.latency_ms for r in off for s in r])),
        "retrain": states["on"][0].get("retrain"),
        "learned_labels": [s["labels"] for s in states["on"]],
        "learned_labels_poisoned": [s["labels"] for s in states["poisoned"]],
        "learned_labels_confusable": [s["labels"] for s in states["confusable"]],
        "objects": {
            "unfamiliar": list(UNFAMILIAR),
            "per_unfamiliar_class": args.instances,
            "known_per_class": args.known_instances,
            "encounters": len(encs),
            "views_per_object": 4,
        },
        "service": args.service,
        "split": args.split,
        "runs": args.runs,
        "guards": guards.__dict__,
        "lookup": {"min_view_share": lookup[0], "min_psi": lookup[1]},
        "psi": args.psi,
        "model_dir": str(args.model_dir),
        "seconds": round(time.perf_counter() - t_start, 1),
    }


def _acc(runs: list[list[Step]]) -> float:
    return float(np.mean([s.label == s.cls for r in runs for s in r]))


def _share_cloud(runs: list[list[Step]]) -> float:
    return float(np.mean([s.cloud for r in runs for s in r]))


def _wrong_answers(runs: list[list[Step]]) -> float:
    """Share of learned answers that were wrong."""
    learned = [s for r in runs for s in r if s.source == "learned"]
    return float(np.mean([s.label != s.cls for s in learned])) if learned else 0.0


def run(args: argparse.Namespace) -> int:
    result = evaluate(args)
    if args.docs is not None:
        from edge_server.knowledge.plots import plot_learning

        args.docs.mkdir(parents=True, exist_ok=True)
        (args.docs / "knowledge_eval.json").write_text(json.dumps(result, indent=1) + "\n")
        plot_learning(result, args.docs / "knowledge_learning.png")
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"local after first public answer: {result['local_after_first']:.3f} "
          f"({result['local_after_first_n']} later unfamiliar instances); of the doubtful ones "
          f"{result['local_after_first_doubtful']:.3f} ({result['local_after_first_doubtful_n']});"
          f" after the label was accepted {result['local_after_learned']:.3f}")  # fmt: skip
    for k in ("known_class_accuracy_before", "known_class_accuracy_after", "wrong_learned_rate",
              "wrong_learned_rate_unguarded", "accuracy_on", "accuracy_off", "cloud_share_on",
              "cloud_share_off", "mean_latency_ms_on", "mean_latency_ms_off"):  # fmt: skip
        print(f"{k}: {result[k]:.3f}")
    return 0
