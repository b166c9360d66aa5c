"""`robocloud train --meshes` (issue 19): bad input is one line each and writes nothing; a class
of 5 generated meshes (5 formats) is added incrementally — only its meshes rendered, cached by
content hash, the old classes' held-out accuracy kept, leave-one-mesh-out for the new class —
swapped in atomically with rollback; a learned label's exemplars are merged; `robocloud
classes` says what the model knows."""

from __future__ import annotations

import contextlib
import io
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.deps import require
from tests.edge_server.byo_support import write_dumbbells

ROOT = Path(__file__).resolve().parents[2]
VIEWS = "16"  # training views per mesh in these tests (the default is 80)


def _cli(argv: list[str]) -> tuple[int, str, str]:
    from edge_server.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def _box_file(path: Path, size: float) -> None:
    import trimesh

    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.creation.box((size, size, size)).export(path)


def test_bad_input_one_line_each_and_no_model(tmp_path: Path) -> None:
    root = tmp_path / "meshes"
    (root / "empty").mkdir(parents=True)
    (root / "empty" / "README.txt").write_text("no meshes here")
    _box_file(root / "giant" / "g.obj", 50.0)
    (root / "giant" / "class.toml").write_text('units = "m"\n')
    _box_file(root / "tiny" / "t.stl", 20.0)  # 20 units: taken as mm -> 2 cm, far too small
    (root / "hollow").mkdir()
    (root / "hollow" / "h.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")  # no faces
    (root / "Bad Name").mkdir()
    _box_file(root / "Bad Name" / "b.obj", 0.2)
    _box_file(root / "typo" / "x.ply", 0.2)
    (root / "typo" / "class.toml").write_text("sise_m = 0.2\n")
    out = tmp_path / "model"
    rc, _o, err = _cli(["train", "--meshes", str(root), "--model-dir", str(out),
                        "--cache", str(tmp_path / "cache")])  # fmt: skip
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 6, err
    for needle in ("empty: no meshes", "g.obj: far too large", "t.stl: far too small",
                   "h.obj has no triangles", "Bad Name: the folder name is the label",
                   "unknown keys ['sise_m']"):  # fmt: skip
        assert sum(needle in ln for ln in lines) == 1, (needle, err)
    assert not out.exists() and not out.with_name("model.versions").exists()
    assert not (tmp_path / "cache").exists()  # nothing rendered


def test_a_plain_directory_is_never_overwritten(tmp_path: Path) -> None:
    write_dumbbells(tmp_path / "m" / "dumbbell", 1)
    (tmp_path / "plain").mkdir()
    rc, _o, err = _cli(["train", "--meshes", str(tmp_path / "m"), "--model-dir",
                        str(tmp_path / "plain")])  # fmt: skip
    assert rc == 2 and "is not a model link" in err


def test_a_mesh_that_renders_no_valid_view(tmp_path: Path) -> None:
    require("open3d", "sim")
    import trimesh

    root = tmp_path / "meshes"
    (root / "sheet").mkdir(parents=True)
    trimesh.creation.box((0.3, 0.3, 0.002)).export(root / "sheet" / "paper.obj")  # on the floor
    argv = ["train", "--meshes", str(root), "--model-dir", str(tmp_path / "out"), "--views", "4"]
    rc, _o, err = _cli([*argv, "--workers", "1", "--cache", str(tmp_path / "c")])
    assert rc == 2
    assert "paper.obj: renders no valid view" in err
    assert not (tmp_path / "out").exists()


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    require("open3d", "sim")
    tmp = tmp_path_factory.mktemp("byo")
    root = tmp / "meshes"
    write_dumbbells(root / "dumbbell", 5)
    out = tmp / "models" / "mine"
    argv = ["train", "--meshes", str(root), "--model-dir", str(out), "--views", VIEWS,
            "--cache", str(tmp / "cache")]  # fmt: skip
    rc, o, err = _cli(argv)
    assert rc == 0, err
    return {"tmp": tmp, "root": root, "out": out, "argv": argv, "stdout": o}


def test_class_added_checked_and_swapped(trained: dict[str, Any]) -> None:
    from edge_server.recognition import Recognizer

    out: Path = trained["out"]
    assert out.is_symlink() and out.resolve().name == "v0001"
    card = json.loads((out / "model_card.json").read_text())
    shipped = json.loads((ROOT / "models/recognition/model_card.json").read_text())
    assert card["classes"] == [*shipped["classes"], "dumbbell"]
    hist = json.loads((out.with_name("mine.versions") / "history.json").read_text())
    old = hist[-1]["report"]["old_classes_accuracy"]
    assert old["views"] == 240 and old["after"] >= old["before"] - 0.01
    info = card["classes_info"]["dumbbell"]
    assert info["sources"] == {"meshes": 5}
    assert info["held_out"]["method"].startswith("leave-one-mesh-out over 5 meshes")
    assert info["held_out"]["views"] == 80  # 5 meshes x 16 planar views
    rec = Recognizer.from_model_dir(out)
    assert rec.classes[-1] == "dumbbell" and rec.matcher is not None
    assert int(np.sum(rec.matcher.labels == len(rec.classes) - 1)) == 5 * 16 // 4
    z = np.load(out / "openset.npz")
    assert int(np.sum(z["label"] == len(rec.classes) - 1)) > 0  # the new class is calibrated
    assert (out / "descriptors.npz").stat().st_size < 3_000_000


def test_retrain_renders_nothing_replaces_rows_and_rolls_back(
    trained: dict[str, Any], caplog: pytest.LogCaptureFixture
) -> None:
    from edge_server.training.base_model import load_base

    out: Path = trained["out"]
    before = load_base(out)
    with caplog.at_level(logging.INFO):
        rc, _o, err = _cli(trained["argv"])
    assert rc == 0, err
    assert "5 mesh(es) cached, 0 to render" in caplog.text
    assert out.resolve().name == "v0002"
    after = load_base(out)
    k = after.classes.index("dumbbell")
    # the same meshes' rows were replaced, not added twice
    assert np.sum(after.m_label == k) == np.sum(before.m_label == k) == 20
    assert np.sum(after.ho_label == k) == 80
    rc, o, _e = _cli(["train", "--rollback", "--model-dir", str(out)])
    assert rc == 0 and out.resolve().name == "v0001", o
    rc, _o, err = _cli(["train", "--rollback", "--model-dir", str(out)])
    assert rc == 2 and "nothing to roll back" in err


def test_classes_lists_sources_and_accuracy(trained: dict[str, Any]) -> None:
    rc, o, err = _cli(["classes", "--model-dir", str(trained["out"]), "--json"])
    assert rc == 0, err
    rows = {r["class"]: r for r in json.loads(o)}
    assert rows["dumbbell"]["sources"] == {"meshes": 5}
    assert rows["dumbbell"]["method"].startswith("leave-one-mesh-out")
    assert rows["mug"]["sources"] == {"shipped": 1} and rows["mug"]["held_out_views"] > 0
    rc, text, _e = _cli(["classes", "--model-dir", str(trained["out"])])
    assert rc == 0 and "dumbbell" in text and "[leave-one-mesh-out]" in text


def test_replace_keeps_only_the_background_class(trained: dict[str, Any]) -> None:
    import trimesh

    out = trained["tmp"] / "models" / "only"
    rest = trained["argv"][5:]
    rc, _o, err = _cli([*trained["argv"][:4], str(out), *rest, "--replace"])
    assert rc == 2 and "at least 3 classes" in err  # other + dumbbell alone: refused
    assert not out.exists()
    rings = trained["tmp"] / "rings"
    (rings / "ring").mkdir(parents=True)
    for i, (r, t) in enumerate(((0.12, 0.03), (0.1, 0.04))):
        trimesh.creation.torus(r, t).export(rings / "ring" / f"ring{i}.obj")
    (rings / "dumbbell").symlink_to(trained["root"] / "dumbbell")
    rc, _o, err = _cli(["train", "--meshes", str(rings), "--model-dir", str(out), *rest,
                        "--replace"])  # fmt: skip
    assert rc == 0, err
    card = json.loads((out / "model_card.json").read_text())
    assert card["classes"] == ["other", "dumbbell", "ring"]


def test_a_learned_label_is_merged_with_its_exemplars(trained: dict[str, Any]) -> None:
    from edge_server.knowledge.learner import KnowledgeBase, KnowledgeConfig
    from edge_server.recognition import Recognizer
    from edge_server.training.user_classes import scan
    from edge_server.training.view_cache import views_for

    tmp: Path = trained["tmp"]
    items = scan(trained["root"])
    mv = views_for(items, tmp / "cache", n_train=int(VIEWS), workers=1)
    db = tmp / "edge.sqlite"
    kb = KnowledgeBase.open(db, KnowledgeConfig(), Recognizer.from_model_dir(
        ROOT / "models" / "recognition"))  # fmt: skip
    try:
        for i in range(3):  # three public answers "dumbbell" about one dumbbell's views
            sets = mv[0].sets()[mv[0].split == 1][4 * i : 4 * i + 4]
            kb.teach("dumbbell", "google", 0.9, list(sets), "robot0", f"req{i}", 1.0 + i)
        assert kb.label_status().get("dumbbell") == "learned"
    finally:
        kb.close()
    out = tmp / "models" / "merged"
    rc, _o, err = _cli([*trained["argv"][:4], str(out), *trained["argv"][5:],
                        "--knowledge", str(db)])  # fmt: skip
    assert rc == 0, err
    card = json.loads((out / "model_card.json").read_text())
    assert card["classes_info"]["dumbbell"]["sources"] == {"meshes": 5, "knowledge": 3}
    from edge_server.training.base_model import load_base

    b = load_base(out)
    k = b.classes.index("dumbbell")
    assert np.sum(b.m_label == k) == 20 + 12  # every learned view joins the matcher
