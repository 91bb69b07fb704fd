"""SIGKILL the server mid-upload and check what survives, on SQLite and on PostgreSQL.

One round: a real ``aceslam-server serve`` subprocess on 127.0.0.1; several client threads
upload signed maps of realistic size (the default head, ~280 KB) while one more connection sends
half a body and stalls (an upload surely in flight); after some uploads were acknowledged (201)
the server's process group is SIGKILLed at a random moment. The server is restarted on the same
storage and checked over HTTP:

- acknowledged lost: a 201 whose map is not listed, or does not GET, or does not localize;
- half maps visible: a listed map that does not GET or localize (a localize loads and verifies
  the stored blob), a map that GETs but is not listed, or an id whose re-upload is neither 201
  (absent) nor 409 (complete);
- restart seconds: from spawning the server again to its first healthy ``/v1/health``.

    python benchmarks/upload_crash.py --rounds 3 [--backends sqlite,postgres] [--database-url URL]

PostgreSQL: ``--database-url`` (each round uses a new tenant), else a throwaway server is started
(tests/server/pg.py; needs Debian's postgresql). Prints one table row per backend.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
import torch

from aceslam.artifact import build_artifact, generate_keypair, load_private_key, serialize
from aceslam.config import HeadConfig
from aceslam.features.extractors import XFeatDense, sha256_file, xfeat_weights_path
from aceslam.reloc.heads import build_head
from aceslam_client.protocol import encode_rgbd_query

ROOT = Path(__file__).resolve().parents[1]
for extra in (ROOT / "examples", ROOT / "tests" / "server"):
    if str(extra) not in sys.path:
        sys.path.insert(0, str(extra))
from _common import die_with_parent, stop_process_group  # noqa: E402  (examples/_common.py)

SCOPES = frozenset({"maps:write", "maps:read", "localize"})
DIM = 64


@dataclass
class RoundResult:
    backend: str
    attempted: int = 0
    acknowledged: int = 0
    in_flight_at_kill: int = 0
    acknowledged_lost: int = 0
    half_maps_visible: int = 0
    restart_s: float = 0.0
    problems: list[str] = field(default_factory=list)


def make_maps(n: int, signing_key, seed: int = 0) -> list[tuple[str, bytes]]:
    """``n`` signed artifacts with random default-size heads: ``(map_id, bytes)``."""
    weights_sha = sha256_file(xfeat_weights_path())
    out = []
    for i in range(n):
        torch.manual_seed(seed * 100003 + i)
        art = build_artifact(build_head(DIM, HeadConfig()), XFeatDense.extractor_id, weights_sha, DIM, {"feature_scale": 0.5})
        out.append((art.map_id, serialize(art, signing_key)))
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(data_dir: Path, database_url: str | None) -> dict[str, str]:
    env = {**os.environ, "ACESLAM_DEVICE": "cpu", "ACESLAM_TORCH_THREADS": "1", "ACESLAM_DATA_DIR": str(data_dir)}
    env.pop("ACESLAM_DATABASE_URL", None)
    if database_url:
        env["ACESLAM_DATABASE_URL"] = database_url
    return env


def start_server(
    data_dir: Path, database_url: str | None, log_path: Path, timeout_s: float = 300.0
) -> tuple[subprocess.Popen, str, float]:
    """``aceslam-server serve`` in its own process group → ``(process, url, seconds to healthy)``."""
    port = _free_port()
    t0 = time.perf_counter()
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "aceslam_server.cli", "serve", "--host", "127.0.0.1", "--port", str(port)],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=_env(data_dir, database_url),
            start_new_session=True,
            preexec_fn=die_with_parent(),
        )
    url = f"http://127.0.0.1:{port}"
    while time.perf_counter() - t0 < timeout_s:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}: {log_path.read_text(errors='replace')[-2000:]}")
        try:
            if httpx.get(url + "/v1/health", timeout=1.0).status_code == 200:
                return proc, url, time.perf_counter() - t0
        except httpx.HTTPError:
            pass
        time.sleep(0.05)
    stop_process_group(proc)
    raise RuntimeError(f"server did not start within {timeout_s} s")


def _prepare(data_dir: Path, database_url: str | None, pub: bytes) -> str:
    """Trust the signer and create an API key (a new tenant), through the storage the server will use."""
    from aceslam_server.auth import create_key
    from aceslam_server.settings import Settings
    from aceslam_server.storage import open_storage

    storage = open_storage(Settings(data_dir=data_dir, database_url=database_url))
    try:
        storage.add_trusted_key(pub)
        return create_key(storage, f"crash-{uuid.uuid4().hex[:8]}", SCOPES)
    finally:
        storage.close()


def _stalled_upload(url: str, key: str, data: bytes) -> socket.socket:
    """Send the headers and half the body of an upload, then nothing more (closed by the caller)."""
    host, port = url.removeprefix("http://").split(":")
    s = socket.create_connection((host, int(port)), timeout=10)
    head = (
        f"POST /v1/maps HTTP/1.1\r\nHost: {host}\r\nAuthorization: Bearer {key}\r\n"
        f"Content-Type: application/octet-stream\r\nContent-Length: {len(data)}\r\n\r\n"
    )
    s.sendall(head.encode() + data[: len(data) // 2])
    return s


@contextmanager
def _uploaders(url: str, key: str, maps: list[tuple[str, bytes]], threads: int) -> Iterator[dict[str, int]]:
    """Upload ``maps`` from ``threads`` threads; yields {map_id: status} filled as answers come
    (-1: sent, no answer yet)."""
    answers: dict[str, int] = {}
    todo = list(maps)
    lock = threading.Lock()

    def worker() -> None:
        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {key}"}, timeout=60.0) as client:
            while True:
                with lock:
                    if not todo:
                        return
                    map_id, data = todo.pop(0)
                    answers[map_id] = -1
                try:
                    r = client.post("/v1/maps", content=data, headers={"Content-Type": "application/octet-stream"})
                except httpx.HTTPError:
                    return  # the server is gone
                with lock:
                    answers[map_id] = r.status_code

    pool = [threading.Thread(target=worker, daemon=True) for _ in range(threads)]
    for t in pool:
        t.start()
    try:
        yield answers
    finally:
        for t in pool:
            t.join(timeout=90)


def _list_all(client: httpx.Client) -> list[str]:
    ids: list[str] = []
    while True:
        page = client.get("/v1/maps", params={"limit": 1000, "offset": len(ids)}).json()
        ids += [m["map_id"] for m in page["maps"]]
        if not page["maps"] or len(ids) >= page["total"]:
            return ids


def _verify(url: str, key: str, maps: list[tuple[str, bytes]], acked: set[str], result: RoundResult) -> None:
    desc = np.random.default_rng(0).standard_normal((64, DIM)).astype(np.float16)
    pts = np.random.default_rng(1).uniform([-1, -1, 0.5], [1, 1, 4], size=(64, 3)).astype(np.float32)
    query = encode_rgbd_query(desc, pts)
    octet = {"Content-Type": "application/octet-stream"}
    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {key}"}, timeout=60.0) as client:
        listed = set(_list_all(client))
        for map_id, data in maps:
            get = client.get(f"/v1/maps/{map_id}").status_code
            usable = get == 200 and client.post(f"/v1/maps/{map_id}/localize", content=query, headers=octet).status_code == 200
            if map_id in acked and not (map_id in listed and usable):
                result.acknowledged_lost += 1
                result.problems.append(f"acknowledged {map_id}: listed={map_id in listed} GET={get} usable={usable}")
            elif (map_id in listed) != (get == 200) or (map_id in listed and not usable):
                result.half_maps_visible += 1
                result.problems.append(f"half map {map_id}: listed={map_id in listed} GET={get} usable={usable}")
            if map_id not in listed:  # never registered, or lost: a re-upload must work from scratch
                again = client.post("/v1/maps", content=data, headers=octet).status_code
                if again != 201:
                    result.half_maps_visible += 1
                    result.problems.append(f"re-upload of unlisted {map_id} answered {again}")


def crash_round(
    backend: str,
    work_dir: Path,
    database_url: str | None,
    maps: list[tuple[str, bytes]],
    signer_pub: bytes,
    threads: int = 3,
    kill_after_acks: int = 3,
    seed: int = 0,
) -> RoundResult:
    """One upload-crash-restart-verify round (see the module docstring). ``database_url`` None = SQLite."""
    result = RoundResult(backend, attempted=len(maps))
    data_dir = work_dir / "data"
    key = _prepare(data_dir, database_url, signer_pub)
    log_path = work_dir / "server.log"
    proc, url, _ = start_server(data_dir, database_url, log_path)
    stalled = None
    try:
        stalled = _stalled_upload(url, key, maps[-1][1])
        with _uploaders(url, key, maps[:-1], threads) as answers:
            deadline = time.monotonic() + 120
            while sum(s == 201 for s in answers.values()) < kill_after_acks and time.monotonic() < deadline:
                time.sleep(0.005)
            time.sleep(random.Random(seed).uniform(0.0, 0.15))  # somewhere inside the next uploads
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            result.in_flight_at_kill = 1 + sum(s == -1 for s in answers.values())  # + the stalled one
        acked = {m for m, s in answers.items() if s == 201}
    finally:
        if stalled is not None:
            stalled.close()
        stop_process_group(proc)
    result.acknowledged = len(acked)
    proc, url, result.restart_s = start_server(data_dir, database_url, log_path)
    try:
        _verify(url, key, maps, acked, result)
    finally:
        stop_process_group(proc)
    return result


def run(backends: list[str], rounds: int, maps_per_round: int, database_url: str | None, seed: int = 0) -> list[RoundResult]:
    """``rounds`` rounds per backend; a throwaway PostgreSQL when ``database_url`` is None."""
    results: list[RoundResult] = []
    with tempfile.TemporaryDirectory(prefix="aceslam-crash-") as tmp:
        root = Path(tmp)
        priv, pub = generate_keypair(root / "signer")
        key = load_private_key(priv)
        pg = None
        try:
            for backend in backends:
                url = None
                if backend == "postgres" and database_url is None:
                    from pg import start_pg

                    pg = start_pg()
                for r in range(rounds):
                    if backend == "postgres":
                        url = database_url or pg.new_database()  # type: ignore[union-attr]
                    maps = make_maps(maps_per_round + 1, key, seed=seed * 1000 + r)
                    work = root / f"{backend}-{r}"
                    work.mkdir()
                    results.append(crash_round(backend, work, url, maps, pub.read_bytes(), seed=seed * 1000 + r))
        finally:
            if pg is not None:
                pg.stop()
    return results


def table(results: list[RoundResult]) -> str:
    rows = [
        "| backend | rounds | uploads acknowledged | in flight at the kill | acknowledged lost | half maps visible | restart s (mean) |",
        "|---|---|---|---|---|---|---|",
    ]
    for backend in dict.fromkeys(r.backend for r in results):
        rs = [r for r in results if r.backend == backend]
        rows.append(
            f"| {backend} | {len(rs)} | {sum(r.acknowledged for r in rs)} of {sum(r.attempted for r in rs)} | "
            f"{sum(r.in_flight_at_kill for r in rs)} | "
            f"{sum(r.acknowledged_lost for r in rs)} | {sum(r.half_maps_visible for r in rs)} | "
            f"{sum(r.restart_s for r in rs) / len(rs):.1f} |"
        )
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3, help="kill rounds per backend (default 3)")
    ap.add_argument("--maps", type=int, default=12, help="uploads started per round (default 12)")
    ap.add_argument("--backends", default="sqlite,postgres", help="comma-separated: sqlite, postgres")
    ap.add_argument("--database-url", help="an existing PostgreSQL database (default: start a throwaway server)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    backends = [b.strip() for b in args.backends.split(",") if b.strip()]
    if not backends or set(backends) - {"sqlite", "postgres"} or args.rounds < 1 or args.maps < 2:
        print("error: --backends takes sqlite and/or postgres; --rounds >= 1; --maps >= 2", file=sys.stderr)
        return 2
    results = run(backends, args.rounds, args.maps, args.database_url, args.seed)
    print(table(results))
    for r in results:
        for p in r.problems:
            print(f"{r.backend}: {p}")
    return 0 if all(r.acknowledged_lost == 0 and r.half_maps_visible == 0 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
