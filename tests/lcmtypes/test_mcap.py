"""LCM log -> MCAP -> LCM log (issue 21): a real log recorded by lcm-logger through the hub,
read back with the `mcap` package's own reader, and rebuilt byte for byte."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import lcm
import pytest
from mcap.reader import make_reader

from lcmtypes import channels, spy
from lcmtypes import mcap as lmcap
from lcmtypes import robocloud as rc
from lcmtypes.errors import McapConvertError
from lcmtypes.transport import Bus
from tests.lcmtypes.samples import SAMPLES

CHANNELS = {
    "view_t": channels.RC_VIEW,
    "result_t": channels.for_robot(channels.RC_RESULT, "robot0"),
    "view_ack_t": channels.for_robot(channels.RC_VIEW_ACK, "robot0"),
    "pose_t": channels.RC_POSE,
    "status_t": channels.RC_STATUS,
    "map_object_t": channels.RC_MAP,
    "image_t": channels.RC_IMAGE,
    "scan_t": channels.RC_SCAN,
}


def record(path: Path, hub_url: str) -> list[tuple[str, bytes]]:
    """Publish every sample type (and a message of no known type) with lcm-logger recording."""
    logger = subprocess.Popen(
        [str(spy.lcm_bin("lcm-logger")), f"--lcm-url={hub_url}", "-q", "-f", str(path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    sent: list[tuple[str, bytes]] = []
    try:
        time.sleep(1.0)  # subscribed at the hub
        bus = Bus(hub_url)
        for seq in range(3):
            for name, chan in CHANNELS.items():
                msg = SAMPLES[name]()
                if hasattr(msg, "header"):
                    msg.header.seq = seq
                bus.publish(chan, msg)
                sent.append((chan, msg.encode()))
        bus.publish_raw("NOT_LCM_TYPED", b"\x00" * 8 + b"hello")
        sent.append(("NOT_LCM_TYPED", b"\x00" * 8 + b"hello"))
        time.sleep(1.0)
    finally:
        logger.send_signal(signal.SIGTERM)
        logger.wait(timeout=10)
    return sent


def test_log_to_mcap_and_back_is_byte_identical(tmp_path: Path, hub_url: str) -> None:
    log_path, mcap_path, back = tmp_path / "run.lcmlog", tmp_path / "run.mcap", tmp_path / "b.log"
    sent = record(log_path, hub_url)
    ev = lcm.EventLog(str(log_path), "r")
    events = [(e.channel, bytes(e.data)) for e in ev]
    ev.close()
    assert events == sent  # the log holds every message, in order

    st = lmcap.lcm_to_mcap(log_path, mcap_path)
    assert st.messages == len(sent) and st.unknown_type == 1
    with mcap_path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        got = [
            (ch.topic, bytes(m.data), sc.name if sc else None, m.sequence)
            for sc, ch, m in reader.iter_messages(log_time_order=False)
            if ch.message_encoding == "lcm"  # the raw channels (derived ones: other tests)
        ]
    assert [(t, d) for t, d, _, _ in got] == sent
    assert [s for *_, s in got] == list(range(len(sent)))
    raw = [c for c in summary.channels.values() if c.message_encoding == "lcm"]
    assert {c.topic for c in raw} == {c for c, _ in sent}
    derived = {c.topic for c in summary.channels.values() if c.message_encoding != "lcm"}
    assert derived == {f"{channels.RC_MAP}/scene"}  # the sample's view has no real cloud/crop
    schemas = {s.name: s for s in summary.schemas.values() if s.encoding == "lcm"}
    assert set(schemas) == {f"robocloud.{n}" for n in CHANNELS}
    for name, s in schemas.items():
        assert s.encoding == "lcm"
        text = s.data.decode()
        assert f"struct {name.split('.')[1]}" in text and "package robocloud;" in text
    assert "struct header_t" in schemas["robocloud.view_t"].data.decode()  # nested types too
    for topic, data, schema, _ in got:  # every typed message decodes with its schema's binding
        if schema is not None:
            getattr(rc, schema.split(".")[1]).decode(data)
        else:
            assert topic == "NOT_LCM_TYPED"

    lmcap.mcap_to_lcm(mcap_path, back)
    assert back.read_bytes() == log_path.read_bytes()


def test_cli_and_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log_path = tmp_path / "w.lcmlog"
    w = lcm.EventLog(str(log_path), "w", overwrite=True)
    w.write_event(1_000_000, channels.RC_STATUS, SAMPLES["status_t"]().encode())
    w.close()
    out = tmp_path / "w.mcap"
    assert lmcap.main([str(log_path), str(out)]) == 0
    assert "1 messages on 1 channels" in capsys.readouterr().out
    assert lmcap.main(["--reverse", str(out), str(tmp_path / "w2.lcmlog")]) == 0
    assert (tmp_path / "w2.lcmlog").read_bytes() == log_path.read_bytes()
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(McapConvertError):
        lmcap.mcap_to_lcm(junk, tmp_path / "x.lcmlog")
    assert lmcap.main(["--reverse", str(junk), str(tmp_path / "x.lcmlog")]) == 1
    assert "cannot read as MCAP" in capsys.readouterr().err


def test_derived_foxglove_images(tmp_path: Path) -> None:
    import base64
    import json

    import cv2
    import numpy as np

    from lcmtypes.images import encode_jpeg

    rgb = np.zeros((24, 32, 3), np.uint8)
    rgb[:, :16] = (255, 0, 0)
    view = SAMPLES["view_t"](crop=encode_jpeg(rgb))
    view.header.robot_id = "robot0"
    image = SAMPLES["image_t"]()
    image.jpeg = encode_jpeg(rgb[:12])
    image.jpeg_size = len(image.jpeg)
    bad = SAMPLES["view_t"]()  # its crop is not a JPEG payload: raw kept, no derived image
    log_path = tmp_path / "d.lcmlog"
    w = lcm.EventLog(str(log_path), "w", overwrite=True)
    for i, (chan, msg) in enumerate(
        [(channels.RC_VIEW, view), (channels.RC_IMAGE, image), (channels.RC_VIEW, bad)]
    ):
        w.write_event(1_700_000_000_000_000 + i, chan, msg.encode())
    w.close()
    st = lmcap.lcm_to_mcap(log_path, tmp_path / "d.mcap")
    # skipped: the bad crop, and both views' sample clouds (not codec payloads: no PointCloud)
    assert st.messages == 3 and st.derived_skipped == 3
    assert dict(st.derived) == {"RC_VIEW/crop": 1, "RC_IMAGE/color": 1}
    with (tmp_path / "d.mcap").open("rb") as f:
        got = {
            ch.topic: (sc, ch, m)
            for sc, ch, m in make_reader(f).iter_messages(topics=["RC_VIEW/crop", "RC_IMAGE/color"])
        }
    for topic, shape in (("RC_VIEW/crop", (24, 32, 3)), ("RC_IMAGE/color", (12, 32, 3))):
        sc, ch, m = got[topic]
        assert sc is not None and sc.name == "foxglove.CompressedImage"
        assert sc.encoding == "jsonschema" and ch.message_encoding == "json"
        body = json.loads(m.data)
        assert body["format"] == "jpeg" and body["timestamp"]["sec"] == 1_700_000_000
        img = cv2.imdecode(np.frombuffer(base64.b64decode(body["data"]), np.uint8), 1)
        assert img.shape == shape and img[:, :8, 2].mean() > 200  # red stays red (BGR)
    assert got["RC_VIEW/crop"][2].data and "robot0/camera" in got["RC_VIEW/crop"][2].data.decode()
    # the derived channels are not part of the LCM log: the reverse is still byte-identical
    lmcap.mcap_to_lcm(tmp_path / "d.mcap", tmp_path / "d2.lcmlog")
    assert (tmp_path / "d2.lcmlog").read_bytes() == log_path.read_bytes()
    lmcap.lcm_to_mcap(log_path, tmp_path / "raw.mcap", derived=False)
    with (tmp_path / "raw.mcap").open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert {c.topic for c in summary.channels.values()} == {channels.RC_VIEW, channels.RC_IMAGE}


def test_derived_foxglove_clouds_and_scene_entities(tmp_path: Path) -> None:
    """Each view's cloud as foxglove.PointCloud in the robot's map frame, each map object as a
    foxglove.SceneUpdate entity (a removal as a deletion), in Foxglove's published protobuf
    schemas, read back with the mcap reader and mcap-protobuf-support's decoder."""
    import math

    import numpy as np
    from mcap_protobuf.decoder import DecoderFactory

    from lcmtypes import codec

    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.1, 0.1, (500, 3)) + np.array([0.0, 0.0, 1.5])  # 1.5 m ahead
    view = SAMPLES["view_t"](cloud=codec.encode(pts, resolution=0.002))
    view.header.robot_id = "robot0"
    view.pose.x, view.pose.y, view.pose.theta = 1.0, 2.0, math.pi / 2
    # a level camera 1 m up at the base centre: camera z (ahead) -> base x, camera y -> -z
    view.camera.base_from_camera = [0, 0, 1, 0, -1, 0, 0, 0, 0, -1, 0, 1.0, 0, 0, 0, 1]
    skipped = SAMPLES["view_t"](cloud=b"")
    obj = SAMPLES["map_object_t"]()
    gone = SAMPLES["map_object_t"]()
    gone.removed = True
    log_path = tmp_path / "f.lcmlog"
    w = lcm.EventLog(str(log_path), "w", overwrite=True)
    events = [(channels.RC_VIEW, view), (channels.RC_VIEW, skipped), (channels.RC_MAP, obj),
              (channels.RC_MAP, gone)]  # fmt: skip
    for i, (chan, msg) in enumerate(events):
        w.write_event(1_700_000_000_000_000 + i, chan, msg.encode())
    w.close()
    st = lmcap.lcm_to_mcap(log_path, tmp_path / "f.mcap")
    assert st.derived["RC_VIEW/cloud"] == 1 and st.derived["RC_MAP/scene"] == 2
    with (tmp_path / "f.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        got = list(reader.iter_decoded_messages(topics=["RC_VIEW/cloud", "RC_MAP/scene"]))
    (cloud,) = [(sc, ch, d) for sc, ch, _, d in got if ch.topic == "RC_VIEW/cloud"]
    scenes = [(sc, ch, d) for sc, ch, _, d in got if ch.topic == "RC_MAP/scene"]
    sc, ch, pc = cloud
    assert sc.name == "foxglove.PointCloud" and sc.encoding == "protobuf"
    assert ch.message_encoding == "protobuf"
    assert pc.frame_id == "robot0" and pc.point_stride == 12
    assert [f.name for f in pc.fields] == ["x", "y", "z"]
    xyz = np.frombuffer(pc.data, "<f4").reshape(-1, 3)
    want, _ = codec.decode(bytes(view.cloud))
    assert len(xyz) == len(want)
    # 1.5 m ahead of a robot at (1, 2) facing +y: the cloud sits at (1, 3.5), 1 m up
    np.testing.assert_allclose(xyz.mean(axis=0), (1.0, 3.5, 1.0), atol=0.02)
    assert pc.timestamp.seconds == 1_700_000_000
    (sc1, _, up), (_, _, down) = scenes
    assert sc1.name == "foxglove.SceneUpdate"
    (e,) = up.entities
    assert e.id == "robot-1/9" and e.frame_id == "robot-1"
    assert (e.cubes[0].pose.position.x, e.cubes[0].pose.position.y) == (3.0, -1.0)
    assert e.texts[0].text == "9:bowl (mission, 1.00)"
    assert {kv.key: kv.value for kv in e.metadata}["source"] == "mission"
    assert round(e.cubes[0].color.g, 3) == round(0xA0 / 255, 3)  # the page's mission green
    assert not down.entities and down.deletions[0].id == "robot-1/9"
    # the raw channels still rebuild the LCM log byte for byte
    lmcap.mcap_to_lcm(tmp_path / "f.mcap", tmp_path / "f2.lcmlog")
    assert (tmp_path / "f2.lcmlog").read_bytes() == log_path.read_bytes()
