"""`make test-arm64` (scripts/test_arm64.sh) fails loudly, never skips, when it cannot build
its Debian root: an unreachable mirror gives exit 1 and a message naming the mirror. (The full
run is CI's `make test-arm64` itself, minutes long.)"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("debootstrap") is None,
    reason="needs root and debootstrap (as make test-arm64 does)",
)
def test_unreachable_debian_mirror_is_a_clear_failure(tmp_path: Path) -> None:
    mirror = "http://127.0.0.1:9/debian"  # discard port: connection refused at once
    env = dict(os.environ, ROBOCLOUD_ARM64_CACHE=str(tmp_path / "cache"),
               ROBOCLOUD_DEBIAN_MIRROR=mirror)  # fmt: skip
    out = subprocess.run(
        ["bash", str(ROOT / "scripts" / "test_arm64.sh")],
        capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert out.returncode == 1, out.stderr[-2000:]
    assert f"FAILED: debootstrap could not build the bookworm arm64 root from {mirror}" in (
        out.stderr
    ), out.stderr[-2000:]
    assert not (tmp_path / "cache" / "arm64-bookworm").exists()
