"""Localize latency and throughput over HTTP against real uvicorn on 127.0.0.1.

Builds a small map (ACE-SLAM offline on a short synthetic orbit), starts ``aceslam-server serve``
in a subprocess, uploads the map, then for 1024 / 2048 / 4096 features (real XFeat descriptors of
a held-out 640×480 frame, subsampled) runs 1, 4 and 16 concurrent clients (threads, one
keep-alive httpx connection each) and prints p50 / p99 latency (client-side, whole HTTP round
trip) and queries/s. Writes ``benchmarks/results/server.json``.

    python benchmarks/server.py [--queries 200] [--device cpu|cuda] [--out benchmarks/results/server.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from pathlib import Path

import httpx  # noqa: E402
import numpy as np
import torch

from aceslam.artifact import build_artifact, generate_keypair, load_private_key, serialize
from aceslam.config import SlamConfig
from aceslam.io.synthetic import SyntheticSequence, preset
from aceslam.reloc.query import features_to_query
from aceslam.slam.runner import run_slam

FEATURES = (1024, 2048, 4096)
CLIENTS = (1, 4, 16)


def build_map(key) -> tuple[bytes, object]:
    """A map of 24 frames at 320×240 and the features of a 640×480 render of a held-out pose."""
    seq = SyntheticSequence(preset("demo", num_frames=24, width=320, height=240, fx=262.5, fy=262.5))
    run = run_slam(seq, SlamConfig(mode="offline", seed=0).with_overrides(features={"scale": 1.0}))
    ex = run.extractor
    art = build_artifact(run.system.head, ex.extractor_id, ex.weights_sha256, ex.descriptor_dim, {"feature_scale": 1.0})
    big = SyntheticSequence(preset("demo", num_frames=24, width=640, height=480, fx=525.0, fy=525.0))
    feats = ex.extract(big.frame(13), big.intrinsics)  # ~4800 features (1/8 grid of 640×480)
    return serialize(art, key), feats


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(data_dir: Path, device: str) -> tuple[subprocess.Popen, str]:
    port = free_port()
    env = {**os.environ, "ACESLAM_DEVICE": device, "ACESLAM_LOG_LEVEL": "WARNING"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "aceslam_server.cli", "serve", "--port", str(port), "--data-dir", str(data_dir)], env=env
    )
    url = f"http://127.0.0.1:{port}"
    for _ in range(300):
        try:
            if httpx.get(url + "/v1/health", timeout=1).status_code == 200:
                return proc, url
        except httpx.HTTPError:
            time.sleep(0.2)
    proc.kill()
    raise RuntimeError("server did not start")


def run_level(url: str, headers: dict, map_id: str, body: bytes, clients: int, queries: int) -> dict:
    """``queries`` requests spread over ``clients`` threads; latencies in ms."""
    per_client = max(1, queries // clients)

    def client(_: int) -> list[float]:
        out = []
        with httpx.Client(base_url=url, headers=headers, timeout=60) as c:
            c.post(f"/v1/maps/{map_id}/localize", content=body)  # warm the connection
            for _ in range(per_client):
                t0 = time.perf_counter()
                r = c.post(f"/v1/maps/{map_id}/localize", content=body)
                out.append((time.perf_counter() - t0) * 1000)
                if r.status_code != 200:
                    raise RuntimeError(r.text)
        return out

    t0 = time.perf_counter()
    with ThreadPoolExecutor(clients) as pool:
        lat = np.array([x for xs in pool.map(client, range(clients)) for x in xs])
    wall = time.perf_counter() - t0
    return {
        "p50_ms": float(np.percentile(lat, 50)),
        "p99_ms": float(np.percentile(lat, 99)),
        "qps": len(lat) / wall,
        "queries": len(lat),
    }


def hardware() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    hw = {"cpu": cpu, "cores": os.cpu_count(), "torch": torch.__version__, "python": platform.python_version()}
    if torch.cuda.is_available():
        hw["gpu"] = torch.cuda.get_device_name(0)
    return hw


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--queries", type=int, default=200, help="queries per (features, clients) cell")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda", "auto"])
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "server.json")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="aceslam-bench-") as tmp:
        tmp = Path(tmp)
        priv, pub = generate_keypair(tmp / "keys")
        data, feats = build_map(load_private_key(priv))
        data_dir = tmp / "data"
        cli = [sys.executable, "-m", "aceslam_server.cli"]
        subprocess.run(cli + ["trust", "add", str(pub), "--data-dir", str(data_dir)], check=True, capture_output=True)
        key = subprocess.run(
            cli + ["keys", "create", "--tenant", "bench", "--scopes", "maps:write,localize", "--data-dir", str(data_dir)],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.strip()
        headers = {"Authorization": f"Bearer {key}", "Content-Type": "application/octet-stream"}
        proc, url = start_server(data_dir, args.device)
        try:
            map_id = httpx.post(url + "/v1/maps", content=data, headers=headers, timeout=60).json()["map_id"]
            rows = []
            for n in FEATURES:
                body = features_to_query(feats, max_features=n)
                for c in CLIENTS:
                    row = {
                        "features": n,
                        "clients": c,
                        "request_bytes": len(body),
                        **run_level(url, headers, map_id, body, c, args.queries),
                    }
                    rows.append(row)
                    print(
                        f"{n:5d} features  {c:2d} clients  p50 {row['p50_ms']:6.1f} ms  p99 {row['p99_ms']:6.1f} ms  {row['qps']:6.1f} q/s",
                        flush=True,
                    )
        finally:
            proc.terminate()
            proc.wait(10)
    result = {
        "date_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "device": args.device,
        "hardware": hardware(),
        "queries_per_cell": args.queries,
        "rows": rows,
    }
    print(json.dumps(result["hardware"]))
    print("| features | clients | p50 ms | p99 ms | queries/s |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['features']} | {r['clients']} | {r['p50_ms']:.1f} | {r['p99_ms']:.1f} | {r['qps']:.1f} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
