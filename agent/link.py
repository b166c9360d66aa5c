"""The agent's side of the LCM link (DESIGN.md §3): views with bounded re-sends, fused results.

Every view is published on RC_VIEW and waited for on RC_VIEW_ACK for `ack_timeout_s`; without an
acknowledgement it is re-sent (attempt 1, 2, …) at most `max_resends` times. A BUSY ack waits
`busy_backoff_s` and re-sends (counted as a re-send); BAD_PAYLOAD is final (never re-sent);
DUPLICATE means the edge already has the view. The fused result_t of a request is awaited up to
a bound; every `result_poll_s` of that wait the last acknowledged view is re-sent as a small
skipped placeholder (a poll, one datagram): the edge answers a view of a request it has answered
with DUPLICATE and the same result again (a result lost on the way: udpm loss, a long outage;
the copy is recognised by its header and counted as `result_copies`), and an OK to a poll means
the edge no longer knows the request (it restarted), so the object's other acknowledged views
follow (the polled one stays a skipped view there). Acks and results are matched by request id
(only requests this link opened count).

With active recognition the mission also reads the edge's interim answers (RC_INTERIM:
`await_interim`). Acks, interims and results arrive on this robot's own channels
(`channels.for_robot`). With
`hub_token_file` set, the link presents that token to an off-loopback tcpq hub (docs/security.md).

**Two edges for one site** (`link.failover_urls`): every edge is its own LCM endpoint. The link
watches its edge's RC_STATUS heartbeat; after `failover_after_s` without one it moves to the next
endpoint (the one that beat last, else the next in turn), re-sends there every view of its open
requests (their results had not come), and keeps listening on the endpoints it used before: the
first result of a request counts, a second one (the old edge back, or two edges answering) is
dropped and counted (`duplicate_results`). The result wait restarts at a failover.

A refused publish (the hub restarting) is counted and treated like a lost message, and so is a
failed receive (the dead socket; before bench/faults.py found it, that OSError ended the
mission); LCM's tcpq provider reconnects on a later publish. All bus access goes through one
lock so that the supervisor can publish heartbeats while the mission thread waits; waits call
`on_wait()` about every 10 ms (the daemon's liveness kick).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from agent.config import LinkConfig
from agent.errors import ConfigError
from agent.messages import Stamper
from lcmtypes import channels
from lcmtypes.errors import WireError
from lcmtypes.hub_auth import present_token, read_token_file
from lcmtypes.robocloud import interim_t, result_t, status_t, view_ack_t, view_t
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
        failover: Sequence[str] = (),
        open_bus: Callable[[str], Bus] | None = None,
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
        self._answered: deque[str] = deque(maxlen=256)  # closed requests: late results are dups
        self._sent: dict[str, dict[int, view_t]] = {}  # the views of open requests (re-sent)
        self._delivered: dict[str, dict[int, view_t]] = {}  # acked views, for result polls
        self._last_publish_warning = -1e9
        self._last_receive_warning = -1e9
        # the site's edges: [this bus's url, *failover]; buses opened when first needed
        self.endpoints = [bus.url, *failover]
        self.buses: list[Bus | None] = [bus] + [None] * len(failover)
        self.active = 0
        self._open_bus = open_bus or (lambda url: Bus(url, role="agent"))
        self._beats = [clock()] * len(self.endpoints)  # last edge heartbeat per endpoint
        self._attach(bus, 0)

    def _attach(self, bus: Bus, index: int) -> None:
        if self.cfg.hub_token_file:  # first, so LCM re-sends it first after every reconnect
            try:
                present_token(bus.lc, read_token_file(self.cfg.hub_token_file))
            except WireError as exc:
                raise ConfigError(f"link.hub_token_file: {exc}") from exc
        # this robot's own channels: the edge answers each robot on RC_*.<robot_id>
        ack_ch = channels.for_robot(channels.RC_VIEW_ACK, self.stamper.robot_id)
        result_ch = channels.for_robot(channels.RC_RESULT, self.stamper.robot_id)
        bus.subscribe(channels.exact(ack_ch), view_ack_t, self._on_ack)
        bus.subscribe(channels.exact(result_ch), result_t, self._on_result)
        interim_ch = channels.for_robot(channels.RC_INTERIM, self.stamper.robot_id)
        bus.subscribe(channels.exact(interim_ch), interim_t, self._on_interim)
        if len(self.endpoints) > 1:  # the heartbeat watch costs every RC_STATUS on the bus
            bus.subscribe(channels.exact(channels.RC_STATUS), status_t,
                          lambda msg: self._on_status(msg, index))  # fmt: skip

    # --- inbound -------------------------------------------------------------------------------
    def _on_ack(self, msg: Any) -> None:
        if msg.request_id not in self._open:
            self.counters["foreign_acks"] += 1
            return
        self._acks.setdefault((msg.request_id, int(msg.view_index)), []).append(msg)

    def _on_result(self, msg: Any) -> None:
        rid = msg.request_id
        first = self._results.get(rid)
        if first is not None and (first.header.seq, first.header.utime) == (
            msg.header.seq,
            msg.header.utime,
        ):
            self.counters["result_copies"] += 1  # the edge's answer to a poll, again
            return
        if rid in self._results or (rid not in self._open and rid in self._answered):
            self.counters["duplicate_results"] += 1  # the first answer counts
            log.info("request %s: a second result (from %s) dropped", rid, msg.header.sender_id)
            return
        if rid not in self._open:
            self.counters["foreign_results"] += 1
            return
        self._results[rid] = msg
        self._sent.pop(rid, None)  # answered: nothing to re-send at a failover

    def _on_status(self, msg: Any, index: int) -> None:
        if msg.daemon == "edge":
            self._beats[index] = self.clock()

    # --- failover --------------------------------------------------------------------------------
    def _await_failover(self) -> bool:
        """A view got no acknowledgement at all: with other edges configured, wait until the
        heartbeat watch has judged this edge (failing over if it is silent). True if it did."""
        if len(self.endpoints) < 2:
            return False
        before = self.counters["failovers"]
        left = self._beats[self.active] + self.cfg.failover_after_s - self.clock() + 0.5
        self._wait_for(lambda: self.counters["failovers"] != before, max(0.0, left))
        return self.counters["failovers"] != before

    def _watch(self) -> None:
        """Fail over when the active edge's heartbeat stopped (only with failover endpoints)."""
        if len(self.endpoints) < 2:
            return
        now = self.clock()
        if now - self._beats[self.active] <= self.cfg.failover_after_s:
            return
        others = [i for i in range(len(self.endpoints)) if i != self.active]
        alive = [i for i in others if now - self._beats[i] <= self.cfg.failover_after_s]
        target = max(alive, key=lambda i: self._beats[i]) if alive else others[0]
        bus = self.buses[target]
        if bus is None:
            try:
                bus = self._open_bus(self.endpoints[target])
                self._attach(bus, target)
            except (WireError, OSError) as exc:
                self.counters["failover_errors"] += 1
                log.warning("failover to %s failed: %s", self.endpoints[target], exc)
                self._beats[self.active] = now  # try again after another silence
                return
            self.buses[target] = bus
        log.warning(
            "edge on %s silent for %.1f s: failing over to %s, re-sending %d open requests",
            self.endpoints[self.active], now - self._beats[self.active],
            self.endpoints[target], len(self._sent),
        )  # fmt: skip
        self.active, self.bus = target, bus
        self._beats[target] = now  # give the new edge a full period before judging it
        self.counters["failovers"] += 1
        for views in list(self._sent.values()):
            for msg in list(views.values()):
                msg.attempt = int(msg.attempt) + 1
                msg.header = self.stamper.header(channels.RC_VIEW)
                if self.publish(channels.RC_VIEW, msg):
                    self.counters["failover_resends"] += 1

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
                for bus in self.buses:  # the endpoints used before still answer (dups dropped)
                    if bus is not None:
                        self._drain(bus)
            self._watch()  # outside the lock: a failover publishes (under the lock)
            if self.on_wait is not None:
                self.on_wait()
            left = end - self.clock()
            if left <= 0:
                return
            time.sleep(min(0.01, left))

    def _drain(self, bus: Bus) -> None:
        try:
            bus.drain()
        except OSError as exc:  # the tcpq socket died (hub restart): LCM reconnects on a later
            self.counters["receive_errors"] += 1  # publish (a result poll, a heartbeat)
            now = self.clock()
            if now - self._last_receive_warning > 5.0:
                self._last_receive_warning = now
                log.warning("receive failed: %s (edge or hub down?)", exc)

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
        if request_id in self._open and request_id in self._results:
            self._answered.append(request_id)
        self._open.discard(request_id)
        self._sent.pop(request_id, None)
        self._delivered.pop(request_id, None)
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
        if len(self.endpoints) > 1:  # kept until the result: re-sent to the next edge
            self._sent.setdefault(msg.request_id, {})[int(msg.view_index)] = msg
        sends = extra = 0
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
                if ack.status in (view_ack_t.STATUS_OK, view_ack_t.STATUS_DUPLICATE):
                    self._delivered.setdefault(msg.request_id, {})[key[1]] = msg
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
            if sends > self.cfg.max_resends + extra:
                if self._await_failover():  # the edge died: the next one gets the same budget
                    extra = sends
                    continue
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
        """The fused result_t of a request, or None after the bound (result_timeout_s); polls
        every result_poll_s meanwhile (module docstring)."""
        self.open_request(request_id)
        bound = self.cfg.result_timeout_s if timeout_s is None else timeout_s
        poll = self.cfg.result_poll_s
        while True:
            failovers = self.counters["failovers"]

            def done(n: int = failovers) -> bool:
                return request_id in self._results or self.counters["failovers"] != n

            end = self.clock() + bound
            failed_over = False
            while True:
                left = end - self.clock()
                if self._wait_for(done, max(0.0, min(left, poll) if poll > 0 else left)):
                    if request_id in self._results:
                        self.counters["results"] += 1
                        return self._results[request_id]
                    failed_over = True  # the new edge gets the whole bound
                    break
                if end - self.clock() <= 0:
                    break
                self._poll(request_id)
            if failed_over:
                continue
            self.counters["result_timeouts"] += 1
            return None

    def _poll_msg(self, view: view_t) -> view_t:
        """A poll: the acknowledged view as a skipped placeholder (no cloud, no crop), so that it
        fits one datagram whatever the view's size (lossy udpm drops most multi-fragment ones).
        The edge answers it by its ids before looking at any payload."""
        msg = view_t.decode(view.encode())
        msg.header = self.stamper.header(channels.RC_VIEW)
        msg.skipped, msg.skip_reason = 1, "result poll"
        msg.cloud, msg.cloud_size, msg.crop, msg.crop_size, msg.n_points = b"", 0, b"", 0, 0
        return msg

    def _poll(self, request_id: str) -> None:
        """Poll with the last acknowledged view; if the edge takes it as new (OK: it forgot the
        request and now holds that view as skipped), send the other acknowledged views again."""
        views = self._delivered.get(request_id)
        if not views:
            return
        self.counters["result_polls"] += 1
        last = max(views)
        key = (request_id, last)
        seen = len(self._acks.get(key, []))
        views[last].attempt = int(views[last].attempt) + 1
        self.publish(channels.RC_VIEW, self._poll_msg(views[last]))
        if not self._wait_for(self._ack_after(key, seen), self.cfg.ack_timeout_s):
            return
        if self._acks[key][-1].status != view_ack_t.STATUS_OK:
            return  # DUPLICATE: the edge has the request (and re-sends its result if answered)
        log.warning("request %s: the edge had forgotten it; re-sending its views", request_id)
        self.counters["requests_resent"] += 1
        for index in sorted(views):
            if index != last:
                self.send_view(views[index])
