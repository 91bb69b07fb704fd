"""Against real uvicorn (``aceslam-server serve`` in a subprocess on 127.0.0.1): CLI-made keys,
upload and localize over HTTP, 8 concurrent clients, privacy of query payloads, streaming size
limit, and a kill -9 in the middle of an upload."""

from __future__ import annotations

import os
import select
import signal
import socket
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import pytest

from aceslam_client.protocol import LocalizeResponse, encode_rgbd_query
from server_helpers import random_query_arrays, server_cli, start_server, tiny_map

OCTET = {"Content-Type": "application/octet-stream"}


def _setup_data_dir(data_dir: Path, signer) -> str:
    """Trust the signer and create a key with the CLI (as an operator would); returns the key."""
    server_cli("trust", "add", str(signer.pub_path), "--data-dir", str(data_dir))
    out = server_cli(
        "keys", "create", "--tenant", "acme", "--scopes", "maps:write,maps:read,localize", "--data-dir", str(data_dir)
    )
    key = out.stdout.strip()
    assert key.startswith("ak_") and key not in (data_dir / "registry.sqlite3").read_bytes().decode("latin-1")
    return key


@pytest.fixture(scope="module")
def live(tmp_path_factory, signer):
    root = tmp_path_factory.mktemp("live")
    data_dir = root / "data"
    key = _setup_data_dir(data_dir, signer)
    server = start_server(data_dir, data_dir / "server.log")  # the log is inside the scanned dir
    headers = {"Authorization": f"Bearer {key}"}
    r = httpx.post(server.url + "/v1/maps", content=tiny_map(signer.private_key), headers={**headers, **OCTET}, timeout=30)
    assert r.status_code == 201, r.text
    yield server, headers, r.json()["map_id"], data_dir
    server.stop()


def test_upload_and_localize_over_http(live):
    server, headers, map_id, _ = live
    with httpx.Client(base_url=server.url, headers=headers, timeout=30) as c:
        assert c.get("/v1/ready").json()["ready"] is True
        assert [m["map_id"] for m in c.get("/v1/maps").json()["maps"]] == [map_id]
        r = c.post(f"/v1/maps/{map_id}/localize", content=encode_rgbd_query(*random_query_arrays(2048)), headers=OCTET)
        assert r.status_code == 200, r.text
        out = LocalizeResponse.model_validate(r.json())
        assert out.num_features == 2048 and out.timings_ms.total > 0
        assert c.get("/metrics").status_code == 200
        bad = c.post(f"/v1/maps/{map_id}/localize", content=b"ACEQ\x01", headers=OCTET)
        assert bad.status_code == 400 and bad.headers["content-type"].startswith("application/problem+json")


def test_eight_clients_fifty_queries_each(live):
    server, headers, map_id, _ = live
    bodies = [encode_rgbd_query(*random_query_arrays(1024, seed=k)) for k in range(8)]

    def client(k: int) -> list[int]:
        with httpx.Client(base_url=server.url, headers=headers, timeout=60) as c:
            statuses = []
            for _ in range(50):
                r = c.post(f"/v1/maps/{map_id}/localize", content=bodies[k], headers=OCTET)
                statuses.append(r.status_code)
                assert r.json()["num_features"] == 1024
            return statuses

    t0 = time.monotonic()
    with ThreadPoolExecutor(8) as pool:
        statuses = [s for ss in pool.map(client, range(8)) for s in ss]
    assert statuses == [200] * 400, {s: statuses.count(s) for s in set(statuses)}
    assert time.monotonic() - t0 < 120


def test_query_payloads_never_reach_the_disk_or_the_log(live):
    server, headers, map_id, data_dir = live
    rng = np.random.default_rng(20261214)
    desc = rng.uniform(-2, 2, (512, 64)).astype(np.float16)
    pts = rng.uniform(0.5, 3.0, (512, 3)).astype(np.float32)
    with httpx.Client(base_url=server.url, headers=headers, timeout=30) as c:
        for k in range(20):
            r = c.post(
                f"/v1/maps/{map_id}/localize", content=encode_rgbd_query(np.roll(desc, k, 0), np.roll(pts, k, 0)), headers=OCTET
            )
            assert r.status_code == 200
        # a rejected query must not be logged either
        assert (
            c.post("/v1/maps/" + map_id + "/localize", content=encode_rgbd_query(desc[:, :32], pts), headers=OCTET).status_code
            == 422
        )
    time.sleep(0.5)  # let the server flush its log and the SQLite WAL
    needles = [desc[0].tobytes(), desc[1].astype(np.float32).tobytes(), pts[:4].tobytes(), desc[:, :32][0].tobytes()]
    needles += [n.hex().encode() for n in needles[:2]]
    files = [p for p in data_dir.rglob("*") if p.is_file()]
    assert any(p.name == "server.log" for p in files) and any(p.suffix == ".acemap" for p in files)
    for p in files:
        content = p.read_bytes()
        for needle in needles:
            assert needle not in content, f"query bytes found in {p}"


def test_upload_stream_is_cut_at_the_limit(live):
    """Chunked upload of up to 256 MB: the server answers 413 after ~32 MB, never buffering it all."""
    server, headers, _, _ = live
    host, port = server.url.removeprefix("http://").split(":")
    sent, chunk = 0, b"\0" * (256 << 10)
    response = b""
    with socket.create_connection((host, int(port)), timeout=30) as s:
        s.sendall(
            (
                f"POST /v1/maps HTTP/1.1\r\nHost: {host}\r\nAuthorization: {headers['Authorization']}\r\n"
                "Content-Type: application/octet-stream\r\nTransfer-Encoding: chunked\r\n\r\n"
            ).encode()
        )
        try:
            while sent < 256 << 20:
                # read the answer as soon as it is there: once the server closes, a reset may drop it
                if select.select([s], [], [], 0.002)[0]:
                    response = s.recv(4096)
                    break
                s.sendall(b"%x\r\n" % len(chunk) + chunk + b"\r\n")
                sent += len(chunk)
            else:
                response = s.recv(4096)
            while response and b"payload_too_large" not in response:  # headers and body may come apart
                more = s.recv(4096)
                if not more:
                    break
                response += more
        except (BrokenPipeError, ConnectionResetError):
            pass
    assert sent < 64 << 20, f"sent {sent >> 20} MB before the server stopped reading"
    assert response.startswith(b"HTTP/1.1 413"), response[:200]
    assert b"payload_too_large" in response


def test_kill_9_during_upload_leaves_no_half_map(tmp_path, signer):
    data_dir = tmp_path / "data"
    key = _setup_data_dir(data_dir, signer)
    headers = {"Authorization": f"Bearer {key}"}
    server = start_server(data_dir, tmp_path / "server.log")
    try:
        first = httpx.post(
            server.url + "/v1/maps", content=tiny_map(signer.private_key, seed=5), headers={**headers, **OCTET}, timeout=30
        )
        assert first.status_code == 201
        big = tiny_map(signer.private_key, seed=6)
        declared = 24 << 20  # within the 32 MB limit; only part of it is ever sent
        host, port = server.url.removeprefix("http://").split(":")
        with socket.create_connection((host, int(port)), timeout=30) as s:
            s.sendall(
                (
                    f"POST /v1/maps HTTP/1.1\r\nHost: {host}\r\nAuthorization: {headers['Authorization']}\r\n"
                    f"Content-Type: application/octet-stream\r\nContent-Length: {declared}\r\n\r\n"
                ).encode()
            )
            s.sendall(big)
            for _ in range(8):  # a slow client: 8 MB over ~0.8 s
                s.sendall(b"\0" * (1 << 20))
                time.sleep(0.1)
            os.kill(server.proc.pid, signal.SIGKILL)
            server.proc.wait(10)
    finally:
        server.stop()
    server = start_server(data_dir, tmp_path / "server.log")
    try:
        with httpx.Client(base_url=server.url, headers=headers, timeout=30) as c:
            maps = c.get("/v1/maps").json()
            assert [m["map_id"] for m in maps["maps"]] == [first.json()["map_id"]] and maps["total"] == 1
            r = c.post(
                f"/v1/maps/{first.json()['map_id']}/localize", content=encode_rgbd_query(*random_query_arrays(256)), headers=OCTET
            )
            assert r.status_code == 200, r.text
    finally:
        server.stop()
    leftovers = [p.name for p in (data_dir / "maps").rglob("*") if p.is_file()]
    assert leftovers == [f"{first.json()['map_id']}.acemap"], leftovers
