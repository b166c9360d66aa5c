"""The aiohttp application of `robocloud-edge`: app factory, cleanup contexts, run().

Cleanup contexts open (in order) the map store, the recognition worker pool (each worker opens its
own ONNX session), the HTTP client session + the cloud phase transition, and the LCM bridge with
the service's tasks; they close in reverse order on SIGTERM / SIGINT.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import logging
import signal
import sys
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

from aiohttp import web

from edge_server.cloud.config import CloudConfig
from edge_server.cloud.service import open_phase_process
from edge_server.daemon.config import EdgeConfig, load
from edge_server.daemon.pool import SwappablePool, make_pool
from edge_server.daemon.service import EdgeService
from edge_server.errors import ConfigError, EdgeError
from edge_server.http.app import add_routes
from edge_server.http.metrics import Registry
from edge_server.map.service import MapService
from edge_server.recognition import ModelCard
from edge_server.recognition.openset import Confidence
from lcmtypes.aio import AsyncBridge
from lcmtypes.codec import rans
from lcmtypes.errors import WireError
from lcmtypes.logs import setup_logging
from lcmtypes.systemd import sd_notify as notify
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
    confidence = Confidence.from_model_dir(
        Path(cfg.work.model_dir), cfg.work.psi, cfg.work.min_view_agreement
    )
    cloud_cfg = gate_from_card(cfg.cloud, confidence)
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
        pool = make_pool(cfg.work)
        state["pool"] = pool
        yield
        await pool.aclose()

    async def cloud_ctx(app: web.Application) -> AsyncIterator[None]:
        # public-cloud requests run in a child process of their own (its own event loop and
        # HTTP session), so recognition and LCM traffic here cannot delay a deadline there
        phase = await open_phase_process(cloud_cfg)
        phase.bind_metrics(registry)  # quota, spend and hedging counters on /metrics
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
        db = cfg.learn.db_path or cfg.map.db_path
        kb = KnowledgeBase.open(db, cfg.learn.knowledge(), recognizer=recognizer)
        state["kb"] = kb
        rt = await _start_retrainer(cfg, kb, state["pool"]) if cfg.learn.retrain else None  # type: ignore[arg-type]
        state["retrainer"] = rt
        from edge_server.knowledge.loop import maintenance_loop

        upkeep = asyncio.get_running_loop().create_task(
            maintenance_loop(kb, cfg.learn.maintain_every_s)  # ageing + cloud retention
        )
        yield
        upkeep.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await upkeep
        if rt is not None:
            await asyncio.get_running_loop().run_in_executor(None, rt.stop)
        kb.close()

    async def lcm_ctx(app: web.Application) -> AsyncIterator[None]:
        hub: HubProcess | None = ensure_hub(cfg.link.lcm_url) if cfg.link.start_hub else None
        bus = Bus(cfg.link.lcm_url, role="edge")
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
            confidence=confidence,
        )
        app[SERVICE] = service
        if cfg.viz.rerun_path:  # Rerun is imported only then (the optional `viz` extra)
            from edge_server.viz.live import LiveViz
            from edge_server.viz.rerun_log import Recorder

            rec = Recorder(cfg.viz.rerun_path, max_points=cfg.viz.max_points,
                           grid_every_s=cfg.viz.grid_every_s)  # fmt: skip
            service.viz = LiveViz(rec, state["map"])
            log.info("recording to %s (Rerun)", cfg.viz.rerun_path)
        # the codec decoder's numba kernels: compiled here on a fresh machine (1.5-3.5 s, then
        # cached on disk for the workers) rather than in the first view's decode
        took = await asyncio.get_running_loop().run_in_executor(None, rans.warm_up_kernels)
        if took is not None:
            log.info("codec decode kernels ready in %.2f s", took)
        bridge = AsyncBridge(bus)
        bridge.start()
        service.start()
        notify("READY=1")
        log.info("edge %s ready on %s", cfg.edge_id, cfg.link.lcm_url)
        yield
        notify("STOPPING=1")
        bridge.stop()
        await service.stop()
        if service.viz is not None:
            service.viz.close()
        if hub is not None:
            hub.stop()

    app.cleanup_ctx.extend([map_ctx, pool_ctx, cloud_ctx, knowledge_ctx, lcm_ctx])

    def status() -> dict[str, object]:
        service = app.get(SERVICE)
        if service is None:
            return {"state": "starting"}
        phase = state.get("phase")
        cloud = phase.status() if phase is not None else None  # type: ignore[attr-defined]
        out = {**service.status(), "cloud": cloud}  # quota, spend, hedging
        # the public-cloud I/O children (respawned when they die): not ready -> degraded
        children = {
            lane.name: {
                "state": lane.dispatcher.state,
                "respawns": lane.dispatcher.respawns,
                "pid": lane.dispatcher.pid,
            }
            for lane in (phase.transition.race.lanes if phase is not None else ())  # type: ignore[attr-defined]
            if hasattr(lane.dispatcher, "respawns")
        }
        if children:
            out["cloud_io"] = children
            if out["state"] in ("ready", "busy") and any(
                c["state"] != "ready" for c in children.values()
            ):
                out["state"] = "degraded"
        return out

    class _LazyMap:
        """The HTTP routes are registered before the map store opens; forward to it."""

        def __getattr__(self, name: str) -> object:
            return getattr(state["map"], name)

    class _LazyKnowledge:
        def __getattr__(self, name: str) -> object:
            return getattr(state["kb"], name)

    class _LazyRetrainer:
        def __getattr__(self, name: str) -> object:
            rt = state.get("retrainer")
            if rt is None:
                raise EdgeError("the retrainer is not running")
            return getattr(rt, name)

    add_routes(app, _LazyMap(), registry, cfg.http.token(), status)  # type: ignore[arg-type]
    if cfg.learn.enabled:
        from edge_server.knowledge.http import add_knowledge_routes

        add_knowledge_routes(
            app,
            _LazyKnowledge(),  # type: ignore[arg-type]
            cfg.http.token(),
            _LazyRetrainer() if cfg.learn.retrain else None,
        )
    return app


async def _start_retrainer(cfg: EdgeConfig, kb: Any, pool: SwappablePool) -> Any:
    """The knowledge loop's background retrainer; its swaps and rollbacks re-point the worker
    pool (a model swapped in by an earlier run is loaded now, before any view arrives)."""
    from edge_server.knowledge.retrain import Retrainer, held_out_from_dataset

    def data(path: str, sets: bool) -> Any:
        return held_out_from_dataset(Path(path), sets=sets) if path else None

    loop = asyncio.get_running_loop()
    store = cfg.learn.db_path or cfg.map.db_path
    held_out, base_train = await loop.run_in_executor(
        None, lambda: (data(cfg.learn.held_out, False), data(cfg.learn.base_train, True))
    )
    rt = await loop.run_in_executor(
        None,
        lambda: Retrainer(
            kb,
            Path(cfg.work.model_dir),
            cfg.learn.models_root(store),
            cfg.learn.retrain_config(),
            held_out=held_out,
            base_train=base_train,
        ),
    )
    if Path(rt.current_dir) != Path(cfg.work.model_dir):
        await pool.swap(rt.current_dir)
    rt.subscribe(lambda model_dir: pool.swap_soon(loop, model_dir))
    return rt.start()


def gate_from_card(cloud: CloudConfig, confidence: Confidence) -> CloudConfig:
    """The cloud config with Ψthr from the model card for the configured confidence, unless
    `[cloud.gate] psi_thr` sets it."""
    if cloud.gate.psi_thr is not None:
        return cloud
    gate = dataclasses.replace(cloud.gate, psi_thr=confidence.threshold)
    log.info("gate: psi = %r, Ψthr %.4f from the model card", confidence.method, gate.psi_thr)
    return dataclasses.replace(cloud, gate=gate)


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
        setup_logging(args.log_level, cfg.log.file, cfg.log.max_bytes, cfg.log.backups)
    except (ConfigError, EdgeError, OSError) as exc:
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
