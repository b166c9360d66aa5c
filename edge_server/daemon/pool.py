"""The recognition worker pool: replaceable at run time, and rebuilt when a worker dies.

`SwappablePool` is a `concurrent.futures.Executor`: the service hands it to
`loop.run_in_executor` as before. `swap(model_dir)` starts a new process pool on the new model
and sends every later task there; the old pool finishes what it already holds (nothing is
dropped) and is shut down in the background. The retrainer (edge_server/knowledge/retrain.py)
calls back from its own thread, so `swap_soon` hops onto the event loop first.

A worker that dies (the OOM killer, a native crash, kill -9) breaks a `ProcessPoolExecutor` for
good: every task it holds fails with `BrokenProcessPool`, and so would every later one. Here the
first task to see a broken pool retires it and a new pool is built after a back-off
(`rebuild_backoff_s` doubling per consecutive failure); the new pool must prove itself by
running `worker.ping` (its workers load the models) before tasks go to it. Tasks that were in
the broken pool are re-submitted once (a view that kills its worker twice fails with
`WorkerPoolError`, so one poisonous view cannot crash-loop the pool); tasks that arrive while it
is down wait for the new pool. After `max_rebuilds` consecutive rebuilds that did not come up,
the pool is `failed`: every task fails with `WorkerPoolError` at once, and the daemon reports
"failed" on /healthz and stops feeding systemd's watchdog, so systemd restarts it.

The same logic drives the Ray backend (`work.backend = "ray"`, edge_server/daemon/ray_pool.py):
its inner executor is a set of Ray actors instead of a process pool, and a dead actor surfaces as
`BrokenExecutor` just as a dead process does here, so swapping, rebuilding and failing behave
alike.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import multiprocessing
import threading
from collections.abc import Callable
from concurrent.futures import BrokenExecutor, Executor, Future, ProcessPoolExecutor
from pathlib import Path
from typing import Any, Literal, TypeVar

from edge_server.daemon import worker
from edge_server.daemon.config import WorkConfig
from edge_server.errors import WorkerPoolError

log = logging.getLogger(__name__)
T = TypeVar("T")
State = Literal["ready", "rebuilding", "failed"]
MAX_TASK_TRIES = 2  # a task whose pool broke is re-submitted once


def _settle(outer: Future[Any], result: Any = None, exc: BaseException | None = None) -> None:
    """Complete `outer` unless its caller cancelled it meanwhile."""
    if outer.done():
        return
    try:
        if exc is not None:
            outer.set_exception(exc)
        else:
            outer.set_result(result)
    except Exception:  # cancelled between the check and the set (InvalidStateError)
        log.debug("worker pool: result of a cancelled task dropped")


class SwappablePool(Executor):
    """A spawn-context process pool of `worker.init`-ed recognition workers on `model_dir`."""

    def __init__(self, work: WorkConfig, model_dir: str | None = None) -> None:
        self._work = work
        self.model_dir = model_dir or work.model_dir
        self._lock = threading.Lock()
        self._pool: Executor | None = self._make(self.model_dir)
        self._generation = 0  # bumped whenever _pool is retired (broken or swapped)
        self._pending: list[Callable[[], None]] = []  # tasks waiting for a rebuilt pool
        self._retiring: set[asyncio.Task[None]] = set()
        self._closed = False
        self.swaps = 0
        self.rebuilds = 0  # pools built after a broken one (counted, in /metrics)
        self.breaks = 0  # broken pools seen
        self.consecutive_failures = 0
        self.state: State = "ready"
        self.last_error = ""

    def _make(self, model_dir: str) -> Executor:
        """A new inner executor on `model_dir` (a backend overrides this: edge_server/daemon/
        ray_pool.py); a dead worker must surface as `BrokenExecutor` from it."""
        return ProcessPoolExecutor(
            max_workers=self._work.n_workers(),
            mp_context=multiprocessing.get_context("spawn"),
            initializer=worker.init,
            initargs=(model_dir, self._work.detector_dir, self._work.worker_nice),
        )

    # ---- tasks ---------------------------------------------------------------------------------
    def submit(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> Future[T]:
        outer: Future[T] = Future()
        self._attempt(outer, functools.partial(fn, *args, **kwargs), 1)
        return outer

    def _attempt(self, outer: Future[Any], call: Callable[[], Any], tries: int) -> None:
        with self._lock:
            if self.state == "failed" or self._closed:
                why = self.last_error if self.state == "failed" else "the pool is shut down"
                _settle(outer, exc=WorkerPoolError(f"recognition workers unavailable: {why}"))
                return
            pool, gen = self._pool, self._generation
            if pool is None:  # being rebuilt: run once the new pool is up
                self._pending.append(lambda: self._attempt(outer, call, tries))
                return
        try:
            inner = pool.submit(call)
        except BrokenExecutor as exc:
            self._broken(gen, exc)
            self._attempt(outer, call, tries)  # waits for the rebuilt pool (same try)
            return
        except RuntimeError as exc:  # shut down between our check and submit
            _settle(outer, exc=WorkerPoolError(f"recognition workers unavailable: {exc}"))
            return
        inner.add_done_callback(lambda f: self._done(f, outer, call, tries, gen))

    def _done(
        self, inner: Future[Any], outer: Future[Any], call: Callable[[], Any], tries: int, gen: int
    ) -> None:
        if inner.cancelled():
            outer.cancel()
            return
        exc = inner.exception()
        if isinstance(exc, BrokenExecutor):
            self._broken(gen, exc)
            if tries >= MAX_TASK_TRIES:
                why = f"a recognition worker died on this task {tries} times"
                _settle(outer, exc=WorkerPoolError(why))
            elif not outer.done():
                self._attempt(outer, call, tries + 1)
            return
        _settle(outer, inner.result() if exc is None else None, exc)

    # ---- breaking and rebuilding ---------------------------------------------------------------
    def _broken(self, gen: int, exc: BaseException) -> None:
        """The pool of generation `gen` is broken: retire it and schedule a rebuild (once)."""
        with self._lock:
            if gen != self._generation or self._closed:
                return  # already handled (every task of a broken pool reports it)
            old, self._pool = self._pool, None
            self._generation += 1
            self.breaks += 1
            self.consecutive_failures += 1
            self.last_error = f"worker pool broken: {exc}"
            if self.consecutive_failures > self._work.max_pool_rebuilds:
                self.state = "failed"
                pending, self._pending = self._pending, []
            else:
                self.state = "rebuilding"
                pending = []
            delay = self._work.pool_rebuild_backoff_s * 2 ** (self.consecutive_failures - 1)
            failed = self.state == "failed"
        if old is not None:
            old.shutdown(wait=False, cancel_futures=True)
        if failed:
            log.critical(
                "worker pool: broken again after %d rebuilds (%s); recognition is down, the "
                "daemon reports failed", self._work.max_pool_rebuilds, exc,
            )  # fmt: skip
            for run in pending:
                run()  # each fails with WorkerPoolError
            return
        log.error(
            "worker pool: a recognition worker died (%s); rebuilding in %.2f s (attempt %d of %d)",
            exc, delay, self.consecutive_failures, self._work.max_pool_rebuilds,
        )  # fmt: skip
        timer = threading.Timer(delay, self._rebuild, (self._generation,))
        timer.daemon = True
        timer.start()

    def _rebuild(self, gen: int) -> None:
        with self._lock:
            if gen != self._generation or self._closed:
                return
            model_dir = self.model_dir
        pool = self._make(model_dir)
        self.rebuilds += 1
        try:
            probe = pool.submit(worker.ping)
        except BrokenExecutor as exc:
            self._install_failed(gen, pool, exc)
            return
        probe.add_done_callback(lambda f: self._probed(f, gen, pool))

    def _probed(self, probe: Future[Any], gen: int, pool: Executor) -> None:
        exc = probe.exception() if not probe.cancelled() else RuntimeError("probe cancelled")
        if exc is not None:
            self._install_failed(gen, pool, exc)
            return
        with self._lock:
            if gen != self._generation or self._closed:
                stale = True
            else:
                stale = False
                self._pool = pool
                self.state, self.consecutive_failures = "ready", 0
                pending, self._pending = self._pending, []
        if stale:
            pool.shutdown(wait=False, cancel_futures=True)
            return
        log.warning("worker pool: rebuilt (rebuild %d); recognition is back", self.rebuilds)
        for run in pending:
            run()

    def _install_failed(self, gen: int, pool: Executor, exc: BaseException) -> None:
        """A rebuilt pool did not come up: count it as another break of generation `gen`."""
        with self._lock:
            if gen != self._generation:
                return
            self._pool = pool  # so that _broken retires it
        self._broken(gen, exc)

    def health(self) -> dict[str, Any]:
        return {
            "state": self.state,
            "rebuilds": self.rebuilds,
            "breaks": self.breaks,
            "last_error": self.last_error,
        }

    def worker_pids(self) -> list[int]:
        """Process ids of the current pool's live workers (tests, diagnostics)."""
        with self._lock:
            pool = self._pool
        own = getattr(pool, "worker_pids", None)  # a backend that knows its workers' pids
        if own is not None:
            return [int(pid) for pid in own()]
        procs = getattr(pool, "_processes", None) or {}
        return [int(pid) for pid, p in dict(procs).items() if p.is_alive()]

    # ---- swapping and closing -------------------------------------------------------------------
    async def swap(self, model_dir: str | Path) -> None:
        """Send later tasks to a new pool on `model_dir`; retire the old one once it is done."""
        new = self._make(str(model_dir))
        with self._lock:
            old, self._pool = self._pool, new
            self.model_dir = str(model_dir)
            self.swaps += 1
            self._generation += 1  # a break reported by the old pool's tasks is not the new one's
            if old is None:  # swapped in while a rebuild was pending: the new pool serves
                self.state = "ready"
            pending, self._pending = self._pending, []
        log.info("worker pool: now on %s (swap %d)", model_dir, self.swaps)
        for run in pending:
            run()
        if old is not None:
            loop = asyncio.get_running_loop()
            await loop.run_in_executor(None, functools.partial(old.shutdown, wait=True))

    def swap_soon(self, loop: asyncio.AbstractEventLoop, model_dir: Path) -> None:
        """Thread-safe: schedule `swap(model_dir)` on `loop` (the retrainer's listener)."""

        def start() -> None:
            task = loop.create_task(self.swap(model_dir))
            self._retiring.add(task)
            task.add_done_callback(self._retired)

        loop.call_soon_threadsafe(start)

    def _retired(self, task: asyncio.Task[None]) -> None:
        self._retiring.discard(task)
        if not task.cancelled() and task.exception() is not None:
            log.error("worker pool: swap failed: %r", task.exception())

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        with self._lock:
            self._closed = True
            pool, self._pool = self._pool, None
            pending, self._pending = self._pending, []
        for run in pending:
            run()  # each fails: the pool is shut down
        if pool is not None:
            pool.shutdown(wait=wait, cancel_futures=cancel_futures)

    async def aclose(self) -> None:
        """Wait for retiring pools, then shut the current one down (cancelling queued work)."""
        if self._retiring:
            await asyncio.gather(*self._retiring, return_exceptions=True)
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(
            None, functools.partial(self.shutdown, wait=True, cancel_futures=True)
        )


def make_pool(work: WorkConfig, model_dir: str | None = None) -> SwappablePool:
    """The pool `work.backend` names: local processes (the default) or actors on a Ray cluster
    (the optional `scale` extra, imported only here)."""
    if work.backend == "ray":
        from edge_server.daemon.ray_pool import RayPool

        return RayPool(work, model_dir)
    return SwappablePool(work, model_dir)
