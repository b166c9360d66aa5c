"""The emulator's battery and dock: charge drains with motion (and at rest), Seek Dock (143)
drives the base home, and on the dock in Passive mode it charges; packets 21/25/26/34 say so."""

from __future__ import annotations

import numpy as np

from firmware_bridge.emulator.firmware import Firmware
from firmware_bridge.emulator.kinematics import BaseModel, BaseState
from firmware_bridge.oi import commands as cmd
from firmware_bridge.oi import protocol as p


def _fw(x: float, y: float, charge: float) -> Firmware:
    fw = Firmware(
        model=BaseModel(),
        rng=np.random.default_rng(0),
        base=BaseState(x=x, y=y, theta=2.0),
        battery_mah=charge,
        battery_capacity_mah=20.0,
        dock_xy=(0.0, 0.0),
    )
    fw.receive(cmd.start() + cmd.safe())
    return fw


def test_drain_at_rest_and_faster_in_motion() -> None:
    still, moving = _fw(1.0, 0.0, 10.0), _fw(1.0, 0.0, 10.0)
    moving.receive(cmd.drive_direct(300, 300))
    for _ in range(400):  # 6 s
        still.step()
        moving.step()
    rest_used, move_used = 10.0 - still.battery_mah, 10.0 - moving.battery_mah
    assert 0.2 < rest_used < 0.4  # 0.18 A x 6 s = 0.3 mAh
    assert move_used > rest_used * 1.5
    v = still.sensor_values([21, 25, 26, 34])
    assert (v[21], v[25], v[26], v[34]) == (0, 9, 20, 0)


def test_seek_dock_drives_home_and_charges_in_passive_mode() -> None:
    fw = _fw(1.2, -0.7, 6.0)
    fw.receive(cmd.seek_dock())
    assert fw.mode == p.Mode.PASSIVE and fw.seeking
    for _ in range(int(60 / p.STREAM_PERIOD_S)):
        fw.step()
        if not fw.seeking:
            break
    assert not fw.seeking and fw.docked and fw.counters["docked"] == 1
    low = fw.battery_mah
    for _ in range(int(10 / p.STREAM_PERIOD_S)):
        fw.step()
    assert fw.battery_mah > low + 3.0  # 1.5 A for 10 s = 4.2 mAh, less the 0.5 mAh drain
    v = fw.sensor_values([21, 23, 34])
    assert v[21] == 2 and v[23] > 0 and v[34] == 2
    fw.receive(cmd.safe())  # leaving Passive ends the charging
    assert fw.sensor_values([21])[21] == 0
