"""The HTTP API through TestClient: maps CRUD, auth (401/403/404), every bad input → 4xx problem+json."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from aceslam.artifact import MAGIC
from aceslam_client.protocol import LocalizeResponse, MapInfo, Problem, encode_rgb_query, encode_rgbd_query
from server_helpers import random_query_arrays, tiny_map

OCTET = {"Content-Type": "application/octet-stream"}


def _problem(resp, status: int, code: str) -> Problem:
    assert resp.status_code == status, resp.text
    assert resp.headers["content-type"].startswith("application/problem+json")
    p = Problem.model_validate(resp.json())
    assert (p.status, p.code) == (status, code) and p.title and "Traceback" not in resp.text
    return p


@pytest.fixture()
def tiny(signer) -> bytes:
    return tiny_map(signer.private_key)


def _map_id(env, data) -> str:
    r = env.upload(data)
    assert r.status_code == 201, r.text
    return r.json()["map_id"]


def _localize(env, map_id, body, who="a"):
    return env.client.post(f"/v1/maps/{map_id}/localize", content=body, headers={**env.h(who), **OCTET})


def test_health_ready_and_openapi(env):
    assert env.client.get("/v1/health").json()["status"] == "ok"
    ready = env.client.get("/v1/ready").json()
    assert ready["ready"] and all(ready["checks"].values())
    paths = env.client.get("/openapi.json").json()["paths"]
    assert {"/v1/maps", "/v1/maps/{map_id}", "/v1/maps/{map_id}/localize", "/v1/health", "/v1/ready"} <= set(paths)
    body = paths["/v1/maps/{map_id}/localize"]["post"]["requestBody"]["content"]
    assert "application/octet-stream" in body


def test_upload_list_get_delete(env, tiny):
    r = env.upload(tiny)
    assert r.status_code == 201
    info = MapInfo.model_validate(r.json())
    assert r.headers["location"] == f"/v1/maps/{info.map_id}"
    assert info.size_bytes == len(tiny) and info.extractor.descriptor_dim == 64 and info.signer_key_id
    listed = env.client.get("/v1/maps", headers=env.h()).json()
    assert listed["total"] == 1 and listed["maps"][0]["map_id"] == info.map_id
    assert env.client.get(f"/v1/maps/{info.map_id}", headers=env.h("a_read")).json() == r.json()
    _problem(env.upload(tiny), 409, "map_exists")
    assert env.client.delete(f"/v1/maps/{info.map_id}", headers=env.h()).status_code == 204
    _problem(env.client.get(f"/v1/maps/{info.map_id}", headers=env.h()), 404, "map_not_found")
    _problem(env.client.delete(f"/v1/maps/{info.map_id}", headers=env.h()), 404, "map_not_found")
    assert not list(env.settings.maps_dir.rglob("*.acemap"))
    assert env.upload(tiny).status_code == 201  # re-upload after delete is fine


def test_auth_401_403_404(env, tiny):
    map_id = _map_id(env, tiny)
    for headers in (
        {},
        {"Authorization": "Bearer nope"},
        {"Authorization": "Basic abc"},
        {"Authorization": "Bearer " + "x" * 5000},
    ):
        p = _problem(env.client.get("/v1/maps", headers=headers), 401, "unauthorized")
        assert p.detail
    _problem(env.client.post("/v1/maps", content=tiny, headers=OCTET), 401, "unauthorized")
    # a read-only key can list but not upload, delete or localize
    assert env.client.get("/v1/maps", headers=env.h("a_read")).status_code == 200
    _problem(env.upload(tiny, who="a_read"), 403, "forbidden")
    _problem(env.client.delete(f"/v1/maps/{map_id}", headers=env.h("a_read")), 403, "forbidden")
    desc, pts = random_query_arrays(50)
    _problem(_localize(env, map_id, encode_rgbd_query(desc, pts), who="a_read"), 403, "forbidden")
    # another tenant sees nothing of tenant A's map
    assert env.client.get("/v1/maps", headers=env.h("b")).json() == {"maps": [], "total": 0}
    _problem(env.client.get(f"/v1/maps/{map_id}", headers=env.h("b")), 404, "map_not_found")
    _problem(env.client.delete(f"/v1/maps/{map_id}", headers=env.h("b")), 404, "map_not_found")
    _problem(_localize(env, map_id, encode_rgbd_query(desc, pts), who="b"), 404, "map_not_found")
    # tenant B may register the same artifact in its own namespace
    assert env.upload(tiny, who="b").status_code == 201


def test_bad_uploads(env, signer, other_signer, tiny):
    data = bytearray(tiny)
    data[len(data) // 2] ^= 0x01
    _problem(env.upload(bytes(data)), 422, "artifact_bad_signature")
    _problem(env.upload(tiny_map(None)), 422, "artifact_unsigned")
    _problem(env.upload(tiny_map(other_signer.private_key)), 422, "artifact_unknown_signer")
    _problem(env.upload(b"not a map"), 422, "artifact_bad_magic")
    _problem(env.upload(b""), 422, "artifact_truncated")
    _problem(env.upload(tiny[: len(tiny) // 3]), 422, "artifact_truncated")
    _problem(env.upload(MAGIC + b"\xff" * 64), 422, "artifact_too_large")  # a header length field of 4 GB
    assert env.client.get("/v1/maps", headers=env.h()).json()["total"] == 0
    assert not [p for p in env.settings.data_dir.rglob("*") if p.suffix in (".acemap", ".tmp")]


def test_untrusted_signer_becomes_trusted_without_restart(env, other_signer):
    data = tiny_map(other_signer.private_key, seed=1)
    _problem(env.upload(data), 422, "artifact_unknown_signer")
    env.trust(other_signer.pub_path)
    assert env.upload(data).status_code == 201


def test_oversized_bodies_are_refused_while_streaming(env_factory):
    env = env_factory(max_upload_bytes=64 * 1024, max_query_bytes=4096)

    def body(n_chunks, size=16 * 1024):
        yield from (b"\0" * size for _ in range(n_chunks))

    # no Content-Length (chunked transfer); that reading stops at the limit is checked against
    # real uvicorn in test_e2e.py (TestClient buffers the whole body before the app sees it)
    _problem(env.client.post("/v1/maps", content=body(100), headers={**env.h(), **OCTET}), 413, "payload_too_large")
    # a declared Content-Length over the limit is refused before reading
    _problem(env.client.post("/v1/maps", content=b"\0" * (64 * 1024 + 1), headers={**env.h(), **OCTET}), 413, "payload_too_large")
    desc, pts = random_query_arrays(200)
    _problem(_localize(env, "00000000-0000-0000-0000-000000000000", encode_rgbd_query(desc, pts)), 413, "payload_too_large")


def test_default_limits_upload_32mb_query_4mb(env):
    assert env.settings.max_upload_bytes == 32 * 1024 * 1024 and env.settings.max_query_bytes == 4 * 1024 * 1024
    _problem(
        env.client.post("/v1/maps", content=b"\0" * (32 * 1024 * 1024 + 1), headers={**env.h(), **OCTET}),
        413,
        "payload_too_large",
    )


def test_bad_localize_payloads(env, tiny):
    map_id = _map_id(env, tiny)
    desc, pts = random_query_arrays(100)
    good = encode_rgbd_query(desc, pts)
    assert _localize(env, map_id, good).status_code == 200
    _problem(_localize(env, map_id, good[:-3]), 400, "truncated")
    _problem(_localize(env, map_id, good + b"\0" * 4), 400, "length_mismatch")
    _problem(_localize(env, map_id, b"GET / HTTP/1.1"), 400, "bad_magic")
    _problem(_localize(env, map_id, b""), 400, "truncated")
    nan = bytearray(good)
    nan[16:20] = struct.pack("<f", float("inf"))
    _problem(_localize(env, map_id, bytes(nan)), 422, "non_finite")
    p = _problem(_localize(env, map_id, encode_rgbd_query(*random_query_arrays(100, d=128))), 422, "descriptor_dim_mismatch")
    assert "64" in p.detail and "128" in p.detail
    too_many = struct.pack("<4sHHII", b"ACEQ", 1, 1, 16385, 64) + b"\0" * 1024
    _problem(_localize(env, map_id, too_many), 422, "too_many_features")
    _problem(_localize(env, "not-a-map", good), 404, "map_not_found")
    bad_rgb = bytearray(encode_rgb_query(desc, pts[:, :2], 500, 500, 320, 240))
    bad_rgb[16:20] = struct.pack("<f", 0.0)
    _problem(_localize(env, map_id, bytes(bad_rgb)), 422, "bad_intrinsics")


def test_localize_response_shape_and_16384_features_accepted(env, tiny):
    map_id = _map_id(env, tiny)
    desc, pts = random_query_arrays(16384)
    r = _localize(env, map_id, encode_rgbd_query(desc, pts))
    assert r.status_code == 200, r.text
    out = LocalizeResponse.model_validate(r.json())
    assert out.map_id == map_id and out.num_features == 16384
    T = out.world_from_cam_44()
    assert T.shape == (4, 4) and np.allclose(T[3], [0, 0, 0, 1])
    assert np.allclose(out.translation, T[:3, 3]) and np.isclose(np.linalg.norm(out.quaternion_xyzw), 1.0)
    assert set(out.timings_ms.model_dump()) == {"decode", "predict", "ransac", "total"}
    assert out.timings_ms.total >= out.timings_ms.predict + out.timings_ms.ransac
    # a random head explains random points poorly: a failed pose is a 200 with success=False
    few = _localize(env, map_id, encode_rgbd_query(*random_query_arrays(2)))
    assert few.status_code == 200 and few.json()["success"] is False and few.json()["inliers"] == 0


def test_validation_and_routing_errors_are_problem_json(env):
    _problem(env.client.get("/v1/maps?limit=0", headers=env.h()), 422, "validation_error")
    _problem(env.client.get("/v1/maps?offset=abc", headers=env.h()), 422, "validation_error")
    _problem(env.client.get("/v1/nowhere"), 404, "not_found")
    _problem(env.client.put("/v1/maps", headers=env.h()), 405, "method_not_allowed")


@pytest.mark.local_only  # exact counts of one app's requests (the Ray ingress counts every test's)
def test_metrics_count_routes_without_map_ids_or_tenants(env, tiny):
    map_id = _map_id(env, tiny)
    desc, pts = random_query_arrays(100)
    for _ in range(3):
        assert _localize(env, map_id, encode_rgbd_query(desc, pts)).status_code == 200
    text = env.client.get("/metrics").text
    assert 'aceslam_http_requests_total{method="POST",route="/v1/maps/{map_id}/localize",status="200"} 3.0' in text
    assert "aceslam_localize_duration_seconds_count" in text
    assert "aceslam_map_cache_misses_total 1.0" in text and "aceslam_map_cache_hits_total 2.0" in text
    assert "aceslam_maps_loaded 1.0" in text
    assert map_id not in text and "tenant-a" not in text
