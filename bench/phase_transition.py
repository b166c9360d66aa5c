"""Theorems 4 and 5 of the RoboCloud paper, and its Figure 3/4-style curves, measured.

    OMP_NUM_THREADS=1 .venv/bin/python bench/phase_transition.py [--json] [--scale 0.05]

Mission cloud (the 2D crop path; the 3D ESF/SVM path is not used here — see docs/cloud.md):
a real classifier trained in this bench on rendered crops of the mission's *known* classes
plus the other/background class (random shapes): the same HOG features as the simulator's
recogniser, softmax Ψ = max probability. A second mission model without the other class gives
the ablation. Unfamiliar classes (teddy, bunny) are never shown to the mission cloud.

Public cloud: the simulator (separate process, real HTTP, CloudSight API by default) with
its latency model scaled by --scale (0.05: mean 613 ms) and its recogniser trained on the
superset. Test objects are rendered crops of *held-out instances* (seen by neither model).

Per t_tol, every test object is sent once through the real client with deadline t_tol; the
public outcome per object (label or `unknown`, and its latency) is then combined with each
Ψthr through the pure gate (`decide`) — the public answer does not depend on Ψthr. t_est is
the estimator's p90 after probe requests. One configuration is also run end to end through
`PhaseTransition.resolve` as a cross-check.

Reports, per (Ψthr, t_tol): M, P, ρ (wrong mission answers not sent), ϱ (correct mission
answers sent), H measured vs H = M(1−ϱ) + MϱP + (1−M)(1−ρ)P, Theorem 4's threshold
P* = Mϱ / (Mϱ + (1−M)(1−ρ)); l_m + l_p·ϱ vs the measured latency of mission-correct objects
and Theorem 5's condition ϱ < 1 − l_m/l_p.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.append(str(ROOT / "bench"))  # after the packages: bench/agent.py must not shadow agent/

from deadline import simulator  # noqa: E402

from edge_server.cloud.config import CloudConfig, LatencyConfig, ServiceConfig  # noqa: E402
from edge_server.cloud.gate import LocalAnswer, Route, decide  # noqa: E402
from edge_server.cloud.latency import FixedEstimate, LatencyEstimator  # noqa: E402
from edge_server.cloud.service import open_phase  # noqa: E402
from edge_server.cloud.simulator.recogniser import crop_features  # noqa: E402
from edge_server.cloud.simulator.train import render_crops, split_instances  # noqa: E402

OTHER = "other"
WORKERS = 16  # objects in flight at once


@dataclass
class Obj:
    truth: str
    unfamiliar: bool
    jpeg: bytes
    feat: np.ndarray


def render_sets(views: int, test_views: int, seed: int) -> tuple[dict[str, Any], list[Obj]]:
    from firmware_bridge.sim.meshes import catalog

    cat = catalog()
    known = [n for n, c in cat.items() if c.kind == "known"]
    unfamiliar = [n for n, c in cat.items() if c.kind == "unfamiliar"]
    train: dict[str, Any] = {"x": [], "y": []}
    for name in [*known, OTHER]:
        tr, _ = split_instances(name, cat[name].instances)
        for crop in render_crops(name, tr, views, seed + 11):
            train["x"].append(crop_features(crop))
            train["y"].append(name)
    test: list[Obj] = []
    for name in known + unfamiliar:
        _, te = split_instances(name, cat[name].instances)
        for crop in render_crops(name, te, test_views, seed + 23):
            ok, jpg = cv2.imencode(".jpg", crop, [cv2.IMWRITE_JPEG_QUALITY, 90])
            assert ok
            test.append(Obj(name, name in unfamiliar, jpg.tobytes(), crop_features(crop)))
    train["known"] = known
    return train, test


def train_mission(train: dict[str, Any], with_other: bool) -> Any:
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    x, y = np.array(train["x"]), np.array(train["y"])
    keep = np.ones(len(y), bool) if with_other else y != OTHER
    clf = make_pipeline(StandardScaler(), LogisticRegression(C=0.05, max_iter=3000))
    clf.fit(x[keep], y[keep])
    return clf


def mission_answers(clf: Any, objs: list[Obj]) -> tuple[list[LocalAnswer], float]:
    """Local answers and the mean mission latency l_m (ms per object, features + classifier)."""
    t0 = time.perf_counter()
    out = []
    for o in objs:
        p = clf.predict_proba(o.feat[None, :])[0]
        k = int(np.argmax(p))
        label = str(clf.classes_[k])
        out.append(LocalAnswer(label, float(p[k]), label == OTHER))
    return out, (time.perf_counter() - t0) * 1000.0 / len(objs)


def service(kind: str, url: str, scale: float) -> ServiceConfig:
    """CloudSight's documented polling (first after 5 s, then every 1 s), scaled like the
    simulator's latency; no queueing (concurrency above the test set size)."""
    return ServiceConfig(
        kind=kind,  # type: ignore[arg-type]
        base_url=url,
        first_poll_ms=5000 * scale,
        poll_interval_ms=1000 * scale,
        max_concurrency=500,
    )


async def public_pass(
    url: str, objs: list[Obj], t_tol_ms: float, kind: str, scale: float
) -> list[tuple[str, str, float]]:
    """Every object once through the real client with deadline t_tol: (source, label, ms)."""
    svc = service(kind, url, scale)
    phase = open_phase(CloudConfig(service=svc), estimator=FixedEstimate(0.0))
    rs: list[Any] = [None] * len(objs)
    todo = list(range(len(objs)))

    async def worker() -> None:  # objects arrive over time, WORKERS at once (no queueing)
        while todo:
            i = todo.pop()
            rs[i] = await phase.transition.resolve(LocalAnswer("x", 0.0), objs[i].jpeg, t_tol_ms)

    try:
        await asyncio.gather(*(worker() for _ in range(WORKERS)))
    finally:
        await phase.aclose()
    return [(r.source, r.label, r.latencies.total_ms) for r in rs]


async def probe_t_est(
    url: str, objs: list[Obj], kind: str, n: int, q: float, scale: float
) -> float:
    """t_est from `n` probe requests (generous deadline), like the paper's hourly samples."""
    rng = np.random.default_rng(5)
    sample = [objs[int(i)] for i in rng.integers(len(objs), size=n)]
    res = await public_pass(url, sample, 60_000.0, kind, scale)
    est = LatencyEstimator(LatencyConfig(quantile=q, min_samples=5, utc=True))
    for src, _lab, ms in res:
        est.record(ms, censored=src == "unknown")
    return est.t_est_ms()


def evaluate(
    objs: list[Obj],
    local: list[LocalAnswer],
    public: list[tuple[str, str, float]],
    psi_thr: float,
    t_tol: float,
    t_est: float,
    l_m: float,
    use_psi: bool = True,
) -> dict[str, float]:
    n = len(objs)
    mission_ok = np.array([a.label == o.truth for a, o in zip(local, objs, strict=True)])
    thr = psi_thr if use_psi else 0.0
    sent = np.array(
        [
            decide(a.psi, a.label, a.is_other, thr, t_tol, t_est).route is Route.ASK_PUBLIC
            for a in local
        ]
    )
    pub_ok = np.array(
        [src == "public" and lab == o.truth for (src, lab, _), o in zip(public, objs, strict=True)]
    )
    pub_ms = np.array([ms for _, _, ms in public])
    final_ok = np.where(sent, pub_ok, mission_ok)
    m = float(mission_ok.mean())
    varrho = float(sent[mission_ok].mean()) if mission_ok.any() else 0.0
    rho = float((~sent[~mission_ok]).mean()) if (~mission_ok).any() else 0.0
    p_all = float(pub_ok.mean())  # the public cloud's accuracy at this deadline, all objects
    h_pred = m * (1 - varrho) + m * varrho * p_all + (1 - m) * (1 - rho) * p_all
    denom = m * varrho + (1 - m) * (1 - rho)
    p_star = m * varrho / denom if denom > 0 else float("nan")
    latency = l_m + np.where(sent, pub_ms, 0.0)
    l_p = float(pub_ms.mean())
    return {
        "psi_thr": psi_thr,
        "t_tol_ms": t_tol,
        "t_est_ms": t_est,
        "n": n,
        "sent": float(sent.mean()),
        "M": m,
        "P": p_all,
        "P_sent": float(pub_ok[sent].mean()) if sent.any() else float("nan"),
        "rho": rho,
        "varrho": varrho,
        "H": float(final_ok.mean()),
        "H_pred": h_pred,
        "P_star": p_star,
        "thm4_pred_H_ge_M": bool(p_all >= p_star) if denom > 0 else True,
        "thm4_meas_H_ge_M": bool(final_ok.mean() >= m - 1e-12),
        "l_m_ms": l_m,
        "l_p_ms": l_p,
        "l_correct_meas_ms": float(latency[mission_ok].mean()) if mission_ok.any() else 0.0,
        "l_correct_pred_ms": l_m + l_p * varrho,
        "thm5_condition": bool(varrho < 1 - l_m / l_p) if l_p > 0 else False,
        "mean_latency_ms": float(latency.mean()),
    }


async def bench(args: argparse.Namespace) -> dict[str, Any]:
    t0 = time.perf_counter()
    train, test = render_sets(args.views, args.test_views, args.seed)
    render_s = time.perf_counter() - t0
    with_other = train_mission(train, True)
    no_other = train_mission(train, False)
    known = [o for o in test if not o.unfamiliar]
    unf = [o for o in test if o.unfamiliar]
    local, l_m = mission_answers(with_other, test)
    local_no, l_m_no = mission_answers(no_other, test)
    out: dict[str, Any] = {
        "render_s": round(render_s, 1),
        "n_known": len(known),
        "n_unfamiliar": len(unf),
        "l_m_ms": l_m,
    }
    async with simulator("--scale", str(args.scale), "--seed", "3") as url:
        t_est = await probe_t_est(url, test, args.service, args.probes, 0.9, args.scale)
        out["t_est_p90_ms"] = t_est
        public = {t: await public_pass(url, test, t, args.service, args.scale) for t in args.t_tol}
        # the sweep (Theorems 4 and 5)
        rows = [
            evaluate(test, local, public[t], thr, t, t_est, l_m)
            for t in args.t_tol
            for thr in args.psi_thr
        ]
        out["sweep"] = rows
        # end-to-end cross-check through resolve() at one configuration
        t_big = max(args.t_tol)
        svc = service(args.service, url, args.scale)
        phase = open_phase(CloudConfig(service=svc), estimator=FixedEstimate(t_est))
        rs: list[Any] = [None] * len(test)
        todo = list(range(len(test)))

        async def worker() -> None:
            while todo:
                i = todo.pop()
                a = local[i]
                rs[i] = await phase.transition.resolve(
                    LocalAnswer(a.label, a.psi, a.is_other), test[i].jpeg, t_big
                )

        await asyncio.gather(*(worker() for _ in range(WORKERS)))
        await phase.aclose()
        e2e = float(np.mean([r.label == o.truth for r, o in zip(rs, test, strict=True)]))
        ref = evaluate(test, local, public[t_big], 0.7, t_big, t_est, l_m)
        out["end_to_end"] = {
            "psi_thr": 0.7,
            "t_tol_ms": t_big,
            "H_resolve": e2e,
            "H_sweep": ref["H"],
            "sent": ref["sent"],
        }
    # Figure 4 analogue: k unfamiliar objects added to the known test set; t_tol = largest
    t_big = max(args.t_tol)
    pub = public[t_big]
    idx_known = [i for i, o in enumerate(test) if not o.unfamiliar]
    idx_unf = [i for i, o in enumerate(test) if o.unfamiliar]
    rng = np.random.default_rng(1)
    rng.shuffle(idx_unf)
    fig = []
    for k in np.linspace(0, len(idx_unf), 7).astype(int):
        ids = idx_known + idx_unf[:k]

        def sub(xs: list[Any], ids: list[int] = ids) -> list[Any]:
            return [xs[i] for i in ids]

        full = evaluate(sub(test), sub(local), sub(pub), 0.7, t_big, t_est, l_m)
        psi_only = evaluate(sub(test), sub(local_no), sub(pub), 0.7, t_big, t_est, l_m_no)
        other_only = evaluate(
            sub(test), sub(local), sub(pub), 0.7, t_big, t_est, l_m, use_psi=False
        )
        pub_ok = np.mean(
            [
                s == "public" and lab == test[i].truth
                for i, (s, lab, _) in zip(ids, sub(pub), strict=True)
            ]
        )
        fig.append(
            {
                "unfamiliar": int(k),
                "n": len(ids),
                "acc_mission": full["M"],
                "acc_public": float(pub_ok),
                "acc_robocloud": full["H"],
                "acc_psi_only": psi_only["H"],
                "acc_other_only": other_only["H"],
                "acc_mission_no_other": psi_only["M"],
                "lat_mission_ms": l_m,
                "lat_public_ms": full["l_p_ms"],
                "lat_robocloud_ms": full["mean_latency_ms"],
            }
        )
    out["figure4_2d"] = fig
    out["note"] = (
        "2D crop path, mission = HOG+LR trained here; 2 shared cores; simulator in its "
        f"own process, latency scale {args.scale}"
    )
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--scale", type=float, default=0.05)
    ap.add_argument("--service", choices=["cloudsight", "google"], default="google")
    ap.add_argument("--views", type=int, default=200, help="mission training crops per class")
    ap.add_argument("--test-views", type=int, default=30, help="test crops per class")
    ap.add_argument("--probes", type=int, default=60)
    ap.add_argument("--seed", type=int, default=40)
    ap.add_argument("--psi-thr", type=float, nargs="+", default=[0.5, 0.6, 0.7, 0.8, 0.9])
    ap.add_argument("--t-tol", type=float, nargs="+", default=[300, 600, 900, 1200, 2000, 4000])
    ap.add_argument("--plot", type=Path, default=None, help="write the Figure-4 style PNG here")
    ap.add_argument("--from-json", type=Path, default=None, help="print tables of a saved run")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    out = json.loads(args.from_json.read_text()) if args.from_json else asyncio.run(bench(args))
    if args.plot:
        plot(out, args.plot)
    if args.json:
        print(json.dumps(out))
        return 0
    print(
        f"t_est (p90 of {args.probes} probes) = {out['t_est_p90_ms']:.0f} ms; "
        f"l_m = {out['l_m_ms']:.2f} ms; {out['n_known']} known + {out['n_unfamiliar']} unfamiliar"
    )
    print(
        f"{'thr':>4s} {'t_tol':>6s} {'sent':>5s} {'M':>5s} {'P':>5s} {'rho':>5s} {'vrho':>5s} "
        f"{'H':>5s} {'Hpred':>5s} {'Ps':>5s} {'HpPs':>5s} "
        f"{'P*':>5s} T4ok {'l_corr':>7s} {'pred':>7s} {'l_p':>7s} T5"
    )
    for r in out["sweep"]:
        t4 = r["thm4_pred_H_ge_M"] == r["thm4_meas_H_ge_M"]
        m, vr, rh, ps = r["M"], r["varrho"], r["rho"], r["P_sent"]
        ps = 0.0 if ps != ps else ps  # NaN: nothing sent
        h_ps = m * (1 - vr) + m * vr * ps + (1 - m) * (1 - rh) * ps  # Theorem 4's H with P_sent
        print(
            f"{r['psi_thr']:4.1f} {r['t_tol_ms']:6.0f} {r['sent']:5.2f} {r['M']:5.3f} "
            f"{r['P']:5.3f} {r['rho']:5.2f} {r['varrho']:5.2f} {r['H']:5.3f} "
            f"{r['H_pred']:5.3f} {ps:5.3f} {h_ps:5.3f} {r['P_star']:5.2f} "
            f"{'yes' if t4 else 'NO ':4s} "
            f"{r['l_correct_meas_ms']:7.1f} {r['l_correct_pred_ms']:7.1f} "
            f"{r['l_p_ms']:7.1f} {'yes' if r['thm5_condition'] else 'no'}"
        )
    print("end to end:", out["end_to_end"])
    print(
        f"{'unf':>4s} {'mission':>7s} {'public':>7s} {'robo':>7s} {'psi-only':>8s} "
        f"{'oth-only':>8s} {'lat_m':>6s} {'lat_p':>7s} {'lat_rc':>7s}"
    )
    for f in out["figure4_2d"]:
        print(
            f"{f['unfamiliar']:4d} {f['acc_mission']:7.3f} {f['acc_public']:7.3f} "
            f"{f['acc_robocloud']:7.3f} {f['acc_psi_only']:8.3f} {f['acc_other_only']:8.3f} "
            f"{f['lat_mission_ms']:6.2f} {f['lat_public_ms']:7.1f} {f['lat_robocloud_ms']:7.1f}"
        )
    return 0


def plot(out: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = out["figure4_2d"]
    k = [f["unfamiliar"] for f in fig]
    f1, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for key, lab in (
        ("acc_mission", "mission only"),
        ("acc_public", "public cloud only"),
        ("acc_robocloud", "RoboCloud"),
    ):
        a.plot(k, [f[key] for f in fig], marker="o", label=lab)
    a.set_xlabel("unfamiliar objects in the test set")
    a.set_ylabel("accuracy")
    a.legend()
    for key, lab in (
        ("lat_mission_ms", "mission only"),
        ("lat_public_ms", "public cloud only"),
        ("lat_robocloud_ms", "RoboCloud"),
    ):
        b.plot(k, [f[key] for f in fig], marker="o", label=lab)
    b.set_xlabel("unfamiliar objects in the test set")
    b.set_ylabel("mean latency (ms, simulator scaled)")
    b.legend()
    f1.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    f1.savefig(path, dpi=90)


if __name__ == "__main__":
    raise SystemExit(main())
