"""Record what a bus carries into an LCM log (lcm-logger's format, the lcm package's EventLog).

    rec = record(bus, "/var/lib/robocloud/missions/robot0.lcmlog")   # every channel
    ...
    rec.close()

The recorder subscribes to the bus's own LCM instance (so it sees what that instance receives,
memq:// included) and writes each message as it is dispatched: the file reads back with
`lcm.EventLog`, `lcm-logplayer`, lcm-spy and `robocloud label` / `robocloud replay`. An existing
file is never overwritten: a numbered suffix is added (`robot0.1.lcmlog`), so back-to-back
missions each keep their log. A write error is logged once and counted; recording then stops,
the mission does not. The agent turns it on with `[agent] record_lcm = "PATH"`.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


def free_path(path: Path) -> Path:
    """`path`, or the first `stem.N.suffix` that does not exist yet."""
    if not path.exists():
        return path
    n = 1
    while True:
        p = path.with_name(f"{path.stem}.{n}{path.suffix}")
        if not p.exists():
            return p
        n += 1


class Recording:
    """An open EventLog fed by a subscription on `bus.lc`."""

    def __init__(self, bus: Any, path: Path, pattern: str = ".*") -> None:
        import lcm

        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = free_path(path)
        self._log: Any = lcm.EventLog(str(self.path), "w")
        self._lock = threading.Lock()
        self._lc = bus.lc
        self.events = 0
        self.errors = 0
        self._sub = self._lc.subscribe(pattern, self._write)
        self._sub.set_queue_capacity(getattr(bus, "queue_capacity", 1000))
        log.info("recording LCM traffic (%s) into %s", pattern, self.path)

    def _write(self, channel: str, data: bytes) -> None:
        with self._lock:
            if self._log is None:
                return
            try:
                self._log.write_event(int(time.time() * 1e6), channel, data)
                self.events += 1
            except (OSError, ValueError) as exc:
                self.errors += 1
                log.error("LCM recording into %s stopped: %s", self.path, exc)
                self._close_locked()

    def _close_locked(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None

    def close(self) -> None:
        with self._lock:
            if self._sub is not None:
                self._lc.unsubscribe(self._sub)
                self._sub = None
            self._close_locked()


def record(bus: Any, path: str | Path, pattern: str = ".*") -> Recording:
    return Recording(bus, Path(path), pattern)
