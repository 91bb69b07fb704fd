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
from _common import stop_process_group  # noqa: E402
from aceslam.artifact import generate_keypair, load_private_key  # noqa: E402
from scale import Engine, load, make_maps, start_server  # noqa: E402

DIRECT_PORT = 20741  # outside Ray's worker port range (10002-19999)


def start(kind: str, data_dir: Path, pub: Path, threads: int, direct_port: int) -> tuple[Engine, subprocess.Popen]:
    """``kind``: local | ray | ray-fast; both engines compute with ``threads`` torch threads."""
    env = {
        "ACESLAM_TORCH_THREADS": str(threads),
        "ACESLAM_RAY_REPLICA_CPUS": str(threads),
        "ACESLAM_RAY_MIN_REPLICAS": "1",
        "ACESLAM_RAY_MAX_REPLICAS": "1",
    }
    answer_port = None
    if kind == "ray-fast":  # the product's own switch (ray_engine.direct_ingress_env)
        env["ACESLAM_RAY_DIRECT_INGRESS_PORT"] = str(direct_port)
        answer_port = direct_port
    return start_server(data_dir, pub, "local" if kind == "local" else "ray", env, answer_port)


def measure(engine: Engine, bodies: list[bytes], queries: int) -> dict[str, float]:
    """p50 ms, one client (after 5 warm-up queries): the whole request as the client sees it, the
    server's ``total`` (from the ingress's receipt of the body to the answer) and its compute."""
    load(engine, bodies, 1, 1, queries=5)
    run = load(engine, bodies, 1, 1, queries=queries)
    if run.row()["errors"]:
        raise SystemExit(f"error: {engine.name}: {run.row()['errors']} of {queries} queries failed")
    timings = [answer["timings_ms"] for *_, answer in run.answers if answer is not None]
    return {
        "client": run.row()["p50_ms"],
        "server": float(np.median([t["total"] for t in timings])),
        "compute": float(np.median([t["predict"] + t["ransac"] for t in timings])),
    }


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
