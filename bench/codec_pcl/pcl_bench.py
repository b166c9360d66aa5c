"""PCL's octree compression profiles as rows of bench/codec.py (issue 5).

Builds bench/codec_pcl/codec_pcl.cpp (PCL's `pcl::io::OctreePointCloudCompression<PointXYZRGB>`)
against Debian's libpcl-dev into build/codec_pcl/ at bench time (never part of `make test`), runs
it on each cloud and measures the decoded clouds the way bench/codec.py does: max error = the
symmetric Hausdorff distance (m → mm) between decoded and input points; bits per point are over
the INPUT point count; times are the C++ medians of `repeats` fresh encoders/decoders (one
thread; process start and file I/O excluded).

Rows per (cloud, error budget), `codec` = "pcl":
- the 12 named profiles (`variant` = PCL's enum name), measured as they are, `within_budget`
  says whether their max error fits. WITH_COLOR profiles have `bpp_total` from the profile and
  `bpp_geometry` from the same geometry settings with colour coding off (PCL codes both in one
  stream);
- `manual-voxel-…`: MANUAL_CONFIGURATION with voxel-grid coding (one point per occupied voxel,
  colour averaged per voxel) at the coarsest octree resolution tried whose measured max error
  fits the budget; `decoded_points` is then below `points`;
- `manual-detail-…`: point-detail coding (every point kept, coded to `point_resolution` inside its
  voxel, 8-bit colour lossless) at the coarsest point resolution tried that fits, with the octree
  resolution (a multiple of it) that gives the smallest geometry.
Each manual setting appears with 8-bit colour (`-rgb8`) and without (`-nocolour`).

    .venv/bin/python bench/codec_pcl/pcl_bench.py [--synthetic] [--repeats 3] [--json]
"""

from __future__ import annotations

import glob
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
BUILD_DIR = ROOT / "build" / "codec_pcl"
RAW_BYTES_PER_POINT = 15  # 3 × float32 + 3 × uint8, as bench/codec.py
LEVELS = [f"{r}_RES_{m}_COMPRESSION" for m in ("ONLINE", "OFFLINE") for r in ("LOW", "MED", "HIGH")]
PROFILES = [f"{lv}_{c}" for lv in LEVELS for c in ("WITHOUT_COLOR", "WITH_COLOR")]
VOXEL_FACTORS = (0.9, 0.95, 0.98, 1.0, 1.05, 1.1, 1.2, 1.35, 1.5, 1.75, 2.0)  # × 2·budget/√3
DETAIL_FACTORS = (0.9, 0.95, 1.0, 1.05, 1.1, 1.2, 1.35, 1.5)  # × budget/√3 (truncation bound)
DETAIL_OCTREE_MULTIPLES = (2, 4, 8, 16, 32, 64)  # octree resolution / point resolution (≤ 127)


class CloudLike(Protocol):
    """What bench/codec.py's Cloud provides: points (N,3) m, colours (N,3) uint8."""

    name: str
    points: F64
    colors: U8


class PclUnavailable(RuntimeError):
    """libpcl-dev, cmake or a C++ compiler is missing, or the tool did not build."""


@dataclass(frozen=True)
class Run:
    """One configuration's result: the tool's JSON line and the decoded cloud."""

    stats: dict[str, Any]
    points: F64
    colors: U8


def unavailable_reason() -> str | None:
    """None when the PCL tool can be built here, else why not (one line)."""
    if not glob.glob("/usr/include/pcl-*/pcl/compression/octree_pointcloud_compression.h"):
        return "libpcl-dev not installed (no pcl/compression/octree_pointcloud_compression.h)"
    if shutil.which("cmake") is None:
        return "cmake not found"
    if shutil.which("c++") is None and shutil.which("g++") is None:
        return "no C++ compiler (c++/g++) found"
    return None


def build(build_dir: Path = BUILD_DIR) -> Path:
    """Configure and build the tool once (cmake Release); the executable's path."""
    exe = build_dir / "codec_pcl"
    src = HERE / "codec_pcl.cpp"
    if exe.exists() and exe.stat().st_mtime >= src.stat().st_mtime:
        return exe
    reason = unavailable_reason()
    if reason is not None:
        raise PclUnavailable(reason)
    build_dir.mkdir(parents=True, exist_ok=True)
    for cmd in (
        ["cmake", "-S", str(HERE), "-B", str(build_dir), "-DCMAKE_BUILD_TYPE=Release"],
        ["cmake", "--build", str(build_dir)],
    ):
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            tail = (res.stderr or res.stdout).strip().splitlines()[-3:]
            raise PclUnavailable(f"{' '.join(cmd[:2])} failed: {' | '.join(tail)}")
    return exe


def _write_cloud(path: Path, points: F64, colors: U8) -> None:
    n = points.shape[0]
    with path.open("wb") as f:
        f.write(np.uint32(n).astype("<u4").tobytes())
        f.write(np.ascontiguousarray(points, dtype="<f4").tobytes())
        f.write(np.ascontiguousarray(colors, dtype=np.uint8).tobytes())


def _read_cloud(path: Path) -> tuple[F64, U8]:
    raw = path.read_bytes()
    n = int(np.frombuffer(raw[:4], dtype="<u4")[0])
    if len(raw) != 4 + 15 * n:
        raise PclUnavailable(f"{path}: {len(raw)} bytes for {n} points")
    pts = np.frombuffer(raw[4 : 4 + 12 * n], dtype="<f4").reshape(n, 3).astype(np.float64)
    cols = np.frombuffer(raw[4 + 12 * n :], dtype=np.uint8).reshape(n, 3).copy()
    return pts, cols


def run(exe: Path, points: F64, colors: U8, configs: list[str], repeats: int) -> list[Run]:
    """Encode + decode `points` with every config; one Run per config, in order."""
    with tempfile.TemporaryDirectory(prefix="codec_pcl_") as tmp:
        src = Path(tmp) / "cloud.bin"
        _write_cloud(src, points, colors)
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        res = subprocess.run(
            [str(exe), str(src), tmp, str(repeats), *configs],
            capture_output=True, text=True, env=env,
        )  # fmt: skip
        if res.returncode != 0:
            raise PclUnavailable(f"codec_pcl exited {res.returncode}: {res.stderr.strip()}")
        lines = [json.loads(line) for line in res.stdout.splitlines() if line.startswith("{")]
        if len(lines) != len(configs):
            raise PclUnavailable(f"codec_pcl printed {len(lines)} results for {len(configs)}")
        return [Run(st, *_read_cloud(Path(tmp) / f"{i}.bin")) for i, st in enumerate(lines)]


def hausdorff(a: F64, b: F64) -> float:
    """Symmetric Hausdorff distance (m), as bench/codec.py measures max decoded error."""
    from scipy.spatial import cKDTree

    if a.shape[0] == 0 or b.shape[0] == 0:
        return 0.0 if a.shape[0] == b.shape[0] else math.inf
    return float(max(cKDTree(a).query(b)[0].max(), cKDTree(b).query(a)[0].max()))


def manual(point_res: float, octree_res: float, voxel: bool, colour: bool) -> str:
    """The tool's MANUAL_CONFIGURATION string (8-bit colour when colour is on)."""
    return f"manual:{point_res:.9g}:{octree_res:.9g}:{int(voxel)}:{int(colour)}:8"


def _row(
    cloud: CloudLike, variant: str, geom: Run, full: Run, err: float, budget: float
) -> dict[str, Any]:
    """A bench/codec.py row (same keys, plus PCL's settings and the decoded point count)."""
    n = cloud.points.shape[0]
    st = full.stats
    step = st["octree_resolution"] if st["voxel_grid"] else st["point_resolution"]
    return {
        "input": cloud.name,
        "codec": "pcl",
        "variant": variant,
        "resolution_mm": round(step * 1e3, 4),
        "points": n,
        "bpp_geometry": round(geom.stats["bytes"] * 8 / n, 3),
        "bpp_total": round(st["bytes"] * 8 / n, 3),
        "ratio": round(RAW_BYTES_PER_POINT * n / st["bytes"], 2),
        "encode_ms": round(st["encode_ms"], 2),
        "decode_ms": round(st["decode_ms"], 2),
        "encode_cpu_ms": round(st["encode_cpu_ms"], 2),
        "decode_cpu_ms": round(st["decode_cpu_ms"], 2),
        "max_error_mm": round(err * 1e3, 4),
        "decoded_points": st["decoded_points"],
        "within_budget": bool(err <= budget),
        "voxel_grid": st["voxel_grid"],
        "colour_bits": st["colour_bits"] if st["colour"] else 0,
        "point_resolution_mm": round(st["point_resolution"] * 1e3, 4),
        "octree_resolution_mm": round(st["octree_resolution"] * 1e3, 4),
    }


_PROFILE_CACHE: dict[tuple[str, int, int], list[tuple[str, Run, Run, float]]] = {}


def _profiles(exe: Path, cloud: CloudLike, repeats: int) -> list[tuple[str, Run, Run, float]]:
    """(name, geometry-only run, full run, max error m) per named profile; cached per cloud."""
    key = (cloud.name, cloud.points.shape[0], repeats)
    if key not in _PROFILE_CACHE:
        named = run(exe, cloud.points, cloud.colors, PROFILES, repeats)
        runs = dict(zip(PROFILES, named, strict=True))
        with_colour = [p for p in PROFILES if p.endswith("_WITH_COLOR")]
        geo_cfg = [
            manual(s["point_resolution"], s["octree_resolution"], s["voxel_grid"], False)
            for s in (runs[p].stats for p in with_colour)
        ]
        geo = dict(zip(with_colour, run(exe, cloud.points, cloud.colors, geo_cfg, 1), strict=True))
        out = []
        for p in PROFILES:
            err = hausdorff(runs[p].points, cloud.points)
            out.append((p, geo.get(p, runs[p]), runs[p], err))
        _PROFILE_CACHE[key] = out
    return _PROFILE_CACHE[key]


def _coarsest(
    exe: Path, cloud: CloudLike, configs: list[str], budget: float
) -> tuple[int, float] | None:
    """Index and error of the last config (ordered fine → coarse) before the first that exceeds
    the budget, measured without timing; None when even the finest exceeds it."""
    best: tuple[int, float] | None = None
    for i, r in enumerate(run(exe, cloud.points, cloud.colors, configs, 1)):
        err = hausdorff(r.points, cloud.points)
        if err > budget:
            break
        best = (i, err)
    return best


def _manual_rows(
    exe: Path, cloud: CloudLike, budget: float, repeats: int, name: str, pt: float, oc: float,
    voxel: bool, err: float,
) -> list[dict[str, Any]]:  # fmt: skip
    geo, full = run(
        exe, cloud.points, cloud.colors,
        [manual(pt, oc, voxel, False), manual(pt, oc, voxel, True)], repeats,
    )  # fmt: skip
    return [
        _row(cloud, f"{name}-rgb8", geo, full, err, budget),
        _row(cloud, f"{name}-nocolour", geo, geo, err, budget),
    ]


def pcl_rows(
    cloud: CloudLike, budget: float, repeats: int, exe: Path | None = None
) -> list[dict[str, Any]]:
    """All PCL rows for one cloud at one max-error budget (m); see the module docstring.

    Raises PclUnavailable when the tool cannot be built or run."""
    exe = exe or build()
    rows = [
        _row(cloud, name, geo, full, err, budget)
        for name, geo, full, err in _profiles(exe, cloud, repeats)
    ]
    # voxel grid: one point per voxel at its centre, error up to half the voxel diagonal
    bound = 2 * budget / math.sqrt(3)
    octs = [f * bound for f in VOXEL_FACTORS]
    found = _coarsest(exe, cloud, [manual(o, o, True, False) for o in octs], budget)
    if found is not None:
        o = octs[found[0]]
        rows += _manual_rows(
            exe, cloud, budget, repeats, f"manual-voxel-oct{o * 1e3:.3f}mm", o, o, True, found[1]
        )
    # point detail: offsets truncated to the point resolution, error up to √3 × it
    pts = [f * budget / math.sqrt(3) for f in DETAIL_FACTORS]
    found = _coarsest(exe, cloud, [manual(p, 8 * p, False, False) for p in pts], budget)
    if found is not None:
        p = pts[found[0]]
        sizes = run(
            exe, cloud.points, cloud.colors,
            [manual(p, k * p, False, False) for k in DETAIL_OCTREE_MULTIPLES], 1,
        )  # fmt: skip
        k = DETAIL_OCTREE_MULTIPLES[int(np.argmin([r.stats["bytes"] for r in sizes]))]
        rows += _manual_rows(
            exe, cloud, budget, repeats, f"manual-detail-pt{p * 1e3:.3f}mm-oct{k}x",
            p, k * p, False, found[1],
        )  # fmt: skip
    return rows


class PclBench:
    """bench/codec.py's hook: the built tool, and rows that never stop the bench."""

    def __init__(self, exe: Path) -> None:
        self.exe = exe

    @classmethod
    def load(cls) -> PclBench | None:
        """Build the tool; None (and a note on stderr) when PCL is not usable here."""
        try:
            return cls(build())
        except (PclUnavailable, OSError) as e:
            print(f"# PCL octree rows skipped: {e}", file=sys.stderr)
            return None

    def rows(self, cloud: CloudLike, budget: float, repeats: int) -> list[dict[str, Any]]:
        """pcl_rows(), or [] with a note on stderr when the tool fails on this cloud."""
        try:
            return pcl_rows(cloud, budget, repeats, self.exe)
        except (PclUnavailable, OSError, ValueError) as e:
            print(f"# PCL rows for {cloud.name} at {budget * 1e3:g} mm skipped: {e}",
                  file=sys.stderr)  # fmt: skip
            return []


def ratios_vs_pcl(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """robocloud bpp / the best PCL row within the same budget that decodes every point (voxel-
    grid rows merge points and are left out), geometry and total (over rows with colour), per
    (budget, input, robocloud variant). Rows need bench/codec.py's `budget_mm`."""
    out = []
    keys = dict.fromkeys((r["budget_mm"], r["input"]) for r in rows)
    for budget, name in keys:
        same = [r for r in rows if r["budget_mm"] == budget and r["input"] == name]
        pcl = [
            r for r in same
            if r["codec"] == "pcl" and r["within_budget"] and r["decoded_points"] == r["points"]
        ]  # fmt: skip
        if not pcl:
            continue
        g = min(pcl, key=lambda r: (r["bpp_geometry"], r["colour_bits"]))  # the no-colour row
        coloured = [r for r in pcl if r["colour_bits"] > 0]
        t = min(coloured, key=lambda r: r["bpp_total"]) if coloured else None
        for r in (r for r in same if r["codec"] == "robocloud"):
            out.append({
                "input": name, "budget_mm": budget, "variant": r["variant"],
                "geometry": round(r["bpp_geometry"] / g["bpp_geometry"], 3),
                "pcl_geometry_variant": g["variant"],
                "total": round(r["bpp_total"] / t["bpp_total"], 3) if t else None,
                "pcl_total_variant": t["variant"] if t else None,
            })  # fmt: skip
    return out


def print_summary(rows: list[dict[str, Any]]) -> None:
    """bench/codec.py's PCL tables (markdown): the PCL rows with their decoded point counts and
    whether they fit the budget, then ratio_vs_pcl. Prints nothing without PCL rows."""
    pcl = [r for r in rows if r["codec"] == "pcl"]
    if not pcl:
        return
    cols = ["budget_mm", "input", "variant", "points", "decoded_points", "bpp_geometry",
            "bpp_total", "encode_cpu_ms", "decode_cpu_ms", "max_error_mm",
            "within_budget"]  # fmt: skip
    print("\nPCL rows: decoded point count (voxel-grid coding merges points) and budget check")
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in pcl:
        print("| " + " | ".join(str(r[c]) for c in cols) + " |")
    print_ratios(ratios_vs_pcl(rows))


def print_ratios(summary: list[dict[str, Any]]) -> None:
    """The ratio_vs_pcl table (markdown)."""
    print("\nratio_vs_pcl (robocloud bpp / best PCL bpp within the same error budget, PCL rows "
          "that decode every point)")  # fmt: skip
    print("| budget_mm | input | variant | geometry | total | pcl geometry | pcl total |")
    print("|---|---|---|---|---|---|---|")
    for s in summary:
        keys = ("budget_mm", "input", "variant", "geometry", "total", "pcl_geometry_variant",
                "pcl_total_variant")  # fmt: skip
        print("| " + " | ".join(str(s[k]) for k in keys) + " |")


COLUMNS = ["budget_mm", "input", "variant", "resolution_mm", "points", "decoded_points",
           "bpp_geometry", "bpp_total", "ratio", "encode_ms", "decode_ms", "encode_cpu_ms",
           "decode_cpu_ms", "max_error_mm", "within_budget"]  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Only the PCL rows, on bench/codec.py's inputs."""
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--synthetic", action="store_true", help="codec's synthetic frame, no sim")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--budgets-mm", type=float, nargs="+", default=[1.0, 5.0])
    ap.add_argument("--inputs", nargs="*", help="only these input names")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_codec", ROOT / "bench" / "codec.py")
    assert spec is not None and spec.loader is not None
    bench_codec: Any = importlib.util.module_from_spec(spec)  # bench/codec.py: the same inputs
    sys.modules["bench_codec"] = bench_codec  # dataclasses look their module up there
    spec.loader.exec_module(bench_codec)

    clouds, source = bench_codec.synthetic_inputs() if args.synthetic else bench_codec.sim_inputs()
    clouds = [c for c in clouds if not args.inputs or c.name in args.inputs]
    rows = []
    for b in args.budgets_mm:
        for c in clouds:
            for r in pcl_rows(c, b / 1e3, args.repeats):
                rows.append({"budget_mm": b, **r})
    if args.json:
        print(json.dumps({"source": source, "repeats": args.repeats, "rows": rows}, indent=1))
        return 0
    print(f"# inputs: {source}; PCL one thread; median of {args.repeats}; "
          f"load average {os.getloadavg()}")  # fmt: skip
    print("| " + " | ".join(COLUMNS) + " |")
    print("|" + "---|" * len(COLUMNS))
    for r in rows:
        print("| " + " | ".join(str(r[k]) for k in COLUMNS) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
