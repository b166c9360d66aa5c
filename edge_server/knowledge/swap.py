"""Atomic model swaps: a model directory is written aside, fsynced, renamed into place, and a
symlink is re-pointed with one `os.replace` — a reader sees the old model or the new one, never a
half-written one, and a crash at any step leaves the link on a complete model.

Used by the knowledge loop's retrainer (`models_root/current`, retrain.py) and by
`robocloud train --meshes` / `robocloud label` (`--model-dir OUT` is such a link into
`OUT.versions/`, edge_server/training/install.py).
"""

from __future__ import annotations

import os
from pathlib import Path


def fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(path: Path) -> None:
    """fsync every file directly in `path`, then the directory itself."""
    for p in path.iterdir():
        if p.is_file():
            with open(p, "rb") as fh:
                os.fsync(fh.fileno())
    fsync_dir(path)


def point_symlink(link: Path, target: Path) -> None:
    """Make `link` a symlink to `target` (absolute) atomically, replacing an older link."""
    tmp = link.with_name(f".{link.name}.tmp")
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    os.symlink(os.path.abspath(target), tmp)
    os.replace(tmp, link)
    fsync_dir(link.parent)
