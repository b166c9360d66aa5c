"""lcmtypes.record: a bus's traffic into an LCM log that lcm.EventLog reads back (the agent's
`[agent] record_lcm`); an existing log is never overwritten."""

from __future__ import annotations

from pathlib import Path

import lcm

from lcmtypes.record import free_path, record
from lcmtypes.transport import Bus


def test_records_every_channel_and_never_overwrites(tmp_path: Path) -> None:
    bus = Bus("memq://")
    path = tmp_path / "missions" / "robot0.lcmlog"
    rec = record(bus, path)
    for i in range(5):
        bus.publish_raw("RC_VIEW" if i % 2 else "RC_SCAN.robot0", bytes([i]) * 100)
    assert bus.drain() == 5
    rec.close()
    bus.publish_raw("RC_VIEW", b"after close")
    bus.drain()
    events = list(lcm.EventLog(str(path), "r"))
    assert [e.channel for e in events] == ["RC_SCAN.robot0", "RC_VIEW"] * 2 + ["RC_SCAN.robot0"]
    assert events[3].data == bytes([3]) * 100 and rec.events == 5
    assert free_path(path) == path.with_name("robot0.1.lcmlog")
    rec2 = record(bus, path)
    assert rec2.path.name == "robot0.1.lcmlog"
    rec2.close()
    bus.close()


def test_agent_config_takes_the_switch(tmp_path: Path) -> None:
    from agent.config import load_config

    cfg = tmp_path / "agent.toml"
    cfg.write_text('[agent]\nrecord_lcm = "/tmp/x.lcmlog"\n[camera]\npath = "."\n')
    assert load_config(cfg).agent.record_lcm == "/tmp/x.lcmlog"
