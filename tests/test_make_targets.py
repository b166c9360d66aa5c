"""Every script the Makefile runs exists (`make bench` once named a missing bench/run_all.py), and
`make test` keeps the aarch64 wheel check of the robot install."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _recipes() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    target = ""
    for line in (ROOT / "Makefile").read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9_.-]+):(?!=)(.*)$", line)
        if m:
            target = m.group(1)
            out[target] = [m.group(2)]
        elif line.startswith("\t") and target:
            out[target].append(line.strip())
    return out


def test_every_python_script_the_makefile_runs_exists() -> None:
    scripts = {
        (target, path)
        for target, lines in _recipes().items()
        for line in lines
        for path in re.findall(r"\$\(PY\)\s+([\w./-]+\.py)", line)
    }
    assert ("bench", "bench/run_all.py") in scripts
    missing = [(t, p) for t, p in sorted(scripts) if not (ROOT / p).is_file()]
    assert not missing, f"Makefile targets run scripts that do not exist: {missing}"


def test_make_test_includes_the_arm_wheel_check() -> None:
    recipes = _recipes()
    assert "arm-wheels" in recipes["test"][0].split()
    assert any("scripts/check_arm_wheels.py" in ln for ln in recipes["arm-wheels"])


def test_ci_runs_the_readme_test_command_then_the_arm64_target() -> None:
    """`.ci/run` runs `make test` (the README's command) first, then `make test-arm64`."""
    lines = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text().splitlines()]
    cmds = [ln for ln in lines if ln.startswith("make ")]
    assert cmds == ["make test", "make test-arm64"], cmds
    assert any("scripts/test_arm64.sh" in ln for ln in _recipes()["test-arm64"])
