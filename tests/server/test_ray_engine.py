"""The Ray Serve engine on a one-machine Ray cluster (HTTP on 127.0.0.1, 2 Localizer replicas of at most 2 maps
each; ``conftest.ray_serve``, one per session): the local engine's answers, multiplexing bounds and
routing, the replicas' own refusals as the local engine's problem+json, a replica killed under load.

test_api.py's tests run on this deployment too (their ``[ray]`` cases).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import torch

from aceslam.reloc.query import features_to_query
from aceslam_client.protocol import encode_rgbd_query
from aceslam_client.protocol.wire import decode_query
from aceslam_server.auth import hash_key
from ray_helpers import MAPS_PER_REPLICA, REPLICAS, _untrust
from server_helpers import make_env, random_query_arrays, tiny_map

pytest.importorskip("ray.serve", reason="the Ray engine tests need the scale extra (ray[serve])")

OCTET = {"Content-Type": "application/octet-stream"}


def _post(env, map_id, body):
    return env.client.post(f"/v1/maps/{map_id}/localize", content=body, headers={**env.h(), **OCTET})


def _answer(r, status: int = 200) -> dict:
    assert r.status_code == status, r.text
    return r.json()


def _upload(env, data: bytes) -> str:
    return _answer(env.upload(data), 201)["map_id"]


def _same(a: dict, b: dict) -> None:
    """Equal answers: success, counts, inlier ratio; the pose to 1e-6."""
    assert (a["success"], a["inliers"], a["num_features"]) == (b["success"], b["inliers"], b["num_features"])
    assert a["inlier_ratio"] == pytest.approx(b["inlier_ratio"], abs=1e-9)
    assert np.allclose(a["world_from_cam"], b["world_from_cam"], atol=1e-6, rtol=0)


@pytest.fixture()
def ray_env(ray_serve):
    e = ray_serve.env()
    yield e
    e.close()


@pytest.fixture()
def local_env(tmp_path, signer):
    e = make_env(tmp_path / "local", signer)
    yield e
    e.close()


def test_answers_equal_the_local_engine_on_several_maps(ray_env, local_env, signer, trained_map):
    maps = [trained_map.data] + [tiny_map(signer.private_key, seed=s) for s in (1, 2, 3)]
    feats = list(trained_map.held_out.values())[:6]
    queries = {
        0: [features_to_query(f) for f in feats] + [features_to_query(feats[0], trained_map.sequence.intrinsics, rgb_only=True)],
        **{k: [encode_rgbd_query(*random_query_arrays(n, seed=k)) for n in (50, 700, 3000)] for k in (1, 2, 3)},
    }
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the replicas (torch_threads=1): the same float sums
    try:
        for k, data in enumerate(maps):
            ray_id, local_id = _upload(ray_env, data), _upload(local_env, data)
            for body in queries[k]:
                _same(_answer(_post(ray_env, ray_id, body)), _answer(_post(local_env, local_id, body)))
    finally:
        torch.set_num_threads(threads)


def test_64_maps_spread_over_the_replicas_answer_as_the_local_engine(ray_env, ray_serve, local_env, signer, trained_map):
    """Done-when of issue 21: 64 maps, queries spread over them (each map three times, in an order
    that keeps evicting: 2 replicas hold at most 2 maps each), every answer the local engine's."""
    maps = [trained_map.data] + [tiny_map(signer.private_key, seed=100 + s) for s in range(63)]
    real = [features_to_query(f) for f in list(trained_map.held_out.values())[:3]]
    ids = [(_upload(ray_env, data), _upload(local_env, data)) for data in maps]
    before = sum(s["loads"] for s in ray_serve.replica_stats())
    order = np.random.default_rng(0).permutation(np.repeat(np.arange(len(maps)), 3))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the replicas (torch_threads=1): the same float sums
    try:
        for n, k in enumerate(order):
            body = real[n % 3] if k == 0 else encode_rgbd_query(*random_query_arrays(300, seed=int(k)))
            _same(_answer(_post(ray_env, ids[k][0], body)), _answer(_post(local_env, ids[k][1], body)))
    finally:
        torch.set_num_threads(threads)
    stats = ray_serve.replica_stats()
    assert len(stats) == REPLICAS and all(len(s["maps"]) <= MAPS_PER_REPLICA for s in stats), stats
    assert sum(s["loads"] for s in stats) - before >= len(maps)  # every map was loaded, most of them again


def _metric(text: str, name: str) -> float:
    return float(next(line.split()[-1] for line in text.splitlines() if line.startswith(name + " ")))


def test_multiplexing_bounds_maps_per_replica_and_routes_to_holders(ray_env, ray_serve, signer):
    ids = [_upload(ray_env, tiny_map(signer.private_key, seed=10 + i)) for i in range(6)]
    body = encode_rgbd_query(*random_query_arrays(200))
    for map_id in ids + ids[::-1]:
        _answer(_post(ray_env, map_id, body))
    stats = ray_serve.replica_stats()
    assert len(stats) == REPLICAS
    assert all(len(s["maps"]) <= MAPS_PER_REPLICA for s in stats), stats
    # queries on maps a replica holds go to it: no more loads
    time.sleep(1.0)  # the replicas push what they hold to the routers every 0.1 s
    before = ray_serve.replica_stats()
    # only this test's maps: a replica no query here reached still holds an earlier test's (maybe deleted) map
    held = [map_id for s in before for m in s["maps"] if (map_id := m.partition(":")[2]) in ids]
    assert len(held) >= MAPS_PER_REPLICA  # a replica that saw >= 3 of the 6 maps holds its last 2
    metrics0 = ray_env.client.get("/metrics").text
    for map_id in held * 4:
        _answer(_post(ray_env, map_id, body))
    after = ray_serve.replica_stats()
    assert sum(s["loads"] for s in after) == sum(s["loads"] for s in before), (before, after)
    metrics1 = ray_env.client.get("/metrics").text
    hits = _metric(metrics1, "aceslam_map_cache_hits_total") - _metric(metrics0, "aceslam_map_cache_hits_total")
    assert hits == len(held) * 4 and _metric(metrics1, "aceslam_maps_loaded") <= REPLICAS * MAPS_PER_REPLICA


def test_replica_refusals_are_the_local_engines_problems(ray_env, ray_serve, signer):
    map_id = _upload(ray_env, tiny_map(signer.private_key, seed=20))
    tenant = ray_env.storage.lookup_key(hash_key(ray_env.keys["a"])).tenant_id
    handle = ray_serve.localizer()
    query = decode_query(encode_rgbd_query(*random_query_arrays(100)))
    # a map gone between the ingress's check and the replica's load
    gone = handle.options(multiplexed_model_id=f"{tenant}:00000000-0000-0000-0000-000000000000").localize.remote(query, "")
    assert gone.result(timeout_s=60).problem[:2] == (404, "map_not_found")
    wide = decode_query(encode_rgbd_query(*random_query_arrays(100, d=128)))
    reply = handle.options(multiplexed_model_id=f"{tenant}:{map_id}").localize.remote(wide, "").result(timeout_s=60)
    assert reply.problem[:2] == (422, "descriptor_dim_mismatch") and reply.outcome is None


def test_a_map_whose_signer_was_untrusted_is_refused_alike(env, other_signer):
    """On every engine: a stored map that no longer verifies (its signer untrusted after upload) is a 422 when loaded."""
    kid = env.trust(other_signer.pub_path)
    map_id = _upload(env, tiny_map(other_signer.private_key, seed=30))
    _untrust(env.settings, {kid})
    r = _post(env, map_id, encode_rgbd_query(*random_query_arrays(100)))
    assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json"), r.text
    assert r.json()["code"] == "artifact_unknown_signer" and "Traceback" not in r.text


def _localizer_actors() -> list[str]:
    import ray

    return [a["name"] for a in ray.util.list_named_actors(all_namespaces=True) if "#Localizer#" in a["name"]]


def test_a_killed_replica_costs_only_its_in_flight_queries(ray_env, ray_serve, signer):
    import ray

    ids = [_upload(ray_env, tiny_map(signer.private_key, seed=40 + i)) for i in range(2)]
    bodies = [encode_rgbd_query(*random_query_arrays(2048, seed=i)) for i in range(2)]
    expected = [_answer(_post(ray_env, m, b)) for m, b in zip(ids, bodies)]
    killed_at: list[float] = []
    done: list[tuple[float, int, dict | str]] = []  # (start time, status, answer or text)

    def client(k: int) -> None:  # until 20 queries started after the kill (at most 40 s)
        deadline, n, after = time.monotonic() + 40.0, k, 0
        while time.monotonic() < deadline and after < 20:
            t0 = time.monotonic()
            r = _post(ray_env, ids[n % 2], bodies[n % 2])
            done.append((t0, r.status_code, r.json() if r.status_code == 200 else r.text))
            n += 1
            after += bool(killed_at and t0 > killed_at[0])

    threads = [threading.Thread(target=client, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    time.sleep(2.0)
    victim = _localizer_actors()[0]
    killed_at.append(time.monotonic())
    ray.kill(ray.get_actor(victim, namespace="serve"), no_restart=True)
    for t in threads:
        t.join(60)
    failed = [(t0, s, a) for t0, s, a in done if s != 200]
    assert len(failed) <= len(threads), failed  # at most the queries in flight at the kill
    assert all(s == 503 and "problem" in a for _, s, a in failed), failed  # never a 500
    later = [a for t0, s, a in done if t0 > killed_at[0]]
    assert len(later) >= 40 and all(isinstance(a, dict) for a in later)
    for a in later:
        _same(a, expected[ids.index(a["map_id"])])
    # Serve replaces the replica (a fresh worker process: tens of seconds on 2 busy cores)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(ray_serve.replica_stats()) < REPLICAS:
        time.sleep(1.0)
    assert len(ray_serve.replica_stats()) == REPLICAS and victim not in _localizer_actors()


def test_serve_engine_ray_refuses_bad_replica_bounds_in_one_line(tmp_path):
    """Checked before any Ray process starts: exit 2, one ``error:`` line."""
    env = {**os.environ, "ACESLAM_RAY_MIN_REPLICAS": "3", "ACESLAM_RAY_MAX_REPLICAS": "2"}
    cmd = [sys.executable, "-m", "aceslam_server.cli", "serve", "--engine", "ray", "--data-dir", str(tmp_path / "d")]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 2 and p.stderr.strip().splitlines() == [
        "error: need ACESLAM_RAY_MIN_REPLICAS <= ACESLAM_RAY_INITIAL_REPLICAS <= ACESLAM_RAY_MAX_REPLICAS"
    ], p.stderr


def test_direct_ingress_flags_only_for_the_in_process_cluster_and_outside_rays_ports(tmp_path):
    from aceslam_server.ray_engine import direct_ingress_env
    from aceslam_server.settings import Settings, SettingsError

    assert direct_ingress_env(Settings(data_dir=tmp_path), 8000) == {}
    flags = direct_ingress_env(Settings(data_dir=tmp_path, ray_direct_ingress_port=20741, ray_ingress_replicas=2), 8000)
    assert flags == {
        "RAY_SERVE_ENABLE_DIRECT_INGRESS": "1",
        "RAY_SERVE_THROUGHPUT_OPTIMIZED": "1",
        "RAY_SERVE_DIRECT_INGRESS_MIN_HTTP_PORT": "20741",
        "RAY_SERVE_DIRECT_INGRESS_MAX_HTTP_PORT": "20743",  # one port per ingress replica, end exclusive
    }
    for bad in (
        {"ray_direct_ingress_port": 18123},  # inside Ray's worker ports: binds fail at random
        {"ray_direct_ingress_port": 8000},  # the proxy's own port
        {"ray_direct_ingress_port": 7999, "ray_ingress_replicas": 2},  # a range that takes the proxy's port
        {"ray_direct_ingress_port": 20741, "ray_address": "auto"},  # other nodes would not see the flags
    ):
        with pytest.raises(SettingsError):
            direct_ingress_env(Settings(data_dir=tmp_path, **bad), 8000)


def test_serve_engine_ray_refuses_a_direct_ingress_port_in_rays_range_in_one_line(tmp_path):
    env = {**os.environ, "ACESLAM_RAY_DIRECT_INGRESS_PORT": "15000"}
    cmd = [sys.executable, "-m", "aceslam_server.cli", "serve", "--engine", "ray", "--data-dir", str(tmp_path / "d")]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert p.stderr.startswith("error: ACESLAM_RAY_DIRECT_INGRESS_PORT: 15000-15000 must lie outside"), p.stderr
