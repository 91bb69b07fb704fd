"""Ray Serve's overhead per query against the local engine, with the same compute on both sides.

A Localizer replica holds ``ACESLAM_RAY_REPLICA_CPUS`` CPUs and Ray gives its process that many
intra-op threads; the local engine's torch takes every core unless ``ACESLAM_TORCH_THREADS`` says
otherwise. Comparing them as they come measures threads, not Ray; here both engines compute with
``--threads`` torch threads. Each engine is a real ``aceslam-server serve`` subprocess on 127.0.0.1
(``--engine ray``: its own in-process Ray cluster), one trained map, real 2048-feature queries (the
queries of ``benchmarks/scale.py``), one client; rounds alternate local / Ray. ``--fast-path`` also
runs ``ACESLAM_RAY_DIRECT_INGRESS_PORT``: Ray Serve's experimental direct ingress +
throughput-optimized mode (docs/deploy.md#measured).

    python benchmarks/ray_overhead.py [--threads 1] [--queries 150] [--rounds 2] [--fast-path]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "benchmarks"), str(ROOT / "examples"), str(ROOT / "tests" / "server")]
from _common import die_with_parent, stop_process_group, wait_healthy  # noqa: E402
from aceslam.artifact import generate_keypair, load_private_key  # noqa: E402
from aceslam_server.settings import Settings  # noqa: E402
from scale import OCTET, Engine, make_maps, prepare, ray_settings  # noqa: E402
from server_helpers import free_port  # noqa: E402

DIRECT_PORT = 20741  # outside Ray's worker port range (10002-19999)


def start(kind: str, data_dir: Path, pub: Path, threads: int, direct_port: int) -> tuple[Engine, subprocess.Popen]:
    """``kind``: local | ray | ray-fast. The server subprocess and its engine, healthy."""
    settings = ray_settings(data_dir, 1) if kind != "local" else Settings(data_dir=data_dir, device="cpu")
    key = prepare(settings, pub)
    port = free_port()
    env = {
        **os.environ,
        "ACESLAM_DEVICE": "cpu",
        "ACESLAM_LOG_LEVEL": "WARNING",
        "ACESLAM_TORCH_THREADS": str(threads),
        "ACESLAM_RAY_REPLICA_CPUS": str(threads),
        "ACESLAM_RAY_MIN_REPLICAS": "1",
        "ACESLAM_RAY_MAX_REPLICAS": "1",
    }
    url = f"http://127.0.0.1:{port}"
    if kind == "ray-fast":  # the product's own switch (ray_engine.direct_ingress_env)
        env["ACESLAM_RAY_DIRECT_INGRESS_PORT"] = str(direct_port)
        url = f"http://127.0.0.1:{direct_port}"
    engine = "local" if kind == "local" else "ray"
    cmd = [sys.executable, "-m", "aceslam_server.cli", "serve", "--engine", engine, "--data-dir", str(data_dir)]
    cmd += ["--host", "127.0.0.1", "--port", str(port)]
    log = open(data_dir / "server.log", "ab")  # noqa: SIM115 (the child keeps it open)
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=log, start_new_session=True, preexec_fn=die_with_parent())
    wait_healthy(url, proc, 600, log_path=data_dir / "server.log")
    return Engine(kind, url, key), proc


def measure(engine: Engine, bodies: list[bytes], queries: int) -> dict[str, float]:
    """p50 ms, one client: the whole request as the client sees it, the server's ``total`` (from
    the ingress's receipt of the body to the answer) and its compute (head + RANSAC)."""
    import httpx

    ms: dict[str, list[float]] = {"client": [], "server": [], "compute": []}
    with httpx.Client(base_url=engine.url, timeout=120, headers=engine.headers) as c:
        for i in range(queries + 5):
            t0 = time.perf_counter()
            r = c.post(f"/v1/maps/{engine.map_ids[0]}/localize", content=bodies[i % len(bodies)], headers=OCTET)
            client_ms = (time.perf_counter() - t0) * 1e3
            r.raise_for_status()
            if i < 5:
                continue  # warm-up
            t = r.json()["timings_ms"]
            ms["client"].append(client_ms)
            ms["server"].append(t["total"])
            ms["compute"].append(t["predict"] + t["ransac"])
    return {k: float(np.median(v)) for k, v in ms.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=1, help="torch threads of both engines (= CPUs per replica)")
    ap.add_argument("--queries", type=int, default=150, help="queries per engine per round (after 5 warm-up)")
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds")
    ap.add_argument("--fast-path", action="store_true", help="also Ray Serve's direct ingress + throughput mode")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="aceslam-overhead-"))
    priv, pub = generate_keypair(tmp / "keys")
    maps, bodies = make_maps(load_private_key(priv), 1, quick=False)
    kinds = ["local", "ray"] + (["ray-fast"] if args.fast_path else [])
    p50: dict[str, list[dict[str, float]]] = {k: [] for k in kinds}
    for r in range(args.rounds):
        for kind in kinds if r % 2 == 0 else kinds[::-1]:
            data = tmp / f"{kind}-{r}"
            data.mkdir()
            # a port per round: the last round's ingress replica may still hold its port a while
            engine, proc = start(kind, data, pub, args.threads, DIRECT_PORT + 10 * r)
            try:
                engine.upload_all(maps)
                p50[kind].append(measure(engine, bodies, args.queries))
                print(f"round {r} {kind}: p50 ms {p50[kind][-1]}", flush=True)
            finally:
                stop_process_group(proc)
                time.sleep(2)  # let the cluster's processes go before the next engine starts
    print(
        f"\n1 client, 1 map, 2048-feature queries, torch {args.threads} thread(s) on both sides, "
        f"{args.queries} queries per round, {os.cpu_count()} CPUs"
    )
    print("| engine | client p50 ms per round | minus local | server total | compute | client − server |")
    print("|---|---|---|---|---|---|")
    mean = {k: {m: float(np.mean([row[m] for row in rows])) for m in rows[0]} for k, rows in p50.items()}
    for kind in kinds:
        m = mean[kind]
        rounds = " / ".join(f"{row['client']:.1f}" for row in p50[kind])
        print(
            f"| {kind} | {rounds} | "
            f"{m['client'] - mean['local']['client']:+.1f} | {m['server']:.1f} | {m['compute']:.1f} | "
            f"{m['client'] - m['server']:.1f} |"
        )


if __name__ == "__main__":
    main()
