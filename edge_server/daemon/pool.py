"""The recognition worker pool, replaceable at run time when the knowledge loop swaps a model.

`SwappablePool` is a `concurrent.futures.Executor`: the service hands it to
`loop.run_in_executor` as before. `swap(model_dir)` starts a new process pool on the new model
and sends every later task there; the old pool finishes what it already holds (nothing is
dropped) and is shut down in the background. The retrainer (edge_server/knowledge/retrain.py)
calls back from its own thread, so `swap_soon` hops onto the event loop first.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import multiprocessing
import threading
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

from edge_server.daemon import worker
from edge_server.daemon.config import WorkConfig

log = logging.getLogger(__name__)
T = TypeVar("T")


class SwappablePool(Executor):
    """A spawn-context process pool of `worker.init`-ed recognition workers on `model_dir`."""

    def __init__(self, work: WorkConfig, model_dir: str | None = None) -> None:
        self._work = work
        self.model_dir = model_dir or work.model_dir
        self._lock = threading.Lock()
        self._pool = self._make(self.model_dir)
        self._retiring: set[asyncio.Task[None]] = set()
        self.swaps = 0

    def _make(self, model_dir: str) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=self._work.n_workers(),
            mp_context=multiprocessing.get_context("spawn"),
            initializer=worker.init,
            initargs=(model_dir, self._work.detector_dir, self._work.worker_nice),
        )

    def submit(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> Future[T]:
        with self._lock:
            return self._pool.submit(fn, *args, **kwargs)

    async def swap(self, model_dir: str | Path) -> None:
        """Send later tasks to a new pool on `model_dir`; retire the old one once it is done."""
        new = self._make(str(model_dir))
        with self._lock:
            old, self._pool = self._pool, new
            self.model_dir = str(model_dir)
            self.swaps += 1
        log.info("worker pool: now on %s (swap %d)", model_dir, self.swaps)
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
            pool = self._pool
        pool.shutdown(wait=wait, cancel_futures=cancel_futures)

    async def aclose(self) -> None:
        """Wait for retiring pools, then shut the current one down (cancelling queued work)."""
        if self._retiring:
            await asyncio.gather(*self._retiring, return_exceptions=True)
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(
            None, functools.partial(self.shutdown, wait=True, cancel_futures=True)
        )
