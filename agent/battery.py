"""Battery watch and the docking trip (issue 18): go home on a low charge, charge, come back.

The mission asks `due(state, cfg)` at its safe points (between survey steps, exploration
stations and objects); a trip is `DockingTrip.run`: Seek Dock (OI 143: the robot's firmware drives
itself home and charges in Passive mode), wait until docked, wait until charged to
`resume_fraction`, back off the dock, and let the mission drive back to where it stopped.
Every wait is bounded (`BatteryError` past it) and calls the mission's `progress()`, so a stop
request ends it at once.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from agent.config import BatteryConfig
from agent.errors import BatteryError

log = logging.getLogger(__name__)

#: charging states of OI packet 21 that mean "on a charger": reconditioning, full, trickle, waiting
CHARGING_STATES = frozenset({1, 2, 3, 4})
#: robot seconds in Safe/Full after a Seek Dock before it is sent again (the OI's frames lag)
REISSUE_AFTER_S = 2.0


@dataclass(frozen=True)
class BatteryState:
    """One battery reading: charge and capacity (mAh, packets 25/26), charging state (21),
    OI mode (35: 1 Passive, where the robot docks and charges; 2/3 Safe/Full)."""

    charge_mah: int
    capacity_mah: int
    charging_state: int
    oi_mode: int = 1

    @property
    def fraction(self) -> float | None:
        """Charge / capacity in [0, 1]; None while the capacity is unknown (no frame yet)."""
        if self.capacity_mah <= 0:
            return None
        return max(0.0, min(1.0, self.charge_mah / self.capacity_mah))

    @property
    def charging(self) -> bool:
        return self.charging_state in CHARGING_STATES


@runtime_checkable
class DockingBase(Protocol):
    """What a base offers for the battery work (the Create 2 adapter does; test fakes may not)."""

    def battery(self) -> BatteryState: ...

    def seek_dock(self) -> None: ...


def due(state: BatteryState, cfg: BatteryConfig) -> bool:
    """True when the charge is known and below `low_fraction` (and the robot is not charging)."""
    f = state.fraction
    return cfg.enabled and f is not None and f < cfg.low_fraction and not state.charging


@dataclass(frozen=True)
class TripRecord:
    """One docking trip: charge fraction when it left, when it resumed; robot seconds spent
    reaching the dock and charging."""

    left_at: float
    resumed_at: float
    to_dock_s: float
    charge_s: float


class DockingTrip:
    """Seek the dock, wait to be docked, wait to be charged (robot seconds from `robot_s`)."""

    def __init__(
        self,
        base: DockingBase,
        cfg: BatteryConfig,
        robot_s: Callable[[], float],
        progress: Callable[[], None],
    ) -> None:
        self.base, self.cfg, self.robot_s, self.progress = base, cfg, robot_s, progress
        self.reissued = 0

    def _wait(self, done: Callable[[BatteryState], bool], bound_s: float, what: str) -> float:
        t0 = self.robot_s()
        sent = t0
        while True:
            self.progress()
            st = self.base.battery()
            if done(st):
                return self.robot_s() - t0
            if st.oi_mode in (2, 3) and self.robot_s() - sent > REISSUE_AFTER_S:
                # Back in Safe/Full: something re-entered the driving mode (the driver's
                # handshake after a lost serial link does), which ends docking and charging.
                self.reissued += 1
                log.warning("battery: OI in mode %d while %s: Seek Dock again", st.oi_mode, what)
                self.base.seek_dock()
                sent = self.robot_s()
            if self.robot_s() - t0 > bound_s:
                raise BatteryError(
                    f"{what} not within {bound_s:.0f} s (charge {st.charge_mah}/"
                    f"{st.capacity_mah} mAh, charging state {st.charging_state})"
                )
            time.sleep(self.cfg.poll_s)

    def run(self) -> TripRecord:
        start = self.base.battery()
        log.info(
            "battery: %d/%d mAh (below %.0f %%): seeking the dock",
            start.charge_mah, start.capacity_mah, 100 * self.cfg.low_fraction,
        )  # fmt: skip
        self.base.seek_dock()
        to_dock = self._wait(lambda s: s.charging, self.cfg.dock_timeout_s, "docked")
        log.info("battery: docked after %.1f s, charging", to_dock)
        want = self.cfg.resume_fraction
        charge = self._wait(
            lambda s: (s.fraction or 0.0) >= want, self.cfg.charge_timeout_s, f"charged to {want}"
        )
        end = self.base.battery()
        log.info("battery: %d/%d mAh after %.1f s on the dock", end.charge_mah,
                 end.capacity_mah, charge)  # fmt: skip
        return TripRecord(start.fraction or 0.0, end.fraction or 0.0, to_dock, charge)
