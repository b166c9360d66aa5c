"""The aiohttp application of `robocloud-edge`: app factory, cleanup contexts, run().

Cleanup contexts open (in order) the map store, the recognition worker pool (each worker opens its
own ONNX session), the HTTP client session + the cloud phase transition, and the LCM bridge with
the service's tasks; they close in reverse order on SIGTERM / SIGINT.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import multiprocessing
import signal
import sys
from collections.abc import AsyncIterator
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from aiohttp import web

from edge_server.cloud.service import open_phase_process
from edge_server.daemon import worker
from edge_server.daemon.config import EdgeConfig, load
from edge_server.daemon.service import EdgeService
from edge_server.daemon.systemd import notify
from edge_server.errors import ConfigError, EdgeError
from edge_server.http.app import add_routes
from edge_server.http.metrics import Registry
from edge_server.map.service import MapService
from edge_server.recognition import ModelCard
from lcmtypes.aio import AsyncBridge
from lcmtypes.errors import WireError
from lcmtypes.transport import Bus, HubProcess, ensure_hub

log = logging.getLogger("edge_server.daemon")
CFG = web.AppKey("cfg", EdgeConfig)
SERVICE = web.AppKey("service", EdgeService)


def make_app(cfg: EdgeConfig) -> web.Application:
    """The daemon's application for `cfg` (nothing is opened until the app starts)."""
    app = web.Application(client_max_size=64 * 1024)
    app[CFG] = cfg
    registry = Registry()
    card = ModelCard.read(Path(cfg.work.model_dir) / "model_card.json")
    state: dict[str, object] = {}

    async def map_ctx(app: web.Application) -> AsyncIterator[None]:
        state["map"] = MapService(
            cfg.map.db_path,
            cfg.map.merge_radius_m,
            shared_frame=cfg.map.shared_frame or None,
            metrics=registry,
        )
        yield
        state["map"].close()  # type: ignore[attr-defined]

    async def pool_ctx(app: web.Application) -> AsyncIterator[None]:
        pool = ProcessPoolExecutor(
            max_workers=cfg.work.n_workers(),
            mp_context=multiprocessing.get_context("spawn"),
            initializer=worker.init,
            initargs=(cfg.work.model_dir, cfg.work.detector_dir, cfg.work.worker_nice),
        )
        state["pool"] = pool
        yield
        pool.shutdown(wait=True, cancel_futures=True)

    async def cloud_ctx(app: web.Application) -> AsyncIterator[None]:
        # public-cloud requests run in a child process of their own (its own event loop and
        # HTTP session), so recognition and LCM traffic here cannot delay a deadline there
        phase = await open_phase_process(cfg.cloud)
        state["phase"] = phase
        yield
        await phase.aclose()

    async def knowledge_ctx(app: web.Application) -> AsyncIterator[None]:
        if not cfg.learn.enabled:
            yield
            return
        from edge_server.knowledge import KnowledgeBase
        from edge_server.recognition import Recognizer

        recognizer = Recognizer.from_model_dir(Path(cfg.work.model_dir))
        kb = KnowledgeBase.open(
            cfg.learn.db_path or cfg.map.db_path, cfg.learn.knowledge(), recognizer=recognizer
        )
        state["kb"] = kb
        yield
        kb.close()

    async def lcm_ctx(app: web.Application) -> AsyncIterator[None]:
        hub: HubProcess | None = ensure_hub(cfg.link.lcm_url) if cfg.link.start_hub else None
        bus = Bus(cfg.link.lcm_url)
        phase = state["phase"]
        service = EdgeService(
            cfg,
            bus,
            state["pool"],  # type: ignore[arg-type]
            phase.transition,  # type: ignore[attr-defined]
            state["map"],  # type: ignore[arg-type]
            registry,
            card.other_class,
            knowledge=state.get("kb"),
        )
        app[SERVICE] = service
        bridge = AsyncBridge(bus)
        bridge.start()
        service.start()
        notify("READY=1")
        log.info("edge %s ready on %s", cfg.edge_id, cfg.link.lcm_url)
        yield
        notify("STOPPING=1")
        bridge.stop()
        await service.stop()
        if hub is not None:
            hub.stop()

    app.cleanup_ctx.extend([map_ctx, pool_ctx, cloud_ctx, knowledge_ctx, lcm_ctx])

    def status() -> dict[str, object]:
        service = app.get(SERVICE)
        return service.status() if service is not None else {"state": "starting"}

    class _LazyMap:
        """The HTTP routes are registered before the map store opens; forward to it."""

        def __getattr__(self, name: str) -> object:
            return getattr(state["map"], name)

    class _LazyKnowledge:
        def __getattr__(self, name: str) -> object:
            return getattr(state["kb"], name)

    add_routes(app, _LazyMap(), registry, cfg.http.token(), status)  # type: ignore[arg-type]
    if cfg.learn.enabled:
        from edge_server.knowledge.http import add_knowledge_routes

        add_knowledge_routes(app, _LazyKnowledge(), cfg.http.token())  # type: ignore[arg-type]
    return app


async def serve(cfg: EdgeConfig, stop: asyncio.Event) -> None:
    """Run the daemon until `stop` is set."""
    app = make_app(cfg)
    runner = web.AppRunner(app, handle_signals=False)
    await runner.setup()
    site = web.TCPSite(runner, cfg.http.host, cfg.http.port)
    await site.start()
    port = site._server.sockets[0].getsockname()[1]  # type: ignore[union-attr]
    log.info("HTTP on http://%s:%d/", cfg.http.host, port)
    print(f"robocloud-edge: http://{cfg.http.host}:{port}/", flush=True)
    if cfg.http.port_file:
        Path(cfg.http.port_file).write_text(str(port))
    try:
        await stop.wait()
    finally:
        await runner.cleanup()


def run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="robocloud-edge", description="RoboCloud edge daemon")
    parser.add_argument("--config", required=True, type=Path)
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=args.log_level.upper(),
        stream=sys.stderr,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        cfg = load(args.config)
        ModelCard.read(Path(cfg.work.model_dir) / "model_card.json")
    except (ConfigError, EdgeError) as exc:
        print(f"robocloud-edge: bad configuration: {exc}", file=sys.stderr)
        return 2

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop.set)
        await serve(cfg, stop)

    try:
        asyncio.run(main())
    except (EdgeError, WireError, OSError) as exc:
        log.error("robocloud-edge stopped: %s", exc)
        return 1
    with contextlib.suppress(Exception):
        logging.shutdown()
    return 0
