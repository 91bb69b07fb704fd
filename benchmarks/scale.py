"""Scale-out on Ray Serve against the local engine, on this machine, HTTP on 127.0.0.1 (issue 21 part 4). Prints tables.

1. queries/s and p50 / p99 (client-side, whole HTTP round trip) of the local engine (a real
   ``aceslam-server serve`` subprocess) and of the Ray engine with 1 and 2 Localizer replicas,
   for 1 / 8 / 64 distinct maps queried at random (seeded), with the map-cache hit share
   (the local LRU of ``cache_size`` maps; Ray: ``ray_max_maps_per_replica`` per replica);
2. Ray's overhead per query: single-client p50 on one map, Ray minus local (target <= 5 ms);
3. a Localizer replica ``ray.kill``-ed under 4-client load: share of failed queries, seconds until
   Serve's replacement serves, whether every later answer equals the one before the kill;
4. a 16-client load run (60 s) on the Ray engine: errors must be 0;
5. schemathesis over the whole OpenAPI schema against the Ray deployment: 5xx must be 0;
6. benchmarks/upload_crash.py (SIGKILL mid-upload, SQLite and PostgreSQL) when it is there.

Maps: by default one map trained by ACE-SLAM on a short synthetic orbit, registered 64 times
(64 map ids, each loaded on its own), queried with real XFeat features of held-out 640x480
frames (2048 each); ``--quick``: random default-size heads and random 2048-feature queries, far
fewer queries, 10 s runs (a smoke run, not numbers to quote).

    python benchmarks/scale.py [--quick] [--queries 240] [--load-seconds 60] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import random
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "examples"), str(ROOT / "tests" / "server")]
from _common import die_with_parent, stop_process_group, wait_healthy  # noqa: E402
from aceslam.artifact import build_artifact, generate_keypair, load_private_key, serialize  # noqa: E402
from aceslam.config import HeadConfig, SlamConfig  # noqa: E402
from aceslam.features.extractors import XFeatDense, sha256_file, xfeat_weights_path  # noqa: E402
from aceslam.reloc.heads import build_head  # noqa: E402
from aceslam_client.protocol import encode_rgbd_query  # noqa: E402
from aceslam_server.auth import create_key  # noqa: E402
from aceslam_server.settings import Settings  # noqa: E402
from aceslam_server.storage import open_storage  # noqa: E402

SCOPES = frozenset({"maps:write", "maps:read", "localize", "sessions"})
OCTET = {"Content-Type": "application/octet-stream"}
MAP_COUNTS = (1, 8, 64)
FEATURES = 2048


# --- maps and queries ---------------------------------------------------------------------------


def make_maps(key, n: int, quick: bool) -> tuple[list[bytes], list[bytes]]:
    """``n`` signed maps and 4 query bodies (see the module docstring)."""
    if quick:
        ex_id, sha = XFeatDense.extractor_id, sha256_file(xfeat_weights_path())
        maps = []
        for i in range(n):
            torch.manual_seed(i)
            maps.append(serialize(build_artifact(build_head(64, HeadConfig()), ex_id, sha, 64, {"feature_scale": 1.0}), key))
        rng = np.random.default_rng(0)
        bodies = [
            encode_rgbd_query(
                rng.standard_normal((FEATURES, 64)).astype(np.float16),
                rng.uniform([-1, -1, 0.5], [1, 1, 4], (FEATURES, 3)).astype(np.float32),
            )
            for _ in range(4)
        ]
        return maps, bodies
    from aceslam.io.synthetic import SyntheticSequence, preset
    from aceslam.reloc.query import features_to_query
    from aceslam.slam.runner import run_slam

    seq = SyntheticSequence(preset("demo", num_frames=24, width=320, height=240, fx=262.5, fy=262.5))
    run = run_slam(seq, SlamConfig(mode="offline", seed=0).with_overrides(features={"scale": 1.0}))
    ex = run.extractor
    maps = [
        serialize(
            build_artifact(run.system.head, ex.extractor_id, ex.weights_sha256, ex.descriptor_dim, {"feature_scale": 1.0}), key
        )
        for _ in range(n)
    ]
    big = SyntheticSequence(preset("demo", num_frames=24, width=640, height=480, fx=525.0, fy=525.0))
    bodies = []
    for i in (3, 9, 13, 19):  # held-out renders, ~4800 features each, 2048 kept (seeded)
        bodies.append(features_to_query(ex.extract(big.frame(i), big.intrinsics), max_features=FEATURES, seed=i))
    return maps, bodies


# --- engines ------------------------------------------------------------------------------------


@dataclass
class Engine:
    name: str
    url: str
    key: str
    map_ids: list[str] = field(default_factory=list)

    @property
    def headers(self) -> dict:
        return {"Authorization": f"Bearer {self.key}"}

    def upload_all(self, maps: list[bytes]) -> None:
        with httpx.Client(base_url=self.url, timeout=120) as c:
            for data in maps:
                r = c.post("/v1/maps", content=data, headers={**self.headers, **OCTET})
                if r.status_code not in (201, 409):
                    raise RuntimeError(f"upload: {r.status_code} {r.text}")
                if r.status_code == 201:
                    self.map_ids.append(r.json()["map_id"])

    def metric(self, name: str) -> float:
        text = httpx.get(self.url + "/metrics", timeout=30).text
        return sum(float(line.split()[-1]) for line in text.splitlines() if line.startswith(name) and not line.startswith("#"))


def prepare(settings: Settings, signer_pub: Path) -> str:
    """Trust the signer and make an API key on the engine's storage; returns the key."""
    storage = open_storage(settings)
    try:
        storage.add_trusted_key(signer_pub.read_bytes())
        return create_key(storage, "bench", SCOPES)
    finally:
        storage.close()


def start_server(
    data_dir: Path, key_pub: Path, engine: str = "local", extra_env: dict | None = None, answer_port: int | None = None
) -> tuple[Engine, subprocess.Popen]:
    """``aceslam-server serve --engine ENGINE`` as a subprocess on 127.0.0.1 (its log in
    ``data_dir/server.log``), healthy; ``answer_port``: where it answers when not ``--port``."""
    from server_helpers import free_port

    data_dir.mkdir(parents=True, exist_ok=True)
    key = prepare(Settings(data_dir=data_dir, device="cpu"), key_pub)
    port = free_port()
    env = {**os.environ, "ACESLAM_DEVICE": "cpu", "ACESLAM_LOG_LEVEL": "WARNING", **(extra_env or {})}
    cmd = [sys.executable, "-m", "aceslam_server.cli", "serve", "--engine", engine, "--data-dir", str(data_dir)]
    log_path = data_dir / "server.log"
    with open(log_path, "ab") as log:  # the child keeps its own copy of the descriptor
        proc = subprocess.Popen(
            cmd + ["--host", "127.0.0.1", "--port", str(port)],
            env=env,
            stdout=log,
            stderr=log,
            start_new_session=True,
            preexec_fn=die_with_parent(),
        )
    url = f"http://127.0.0.1:{answer_port or port}"
    wait_healthy(url, proc, 600, log_path)
    return Engine(engine, url, key), proc


def ray_settings(data_dir: Path, replicas: int) -> Settings:
    return Settings(data_dir=data_dir, device="cpu", ray_min_replicas=replicas, ray_max_replicas=replicas, log_level="WARNING")


def deploy_ray(data_dir: Path, replicas: int, port: int) -> str:
    """(Re)deploy with ``replicas`` Localizers; the old application goes first (2 CPUs hold no more)."""
    from ray import serve

    from aceslam_server.ray_engine import APP_NAME, deploy

    if APP_NAME in serve.status().applications:
        serve.delete(APP_NAME)
    url = deploy(ray_settings(data_dir, replicas), "127.0.0.1", port)
    wait_healthy(url, None, 300)
    return url


def replica_count() -> int:
    from ray import serve

    from aceslam_server.ray_engine import APP_NAME

    results = (
        serve.get_deployment_handle("Localizer", app_name=APP_NAME)
        .broadcast("stats")
        .results(timeout_s=30, return_exceptions=True)
    )
    return sum(isinstance(r, dict) for r in results)  # a dead replica still known to the router: an exception


# --- load ---------------------------------------------------------------------------------------


@dataclass
class Run:
    latencies_ms: list[float] = field(default_factory=list)
    statuses: list[int] = field(default_factory=list)
    answers: list[tuple[float, int, int, dict | None]] = field(default_factory=list)  # (start, map, body, answer)
    seconds: float = 0.0

    def row(self) -> dict:
        ok = [lat for lat, s in zip(self.latencies_ms, self.statuses) if s == 200]
        return {
            "queries": len(self.statuses),
            "errors": sum(s != 200 for s in self.statuses),
            "qps": len(ok) / self.seconds if self.seconds else 0.0,
            "p50_ms": float(np.percentile(ok, 50)) if ok else float("nan"),
            "p99_ms": float(np.percentile(ok, 99)) if ok else float("nan"),
        }


def load(
    engine: Engine,
    bodies: list[bytes],
    maps: int,
    clients: int,
    queries: int | None = None,
    seconds: float | None = None,
    seed: int = 0,
) -> Run:
    """``clients`` threads (one keep-alive connection each) query ``maps`` map ids at random (seeded)."""
    rng = random.Random(seed)
    plan = [(rng.randrange(maps), rng.randrange(len(bodies))) for _ in range(queries or 10**6)]
    counter, run, lock = itertools.count(), Run(), threading.Lock()
    deadline = time.monotonic() + (seconds or 3600)

    def client() -> None:
        with httpx.Client(base_url=engine.url, timeout=120) as c:
            while time.monotonic() < deadline:
                i = next(counter)
                if i >= len(plan):
                    return
                m, b = plan[i]
                t0 = time.monotonic()
                try:
                    r = c.post(f"/v1/maps/{engine.map_ids[m]}/localize", content=bodies[b], headers={**engine.headers, **OCTET})
                    status, answer = r.status_code, (r.json() if r.status_code == 200 else None)
                except httpx.HTTPError:
                    status, answer = 599, None
                with lock:
                    run.latencies_ms.append((time.monotonic() - t0) * 1000)
                    run.statuses.append(status)
                    run.answers.append((t0, m, b, answer))

    t0 = time.monotonic()
    threads = [threading.Thread(target=client) for _ in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    run.seconds = time.monotonic() - t0
    return run


def same(a: dict, b: dict) -> bool:
    return (a["success"], a["inliers"]) == (b["success"], b["inliers"]) and np.allclose(
        a["world_from_cam"], b["world_from_cam"], atol=1e-6
    )


def cells(engine: Engine, bodies: list[bytes], queries: int, clients: int) -> list[dict]:
    rows = []
    for m in MAP_COUNTS:
        hits0, miss0 = engine.metric("aceslam_map_cache_hits_total"), engine.metric("aceslam_map_cache_misses_total")
        run = load(engine, bodies, m, clients, queries=queries, seed=m)
        hits, misses = (
            engine.metric("aceslam_map_cache_hits_total") - hits0,
            engine.metric("aceslam_map_cache_misses_total") - miss0,
        )
        rows.append(
            {"engine": engine.name, "maps": m, "clients": clients, **run.row(), "hit_share": hits / max(hits + misses, 1)}
        )
        print(
            f"  {engine.name:>14} {m:>3} maps: {rows[-1]['qps']:6.1f} q/s  p50 {rows[-1]['p50_ms']:6.1f} ms  p99 {rows[-1]['p99_ms']:6.1f} ms",
            flush=True,
        )
    return rows


def single_client_p50(engine: Engine, bodies: list[bytes], queries: int) -> float:
    load(engine, bodies, 1, 1, queries=5)  # warm
    return load(engine, bodies, 1, 1, queries=queries).row()["p50_ms"]


# --- the Ray fault / load / fuzz sections ---------------------------------------------------------


def kill_run(engine: Engine, bodies: list[bytes], seconds: float) -> dict:
    import ray

    expected = {}
    with httpx.Client(base_url=engine.url, timeout=120) as c:
        for m in range(8):
            for b in range(len(bodies)):
                r = c.post(f"/v1/maps/{engine.map_ids[m]}/localize", content=bodies[b], headers={**engine.headers, **OCTET})
                expected[(m, b)] = r.json()
    out: dict = {}

    def killer() -> None:
        time.sleep(seconds / 3)
        victim = next(a["name"] for a in ray.util.list_named_actors(all_namespaces=True) if "#Localizer#" in a["name"])
        out["killed_at"] = time.monotonic()
        ray.kill(ray.get_actor(victim, namespace="serve"), no_restart=True)
        while time.monotonic() - out["killed_at"] < 180:
            time.sleep(0.5)
            if replica_count() == 2 and victim not in [a["name"] for a in ray.util.list_named_actors(all_namespaces=True)]:
                out["recovery_s"] = time.monotonic() - out["killed_at"]
                return

    k = threading.Thread(target=killer)
    k.start()
    run = load(engine, bodies, 8, 4, seconds=seconds, seed=1)
    k.join()
    later = [(m, b, a) for t0, m, b, a in run.answers if t0 > out["killed_at"]]
    correct = sum(a is not None and same(a, expected[(m, b)]) for m, b, a in later)
    return {
        **run.row(),
        "failed_share": sum(s != 200 for s in run.statuses) / max(len(run.statuses), 1),
        "recovery_s": out.get("recovery_s", float("nan")),
        "later_correct": f"{correct}/{len(later)}",
    }


def schemathesis_run(engine: Engine, max_time_s: int, examples: int) -> dict:
    five0 = _fivexx(engine)
    cmd = [
        str(Path(sys.executable).parent / "schemathesis"), "run", engine.url + "/openapi.json", "-c", "not_a_server_error",
        "-n", str(examples), "--max-time", str(max_time_s), "--seed", "0", "-H", f"Authorization: Bearer {engine.key}",
        "--request-timeout", "60",
    ]  # fmt: skip
    t0 = time.monotonic()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=max_time_s + 300)
    tail = [line for line in p.stdout.splitlines() if line.strip()][-3:]
    return {
        "exit": p.returncode,
        "fivexx": _fivexx(engine) - five0,
        "seconds": time.monotonic() - t0,
        "summary": " | ".join(tail),
    }


def _fivexx(engine: Engine) -> float:
    text = httpx.get(engine.url + "/metrics", timeout=30).text
    return sum(
        float(line.split()[-1])
        for line in text.splitlines()
        if line.startswith("aceslam_http_requests_total") and 'status="5' in line
    )


def table(rows: list[dict], cols: list[str]) -> str:
    def fmt(v):
        return f"{v:.2f}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r.get(c, "")) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a smoke run: random heads, few queries, 10 s runs")
    p.add_argument("--queries", type=int, help="queries per (engine, maps) cell (default 240; quick 40)")
    p.add_argument("--load-seconds", type=float, help="the 16-client run (default 60; quick 10)")
    p.add_argument("--out", type=Path, help="JSON results (default benchmarks/results/scale[_quick].json)")
    a = p.parse_args(argv)
    quick = a.quick
    queries = a.queries or (40 if quick else 240)
    load_s = a.load_seconds or (10.0 if quick else 60.0)
    out_path = a.out or ROOT / "benchmarks" / "results" / ("scale_quick.json" if quick else "scale.json")
    results: dict = {
        "when_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "host": {"cpus": os.cpu_count(), "machine": platform.processor() or platform.machine(), "load_avg": os.getloadavg()},
        "quick": quick,
        "features": FEATURES,
    }
    tmp = Path(tempfile.mkdtemp(prefix="aceslam-scale-"))
    priv, pub = generate_keypair(tmp / "keys")
    t0 = time.monotonic()
    maps, bodies = make_maps(load_private_key(priv), max(MAP_COUNTS), quick)
    print(
        f"{len(maps)} maps ({len(maps[0]) // 1024} KB each), {len(bodies)} queries of {FEATURES} features in {time.monotonic() - t0:.0f} s",
        flush=True,
    )
    rows: list[dict] = []

    local, proc = start_server(tmp / "local", pub)
    try:
        local.upload_all(maps)
        local_p50 = single_client_p50(local, bodies, queries)
        load(local, bodies, 8, 4, queries=16)  # warm, as the Ray replicas
        rows += cells(local, bodies, queries, clients=4)
    finally:
        stop_process_group(proc)

    import ray

    from aceslam_server.ray_engine import RAY_SYSTEM_CONFIG
    from server_helpers import free_port

    ray.init(
        address="local",
        num_cpus=os.cpu_count() or 2,
        include_dashboard=False,
        log_to_driver=False,
        _system_config=RAY_SYSTEM_CONFIG,
    )
    try:
        port = free_port()
        data = tmp / "ray"
        key = prepare(ray_settings(data, 1), pub)
        for replicas in (1, 2):
            engine = Engine(f"ray, {replicas} replica{'s' if replicas > 1 else ''}", deploy_ray(data, replicas, port), key)
            if replicas == 1:
                engine.upload_all(maps)
                ray_ids = engine.map_ids
                ray_p50 = single_client_p50(engine, bodies, queries)
            engine.map_ids = ray_ids
            load(engine, bodies, 8, 4, queries=16)  # warm every replica (first queries of a fresh process)
            rows += cells(engine, bodies, queries, clients=4)
        results["overhead"] = {"local_p50_ms": local_p50, "ray_p50_ms": ray_p50, "overhead_ms": ray_p50 - local_p50}
        results["kill"] = kill_run(engine, bodies, seconds=15.0 if quick else 45.0)
        print("  kill:", results["kill"], flush=True)
        results["load16"] = load(engine, bodies, 8, 16, seconds=load_s, seed=2).row()
        print("  16 clients:", results["load16"], flush=True)
        results["schemathesis"] = schemathesis_run(engine, 60 if quick else 600, 10 if quick else 50)
    finally:
        from ray import serve

        serve.shutdown()
        ray.shutdown()
    results["cells"] = rows
    crash = ROOT / "benchmarks" / "upload_crash.py"
    if crash.is_file():
        args = ["--rounds", "1", "--maps", "6"] if quick else ["--rounds", "3"]
        p = subprocess.run([sys.executable, str(crash), *args], capture_output=True, text=True, timeout=1800)
        results["upload_crash"] = {"exit": p.returncode, "output": p.stdout[-3000:]}

    print(
        f"\n## throughput and latency ({FEATURES} features, 4 clients, {queries} queries per cell{', QUICK' if quick else ''})\n"
    )
    print(table(rows, ["engine", "maps", "qps", "p50_ms", "p99_ms", "hit_share", "errors"]))
    o = results["overhead"]
    print(
        f"\nRay overhead per query (1 client, 1 map, p50): local {o['local_p50_ms']:.1f} ms, Ray {o['ray_p50_ms']:.1f} ms, +{o['overhead_ms']:.1f} ms\n"
    )
    print(table([results["kill"]], ["queries", "errors", "failed_share", "recovery_s", "later_correct", "p99_ms"]))
    print()
    print(table([results["load16"]], ["queries", "errors", "qps", "p50_ms", "p99_ms"]))
    s = results["schemathesis"]
    print(f"\nschemathesis against Ray: exit {s['exit']}, 5xx responses {s['fivexx']:.0f}, {s['seconds']:.0f} s: {s['summary']}")
    if "upload_crash" in results:
        print("\n## upload_crash.py\n" + results["upload_crash"]["output"])
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(results, indent=2, default=str))
    print(f"\nwrote {out_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
