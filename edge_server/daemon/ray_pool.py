"""The Ray backend of the recognition pool (`work.backend = "ray"`, the optional `scale` extra).

A site that outgrows one edge machine runs recognition on its own Ray cluster: `work.workers`
Ray actors, each a `RecognitionActor` that loads the models once (as a process-pool worker does
in `worker.init`) and then runs the same `worker.recognise` / `worker.detect_image` calls. The
daemon stays the site's one LCM endpoint: robots never join the cluster; the daemon is a Ray
driver that hands views to the actors and gets `ViewOutcome`s back through Ray's object store.

`RayPool` is a `SwappablePool` whose inner executor is an `ActorExecutor` instead of a process
pool, so model swaps (the retrainer's swap and rollback), the rebuild after a dead worker (an
actor killed, its node lost) with back-off and a ping probe, the re-submission of its tasks
once, and the "failed" state all come from the same code (edge_server/daemon/pool.py). The
actors are not restarted by Ray (`max_restarts=0`): a dead actor breaks its executor, like a
dead process breaks a `ProcessPoolExecutor`, and the pool builds a new set.

The model files travel through the object store (one copy per model version and node, under
the node's temp directory, keyed by content hash): the cluster's nodes need the `robocloud`
package, not the edge's model directories (retrained models live next to the edge's store).
"""

from __future__ import annotations

import hashlib
import logging
import os
import queue
import tempfile
import threading
from collections.abc import Callable
from concurrent.futures import BrokenExecutor, CancelledError, Executor, Future
from concurrent.futures import wait as wait_all
from pathlib import Path
from typing import Any, TypeVar

from edge_server.daemon import worker
from edge_server.daemon.config import WorkConfig
from edge_server.daemon.pool import SwappablePool
from edge_server.errors import WorkerPoolError

log = logging.getLogger(__name__)
T = TypeVar("T")
MAX_MODEL_BYTES = 512 * 1024 * 1024  # a model directory larger than this is a mistake
PING_TIMEOUT_S = 60.0


def _ray() -> Any:
    """Import Ray (an optional extra) with its usage reporting off, or say what is missing."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # Ray reports usage outside otherwise
    try:
        import ray
    except ImportError as exc:
        raise WorkerPoolError(
            "work.backend = 'ray' needs Ray: pip install 'robocloud[scale]'"
        ) from exc
    return ray


def connect(address: str) -> Any:
    """Join the Ray cluster at `address` as a driver (once per process); returns the module."""
    ray = _ray()
    if not ray.is_initialized():
        try:
            ray.init(
                address=address,
                namespace="robocloud",
                logging_level=logging.WARNING,
                log_to_driver=False,
            )
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise WorkerPoolError(f"cannot join the Ray cluster at {address!r}: {exc}") from exc
        log.info("ray: joined the cluster at %s (%s)", address, ray.cluster_resources())
    return ray


def pack_dir(path: str) -> dict[str, bytes]:
    """The files under `path` (relative name -> bytes), to ship a model to the actors."""
    root = Path(path)
    if not root.is_dir():
        raise WorkerPoolError(f"model directory {path!r} does not exist")
    files, total = {}, 0
    for p in sorted(root.rglob("*")):
        if p.is_file():
            data = p.read_bytes()
            total += len(data)
            if total > MAX_MODEL_BYTES:
                raise WorkerPoolError(f"model directory {path!r} is over {MAX_MODEL_BYTES} bytes")
            files[p.relative_to(root).as_posix()] = data
    return files


def unpack_dir(files: dict[str, bytes], tag: str) -> str:
    """Write `files` under this node's temp dir once (keyed by their hash); returns the dir."""
    digest = hashlib.sha256()
    for name in sorted(files):
        digest.update(name.encode() + b"\0" + hashlib.sha256(files[name]).digest())
    dest = Path(tempfile.gettempdir()) / "robocloud-ray-models" / f"{tag}-{digest.hexdigest()[:16]}"
    if dest.is_dir():
        return str(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{tag}-", dir=dest.parent))
    for name, data in files.items():
        target = tmp / name
        if not target.resolve().is_relative_to(tmp.resolve()):
            raise WorkerPoolError(f"model file name {name!r} leaves its directory")
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    try:
        tmp.rename(dest)  # atomic; another actor on this node may have won the race
    except OSError:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
    return str(dest)


class RecognitionActor:
    """One recognition worker on the cluster: the models loaded once, then any worker call."""

    def __init__(self, model: dict[str, bytes], detector: dict[str, bytes] | None, nice: int):
        model_dir = unpack_dir(model, "model")
        detector_dir = unpack_dir(detector, "detector") if detector else ""
        worker.load(model_dir, detector_dir, nice)

    def run(self, fn: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
        return fn(*args, **kwargs)

    def pid(self) -> int:
        return worker.ping()

    def node(self) -> str:
        import ray

        return str(ray.get_runtime_context().get_node_id())


class _Completer:
    """Completes the executors' futures on a thread of its own: Ray runs an ObjectRef future's
    callbacks on its own thread, where calling Ray again (the pool's re-submission after a
    break, `ray.kill` of the broken set) deadlocks (seen here: a kill -9 of an actor hung)."""

    def __init__(self) -> None:
        self._jobs: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def put(self, job: Callable[[], None]) -> None:
        with self._lock:
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="ray-complete", daemon=True)
                self._thread.start()
        self._jobs.put(job)

    def _run(self) -> None:
        while True:
            job = self._jobs.get()
            try:
                job()
            except Exception:  # a callback's own bug must not stop every later completion
                log.exception("ray: completing a task failed")


_COMPLETER = _Completer()


class ActorExecutor(Executor):
    """`n` RecognitionActors on the cluster behind the `Executor` interface: a task goes to the
    actor with the fewest tasks in flight; a dead actor breaks the executor (`BrokenExecutor`
    for its tasks and every later submit), as a dead worker breaks a process pool."""

    def __init__(self, ray: Any, n: int, model_dir: str, detector_dir: str, nice: int) -> None:
        self._ray = ray
        model = ray.put(pack_dir(model_dir))
        detector = ray.put(pack_dir(detector_dir)) if detector_dir else None
        cls = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(RecognitionActor)
        # SPREAD: the actors go to different nodes while there are free ones
        self._actors = [
            cls.options(scheduling_strategy="SPREAD").remote(model, detector, nice)
            for _ in range(n)
        ]
        self._load = [0] * n
        self._lock = threading.Lock()
        self._inflight: set[Future[Any]] = set()
        self._broken = ""
        self._shutdown = False
        self._dead = (ray.exceptions.RayActorError, ray.exceptions.ObjectLostError)

    def submit(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> Future[T]:
        with self._lock:
            if self._broken:
                raise BrokenExecutor(self._broken)
            if self._shutdown:
                raise RuntimeError("cannot schedule new futures after shutdown")
            i = min(range(len(self._actors)), key=self._load.__getitem__)
            self._load[i] += 1
            outer: Future[T] = Future()
            outer.set_running_or_notify_cancel()
            self._inflight.add(outer)
        ref = self._actors[i].run.remote(fn, args, kwargs)
        ref.future().add_done_callback(
            lambda f: _COMPLETER.put(lambda: self._finished(f, outer, i))
        )
        return outer

    def _finished(self, inner: Future[Any], outer: Future[Any], i: int) -> None:
        exc = inner.exception() if not inner.cancelled() else CancelledError("ray task cancelled")
        if isinstance(exc, self._dead):
            with self._lock:
                if not self._broken:
                    self._broken = f"a recognition actor died: {type(exc).__name__}: {exc}"
                why = self._broken
            exc = BrokenExecutor(why)
        with self._lock:
            self._load[i] -= 1
            self._inflight.discard(outer)
        if exc is not None:
            outer.set_exception(exc)
        else:
            outer.set_result(inner.result())

    def worker_pids(self) -> list[int]:
        """Process ids of the live actors (tests, diagnostics; the actors may be on other nodes)."""
        refs = [a.pid.remote() for a in self._actors]
        pids = []
        for ref in refs:
            try:
                pids.append(int(self._ray.get(ref, timeout=PING_TIMEOUT_S)))
            except Exception:  # a dead actor has no pid
                log.debug("ray: an actor did not answer its pid")
        return pids

    def nodes(self) -> list[str]:
        """The Ray node of each live actor (diagnostics; SPREAD puts them on different nodes)."""
        return [str(n) for n in self._ray.get([a.node.remote() for a in self._actors])]

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        with self._lock:
            self._shutdown = True
            inflight = list(self._inflight)
        if cancel_futures:
            self._kill()  # their tasks fail (as BrokenExecutor) at once
            return
        if wait:
            wait_all(inflight)
            self._kill()
            return

        # like a process pool: what was submitted still finishes, then the actors go
        def later() -> None:
            wait_all(inflight)
            self._kill()

        threading.Thread(target=later, daemon=True).start()

    def _kill(self) -> None:
        for actor in self._actors:
            try:
                self._ray.kill(actor, no_restart=True)
            except Exception as exc:  # already dead, or the cluster is gone
                log.debug("ray: kill actor: %s", exc)


class RayPool(SwappablePool):
    """`SwappablePool` on Ray actors at `work.ray_address` (see the module docstring)."""

    def __init__(self, work: WorkConfig, model_dir: str | None = None) -> None:
        self._ray_mod = connect(work.ray_address)
        super().__init__(work, model_dir)

    def _make(self, model_dir: str) -> Executor:
        w = self._work
        return ActorExecutor(self._ray_mod, w.n_workers(), model_dir, w.detector_dir, w.worker_nice)
