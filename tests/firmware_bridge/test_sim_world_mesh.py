"""World files may place a user's mesh by path (issue 19): `mesh = "..."` relative to the world
file, with label, scale, units and up axis; errors name the object."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from firmware_bridge.errors import WorldFileError
from firmware_bridge.sim.world import load_world, parse_world
from tests.edge_server.byo_support import write_dumbbells

WORLD = """name = "mine"
[room]
size_m = [6.0, 6.0]
[[objects]]
id = 1
mesh = "props/{file}"
label = "dumbbell"
scale = {scale}
position_m = [1.0, -0.5]
yaw_deg = 90.0
[[objects]]
id = 2
class = "mug"
position_m = [-1.0, 1.0]
"""


def test_a_mesh_object_by_relative_path(tmp_path: Path) -> None:
    (f,) = write_dumbbells(tmp_path / "props", 1, seed=3, first_format=1)  # STL, in mm
    w_path = tmp_path / "room.toml"
    w_path.write_text(WORLD.format(file=f.name, scale=1.0))
    w = load_world(w_path)
    p = w.objects[0]
    assert p.mesh == str(f.resolve()) and p.label == "dumbbell" and p.kind == "user"
    m = w.object_mesh(p)
    ext = m.extents
    # mm detected; yaw 90 deg turns the bar (file x) onto world y; resting on the floor
    assert 0.25 < ext[1] < 0.45 and ext[0] < 0.15 and abs(m.bounds[0, 2]) < 1e-9
    assert np.allclose((m.bounds[0, :2] + m.bounds[1, :2]) / 2, (1.0, -0.5), atol=1e-6)
    truth = w.truth()
    assert truth[0]["kind"] == "user" and truth[0]["known"] is False
    assert truth[0]["label"] == "dumbbell" and truth[1]["kind"] == "known"
    w2_path = tmp_path / "room2.toml"
    w2_path.write_text(WORLD.format(file=f.name, scale=0.5))
    m2 = load_world(w2_path).object_mesh(load_world(w2_path).objects[0])
    assert np.allclose(m2.extents, ext[[0, 1, 2]] * 0.5, rtol=1e-6)


@pytest.mark.parametrize(
    ("obj", "needle"),
    [
        ('mesh = "props/none.obj"\nlabel = "x"', "mesh file not found"),
        ('mesh = "props/a.obj"', "needs its label"),
        ('mesh = "props/a.obj"\nlabel = "x"\nclass = "mug"', "either class or mesh"),
        ('mesh = "props/a.obj"\nlabel = "x"\nscale = -1', "scale must be a number > 0"),
        ('mesh = "props/a.obj"\nlabel = "x"\nup = "w"', "up must be one of"),
        ('mesh = "props/a.obj"\nlabel = "x"\nscale = 100', "far too large"),
    ],
)
def test_bad_mesh_objects_name_the_object(tmp_path: Path, obj: str, needle: str) -> None:
    import tomllib

    import trimesh

    (tmp_path / "props").mkdir()
    trimesh.creation.box((0.2, 0.2, 0.2)).export(tmp_path / "props" / "a.obj")
    doc = tomllib.loads(f'[room]\nsize_m = [6.0, 6.0]\n[[objects]]\nid = 1\n'
                        f'position_m = [0.0, 0.0]\n{obj}\n')  # fmt: skip
    with pytest.raises(WorldFileError, match="objects\\[0\\]") as e:
        parse_world(doc, "w", base_dir=tmp_path)
    assert needle in str(e.value)
