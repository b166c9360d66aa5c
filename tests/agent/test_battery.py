"""Battery (issue 18): the mission watches the Create 2's charge over the real serial protocol
(the emulator on a pty, with a small battery), seeks the dock when it runs low, charges, comes
back and resumes: every object answered, no view sent twice, the trip in the summary."""

from __future__ import annotations

import json
import logging
import math
from collections import Counter
from collections.abc import Iterator

import pytest

from agent.battery import BatteryState, due
from agent.config import (
    AgentConfig,
    BaseConfig,
    BatteryConfig,
    CameraConfig,
    LinkConfig,
    SurveyConfig,
    parse_config,
)
from agent.devices import Create2Base
from agent.errors import ConfigError
from agent.link import EdgeLink
from agent.messages import Stamper
from agent.mission import Mission
from firmware_bridge.emulator import Create2Emulator
from firmware_bridge.oi import protocol as p
from firmware_bridge.oi.driver import Create2
from lcmtypes.transport import Bus
from tests.agent.receiver import StandInEdge
from tests.agent.test_mission import SceneCamera

SCALE = 10.0
CAPACITY = 20.0  # mAh: a tiny pack, so that one short mission needs a trip home


def test_battery_config_is_typed_and_validated() -> None:
    cfg = parse_config({"battery": {"low_fraction": 0.3, "resume_fraction": 0.8}})
    assert cfg.battery.low_fraction == 0.3 and cfg.battery.enabled
    with pytest.raises(ConfigError, match=r"battery\.low_fraction"):
        parse_config({"battery": {"low_fraction": 0.9, "resume_fraction": 0.5}})
    with pytest.raises(ConfigError, match=r"battery\.bogus"):
        parse_config({"battery": {"bogus": 1}})
    low = BatteryState(3, 20, 0)
    assert due(low, BatteryConfig()) and not due(BatteryState(3, 20, 2), BatteryConfig())
    assert not due(BatteryState(3, 0, 0), BatteryConfig())  # no capacity read yet
    assert not due(low, BatteryConfig(enabled=False))


@pytest.fixture
def rig() -> Iterator[tuple[Create2Emulator, Create2Base, Bus]]:
    # starts 0.6 m from its dock at 45 % charge
    emu = Create2Emulator(
        seed=5,
        time_scale=SCALE,
        battery_capacity_mah=CAPACITY,
        battery_mah=0.45 * CAPACITY,
        dock_pose=(-0.6, 0.0),
    )
    driver = Create2(emu.start(), time_scale=SCALE)
    driver.connect()
    bus = Bus("memq://")
    yield emu, Create2Base(driver), bus
    driver.close()
    bus.close()
    emu.stop()


def test_low_battery_seeks_the_dock_charges_and_resumes_where_it_stopped(
    rig: tuple[Create2Emulator, Create2Base, Bus], caplog: pytest.LogCaptureFixture
) -> None:
    emu, base, bus = rig
    cfg = AgentConfig(
        base=BaseConfig(port="pty", settle_s=0.0, time_scale=SCALE),
        camera=CameraConfig(path="unused", tilt_deg=40.0),
        survey=SurveyConfig(steps=6, min_sightings=1),
        link=LinkConfig(ack_timeout_s=0.5, result_timeout_s=5.0),
        battery=BatteryConfig(low_fraction=0.35, resume_fraction=0.95, poll_s=0.02),
    )
    edge = StandInEdge(bus)
    stamper = Stamper("b1")
    mission = Mission(cfg, base, SceneCamera(emu), EdgeLink(bus, stamper, cfg.link), stamper)
    with caplog.at_level(logging.INFO, logger="agent.mission"):
        report = mission.run()

    trips = mission.counters["docking_trips"]
    fw = emu.stats().firmware
    assert trips >= 1 and fw["seek_dock"] >= trips and fw["docked"] >= trips
    # the mission went on after the trip: both objects visited and answered, four views each
    assert len(report.objects) == 2 and all(o.result == "ok" for o in report.objects)
    for o in report.objects:
        assert [v.status for v in o.views] == ["sent"] * 4
        assert math.dist(o.xyz[:2], (1.9, 0.2)) < 0.15 or math.dist(o.xyz[:2], (-1.0, 2.0)) < 0.15
    # no view reached the edge twice as a new view (re-sends carry attempt > 0)
    firsts = Counter((v.request_id, v.view_index) for v in edge.views if v.attempt == 0)
    assert firsts and max(firsts.values()) == 1
    # charged on the dock, back in Safe mode to drive, and the trip is in the summary line
    assert emu.mode() == p.Mode.SAFE
    summary = next(r.message for r in caplog.records if r.message.startswith("mission summary"))
    doc = json.loads(summary.split(": ", 1)[1])
    assert doc["docking_trips"] == trips and doc["times_s"]["dock"] > 0
    assert any("resuming" in r.message for r in caplog.records)
