"""LCM logs (lcm-logger, read back with lcm.EventLog) and the lcm-spy types jar (Java decodes)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import lcm
import pytest

from lcmtypes import channels, spy
from lcmtypes import robocloud as rc
from lcmtypes.transport import Bus
from tests.lcmtypes.samples import SAMPLES


def read_log(path: Path) -> list[tuple[str, bytes]]:
    events = []
    log = lcm.EventLog(str(path), "r")
    try:
        for event in log:  # the iterator ends cleanly at end of file
            events.append((event.channel, event.data))
    finally:
        log.close()
    return events


def test_lcm_logger_records_what_was_published(tmp_path: Path, hub_url: str) -> None:
    path = tmp_path / "run.lcmlog"
    # the real binary, not the pip wrapper: SIGTERM to it closes the log cleanly
    logger = subprocess.Popen(
        [str(spy.lcm_bin("lcm-logger")), f"--lcm-url={hub_url}", "--flush-interval=10", str(path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        time.sleep(1.0)  # subscribed at the hub
        bus = Bus(hub_url)
        sent = []
        for seq in range(20):
            v = SAMPLES["view_t"]()
            v.header.seq = seq
            bus.publish(channels.RC_VIEW, v)
            sent.append(v.encode())
        bus.publish(channels.RC_RESULT, SAMPLES["result_t"]())
        time.sleep(1.0)
    finally:
        logger.send_signal(signal.SIGTERM)
        logger.wait(timeout=10)
    events = read_log(path)
    views = [data for chan, data in events if chan == channels.RC_VIEW]
    assert views == sent
    assert [rc.view_t.decode(d).header.seq for d in views] == list(range(20))
    results = [rc.result_t.decode(d) for chan, d in events if chan == channels.RC_RESULT]
    assert [r.label for r in results] == ["mug"]


def test_file_provider_writes_a_log_eventlog_reads(tmp_path: Path) -> None:
    path = tmp_path / "direct.lcmlog"
    bus = Bus(f"file://{path}?mode=w")
    bus.publish(channels.RC_STATUS, SAMPLES["status_t"]())
    del bus
    import gc

    gc.collect()
    events = read_log(path)
    assert [chan for chan, _ in events] == [channels.RC_STATUS]
    assert rc.status_t.decode(events[0][1]).counter_names == ["views", "rejected"]


JAVA_DECODER = """
import java.nio.file.*;
public class Decode {
    public static void main(String[] args) throws Exception {
        byte[] data = Files.readAllBytes(Paths.get(args[0]));
        robocloud.view_t v = new robocloud.view_t(data);
        System.out.println(v.request_id + " " + v.view_index + "/" + v.view_count + " "
            + v.header.robot_id + " " + v.cloud_size + " " + v.camera.fx + " " + v.object_xyz[2]);
        robocloud.result_t r = new robocloud.result_t(Files.readAllBytes(Paths.get(args[1])));
        System.out.println(r.label + " " + r.source + " " + r.stage_names[3] + " " + r.stage_ms[3]);
        robocloud.interim_t m = new robocloud.interim_t(Files.readAllBytes(Paths.get(args[2])));
        System.out.println(m.label + " " + m.confidence + " " + m.doubtful + " " + m.enough + " "
            + m.views_answered + "/" + m.views_expected + " v" + m.header.protocol + " "
            + r.map_status + " " + robocloud.header_t.PROTOCOL);
        robocloud.scan_t s = new robocloud.scan_t(Files.readAllBytes(Paths.get(args[3])));
        System.out.println(s.n_ranges + " " + s.sensor_z + " " + s.top_slope + " " + s.heights[1]
            + " " + s.extents[4]);
    }
}
"""


def rc_protocol() -> int:
    from lcmtypes.versions import PROTOCOL

    return PROTOCOL


@pytest.mark.skipif(shutil.which("javac") is None, reason="needs a JDK (javac)")
def test_types_jar_builds_and_java_decodes_python_messages(tmp_path: Path) -> None:
    jar = spy.build_jar(tmp_path / "java")
    assert jar.exists()
    (tmp_path / "Decode.java").write_text(JAVA_DECODER)
    cp = f"{spy.lcm_jar()}:{jar}:{tmp_path}"
    subprocess.run(
        ["javac", "-cp", cp, "-d", str(tmp_path), str(tmp_path / "Decode.java")], check=True
    )
    view, result = SAMPLES["view_t"](), SAMPLES["result_t"]()
    (tmp_path / "view.bin").write_bytes(view.encode())
    (tmp_path / "result.bin").write_bytes(result.encode())
    (tmp_path / "interim.bin").write_bytes(SAMPLES["interim_t"]().encode())
    (tmp_path / "scan.bin").write_bytes(SAMPLES["scan_t"]().encode())
    files = [str(tmp_path / f"{n}.bin") for n in ("view", "result", "interim", "scan")]
    out = subprocess.run(
        ["java", "-cp", cp, "Decode", *files],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.splitlines()
    assert out[0] == f"robot-1/obj-3 1/4 robot-1 {len(view.cloud)} 525.0 0.1"
    assert out[1] == "mug 1 public 812.0"
    p = rc_protocol()
    assert out[2] == f"mug 0.75 true false 2/4 v{p} 1 {p}"  # protocol revision 2's additions
    assert out[3] == "5 1.25 0.25 0.75 0.125"  # revision 3's column model


@pytest.mark.skipif(
    shutil.which("xvfb-run") is None or shutil.which("javac") is None,
    reason="needs xvfb-run and a JDK",
)
def test_lcm_spy_finds_every_project_type(tmp_path: Path, hub_url: str) -> None:
    jar = spy.build_jar(tmp_path / "java")
    env = dict(os.environ, CLASSPATH=str(jar))
    proc = subprocess.Popen(
        ["xvfb-run", "-a", str(spy.lcm_bin("lcm-spy")), f"--lcm-url={hub_url}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        start_new_session=True,
    )
    lines: list[str] = []
    assert proc.stdout is not None
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)  # type: ignore[arg-type]
    reader.start()
    try:
        bus = Bus(hub_url)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any("plugins" in line for line in lines):
            bus.publish(channels.RC_VIEW, SAMPLES["view_t"]())
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=10)
    found = "".join(lines)
    n_types = len(list(spy.SCHEMAS.glob("*.lcm")))
    assert f"Found {n_types} LCM types" in found, found[-2000:]
