"""Ray Serve's own cost per request on this box, with no SLAM code in it (issue 21's ≤ 5 ms target).

The same trivial FastAPI app twice: in one uvicorn process (what the local engine is) and as a Ray
Serve application (the proxy, an ingress replica, and a second deployment behind a handle, the
shape of ``serve --engine ray``). Three requests each: ``GET /v1/health`` ("ping"); ``POST /echo``
with a body the size of a 2048-feature query (~290 KB) answered by whoever takes HTTP (one hop in
Ray); ``POST /relay`` with the same body, passed on to the worker deployment (two hops, as a
localize query is).
Rounds alternate local / Ray so that a busy moment hits both. 127.0.0.1 only; bounded by counts.

    python benchmarks/serve_floor.py [--requests 200] [--rounds 2] [--fast-path]
"""

import argparse
import asyncio
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from fastapi import FastAPI, Request

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
from _common import wait_healthy  # noqa: E402

BODY_BYTES = 290_000  # a 2048-feature localize query (docs/protocol.md)


def make_app():
    """The local app: every route answers in the process that took the request."""
    app = FastAPI()

    @app.get("/v1/health")
    async def ping() -> dict:
        return {"ok": True}

    @app.post("/echo")
    async def echo(request: Request) -> dict:
        return {"n": len(await request.body())}

    @app.post("/relay")
    async def relay(request: Request) -> dict:
        # the local engine computes on a thread pool: the same hop here
        body = await request.body()
        return {"n": await asyncio.get_running_loop().run_in_executor(None, len, body)}

    return app


def serve_local(port: int) -> None:
    import uvicorn

    uvicorn.run(make_app(), host="127.0.0.1", port=port, log_level="warning")


def measure(url: str, n: int) -> dict[str, float]:
    """p50 ms of each request kind, ``n`` of each, interleaved."""
    import httpx

    body = os.urandom(BODY_BYTES)
    ms: dict[str, list[float]] = {"ping": [], "echo": [], "relay": []}
    with httpx.Client(base_url=url, timeout=30) as client:
        for _ in range(5):
            client.post("/relay", content=body)
        for _ in range(n):
            for kind in ms:
                t0 = time.perf_counter()
                r = client.get("/v1/health") if kind == "ping" else client.post("/" + kind, content=body)
                ms[kind].append((time.perf_counter() - t0) * 1e3)
                r.raise_for_status()
    return {k: float(np.median(v)) for k, v in ms.items()}


def start_ray(port: int) -> None:
    """The same routes as a Serve application: proxy → ingress replica (→ worker for /relay)."""
    import ray
    from ray import serve

    from aceslam_server.ray_engine import RAY_SYSTEM_CONFIG

    ray.init(include_dashboard=False, _system_config=RAY_SYSTEM_CONFIG, log_to_driver=False)
    app = FastAPI()

    @serve.deployment
    class Worker:
        def work(self, body: bytes) -> int:
            return len(body)

    @serve.deployment
    @serve.ingress(app)
    class Ingress:
        def __init__(self, worker) -> None:
            self.worker = worker

        @app.get("/v1/health")
        async def ping(self) -> dict:
            return {"ok": True}

        @app.post("/echo")
        async def echo(self, request: Request) -> dict:
            return {"n": len(await request.body())}

        @app.post("/relay")
        async def relay(self, request: Request) -> dict:
            return {"n": await self.worker.work.remote(await request.body())}

    serve.start(http_options={"host": "127.0.0.1", "port": port})
    serve.run(Ingress.bind(Worker.bind()), name="floor", route_prefix="/")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--requests", type=int, default=200, help="requests of each kind per round")
    ap.add_argument("--rounds", type=int, default=2, help="alternating local / Ray rounds")
    ap.add_argument(
        "--fast-path",
        action="store_true",
        help="Ray Serve's experimental direct ingress + throughput-optimized mode (docs/deploy.md#measured)",
    )
    ap.add_argument("--serve-local", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve_local:
        serve_local(args.serve_local)
        return

    local_port, ray_port = 18731, 18732
    if args.fast_path:
        # the ingress replica takes HTTP itself, on a port outside Ray's worker range (10002-19999)
        direct_port = 20731
        os.environ.update(
            RAY_SERVE_ENABLE_DIRECT_INGRESS="1",
            RAY_SERVE_THROUGHPUT_OPTIMIZED="1",
            RAY_SERVE_DIRECT_INGRESS_MIN_HTTP_PORT=str(direct_port),
            RAY_SERVE_DIRECT_INGRESS_MAX_HTTP_PORT=str(direct_port + 1),
        )
    local = subprocess.Popen([sys.executable, __file__, "--serve-local", str(local_port)])
    try:
        start_ray(ray_port)
        urls = {
            "local": f"http://127.0.0.1:{local_port}",
            "ray": f"http://127.0.0.1:{direct_port if args.fast_path else ray_port}",
        }
        for url in urls.values():
            wait_healthy(url, None, 300)
        rows: dict[str, list[dict[str, float]]] = {"local": [], "ray": []}
        for r in range(args.rounds):
            for name in ("local", "ray") if r % 2 == 0 else ("ray", "local"):
                rows[name].append(measure(urls[name], args.requests))
        print(
            f"p50 ms over {args.requests} requests of each kind, {args.rounds} alternating rounds "
            f"(body {BODY_BYTES // 1000} KB; {os.cpu_count()} CPUs{'; Ray fast path' if args.fast_path else ''})"
        )
        print("| request | local (uvicorn) | Ray Serve | Ray − local |")
        print("|---|---|---|---|")
        for kind in ("ping", "echo", "relay"):
            lo = [row[kind] for row in rows["local"]]
            ra = [row[kind] for row in rows["ray"]]
            fmt = " / ".join
            print(
                f"| {kind} | {fmt(f'{v:.1f}' for v in lo)} | {fmt(f'{v:.1f}' for v in ra)} | {np.mean(ra) - np.mean(lo):+.1f} |"
            )
    finally:
        local.terminate()
        local.wait(timeout=30)


if __name__ == "__main__":
    main()
