"""The recorded frame against x86_64's committed output (tests/agent/data/
recorded_frame_x86_64.json), the reference `make test-arm64` compares the arm64 root with: here
it must pass as committed, and fail when the committed objects or payloads differ."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.agent import frame_digest as fd

REC = fd.HERE / "data" / "recorded_frame"


def test_this_machine_matches_the_committed_output() -> None:
    """Fails after a change of perception or of the codec's bytes until the file is rewritten
    (`python tests/agent/frame_digest.py --write` on x86_64) — deliberately."""
    ok, report = fd.check_expected(fd.EXPECTED, REC)
    assert ok, report
    assert report["same_points"] == 1.0 and len(report["objects"]) == 3  # type: ignore[arg-type]


@pytest.mark.parametrize("damage", ["payload", "points"])
def test_a_different_reference_fails_the_check(tmp_path: Path, damage: str) -> None:
    want = json.loads(fd.EXPECTED.read_text())
    obj = want["objects"][0]
    if damage == "payload":
        obj["octree_sha256"] = "0" * 64
    else:  # 1 % of the points moved out of the first object: below the 99.9 % bar
        n = max(1, len(obj["runs"]) // 10)
        obj["runs"] = obj["runs"][n:]
    path = tmp_path / "expected.json"
    path.write_text(json.dumps(want))
    ok, report = fd.check_expected(path, REC)
    assert not ok
    if damage == "payload":
        assert report["codec_differs"] == ["object 0 octree"]
    else:
        assert report["same_points"] < fd.SAME_POINTS  # type: ignore[operator]
