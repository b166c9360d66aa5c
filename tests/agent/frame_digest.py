"""One recorded frame through the agent's perception and codec; prints one JSON line with a digest.

    python tests/agent/frame_digest.py [RECORDING_DIR]
    python tests/agent/frame_digest.py --check [EXPECTED_JSON]   # against x86_64's committed output
    python tests/agent/frame_digest.py --write [EXPECTED_JSON]   # (re)write it (on x86_64)

Run as a file (not `-m`), so that `agent`, `firmware_bridge` and `lcmtypes` come from whatever
environment runs it — the fresh robot venv of tests/test_agent_install.py, the dev venv, or later
an arm64 root. Output: where `agent` was imported from, the objects found (pixels each), the
payload size of each object (the organized codec the agent sends, and the octree codec), and the
SHA-256 over the object masks and all payloads.

`--check` compares with x86_64's committed output (`data/recorded_frame_x86_64.json`: each
object's pixels as runs, and the SHA-256 of its organized and octree payloads): perception must
put ≥ 99.9 % of the points in the same objects (floating point may differ across NEON/AVX), and
the codec, run on the *committed* object masks (so its input is the same whatever perception
did), must give byte-identical payloads. Exit 0 and one JSON line when both hold, else exit 1
naming what differs. Regenerate the file with `--write` on x86_64 after a deliberate change of
perception or of the codec's stream (e.g. a codec version bump).
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from pathlib import Path

import numpy as np

from agent.config import LinkConfig, PerceptionConfig
from agent.perception import segment
from firmware_bridge.camera.replay import ReplayCamera
from lcmtypes.codec import encode as encode_cloud
from lcmtypes.codec import encode_organized

HERE = Path(__file__).resolve().parent
EXPECTED = HERE / "data" / "recorded_frame_x86_64.json"
SAME_POINTS = 0.999  # the fraction of object points that must land in the same objects


def _payloads(frame: object, mask: np.ndarray) -> tuple[bytes, bytes]:
    """The organized payload the agent sends for an object mask, and the octree payload of its
    back-projected points (plain IEEE arithmetic, identical on every platform)."""
    step = LinkConfig().codec_resolution_m
    depth, color, k = frame.depth, frame.color, frame.intrinsics  # type: ignore[attr-defined]
    organized = encode_organized(
        depth, color, intrinsics=k, mask=mask, max_error=step * math.sqrt(3.0) / 2.0
    )
    v, u = np.nonzero(mask)
    z = depth[v, u].astype(np.float64)
    pts = np.stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z], axis=1)
    return organized, encode_cloud(pts, color[v, u], resolution=step)


def _runs(index: np.ndarray) -> list[list[int]]:
    idx = np.sort(np.asarray(index, np.int64))
    if idx.shape[0] == 0:
        return []
    cut = np.flatnonzero(np.diff(idx) != 1) + 1
    starts = idx[np.r_[0, cut]]
    ends = idx[np.r_[cut - 1, idx.shape[0] - 1]]
    return [[int(a), int(b - a + 1)] for a, b in zip(starts, ends, strict=True)]


def _from_runs(runs: list[list[int]]) -> np.ndarray:
    if not runs:
        return np.zeros(0, np.int64)
    return np.concatenate([np.arange(a, a + n) for a, n in runs]).astype(np.int64)


def _sha(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


def write_expected(path: Path, rec: Path) -> dict[str, object]:
    frame = ReplayCamera(rec, loop=False).read()
    seg = segment(frame, PerceptionConfig())
    objects = []
    for obj in seg.objects:
        mask = np.zeros(frame.depth.size, dtype=bool)
        mask[obj.pixel_index] = True
        organized, octree = _payloads(frame, mask.reshape(frame.depth.shape))
        objects.append(
            {
                "pixels": int(obj.n_points),
                "runs": _runs(obj.pixel_index),
                "organized_sha256": _sha(organized),
                "octree_sha256": _sha(octree),
            }
        )
    out = {"note": "x86_64 output of tests/agent/frame_digest.py --write", "objects": objects}
    path.write_text(json.dumps(out) + "\n")
    return out


def check_expected(path: Path, rec: Path) -> tuple[bool, dict[str, object]]:
    """(passed, report): perception's points against the committed objects, and the codec's
    payloads on the committed masks."""
    want = json.loads(path.read_text())
    frame = ReplayCamera(rec, loop=False).read()
    seg = segment(frame, PerceptionConfig())
    mine = [np.sort(np.asarray(o.pixel_index, np.int64)) for o in seg.objects]
    theirs = [_from_runs(o["runs"]) for o in want["objects"]]
    same = 0  # points in the same object on both sides (each committed object's best match)
    for t in theirs:
        same += max((np.intersect1d(t, m, assume_unique=True).shape[0] for m in mine), default=0)
    total = max(sum(t.shape[0] for t in theirs), sum(m.shape[0] for m in mine), 1)
    frac = same / total
    bad_codec = []
    for i, (o, t) in enumerate(zip(want["objects"], theirs, strict=True)):
        mask = np.zeros(frame.depth.size, dtype=bool)
        mask[t] = True
        organized, octree = _payloads(frame, mask.reshape(frame.depth.shape))
        if _sha(organized) != o["organized_sha256"]:
            bad_codec.append(f"object {i} organized")
        if _sha(octree) != o["octree_sha256"]:
            bad_codec.append(f"object {i} octree")
    report: dict[str, object] = {
        "objects": [int(m.shape[0]) for m in mine],
        "expected_objects": [int(t.shape[0]) for t in theirs],
        "same_points": round(frac, 6),
        "codec_differs": bad_codec,
    }
    return frac >= SAME_POINTS and not bad_codec and len(mine) == len(theirs), report


def main(argv: list[str]) -> int:
    rec = HERE / "data" / "recorded_frame"
    if argv and argv[0] in ("--check", "--write"):
        path = Path(argv[1]) if len(argv) > 1 else EXPECTED
        if argv[0] == "--write":
            write_expected(path, rec)
            print(json.dumps({"wrote": str(path)}))
            return 0
        ok, report = check_expected(path, rec)
        print(json.dumps({"passed": ok, **report}))
        return 0 if ok else 1
    rec = Path(argv[0]) if argv else rec
    frame = ReplayCamera(rec, loop=False).read()
    seg = segment(frame, PerceptionConfig())
    step = LinkConfig().codec_resolution_m
    h = hashlib.sha256()
    objects = []
    for obj in seg.objects:
        mask = np.zeros(frame.depth.size, dtype=bool)
        mask[obj.pixel_index] = True
        organized = encode_organized(
            frame.depth,
            frame.color,
            intrinsics=frame.intrinsics,
            mask=mask.reshape(frame.depth.shape),
            max_error=step * math.sqrt(3.0) / 2.0,
        )
        octree = encode_cloud(obj.points_cam, obj.colors, resolution=step)
        h.update(np.sort(np.asarray(obj.pixel_index, dtype=np.int64)).tobytes())
        h.update(organized)
        h.update(octree)
        objects.append({"pixels": int(obj.n_points), "organized_bytes": len(organized),
                        "octree_bytes": len(octree)})  # fmt: skip
    import agent

    print(
        json.dumps(
            {
                "agent_from": str(Path(agent.__file__).resolve().parent),
                "objects": objects,
                "sha256": h.hexdigest(),
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
