"""The agent's side of the LCM link (DESIGN.md §3): views with bounded re-sends, fused results.

Every view is published on RC_VIEW and waited for on RC_VIEW_ACK for `ack_timeout_s`; without an
acknowledgement it is re-sent (attempt 1, 2, …) at most `max_resends` times. A BUSY ack waits
`busy_backoff_s` and re-sends (counted as a re-send); BAD_PAYLOAD is final (never re-sent);
DUPLICATE means the edge already has the view. The fused result_t of a request is awaited up to
a bound. Acks and results are matched by request id (only requests this link opened count).

With active recognition the mission also reads the edge's interim answers (RC_INTERIM:
`await_interim`). Acks, interims and results arrive on this robot's own channels
(`channels.for_robot`). With
`hub_token_file` set, the link presents that token to an off-loopback tcpq hub (docs/security.md).

A refused publish (the hub restarting) is counted and treated like a lost message; LCM's tcpq
provider reconnects on a later publish. All bus access goes through one lock so that the
supervisor can publish heartbeats while the mission thread waits; waits call `on_wait()` about
every 10 ms (the daemon's liveness kick).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from agent.config import LinkConfig
from agent.errors import ConfigError
from agent.messages import Stamper
from lcmtypes import channels
from lcmtypes.errors import WireError
from lcmtypes.hub_auth import present_token, read_token_file
from lcmtypes.robocloud import interim_t, result_t, view_ack_t, view_t
from lcmtypes.transport import Bus

log = logging.getLogger(__name__)

ACKED = "acked"
DUPLICATE = "duplicate"
BAD_PAYLOAD = "bad_payload"
NO_ACK = "no_ack"


@dataclass(frozen=True)
class ViewOutcome:
    """How one view's delivery ended: status (acked | duplicate | bad_payload | no_ack),
    sends made (1 + re-sends), and the edge's detail text if any."""

    status: str
    sends: int
    detail: str = ""


class EdgeLink:
    """Views out, acknowledgements and results in, over one `Bus`."""

    def __init__(
        self,
        bus: Bus,
        stamper: Stamper,
        config: LinkConfig,
        *,
        lock: threading.Lock | None = None,
        on_wait: Callable[[], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.bus = bus
        self.stamper = stamper
        self.cfg = config
        self.lock = lock or threading.Lock()
        self.on_wait = on_wait
        self.clock = clock
        self.counters: Counter[str] = Counter()
        self._open: set[str] = set()
        self._acks: dict[tuple[str, int], list[Any]] = {}
        self._results: dict[str, Any] = {}
        self._interims: dict[str, Any] = {}  # request id -> the latest interim_t
        self._last_publish_warning = -1e9
        if config.hub_token_file:  # first, so LCM re-sends it first after every reconnect
            try:
                present_token(bus.lc, read_token_file(config.hub_token_file))
            except WireError as exc:
                raise ConfigError(f"link.hub_token_file: {exc}") from exc
        # this robot's own channels: the edge answers each robot on RC_*.<robot_id>
        ack_ch = channels.for_robot(channels.RC_VIEW_ACK, stamper.robot_id)
        result_ch = channels.for_robot(channels.RC_RESULT, stamper.robot_id)
        bus.subscribe(channels.exact(ack_ch), view_ack_t, self._on_ack)
        bus.subscribe(channels.exact(result_ch), result_t, self._on_result)
        interim_ch = channels.for_robot(channels.RC_INTERIM, stamper.robot_id)
        bus.subscribe(channels.exact(interim_ch), interim_t, self._on_interim)

    # --- inbound -------------------------------------------------------------------------------
    def _on_ack(self, msg: Any) -> None:
        if msg.request_id not in self._open:
            self.counters["foreign_acks"] += 1
            return
        self._acks.setdefault((msg.request_id, int(msg.view_index)), []).append(msg)

    def _on_result(self, msg: Any) -> None:
        if msg.request_id not in self._open:
            self.counters["foreign_results"] += 1
            return
        self._results[msg.request_id] = msg

    def _on_interim(self, msg: Any) -> None:
        if msg.request_id not in self._open:
            self.counters["foreign_interims"] += 1
            return
        self.counters["interims"] += 1
        old = self._interims.get(msg.request_id)
        if old is None or int(msg.views_answered) >= int(old.views_answered):
            self._interims[msg.request_id] = msg

    # --- bus access ----------------------------------------------------------------------------
    def publish(self, channel: str, msg: Any) -> bool:
        """Publish; False when the transport refused (e.g. the tcpq hub on the edge server is
        restarting: LCM reconnects on a later publish). Counted, logged at most every 5 s."""
        try:
            with self.lock:
                self.bus.publish(channel, msg)
        except OSError as exc:
            self.counters["publish_errors"] += 1
            now = self.clock()
            if now - self._last_publish_warning > 5.0:
                self._last_publish_warning = now
                log.warning("publish on %s failed: %s (edge or hub down?)", channel, exc)
            return False
        return True

    def pump(self, timeout_s: float) -> None:
        """Dispatch what arrives within timeout_s (in slices, so the lock is shared)."""
        end = self.clock() + timeout_s
        while True:
            with self.lock:
                self.bus.drain()
            if self.on_wait is not None:
                self.on_wait()
            left = end - self.clock()
            if left <= 0:
                return
            time.sleep(min(0.01, left))

    def _wait_for(self, cond: Callable[[], bool], timeout_s: float) -> bool:
        end = self.clock() + timeout_s
        while True:
            self.pump(0.0)
            if cond():
                return True
            left = end - self.clock()
            if left <= 0:
                return False
            time.sleep(min(0.01, left))

    # --- outbound ------------------------------------------------------------------------------
    def open_request(self, request_id: str) -> None:
        self._open.add(request_id)

    def close_request(self, request_id: str) -> None:
        self._open.discard(request_id)
        self._results.pop(request_id, None)
        self._interims.pop(request_id, None)
        for key in [k for k in self._acks if k[0] == request_id]:
            del self._acks[key]

    def _ack_after(self, key: tuple[str, int], seen: int) -> Callable[[], bool]:
        return lambda: len(self._acks.get(key, [])) > seen

    def send_view(self, msg: view_t) -> ViewOutcome:
        """Publish one view and wait for its acknowledgement, re-sending a bounded number of
        times. Never raises on a missing ack: the outcome says what happened."""
        key = (msg.request_id, int(msg.view_index))
        self.open_request(msg.request_id)
        sends = 0
        while True:
            msg.attempt = sends
            msg.header = self.stamper.header(channels.RC_VIEW)
            seen = len(self._acks.get(key, []))
            self.publish(channels.RC_VIEW, msg)
            sends += 1
            self.counters["views_sent" if sends == 1 else "view_resends"] += 1
            got = self._wait_for(self._ack_after(key, seen), self.cfg.ack_timeout_s)
            if got:
                ack = self._acks[key][-1]
                if ack.status == view_ack_t.STATUS_OK:
                    self.counters["acks_ok"] += 1
                    return ViewOutcome(ACKED, sends)
                if ack.status == view_ack_t.STATUS_DUPLICATE:
                    self.counters["acks_duplicate"] += 1
                    return ViewOutcome(DUPLICATE, sends, ack.detail)
                if ack.status == view_ack_t.STATUS_BAD_PAYLOAD:
                    self.counters["acks_bad_payload"] += 1
                    log.warning("view %s/%d rejected: %s", *key, ack.detail)
                    return ViewOutcome(BAD_PAYLOAD, sends, ack.detail)
                self.counters["acks_busy"] += 1
                if sends > self.cfg.max_resends:
                    return ViewOutcome(NO_ACK, sends, "edge busy")
                self.pump(self.cfg.busy_backoff_s)
                continue
            self.counters["ack_timeouts"] += 1
            if sends > self.cfg.max_resends:
                log.warning("view %s/%d: no acknowledgement after %d sends", *key, sends)
                return ViewOutcome(NO_ACK, sends, "no acknowledgement")
            log.info("view %s/%d: no acknowledgement, re-sending", *key)

    def await_interim(self, request_id: str, answered: int, timeout_s: float) -> Any | None:
        """The latest interim_t (RC_INTERIM, protocol rev. 2) of a request once it covers at
        least `answered` views, waiting up to timeout_s; else the latest one so far (or None).
        A result that arrives meanwhile ends the wait (there is nothing left to decide)."""
        self.open_request(request_id)

        def ready() -> bool:
            m = self._interims.get(request_id)
            return request_id in self._results or (
                m is not None and int(m.views_answered) >= answered
            )

        if not self._wait_for(ready, timeout_s):
            self.counters["interim_timeouts"] += 1
        return self._interims.get(request_id)

    def await_result(self, request_id: str, timeout_s: float | None = None) -> Any | None:
        """The fused result_t of a request, or None after the bound (result_timeout_s)."""
        self.open_request(request_id)
        bound = self.cfg.result_timeout_s if timeout_s is None else timeout_s
        if self._wait_for(lambda: request_id in self._results, bound):
            self.counters["results"] += 1
            return self._results[request_id]
        self.counters["result_timeouts"] += 1
        return None
