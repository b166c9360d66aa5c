"""The public-cloud simulator speaks both APIs as documented (proto3 JSON for Google), injects
faults, and its shipped recogniser is a real ONNX model with a measured accuracy."""

from __future__ import annotations

import asyncio
import base64
import json
from pathlib import Path
from typing import Any

import aiohttp
import numpy as np
import pytest

from edge_server.cloud.simulator.model import FaultModel, LatencyModel
from edge_server.cloud.simulator.recogniser import DEFAULT_MODEL, OnnxCropRecogniser, decode_image
from edge_server.errors import CloudConfigError
from tests.edge_server.cloud_support import CROP, PAYLOADS, sim

B64 = base64.b64encode(CROP).decode()


def _req(**over: Any) -> dict[str, Any]:
    r = {
        "image": {"content": B64},
        "features": [{"type": "OBJECT_LOCALIZATION"}, {"type": "LABEL_DETECTION", "maxResults": 2}],
    }
    r.update(over)
    return {"requests": [r]}


async def _post(
    url: str,
    body: Any,
    *,
    headers: dict[str, str] | None = None,
    query: str = "?key=k",
    raw: bytes | None = None,
    **kw: Any,
) -> tuple[int, Any, dict[str, str]]:
    async with sim(**kw) as (_app, base), aiohttp.ClientSession() as s:
        data = raw if raw is not None else json.dumps(body).encode()
        async with s.post(f"{base}{url}{query}", data=data, headers=headers or {}) as r:
            text = await r.read()
            try:
                parsed = json.loads(text)
            except ValueError:
                parsed = text
            return r.status, parsed, dict(r.headers)


def g(body: Any, **kw: Any) -> tuple[int, Any, dict[str, str]]:
    kw.setdefault("latency", LatencyModel(fixed_s=0.0))
    return asyncio.run(_post("/v1/images:annotate", body, **kw))


def test_google_success_shape() -> None:
    status, body, _ = g(_req())
    assert status == 200
    (resp,) = body["responses"]
    (obj,) = resp["localizedObjectAnnotations"]
    assert obj["name"] == "Coffee cup" and 0 < obj["score"] <= 1
    assert len(obj["boundingPoly"]["normalizedVertices"]) == 4
    assert [lab["description"] for lab in resp["labelAnnotations"]] == ["Coffee cup", "Rubber duck"]


def test_google_proto3_json_variants() -> None:
    snake = {
        "requests": [
            {"image": {"content": B64}, "features": [{"type": 19, "max_results": "1"}, {"type": 4}]}
        ]
    }
    status, body, _ = g(
        snake, query="?$alt=json;enum-encoding=int", headers={"x-goog-api-key": "k"}
    )
    assert status == 200 and set(body["responses"][0]) == {
        "localizedObjectAnnotations",
        "labelAnnotations",
    }
    urlsafe = base64.urlsafe_b64encode(CROP).decode().rstrip("=")
    status, body, _ = g(_req(image={"content": urlsafe}))
    assert status == 200 and "labelAnnotations" in body["responses"][0]
    status, _, _ = g(_req(), query="", headers={"Authorization": "Bearer tok"})
    assert status == 200


@pytest.mark.parametrize(
    ("body", "kw", "code", "status", "needle"),
    [
        (_req(), {"query": ""}, 403, "PERMISSION_DENIED", "missing a valid API key"),
        (
            _req(),
            {"query": "?key=wrong", "api_keys": frozenset({"good"})},
            400,
            "INVALID_ARGUMENT",
            "API key not valid",
        ),
        (
            _req(),
            {
                "query": "",
                "headers": {"Authorization": "Bearer bad"},
                "api_keys": frozenset({"good"}),
            },
            401,
            "UNAUTHENTICATED",
            "invalid authentication",
        ),
        (None, {"raw": b"{oops"}, 400, "INVALID_ARGUMENT", "Invalid JSON payload"),
        ({"requests": []}, {}, 400, "INVALID_ARGUMENT", "At least one request"),
        (_req(features=[{"type": "NOPE"}]), {}, 400, "INVALID_ARGUMENT", "Feature.Type"),
        (_req(features=[]), {}, 400, "INVALID_ARGUMENT", "No feature"),
        (_req(image={"content": "!!!"}), {}, 400, "INVALID_ARGUMENT", "Base64"),
        ({"requests": [_req()["requests"][0]] * 17}, {}, 400, "INVALID_ARGUMENT", "At most 16"),
    ],
)
def test_google_errors(body: Any, kw: dict[str, Any], code: int, status: str, needle: str) -> None:
    got, resp, _ = g(body, **kw)
    assert got == code
    assert resp["error"]["code"] == code and resp["error"]["status"] == status
    assert needle in resp["error"]["message"]


def test_google_per_image_errors() -> None:
    bad = base64.b64encode(b"not an image").decode()
    _, body, _ = g(_req(image={"content": bad}))
    assert body["responses"][0]["error"] == {"code": 3, "message": "Bad image data."}
    _, body, _ = g(_req(image={"source": {"imageUri": "https://example.com/x.jpg"}}))
    assert body["responses"][0]["error"]["code"] == 7


@pytest.mark.parametrize(
    ("faults", "code"),
    [
        (FaultModel(http_500=1), 500),
        (FaultModel(http_503=1), 503),
        (FaultModel(http_429=1, retry_after_s=7), 429),
    ],
)
def test_google_fault_injection(faults: FaultModel, code: int) -> None:
    got, body, headers = g(_req(), faults=faults)
    assert got == code and body["error"]["code"] == code
    if code == 429:
        assert headers["Retry-After"] == "7"


def test_google_fault_skipped_and_malformed() -> None:
    _, body, _ = g(_req(), faults=FaultModel(skipped=1))
    assert body == {"responses": [{}]}
    status, body, _ = g(_req(), faults=FaultModel(malformed=1))
    assert status == 200 and isinstance(body, bytes)


def test_wrong_label_fault_names_another_object_with_the_same_score() -> None:
    _, right, _ = g(_req())
    _, wrong, _ = g(_req(), faults=FaultModel(wrong_label=1.0))
    (r_obj,), (w_obj,) = (x["responses"][0]["localizedObjectAnnotations"] for x in (right, wrong))
    assert w_obj["name"] != r_obj["name"] and w_obj["score"] == r_obj["score"]
    assert wrong["responses"][0]["labelAnnotations"][0]["description"] == w_obj["name"]
    cs = asyncio.run(
        _cs(steps=1, latency=LatencyModel(fixed_s=0.0), faults=FaultModel(wrong_label=1.0))
    )
    assert cs[1][1]["status"] == "completed" and cs[1][1]["name"] != "coffee cup"


def test_fault_model_validates() -> None:
    with pytest.raises(CloudConfigError):
        FaultModel(hang=0.7, http_500=0.6)
    with pytest.raises(CloudConfigError):
        FaultModel(wrong_label=1.5)
    with pytest.raises(CloudConfigError):
        LatencyModel(scale=0)


async def _cs(steps: int = 0, **kw: Any) -> list[tuple[int, Any]]:
    out: list[tuple[int, Any]] = []
    async with sim(**kw) as (_app, base), aiohttp.ClientSession() as s:
        auth = {"Authorization": "CloudSight k"}
        form = aiohttp.FormData()
        form.add_field("image", CROP, filename="c.jpg", content_type="image/jpeg")
        form.add_field("locale", "en-US")
        async with s.post(f"{base}/v1/images", data=form, headers=auth) as r:
            out.append((r.status, await r.json()))
        token = out[0][1].get("token")
        for _ in range(steps):
            await asyncio.sleep(0.03)
            async with s.get(f"{base}/v1/images/{token}", headers=auth) as r:
                out.append((r.status, await r.json()))
        if steps:
            async with s.post(f"{base}/v1/images/{token}/repost", headers=auth) as r:
                out.append((r.status, await r.json()))
    return out


def test_cloudsight_flow() -> None:
    out = asyncio.run(_cs(steps=2, latency=LatencyModel(fixed_s=0.0)))
    (s0, b0), (s1, b1), _, (s3, b3) = out
    assert s0 == 201 and set(b0) == {"token", "url"}
    assert s1 == 200 and b1["status"] == "completed" and b1["name"] == "coffee cup"
    assert s3 == 201 and b3["status"] == "not completed"
    pending = asyncio.run(_cs(steps=1, latency=LatencyModel(fixed_s=10.0)))
    assert pending[1][1]["status"] == "not completed" and "ttl" in pending[1][1]
    skipped = asyncio.run(
        _cs(steps=1, latency=LatencyModel(fixed_s=0.0), faults=FaultModel(skipped=1))
    )
    assert skipped[1][1]["status"] == "skipped" and skipped[1][1]["reason"]
    hang = asyncio.run(
        _cs(steps=1, latency=LatencyModel(fixed_s=0.0), faults=FaultModel(hang=1), job_ttl_s=0.01)
    )
    assert hang[1][1]["status"] == "timeout"


def test_cloudsight_json_and_validation() -> None:
    async def go() -> list[tuple[int, Any]]:
        res = []
        async with (
            sim(latency=LatencyModel(fixed_s=0.0)) as (_a, base),
            aiohttp.ClientSession() as s,
        ):
            auth = {"Authorization": "CloudSight k"}
            for body, headers in [
                ({"image": "data:image/jpeg;base64," + B64, "locale": "en-US"}, auth),
                ({"locale": "en-US"}, auth),
                ({"image": B64}, auth),
                ({"remote_image_url": "https://example.com/a.jpg", "locale": "en"}, auth),
                ({"image": B64, "locale": "en"}, {"Authorization": "Bearer k"}),
            ]:
                async with s.post(f"{base}/v1/images", json=body, headers=headers) as r:
                    res.append((r.status, await r.json()))
            async with s.get(f"{base}/v1/images/nope", headers=auth) as r:
                res.append((r.status, await r.json()))
        return res

    ok, blank, no_locale, remote, unauth, missing = asyncio.run(go())
    assert ok[0] == 201 and "token" in ok[1]
    assert blank == (422, {"error": {"image": ["can't be blank"]}})
    assert no_locale == (422, {"error": {"locale": ["can't be blank"]}})
    assert remote[0] == 422 and "remote_image_url" in remote[1]["error"]
    assert unauth[0] == 401 and missing[0] == 404


def test_latency_model_matches_the_papers_cloudsight_mean() -> None:
    m = LatencyModel()
    rng = np.random.default_rng(1)
    daily = np.mean([m.sample(rng, h, 4000).mean() for h in range(24)])
    assert abs(daily - 12.26) < 0.5
    assert m.mean_at(20) > m.mean_at(8)  # hour-of-day drift
    x = m.sample(rng, 12, 20000)
    assert np.percentile(x, 99) > 2.5 * np.median(x)  # heavy tail
    assert LatencyModel(scale=0.01).mean_at(3) == pytest.approx(0.01 * m.mean_at(3))


@pytest.mark.skipif(not DEFAULT_MODEL.exists(), reason="model not trained")
def test_shipped_recogniser_is_real_and_knows_more_classes() -> None:
    rec = OnnxCropRecogniser()
    assert {"teddy", "bunny"} <= set(rec.classes)  # unfamiliar to the mission cloud
    assert 0.5 < rec.card.accuracy <= 1.0
    crops = sorted((PAYLOADS / "crops").glob("*.jpg"))
    right = 0
    for p in crops:
        prob = rec.predict(decode_image(p.read_bytes()))
        assert prob.shape == (len(rec.classes),) and abs(float(prob.sum()) - 1) < 1e-4
        right += rec.classes[int(np.argmax(prob))] == p.stem.split("_")[0]
    assert right >= len(crops) // 2, right


def test_simulator_serve_time_does_not_import_open3d() -> None:
    import subprocess
    import sys

    code = (
        "import sys, edge_server.cloud.simulator.cli as c, edge_server.cloud.simulator.app, "
        "edge_server.cloud.simulator.recogniser as r; "
        "r.OnnxCropRecogniser() if r.DEFAULT_MODEL.exists() else None; "
        "print('open3d' in sys.modules, 'firmware_bridge' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        cwd=Path(__file__).parents[2],
    )
    assert out.stdout.split() == ["False", "False"]
