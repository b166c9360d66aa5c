"""Point-cloud codec bench: RoboCloud's codec against Draco (DracoPy), zstd and depth-image anchors.

    .venv/bin/python bench/codec.py            # table
    .venv/bin/python bench/codec.py --json     # {"rows": [...], "ratio_vs_draco": [...]}

Inputs (one run, the shared sensor model of firmware_bridge.sim): a full 640×480 frame of the
demo world (`render_demo_frame(seed=0)`), the objects cut from it by ground-truth instance ids,
and close-up single-object views (5–30 k points, `ObjectViews`). `--synthetic` uses the codec's
own synthetic depth frame instead (no Open3D needed).

For each error budget (default 1 mm and 5 mm maximum decoded error):
- robocloud: the octree codec at the voxel whose half diagonal is the budget;
- draco: compression levels 7 and 10, (a) Draco's own bounding-box quantisation at the coarsest
  bit count whose measured error stays within the budget and (b) the same voxel step as robocloud
  (through `quantization_range`); the ratio is taken against the best Draco variant;
- zstd: level 19 over the quantised int coordinates + raw colour (a baseline);
- pcl: PCL's octree compression profiles and manual settings (bench/codec_pcl/pcl_bench.py), when
  libpcl-dev, cmake and g++ are installed (else a note on stderr); `--no-pcl` skips them;
- robocloud-v2: the previous codec version (constriction's coders, a frozen copy in
  bench/codec_v2) on the same inputs, side by side with today's (`v3_vs_v2`), when constriction
  is installed;
- real depth (bench/codec_depth.py, when Debian's opencv-doc is installed; `--no-real` skips):
  a real stereo frame (SGBM on the Middlebury Aloe pair) and its structured-light ground truth,
  with the depth-image anchors PNG-16, zstd -19, row-delta + zstd -19 and RVL after the same
  quantisation (`ratio_vs_anchors`: organized geometry / the best anchor, Draco included).
Geometry bits per point count the header; colour is 8-bit. Errors are measured, as the symmetric
Hausdorff distance between decoded and input clouds (and point counts must match). Times are the
median of --repeats runs on one thread (OMP/BLAS threads pinned to 1); the machine is shared.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from types import SimpleNamespace  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lcmtypes import codec  # noqa: E402
from lcmtypes.codec import rans  # noqa: E402

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
RAW_BYTES_PER_POINT = 15  # 3 × float32 + 3 × uint8


@dataclass
class Cloud:
    """A cloud and, for organized mode, the image it was back-projected from."""

    name: str
    points: F64
    colors: U8
    depth: Any = None  # (H, W) float32 m
    image: Any = None  # (H, W, 3) uint8
    mask: Any = None  # (H, W) bool or None (all valid pixels)
    intrinsics: Any = None  # fx, fy, cx, cy


def _back_project(depth: Any, fx: float, fy: float, cx: float, cy: float) -> tuple[F64, Any]:
    valid = depth > 0
    v, u = np.nonzero(valid)
    z = depth[valid].astype(np.float64)
    return np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], axis=1), valid


def sim_inputs() -> tuple[list[Cloud], str]:
    from firmware_bridge.sim.meshes import get_class
    from firmware_bridge.sim.scenes import ObjectViews, look_at, render_demo_frame

    sf = render_demo_frame(seed=0, threads=1)
    f, k = sf.frame, sf.frame.intrinsics
    pts, valid = _back_project(f.depth, k.fx, k.fy, k.cx, k.cy)
    cols, ids = f.color[valid], sf.instance_ids[valid]
    out = [Cloud("frame", pts, cols, f.depth, f.color, None, k)]
    for i in sorted(set(np.unique(ids).tolist()) - {0}):
        m = ids == i
        name = f"demo-{sf.labels.get(i, i)}"
        out.append(Cloud(name, pts[m], cols[m], f.depth, f.color, sf.instance_ids == i, k))
    # the mug at 0.56 m is the "10 k-point object cloud" (10 047 points)
    for name, dist in (("mug", 0.56), ("bunny", 0.6), ("teddy", 0.8), ("ball", 0.8)):
        mesh = get_class(name).make(0)
        b = mesh.bounds
        c = (b[0] + b[1]) / 2
        eye = [c[0] - dist * 0.8, c[1] - dist * 0.2, c[2] + dist * 0.55]
        view = ObjectViews(mesh, name, threads=1).render(look_at(eye, c), seed=0)
        vk = view.frame.intrinsics
        p, val = _back_project(view.frame.depth, vk.fx, vk.fy, vk.cx, vk.cy)
        m = view.instance_ids[val] == 1
        out.append(Cloud(f"closeup-{name}", p[m], view.frame.color[val][m], view.frame.depth,
                         view.frame.color, view.instance_ids == 1, vk))  # fmt: skip
    return out, "firmware_bridge.sim render_demo_frame(seed=0) + ObjectViews close-ups"


def synthetic_inputs() -> tuple[list[Cloud], str]:
    from lcmtypes.codec.synthetic import back_project, render

    fr = render(0)
    pts, valid = back_project(fr.depth, fr.fx, fr.fy, fr.cx, fr.cy)
    cols, ids = fr.color[valid], fr.ids[valid]
    k = SimpleNamespace(fx=fr.fx, fy=fr.fy, cx=fr.cx, cy=fr.cy)
    out = [Cloud("frame", pts, cols, fr.depth, fr.color, None, k)]
    for i in sorted(set(np.unique(ids).tolist()) - {0}):
        m = ids == i
        out.append(Cloud(f"sphere-{i}", pts[m], cols[m], fr.depth, fr.color, fr.ids == i, k))
    return out, "lcmtypes.codec.synthetic.render(0) (SYNTHETIC, not the simulator)"


def _hausdorff(a: F64, b: F64) -> float:
    from scipy.spatial import cKDTree

    if a.shape[0] == 0 or b.shape[0] == 0:
        return 0.0 if a.shape[0] == b.shape[0] else math.inf
    return float(max(cKDTree(a).query(b)[0].max(), cKDTree(b).query(a)[0].max()))


CPU_MS: dict[int, float] = {}  # id(result) -> median CPU ms of the last _median_ms call


def _median_ms(fn: Callable[[], Any], repeats: int) -> tuple[Any, float]:
    """(result, median wall ms); the median thread CPU ms goes to CPU_MS["last"]."""
    times, cpu, out = [], [], None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.thread_time()
        out = fn()
        times.append(time.perf_counter() - t)
        cpu.append(time.thread_time() - c)
    CPU_MS[0] = 1e3 * statistics.median(cpu)
    return out, 1e3 * statistics.median(times)


def _paired_ms(
    enc: Callable[[], bytes], dec: Callable[[bytes], Any], repeats: int
) -> tuple[bytes, Any, dict[str, float]]:
    """Encode and decode alternately `repeats` times (a burst of load on the shared machine then
    hits both alike): (payload, decoded, medians {encode_ms, decode_ms, encode_cpu_ms,
    decode_cpu_ms})."""
    samples: dict[str, list[float]] = {k: [] for k in ("encode", "decode")}
    cpu: dict[str, list[float]] = {k: [] for k in ("encode", "decode")}
    data, out = b"", None
    for _ in range(repeats):
        for name in ("encode", "decode"):
            t, c = time.perf_counter(), time.thread_time()
            if name == "encode":
                data = enc()
            else:
                out = dec(data)
            samples[name].append(time.perf_counter() - t)
            cpu[name].append(time.thread_time() - c)
    med = {f"{k}_ms": 1e3 * statistics.median(v) for k, v in samples.items()}
    med |= {f"{k}_cpu_ms": 1e3 * statistics.median(v) for k, v in cpu.items()}
    return data, out, med


def _row(cloud: Cloud, codec_name: str, variant: str, res_mm: float, **kw: float) -> dict[str, Any]:
    """One output row; encode/decode_cpu_ms are thread CPU time (less sensitive to a busy box)."""
    n = cloud.points.shape[0]
    return {
        "input": cloud.name,
        "codec": codec_name,
        "variant": variant,
        "resolution_mm": round(res_mm, 4),
        "points": n,
        "bpp_geometry": round(kw["geom_bytes"] * 8 / n, 3),
        "bpp_total": round(kw["total_bytes"] * 8 / n, 3),
        "ratio": round(RAW_BYTES_PER_POINT * n / kw["total_bytes"], 2),
        "encode_ms": round(kw["encode_ms"], 2),
        "decode_ms": round(kw["decode_ms"], 2),
        "encode_cpu_ms": round(kw.get("encode_cpu_ms", math.nan), 2),
        "decode_cpu_ms": round(kw.get("decode_cpu_ms", math.nan), 2),
        "max_error_mm": round(kw["err"] * 1e3, 4),
    }


def bench_robocloud(
    cloud: Cloud, budget: float, repeats: int, mod: Any = codec, name: str = "robocloud"
) -> dict[str, Any]:
    res = 2 * budget / math.sqrt(3) * (1 - 1e-6)
    data, (pts, cols), med = _paired_ms(
        lambda: mod.encode(cloud.points, cloud.colors, resolution=res), mod.decode, repeats
    )
    assert pts.shape == cloud.points.shape and cols is not None
    sizes = mod.stream_sizes(data)
    return _row(
        cloud, name, "octree", res * 1e3, geom_bytes=sizes["geometry"],
        total_bytes=len(data), err=_hausdorff(pts, cloud.points), **med,
    )  # fmt: skip


class NumpyDecoding:
    """Today's codec with the decoder on its numpy path (`rans.numpy_decoding`): the edge before
    the numba kernels, and the robot's decoder (rows "robocloud-numpy")."""

    encode = staticmethod(codec.encode)
    encode_organized = staticmethod(codec.encode_organized)
    stream_sizes = staticmethod(codec.stream_sizes)

    @staticmethod
    def decode(data: bytes) -> Any:
        with rans.numpy_decoding():
            return codec.decode(data)


def bench_organized(
    cloud: Cloud, budget: float, repeats: int, mode: str, mod: Any = codec, name: str = "robocloud"
) -> dict[str, Any]:
    def enc() -> bytes:
        return mod.encode_organized(
            cloud.depth, cloud.image, intrinsics=cloud.intrinsics, mask=cloud.mask,
            max_error=budget, depth_coding=mode,  # type: ignore[arg-type]
        )  # fmt: skip

    data, (pts, cols), med = _paired_ms(enc, mod.decode, repeats)
    assert pts.shape == cloud.points.shape and cols is not None
    assert (cols == cloud.colors).all()
    per_point = float(np.linalg.norm(pts - cloud.points, axis=1).max())  # same raster order
    assert per_point <= budget * (1 + 1e-9), per_point
    sizes = mod.stream_sizes(data)
    if mode == "auto":  # which depth coding the encoder kept (flags 0x04 inverse, 0x08 lattice)
        kept = "lattice" if data[5] & 0x08 else "inverse" if data[5] & 0x04 else "linear"
        mode = f"auto-{kept}"
    return _row(
        cloud, name, f"organized-{mode}", budget * 1e3, geom_bytes=sizes["geometry"],
        total_bytes=len(data), err=max(per_point, _hausdorff(pts, cloud.points)), **med,
    )  # fmt: skip


def _draco_once(cloud: Cloud, qbits: int, level: int, qrange: float | None) -> tuple[int, float]:
    import DracoPy

    p32 = cloud.points.astype(np.float32)
    kw: dict[str, Any] = {"quantization_bits": qbits, "compression_level": level}
    if qrange is not None:
        kw["quantization_range"] = qrange
        kw["quantization_origin"] = p32.min(axis=0).tolist()
    geom = DracoPy.encode(p32, **kw)
    out = np.asarray(DracoPy.decode(geom).points, dtype=np.float64)
    if out.shape != cloud.points.shape:
        return len(geom), math.inf
    return len(geom), _hausdorff(out, cloud.points)


def bench_draco(cloud: Cloud, budget: float, repeats: int) -> list[dict[str, Any]]:
    import DracoPy

    p32 = cloud.points.astype(np.float32)
    extent = float((cloud.points.max(axis=0) - cloud.points.min(axis=0)).max())
    rows = []
    for level in (7, 10):
        settings: list[tuple[str, int, float | None]] = []
        for q in range(6, 24):  # Draco's own bounding-box quantisation, coarsest that fits
            if _draco_once(cloud, q, level, None)[1] <= budget:
                settings.append((f"q{q}-l{level}", q, None))
                break
        step = 2 * budget / math.sqrt(3) * 0.999  # the robocloud voxel, via quantization_range
        q = max(1, math.ceil(math.log2(extent / step + 2)))
        qrange = step * ((1 << q) - 1)
        if _draco_once(cloud, q, level, qrange)[1] <= budget:
            settings.append((f"q{q}-step{step * 1e3:.3f}mm-l{level}", q, qrange))
        for variant, q, qr in settings:
            kw: dict[str, Any] = {"quantization_bits": q, "compression_level": level}
            if qr is not None:
                kw["quantization_range"] = qr
                kw["quantization_origin"] = p32.min(axis=0).tolist()
            geom = DracoPy.encode(p32, **kw)
            full, enc_ms = _median_ms(
                lambda kw=kw: DracoPy.encode(p32, colors=cloud.colors, **kw), repeats
            )
            enc_cpu = CPU_MS[0]
            mesh, dec_ms = _median_ms(lambda full=full: DracoPy.decode(full), repeats)
            out = np.asarray(mesh.points, dtype=np.float64)
            res_mm = (qr if qr is not None else extent) / ((1 << q) - 1) * 1e3
            rows.append(_row(
                cloud, "draco", variant, res_mm, geom_bytes=len(geom), total_bytes=len(full),
                encode_ms=enc_ms, decode_ms=dec_ms, encode_cpu_ms=enc_cpu,
                decode_cpu_ms=CPU_MS[0], err=_hausdorff(out, cloud.points),
            ))  # fmt: skip
    return rows


def bench_zstd(cloud: Cloud, budget: float, repeats: int) -> dict[str, Any]:
    import zstandard

    res = 2 * budget / math.sqrt(3) * (1 - 1e-6)
    origin = cloud.points.min(axis=0)

    def enc() -> tuple[bytes, bytes]:
        q = np.rint((cloud.points - origin) / res)
        dtype = np.uint16 if q.max() < 65536 else np.uint32
        raw = q.astype(dtype).tobytes()
        c = zstandard.ZstdCompressor(level=19)
        return c.compress(raw), c.compress(cloud.colors.tobytes())

    (g, c), enc_ms = _median_ms(enc, repeats)
    enc_cpu = CPU_MS[0]
    dtype = np.uint16 if np.rint((cloud.points - origin) / res).max() < 65536 else np.uint32

    def dec() -> F64:
        d = zstandard.ZstdDecompressor()
        q = np.frombuffer(d.decompress(g), dtype=dtype).reshape(-1, 3)
        d.decompress(c)
        return origin + q * res

    pts, dec_ms = _median_ms(dec, repeats)
    return _row(
        cloud, "zstd", "level19-int-coords", res * 1e3, geom_bytes=len(g),
        total_bytes=len(g) + len(c), encode_ms=enc_ms, decode_ms=dec_ms, encode_cpu_ms=enc_cpu,
        decode_cpu_ms=CPU_MS[0], err=_hausdorff(pts, cloud.points),
    )  # fmt: skip


def ratios(rows: list[dict[str, Any]], budgets: list[float]) -> list[dict[str, Any]]:
    out = []
    for budget in budgets:
        b_rows = [r for r in rows if r["budget_mm"] == budget * 1e3]
        for name in dict.fromkeys(r["input"] for r in b_rows):
            mine = [r for r in b_rows if r["input"] == name and r["codec"] == "robocloud"]
            draco = [r for r in b_rows if r["input"] == name and r["codec"] == "draco"]
            for r in mine:
                if not draco:
                    continue
                g = min(draco, key=lambda d: d["bpp_geometry"])
                t = min(draco, key=lambda d: d["bpp_total"])
                out.append({
                    "input": name, "budget_mm": budget * 1e3, "variant": r["variant"],
                    "geometry": round(r["bpp_geometry"] / g["bpp_geometry"], 3),
                    "draco_geometry_variant": g["variant"],
                    "total": round(r["bpp_total"] / t["bpp_total"], 3),
                    "draco_total_variant": t["variant"],
                })  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--synthetic", action="store_true", help="codec's synthetic frame, no sim")
    ap.add_argument("--repeats", type=int, default=7, help="timing repeats (median)")
    ap.add_argument("--budgets-mm", type=float, nargs="+", default=[1.0, 5.0])
    ap.add_argument("--from-json", help="print the table of a saved --json run instead")
    ap.add_argument("--no-pcl", action="store_true", help="skip PCL's octree profiles")
    ap.add_argument("--no-real", action="store_true", help="skip the real depth inputs")
    ap.add_argument("--no-v2", action="store_true", help="skip the version-2 codec's rows")
    ap.add_argument("--inputs", nargs="+", help="only inputs whose name starts with one of these")
    ap.add_argument("--no-anchors", action="store_true",
                    help="only robocloud (v3, its numpy decoder) and v2: no Draco, zstd, PCL or "
                    "depth-image anchors (a quick v3-vs-v2 run)")  # fmt: skip
    args = ap.parse_args(argv)
    from bench import codec_depth
    from bench.codec_pcl.pcl_bench import PclBench, print_summary, ratios_vs_pcl

    if args.from_json:
        saved = json.loads(Path(args.from_json).read_text())
        print_table(saved["rows"], saved["ratio_vs_draco"], saved["source"], saved["repeats"],
                    saved["loadavg"])  # fmt: skip
        print_summary(saved["rows"])  # PCL rows, if the run had them
        print_extra(saved.get("v3_vs_v2", []), saved.get("ratio_vs_anchors", []))
        return 0
    clouds, source = synthetic_inputs() if args.synthetic else sim_inputs()
    if not args.no_real:
        real = codec_depth.real_inputs(Cloud, _back_project)
        if real:
            clouds += real
            source += " + real depth (opencv-doc's Middlebury Aloe: SGBM, structured-light GT)"
        else:
            print(f"note: no real depth inputs ({codec_depth.OPENCV_DATA} missing; "
                  "apt-get install opencv-doc)", file=sys.stderr)  # fmt: skip
    if args.inputs:
        clouds = [c for c in clouds if c.name.startswith(tuple(args.inputs))]
    old = None
    if not args.no_v2:
        try:
            import bench.codec_v2 as old
        except ImportError as exc:
            print(f"note: no version-2 rows ({exc})", file=sys.stderr)
    budgets = [b / 1e3 for b in args.budgets_mm]
    # None (noted) without libpcl-dev/cmake/g++
    pcl = None if args.no_pcl or args.no_anchors else PclBench.load()
    rows: list[dict[str, Any]] = []
    for budget in budgets:
        for cloud in clouds:
            new = [bench_robocloud(cloud, budget, args.repeats)]
            new.append(bench_robocloud(cloud, budget, args.repeats, NumpyDecoding,
                                       "robocloud-numpy"))  # fmt: skip
            if old is not None:
                new.append(bench_robocloud(cloud, budget, args.repeats, old, "robocloud-v2"))
            if cloud.depth is not None:
                new.append(bench_organized(cloud, budget, args.repeats, "auto"))
                new.append(bench_organized(cloud, budget, args.repeats, "auto", NumpyDecoding,
                                           "robocloud-numpy"))  # fmt: skip
                if old is not None:
                    new.append(bench_organized(cloud, budget, args.repeats, "auto", old,
                                               "robocloud-v2"))  # fmt: skip
            if not args.no_anchors:
                if cloud.name.startswith("real-"):
                    new += codec_depth.anchor_rows(cloud, budget, args.repeats, _paired_ms, _row)
                new += bench_draco(cloud, budget, args.repeats)
                new.append(bench_zstd(cloud, budget, max(1, args.repeats // 3)))
                if not cloud.name.startswith("real-"):
                    new += pcl.rows(cloud, budget, args.repeats) if pcl else []
            for r in new:
                r["budget_mm"] = budget * 1e3
            rows += new
    summary = ratios(rows, budgets)
    v2 = versus_v2(rows)
    anchors = codec_depth.ratios_vs_anchors(rows)
    if args.json:
        meta = {"source": source, "repeats": args.repeats, "loadavg": os.getloadavg()}
        best = best_per_input(summary)
        out = {**meta, "rows": rows, "ratio_vs_draco": summary, "best_vs_targets": best,
               "ratio_vs_pcl": ratios_vs_pcl(rows), "v3_vs_v2": v2,
               "ratio_vs_anchors": anchors}  # fmt: skip
        print(json.dumps(out, indent=1))
        return 0
    print_table(rows, summary, source, args.repeats, os.getloadavg())
    print_summary(rows)  # PCL rows, if any
    print_extra(v2, anchors)
    return 0


def versus_v2(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Today's codec (v3, numpy rANS) against version 2 (constriction) row by row: size and
    encode CPU-time ratios (issue 16: sizes ≤ 1.03 ×, encode ≤ 1.5 ×)."""
    out = []
    for r in rows:
        if r["codec"] != "robocloud":
            continue
        old = [o for o in rows if o["codec"] == "robocloud-v2" and o["input"] == r["input"]
               and o["budget_mm"] == r["budget_mm"] and o["variant"] == r["variant"]]  # fmt: skip
        if not old:
            continue
        o = old[0]
        npy = [n for n in rows if n["codec"] == "robocloud-numpy" and n["input"] == r["input"]
               and n["budget_mm"] == r["budget_mm"] and n["variant"] == r["variant"]]  # fmt: skip
        dec_np = npy[0]["decode_cpu_ms"] / o["decode_cpu_ms"] if npy else math.nan
        out.append({
            "budget_mm": r["budget_mm"], "input": r["input"], "variant": r["variant"],
            "geometry": round(r["bpp_geometry"] / o["bpp_geometry"], 4),
            "total": round(r["bpp_total"] / o["bpp_total"], 4),
            "encode_cpu": round(r["encode_cpu_ms"] / o["encode_cpu_ms"], 3),
            "decode_cpu": round(r["decode_cpu_ms"] / o["decode_cpu_ms"], 3),
            "decode_cpu_numpy": round(dec_np, 3),
        })  # fmt: skip
    return out


def print_extra(v2: list[dict[str, Any]], anchors: list[dict[str, Any]]) -> None:
    if v2:
        print("\nv3_vs_v2 (numpy rANS / constriction, same inputs, same run: size and thread-CPU "
              "time ratios; goals: size ≤ 1.03, encode ≤ 1.5; decode_cpu: the edge's numba "
              "kernels, decode_cpu_numpy: the decoder's numpy path)")  # fmt: skip
        print("| budget_mm | input | variant | geometry | total | encode_cpu | decode_cpu "
              "| decode_cpu_numpy |")  # fmt: skip
        print("|---|---|---|---|---|---|---|---|")
        for s in v2:
            cells = [s[k] for k in ("budget_mm", "input", "variant", "geometry", "total",
                                    "encode_cpu", "decode_cpu", "decode_cpu_numpy")]  # fmt: skip
            print("| " + " | ".join(str(c) for c in cells) + " |")
    if anchors:
        print("\nratio_vs_anchors (real depth: organized geometry bpp / each anchor's, same max "
              "error; goal ≤ 0.85 × the best)")  # fmt: skip
        print("| budget_mm | input | codec | bpp | vs png16 | vs zstd19 | vs delta-zstd19 | vs rvl "
              "| vs draco | best anchor | ratio vs best | met |")  # fmt: skip
        print("|---|---|---|---|---|---|---|---|---|---|---|---|")
        for a in anchors:
            vs = a["vs"]
            cells = [a["budget_mm"], a["input"], a["codec"], a["bpp_geometry"]]
            cells += [vs.get(k, "") for k in ("png16", "zstd19", "delta-zstd19", "rvl", "draco")]
            cells += [a["best_anchor"], a["ratio_vs_best"], "yes" if a["met"] else "NO"]
            print("| " + " | ".join(str(c) for c in cells) + " |")


TARGETS = {1.0: 0.85, 5.0: 0.7}  # issue 5: geometry ≤ 0.85 × Draco at 1 mm, ≤ 0.7 × at 5 mm
TOTAL_TARGET = 0.85  # total with 8-bit colour


def best_per_input(summary: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The best robocloud variant per (budget, input), against the issue's targets."""
    out = []
    keys = dict.fromkeys((s["budget_mm"], s["input"]) for s in summary)
    for budget, name in keys:
        mine = [s for s in summary if s["budget_mm"] == budget and s["input"] == name]
        g = min(mine, key=lambda s: s["geometry"])
        t = min(mine, key=lambda s: s["total"])
        target = TARGETS.get(budget, math.nan)
        out.append({
            "budget_mm": budget, "input": name, "geometry": g["geometry"],
            "geometry_variant": g["variant"], "geometry_target": target,
            "geometry_met": g["geometry"] <= target, "total": t["total"],
            "total_variant": t["variant"], "total_met": t["total"] <= TOTAL_TARGET,
        })  # fmt: skip
    return out


def print_table(
    rows: list[dict[str, Any]],
    summary: list[dict[str, Any]],
    source: str,
    repeats: int,
    load: Any,
) -> None:
    print(f"# inputs: {source}; one thread; median of {repeats} runs; load average {load}")
    cols = ["budget_mm", "input", "codec", "variant", "resolution_mm", "points", "bpp_geometry",
            "bpp_total", "ratio", "encode_ms", "decode_ms", "encode_cpu_ms", "decode_cpu_ms",
            "max_error_mm"]  # fmt: skip
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rows:
        print("| " + " | ".join(str(r[c]) for c in cols) + " |")
    print("\nratio_vs_draco (robocloud bpp / best Draco bpp within the same error budget)")
    print("| budget_mm | input | variant | geometry | total | draco geometry | draco total |")
    print("|---|---|---|---|---|---|---|")
    for s in summary:
        cells = [s[k] for k in ("budget_mm", "input", "variant", "geometry", "total")]
        cells += [s["draco_geometry_variant"], s["draco_total_variant"]]
        print("| " + " | ".join(str(c) for c in cells) + " |")
    print("\nbest robocloud variant per input vs the targets (geometry 0.85 @ 1 mm, 0.7 @ 5 mm; "
          "total with 8-bit colour 0.85)")  # fmt: skip
    print("| budget_mm | input | geometry | variant | met | total | variant | met |")
    print("|---|---|---|---|---|---|---|---|")
    for b in best_per_input(summary):
        cells = [b["budget_mm"], b["input"], b["geometry"], b["geometry_variant"],
                 "yes" if b["geometry_met"] else "NO", b["total"], b["total_variant"],
                 "yes" if b["total_met"] else "NO"]  # fmt: skip
        print("| " + " | ".join(str(c) for c in cells) + " |")


if __name__ == "__main__":
    raise SystemExit(main())
