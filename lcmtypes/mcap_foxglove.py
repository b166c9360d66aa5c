"""Foxglove's own schemas for `lcmtypes.mcap`'s derived channels: clouds and map objects.

Built with Foxglove's published protobuf schemas (`foxglove-schemas-protobuf`, the `tools` extra)
and registered in the MCAP file through `mcap-protobuf-support` (the schema as a serialized
FileDescriptorSet, schema encoding ``protobuf``), so Foxglove's 3D panel shows them:

- ``<channel>/cloud`` ``foxglove.PointCloud``: each view's decoded cloud (the project's codec) in
  the robot's map frame (frame_id = the robot id: its odometry frame, the map frame unless one is
  shared), placed with the view's pose and camera extrinsics; x, y, z float32 (12-byte stride);
- ``<channel>/scene`` ``foxglove.SceneUpdate``: each map object (RC_MAP) as a scene entity
  ``<frame>/<instance>`` — a 0.2 m cube coloured by source (the map page's colours) and a text
  ``id:label (source, confidence)``; a removed object is a deletion of that id.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from lcmtypes import codec
from lcmtypes import robocloud as rc

POINT_CLOUD = "foxglove.PointCloud"
SCENE_UPDATE = "foxglove.SceneUpdate"
#: derived topic suffix per LCM type
DERIVED_3D = {"robocloud.view_t": "cloud", "robocloud.map_object_t": "scene"}
MAX_POINTS = 200_000  # per view: the decoder's own cap is larger; a derived channel needs less
SOURCE_RGB = {  # docs/map.md's colours by result_t.SOURCE_*
    0: (0x2C, 0xA0, 0x2C),
    1: (0x1F, 0x77, 0xB4),
    2: (0xD6, 0x27, 0x28),
    3: (0x94, 0x67, 0xBD),
}
SOURCE_NAME = {0: "mission", 1: "public", 2: "unknown", 3: "learned"}


def _stamp(ts: Any, ns: int) -> None:
    ts.seconds, ts.nanos = ns // 1_000_000_000, ns % 1_000_000_000


def point_cloud(view: Any, ns: int) -> Any | None:
    """The view's cloud as a foxglove.PointCloud in the map frame; None for a view without one.
    Raises CodecError for a cloud that does not decode."""
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

    if not view.cloud:
        return None
    pts, _ = codec.decode(bytes(view.cloud), max_points=MAX_POINTS)
    ok = np.isfinite(pts).all(axis=1) & (pts[:, 2] > 0)
    base_cam = np.asarray(view.camera.base_from_camera, dtype=np.float64).reshape(4, 4)
    c, s = math.cos(view.pose.theta), math.sin(view.pose.theta)
    map_base = np.array(
        [[c, -s, 0, view.pose.x], [s, c, 0, view.pose.y], [0, 0, 1, 0], [0, 0, 0, 1]]
    )
    m = map_base @ base_cam
    xyz = (pts[ok] @ m[:3, :3].T + m[:3, 3]).astype("<f4")
    msg = PointCloud(frame_id=str(view.header.robot_id), point_stride=12, data=xyz.tobytes())
    _stamp(msg.timestamp, ns)
    msg.pose.orientation.w = 1.0
    for i, name in enumerate("xyz"):
        msg.fields.add(name=name, offset=4 * i, type=PackedElementField.FLOAT32)
    return msg


def scene_update(obj: Any, ns: int) -> Any:
    """A map object as a foxglove.SceneUpdate: one entity (cube + text), or its deletion."""
    from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    up = SceneUpdate()
    eid = f"{obj.map_frame}/{int(obj.instance_id)}"
    if obj.removed:
        d = up.deletions.add(id=eid, type=SceneEntityDeletion.MATCHING_ID)
        _stamp(d.timestamp, ns)
        return up
    e = up.entities.add(frame_id=str(obj.map_frame), id=eid, frame_locked=True)
    _stamp(e.timestamp, ns)
    x, y, z = (float(v) for v in obj.xyz)
    r, g, b = SOURCE_RGB.get(int(obj.source), (0x80, 0x80, 0x80))
    src = SOURCE_NAME.get(int(obj.source), str(int(obj.source)))
    e.metadata.add(key="label", value=str(obj.label))
    e.metadata.add(key="source", value=src)
    e.metadata.add(key="observations", value=str(int(obj.n_observations)))
    cube = e.cubes.add()
    cube.pose.position.x, cube.pose.position.y, cube.pose.position.z = x, y, z
    cube.pose.orientation.w = 1.0
    cube.size.x = cube.size.y = cube.size.z = 0.2
    cube.color.r, cube.color.g, cube.color.b, cube.color.a = r / 255, g / 255, b / 255, 0.8
    text = e.texts.add(billboard=True, font_size=14.0, scale_invariant=True)
    text.text = f"{int(obj.instance_id)}:{obj.label} ({src}, {float(obj.confidence):.2f})"
    text.pose.position.x, text.pose.position.y, text.pose.position.z = x, y, z + 0.25
    text.pose.orientation.w = 1.0
    text.color.r = text.color.g = text.color.b = 0.0
    text.color.a = 1.0
    return up


def derived_3d(name: str, data: bytes, ns: int) -> tuple[str, Any] | None:
    """(topic suffix, protobuf message) for a view or map object, else None. Raises WireError /
    CodecError / ValueError when the message does not parse."""
    if name == "robocloud.view_t":
        msg = point_cloud(rc.view_t.decode(data), ns)
        return None if msg is None else ("cloud", msg)
    if name == "robocloud.map_object_t":
        return "scene", scene_update(rc.map_object_t.decode(data), ns)
    return None
