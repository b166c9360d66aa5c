"""HTTP API of the edge server (aiohttp): health, metrics, the map as JSON / PNG, the live page.

    GET    /healthz               200 if the provider's "state" (or "status") is ready / busy /
                                  degraded, else 503; the body is the provider's dict
    GET    /metrics               Prometheus text format (the daemon's Registry)
    GET    /map                   JSON (?frame=NAME, ?grid=0 without grid images, ?observations=1)
    GET    /map.png               PNG of one frame (?frame=NAME; default the first frame)
    GET    /map/objects/{id}      one instance with every observation (and its crop's metadata)
    GET    /map/objects/{id}/crop bearer token; the instance's latest crop (JPEG, memory only)
    DELETE /map/objects/{id}      bearer token; soft-removes the instance (observations kept)
    POST   /map/reset             bearer token; soft-removes all instances (?frame= one frame)
    GET    /                      the live map page (static/index.html + map.js + map.css)

Reads that render (JSON, PNG, observations) run in the default thread pool, so the event loop
never encodes images or waits on SQLite; writes run on the map service's writer thread.
"""

from __future__ import annotations

import asyncio
import functools
import json
import logging
import time
from collections.abc import Awaitable, Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

from aiohttp import web

from edge_server.errors import MapError, StorageError
from edge_server.http.auth import check_bearer
from edge_server.http.metrics import CONTENT_TYPE, Registry
from edge_server.map.render import instance_json, observation_json
from edge_server.map.service import MapService

log = logging.getLogger(__name__)
T = TypeVar("T")
StatusProvider = Callable[[], Mapping[str, Any]]
HEALTHY = frozenset({"ready", "busy", "degraded"})
STATIC_DIR = Path(__file__).with_name("static")
STATIC_FILES = {"map.js": "application/javascript", "map.css": "text/css"}
CSP = "default-src 'self'; img-src 'self' data:; style-src 'self'; script-src 'self'"

MAP_KEY = web.AppKey("robocloud_map", MapService)
METRICS_KEY = web.AppKey("robocloud_metrics", Registry)
TOKEN_KEY = web.AppKey("robocloud_token", str)
STATUS_KEY = web.AppKey("robocloud_status", object)


async def _off_loop(fn: Callable[..., T], *args: Any, **kw: Any) -> T:
    return await asyncio.get_running_loop().run_in_executor(
        None, functools.partial(fn, *args, **kw)
    )


def _json(data: Any, status: int = 200, headers: Mapping[str, str] | None = None) -> web.Response:
    return web.Response(
        text=json.dumps(data, allow_nan=False),
        status=status,
        content_type="application/json",
        headers=headers,
    )


def _frame(request: web.Request) -> str | None:
    f = request.query.get("frame")
    return f if f else None


def _instance_id(request: web.Request) -> int:
    try:
        return int(request.match_info["id"])
    except ValueError:
        raise web.HTTPBadRequest(text="instance id must be an integer\n") from None


def _metrics_middleware(reg: Registry) -> Any:
    requests = reg.counter(
        "robocloud_http_requests_total", "HTTP requests served", ("method", "route", "status")
    )
    latency = reg.histogram(
        "robocloud_http_request_seconds", "HTTP request handling time", ("route",)
    )

    @web.middleware
    async def mw(
        request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
    ) -> web.StreamResponse:
        route = request.match_info.route.resource
        name = route.canonical if route is not None else "other"
        t0 = time.perf_counter()
        status = 500
        try:
            resp = await handler(request)
            status = resp.status
            return resp
        except web.HTTPException as e:
            status = e.status
            raise
        finally:
            requests.labels(method=request.method, route=name, status=status).inc()
            latency.labels(route=name).observe(time.perf_counter() - t0)

    return mw


@web.middleware
async def _errors_middleware(
    request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
) -> web.StreamResponse:
    try:
        resp = await handler(request)
    except MapError as e:
        raise web.HTTPNotFound(text=f"{e}\n") from e
    except StorageError as e:
        log.error("map store failed on %s %s: %s", request.method, request.path, e)
        raise web.HTTPServiceUnavailable(text="map store unavailable\n") from e
    resp.headers.setdefault("X-Content-Type-Options", "nosniff")
    resp.headers.setdefault("Cache-Control", "no-cache")
    return resp


async def healthz(request: web.Request) -> web.Response:
    provider = request.app[STATUS_KEY]
    try:
        status: dict[str, Any] = dict(provider()) if callable(provider) else {"status": "ready"}
    except Exception as e:  # a broken provider means unhealthy, not a 500
        log.error("status provider failed: %r", e)
        status = {"status": "error", "error": type(e).__name__}
    # the daemon's provider says "state" (as status_t does); "status" is accepted too
    state = str(status.get("state", status.get("status", "ready")))
    m = request.app[MAP_KEY]
    try:
        status.setdefault("map", {"instances": len(m.instances()), "frames": m.frames()})
    except (KeyError, AttributeError):  # a lazily opened map that is not open yet
        status.setdefault("map", None)
    return _json(status, status=200 if state in HEALTHY else 503)


async def metrics(request: web.Request) -> web.Response:
    text = request.app[METRICS_KEY].render()
    return web.Response(body=text.encode("utf-8"), headers={"Content-Type": CONTENT_TYPE})


async def get_map(request: web.Request) -> web.Response:
    m = request.app[MAP_KEY]
    frame, grid = _frame(request), request.query.get("grid", "1") != "0"
    obs = request.query.get("observations", "0") == "1"
    key = f"{frame or '*'}-{int(grid)}-{int(obs)}"
    if request.headers.get("If-None-Match") == f'"{m.revision}-{key}"':
        return web.Response(status=304, headers={"ETag": f'"{m.revision}-{key}"'})
    doc = await _off_loop(m.to_json, frame, with_grid=grid, with_observations=obs)
    return _json(doc, headers={"ETag": f'"{doc["revision"]}-{key}"'})


async def get_png(request: web.Request) -> web.Response:
    m = request.app[MAP_KEY]
    body = await _off_loop(m.png, _frame(request))
    return web.Response(body=body, content_type="image/png")


async def get_object(request: web.Request) -> web.Response:
    m = request.app[MAP_KEY]
    inst = m.instance(_instance_id(request))
    if inst is None:
        raise web.HTTPNotFound(text="no such instance\n")
    doc = instance_json(inst)
    doc["removed"] = inst.removed
    stored = await _off_loop(m.observations, inst.instance_id)
    doc["observations"] = [observation_json(s) for s in stored]
    crop = m.crops.get(inst.instance_id)
    doc["crop"] = None if crop is None else {
        "request_id": crop.request_id, "view_index": crop.view_index, "bytes": len(crop.jpeg),
        "faces_blurred": crop.faces_blurred, "stamp": crop.stamp,
    }  # fmt: skip
    return _json(doc)


async def get_crop(request: web.Request) -> web.Response:
    """The latest crop: a picture of the robot's surroundings, so behind the bearer token like
    every state-changing route (no token configured: 403), never cached by the browser."""
    check_bearer(request, request.app[TOKEN_KEY])
    crop = request.app[MAP_KEY].crops.get(_instance_id(request))
    if crop is None:
        raise web.HTTPNotFound(text="no crop kept for this instance\n")
    return web.Response(body=crop.jpeg, content_type="image/jpeg",
                        headers={"Cache-Control": "no-store"})  # fmt: skip


async def delete_object(request: web.Request) -> web.Response:
    check_bearer(request, request.app[TOKEN_KEY])
    m = request.app[MAP_KEY]
    iid = _instance_id(request)
    if not await m.call(m.remove, iid):
        raise web.HTTPNotFound(text="no such live instance\n")
    log.info("instance %d removed over HTTP", iid)
    return _json({"removed": iid})


async def post_reset(request: web.Request) -> web.Response:
    check_bearer(request, request.app[TOKEN_KEY])
    m = request.app[MAP_KEY]
    frame = _frame(request)
    n = await m.call(m.reset, frame)
    log.info("map reset over HTTP (frame %s): %d instances removed", frame or "*", n)
    return _json({"removed": n, "frame": frame})


async def page(request: web.Request) -> web.FileResponse:
    return web.FileResponse(
        STATIC_DIR / "index.html",
        headers={"Content-Security-Policy": CSP, "Content-Type": "text/html"},
    )


async def static(request: web.Request) -> web.FileResponse:
    name = request.match_info["name"]
    if name not in STATIC_FILES:
        raise web.HTTPNotFound()
    return web.FileResponse(STATIC_DIR / name, headers={"Content-Type": STATIC_FILES[name]})


def add_routes(
    app: web.Application,
    map_service: MapService,
    metrics_registry: Registry,
    token: str | None,
    status_provider: StatusProvider | None = None,
) -> None:
    """Register the API on an application the daemon builds (call before the app starts)."""
    app[MAP_KEY] = map_service
    app[METRICS_KEY] = metrics_registry
    app[TOKEN_KEY] = token or ""
    app[STATUS_KEY] = status_provider
    app.middlewares.append(_metrics_middleware(metrics_registry))
    app.middlewares.append(_errors_middleware)
    app.router.add_get("/healthz", healthz)
    app.router.add_get("/metrics", metrics)
    app.router.add_get("/map", get_map)
    app.router.add_get("/map.png", get_png)
    app.router.add_get("/map/objects/{id}", get_object)
    app.router.add_get("/map/objects/{id}/crop", get_crop)
    app.router.add_delete("/map/objects/{id}", delete_object)
    app.router.add_post("/map/reset", post_reset)
    app.router.add_get("/", page)
    app.router.add_get("/static/{name}", static)


def make_http_app(
    map_service: MapService,
    metrics_registry: Registry,
    token: str | None,
    status_provider: StatusProvider | None = None,
) -> web.Application:
    """A ready aiohttp application serving the API (the daemon may instead call `add_routes`)."""
    app = web.Application(client_max_size=64 * 1024)
    add_routes(app, map_service, metrics_registry, token, status_provider)
    return app
