"""Putting a trained model in place: `--model-dir OUT` is a symlink into `OUT.versions/`.

    OUT -> OUT.versions/v0003          the active model (what the edge config's model_dir names)
    OUT.versions/v0001, v0002, ...     earlier models, kept for rollback
    OUT.versions/rejected-v0004        a candidate that failed the held-out check
    OUT.versions/history.json          [{version, path, active, swapped, report}]

A candidate is written to `OUT.versions/.tmp-vNNNN`, fsynced, renamed, and OUT re-pointed with
the knowledge loop's atomic swap (`edge_server.knowledge.swap.point_symlink`). It goes live only
if the old classes' held-out accuracy did not fall by more than the tolerance (as the
retrainer's check); otherwise it is kept as `rejected-vNNNN` and OUT is untouched.
`rollback(OUT)` re-points OUT at the previous swapped-in version. A running edge daemon keeps
the model it loaded; restart it (`systemctl restart robocloud-edge`) to use the new one.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

from edge_server.errors import TrainingError
from edge_server.knowledge.swap import fsync_dir, fsync_tree, point_symlink


def versions_dir(out: Path) -> Path:
    return out.with_name(out.name + ".versions")


def history(out: Path) -> list[dict[str, Any]]:
    p = versions_dir(out) / "history.json"
    if not p.is_file():
        return []
    h: list[dict[str, Any]] = json.loads(p.read_text())
    return h


def _write_history(out: Path, h: list[dict[str, Any]]) -> None:
    p = versions_dir(out) / "history.json"
    tmp = p.with_suffix(".tmp")
    tmp.write_text(json.dumps(h, indent=1) + "\n")
    with open(tmp, "rb") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, p)


def check_target(out: Path) -> None:
    """OUT must be absent or a link this module made (a plain directory is never replaced)."""
    if out.exists() and not out.is_symlink():
        raise TrainingError(
            f"{out}: exists and is not a model link made by robocloud train (a plain directory "
            "is never overwritten): give a new --model-dir, e.g. models/mine"
        )


def new_candidate(out: Path) -> tuple[int, Path]:
    """(version number, empty temporary directory to write the candidate into)."""
    check_target(out)
    vd = versions_dir(out)
    vd.mkdir(parents=True, exist_ok=True)
    number = max((int(m["version"]) for m in history(out)), default=0) + 1
    tmp = vd / f".tmp-v{number:04d}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    return number, tmp


def commit(out: Path, number: int, tmp: Path, swap: bool, report: dict[str, Any]) -> Path:
    """Rename the candidate into place and, when `swap`, point OUT at it atomically."""
    vd = versions_dir(out)
    final = vd / (f"v{number:04d}" if swap else f"rejected-v{number:04d}")
    shutil.rmtree(final, ignore_errors=True)
    fsync_tree(tmp)
    os.rename(tmp, final)
    fsync_dir(vd)
    h = history(out)
    if swap:
        for m in h:
            m["active"] = False
    h.append({"version": number, "path": str(final), "active": swap, "swapped": swap,
              "report": report})  # fmt: skip
    _write_history(out, h)
    if swap:
        point_symlink(out, final)
    return final


def rollback(out: Path) -> Path:
    """Point OUT at the swapped-in version before the active one; returns its path."""
    h = history(out)
    active = next((m for m in h if m["active"]), None)
    if active is None:
        raise TrainingError(f"{out}: no active model recorded in {versions_dir(out)}")
    before = [m for m in h if m["swapped"] and m["version"] < active["version"]]
    if not before:
        raise TrainingError(f"{out}: {Path(active['path']).name} is the first model: nothing to "
                            "roll back to (the base model is never replaced)")  # fmt: skip
    target = before[-1]
    from edge_server.recognition.recognizer import Recognizer

    Recognizer.from_model_dir(Path(target["path"]))  # refuse to point at a broken model
    for m in h:
        m["active"] = m["version"] == target["version"]
    _write_history(out, h)
    point_symlink(out, Path(target["path"]))
    return Path(target["path"])
