"""Client and AsyncClient against a real server (uvicorn subprocess on 127.0.0.1), and the
retry / integrity rules against an injected transport."""

from __future__ import annotations

import asyncio
import hashlib
import uuid

import httpx
import pytest

from aceslam_client import (
    ArtifactRejectedError,
    AsyncClient,
    BadRequestError,
    Client,
    ConflictError,
    DescriptorMismatchError,
    ForbiddenError,
    IntegrityError,
    MapNotFoundError,
    PayloadTooLargeError,
    TransportError,
    UnauthorizedError,
    _calls,
)
from aceslam_client.errors import ExtractorNotFoundError, ServerError
from client_helpers import random_features, tiny_map


def test_map_lifecycle_and_localize(live, small_frames, small_camera, cache_dir):
    with Client(live.url, live.keys["all"]) as c:
        assert c.health().status == "ok" and c.ready().ready
        info = c.upload_map(live.map_bytes)
        assert info.extractor.id == "xfeat-dense" and info.size_bytes == len(live.map_bytes)
        assert info.map_id in [m.map_id for m in c.list_maps().maps]
        assert c.get_map(info.map_id) == info
        ex = c.feature_extractor(info.map_id, cache_dir=cache_dir)
        assert ex.scale == 0.5  # the map's training_stats.feature_scale
        f = small_frames[5]
        r = c.localize_frame(info.map_id, ex, f.rgb_HW3, f.depth_HW, small_camera)
        assert r.map_id == info.map_id and r.num_features == 300 and r.world_from_cam_44().shape == (4, 4)
        feats = ex.extract(f.rgb_HW3, f.depth_HW, small_camera)
        assert c.localize_points(info.map_id, feats.descriptors_ND, feats.points_cam_N3).num_features == 300
        assert c.localize_rgb(info.map_id, feats, small_camera).num_features == 300
        with pytest.raises(ConflictError) as e:
            c.upload_map(live.map_bytes)
        assert e.value.code == "map_exists" and e.value.status == 409
        c.delete_map(info.map_id)
        with pytest.raises(MapNotFoundError):
            c.get_map(info.map_id)


def test_errors_are_typed(live):
    with Client(live.url, live.keys["all"]) as c:
        map_id = c.upload_map(tiny_map(live.signing_key, seed=11)).map_id
        with pytest.raises(MapNotFoundError) as e:
            c.get_map(str(uuid.uuid4()))
        assert e.value.status == 404 and e.value.problem["code"] == "map_not_found"
        with pytest.raises(BadRequestError) as e:
            c.localize(map_id, b"ACEQ\x01")
        assert e.value.code in ("truncated", "bad_magic")
        with pytest.raises(PayloadTooLargeError):
            c.localize(map_id, b"\0" * (4 * 1024 * 1024 + 1))
        d, p = random_features(100, d=32)
        with pytest.raises(DescriptorMismatchError) as e:
            c.localize_points(map_id, d, p)
        assert e.value.status == 422
        with pytest.raises(ArtifactRejectedError) as e:
            c.upload_map(tiny_map(None, seed=12))  # unsigned
        assert e.value.code.startswith("artifact_") and e.value.status == 422
        with pytest.raises(ValueError):
            c.get_map("../etc/passwd")  # never reaches the server
        with pytest.raises(ExtractorNotFoundError):
            c.extractor_info("ace-encoder")
    with Client(live.url, "ak_not-a-key") as c, pytest.raises(UnauthorizedError):
        c.list_maps()
    with Client(live.url, live.keys["read"]) as c:
        with pytest.raises(ForbiddenError) as e:
            c.upload_map(live.map_bytes)
        assert e.value.code == "forbidden"
        with pytest.raises(ForbiddenError):
            c.localize_points(map_id, *random_features(50))
    with Client(live.url, live.keys["other"]) as c, pytest.raises(MapNotFoundError):
        c.get_map(map_id)  # another tenant's map does not exist for B


def test_async_client(live, cache_dir):
    async def main():
        async with AsyncClient(live.url, live.keys["all"]) as c:
            assert (await c.health()).status == "ok"
            info = await c.upload_map(tiny_map(live.signing_key, seed=21))
            maps, got = await asyncio.gather(c.list_maps(), c.get_map(info.map_id))
            assert info.map_id in [m.map_id for m in maps.maps] and got == info
            results = await asyncio.gather(*[c.localize_points(info.map_id, *random_features(500, seed=k)) for k in range(4)])
            assert [r.num_features for r in results] == [500] * 4
            path = await c.download_extractor(cache_dir=cache_dir)
            assert path.is_file()
            with pytest.raises(MapNotFoundError):
                await c.get_map(str(uuid.uuid4()))
            await c.delete_map(info.map_id)
            with pytest.raises(MapNotFoundError):
                await c.delete_map(info.map_id)

    asyncio.run(main())


def test_extractor_download_verified_and_cached(live, tmp_path):
    with Client(live.url) as c:  # the extractor endpoints need no key
        listed = c.list_extractors().extractors
        info = c.extractor_info("xfeat-dense")
        assert listed == [info] and info.descriptor_dim == 64
        path = c.download_extractor(cache_dir=tmp_path)
        assert hashlib.sha256(path.read_bytes()).hexdigest() == info.onnx_sha256
        mtime = path.stat().st_mtime_ns
        assert c.download_extractor(cache_dir=tmp_path) == path and path.stat().st_mtime_ns == mtime  # cache hit
        r = httpx.get(f"{live.url}/v1/extractors/xfeat-dense", headers={"If-None-Match": f'"{info.onnx_sha256}"'})
        assert r.status_code == 304 and r.headers["X-Content-SHA256"] == info.onnx_sha256


def _info_json(sha: str) -> dict:
    return {
        "extractor_id": "xfeat-dense",
        "weights_sha256": "a" * 64,
        "onnx_sha256": sha,
        "descriptor_dim": 64,
        "scale": 0.5,
        "size_bytes": 5,
    }


def test_tampered_model_is_refused(tmp_path):
    good = b"model"
    sha = hashlib.sha256(good).hexdigest()

    def handler(request: httpx.Request) -> httpx.Response:
        if request.url.path.endswith("/info"):
            return httpx.Response(200, json=_info_json(sha))
        return httpx.Response(200, content=b"MODEL", headers={"X-Content-SHA256": sha})

    with Client("http://server", transport=httpx.MockTransport(handler)) as c, pytest.raises(IntegrityError):
        c.download_extractor(cache_dir=tmp_path)
    assert not list(tmp_path.glob("*.onnx"))


def test_retries_idempotent_calls_only(monkeypatch):
    monkeypatch.setattr(_calls, "BACKOFF_S", 0.0)
    seen: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request.method)
        if len(seen) <= _calls.MAX_RETRIES:
            return httpx.Response(503, json={"code": "unavailable", "status": 503, "title": "x"})
        return httpx.Response(200, json={"status": "ok", "version": "1"})

    with Client("http://server", transport=httpx.MockTransport(handler)) as c:
        assert c.health().status == "ok"
    assert seen == ["GET"] * (_calls.MAX_RETRIES + 1)

    seen.clear()

    def always_503(request: httpx.Request) -> httpx.Response:
        seen.append(request.method)
        return httpx.Response(503, json={"code": "busy", "status": 503, "detail": "later"})

    with Client("http://server", transport=httpx.MockTransport(always_503)) as c, pytest.raises(ServerError) as e:
        c.upload_map(b"x")  # not idempotent: sent once
    assert seen == ["POST"] and e.value.code == "busy"

    def refuse(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("refused", request=request)

    with Client("http://server", transport=httpx.MockTransport(refuse)) as c, pytest.raises(TransportError):
        c.list_maps()


def test_non_problem_error_body():
    def handler(request: httpx.Request) -> httpx.Response:
        return httpx.Response(502, text="<html>bad gateway</html>")

    with Client("http://server", transport=httpx.MockTransport(handler)) as c, pytest.raises(ServerError) as e:
        c.upload_map(b"x")
    assert e.value.code == "http_502" and e.value.status == 502
