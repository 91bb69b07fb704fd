"""Shared by the examples: a local server in a subprocess, synthetic frames, argument defaults.

``local_server()`` starts ``aceslam-server serve`` on 127.0.0.1 (a free port, a temporary data
dir, CPU, one torch thread) and creates an API key with the server CLI, as an operator would.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import httpx

ALL_SCOPES = "maps:write,maps:read,localize,sessions"


@dataclass(frozen=True)
class LocalServer:
    url: str
    api_key: str
    data_dir: Path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cli(*args: str, env: dict) -> str:
    out = subprocess.run([sys.executable, "-m", "aceslam_server.cli", *args], capture_output=True, text=True, env=env, check=True)
    return out.stdout.strip()


def create_key(data_dir: Path, tenant: str = "demo", scopes: str = ALL_SCOPES) -> str:
    return _cli("keys", "create", "--tenant", tenant, "--scopes", scopes, "--data-dir", str(data_dir), env=dict(os.environ))


def trust(data_dir: Path, pub_path: Path) -> None:
    _cli("trust", "add", str(pub_path), "--data-dir", str(data_dir), env=dict(os.environ))


@contextlib.contextmanager
def local_server(data_dir: Path | None = None, timeout_s: float = 90.0, extra_env: dict | None = None) -> Iterator[LocalServer]:
    """A server subprocess on 127.0.0.1 for the duration of the ``with`` block."""
    with contextlib.ExitStack() as stack:
        if data_dir is None:
            data_dir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="aceslam-example-")))
        env = {**os.environ, "ACESLAM_DEVICE": "cpu", "ACESLAM_TORCH_THREADS": "1", "ACESLAM_LOG_LEVEL": "WARNING", **(extra_env or {})}
        key = create_key(data_dir)
        port = _free_port()
        log = open(data_dir / "server.log", "ab")
        proc = subprocess.Popen(
            [sys.executable, "-m", "aceslam_server.cli", "serve", "--port", str(port), "--data-dir", str(data_dir)],
            stdout=log, stderr=subprocess.STDOUT, env=env,
        )
        log.close()
        try:
            url = f"http://127.0.0.1:{port}"
            _wait_healthy(url, proc, data_dir / "server.log", timeout_s)
            yield LocalServer(url, key, data_dir)
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _wait_healthy(url: str, proc: subprocess.Popen, log_path: Path, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the server exited ({proc.returncode}): {log_path.read_text()[-2000:]}")
        try:
            if httpx.get(url + "/v1/health", timeout=1.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise RuntimeError(f"the server did not answer within {timeout_s} s")


@contextlib.contextmanager
def server_or_local(url: str | None, api_key: str | None) -> Iterator[LocalServer]:
    """``--server URL --api-key KEY`` when given, else a local server."""
    if url:
        yield LocalServer(url, api_key or os.environ.get("ACESLAM_API_KEY", ""), Path("."))
    else:
        with local_server() as server:
            yield server


def add_server_args(parser) -> None:
    parser.add_argument("--server", help="server URL (default: start a local one on 127.0.0.1)")
    parser.add_argument("--api-key", help="API key for --server (default: $ACESLAM_API_KEY)")


def add_sequence_args(parser, frames: int = 60, width: int = 320) -> None:
    parser.add_argument("--frames", type=int, default=frames, help="synthetic frames (30 Hz)")
    parser.add_argument("--width", type=int, default=width, help="image width; height = 3/4 of it")
    parser.add_argument("--seed", type=int, default=3, help="synthetic room and path")


def synthetic(frames: int, width: int, seed: int):
    """A synthetic demo-room sequence (the SDK's generator), its rendered frames and client camera."""
    from aceslam.io.synthetic import SyntheticSequence, preset
    from aceslam_client import CameraModel

    f = 525.0 * width / 640
    seq = SyntheticSequence(preset("demo", num_frames=frames, width=width, height=width * 3 // 4, fx=f, fy=f, seed=seed))
    K = seq.intrinsics
    return seq, [seq.frame(i) for i in range(len(seq))], CameraModel(K.fx, K.fy, K.cx, K.cy, tuple(K.dist))


def stream_realtime(session, frames, camera, on_pose=None) -> None:
    """Send frames at their timestamps by the wall clock, like a live camera: a frame whose time
    has passed while the previous one was being sent is skipped."""
    t0 = time.perf_counter()
    stamps = [f.timestamp - frames[0].timestamp for f in frames]
    for i, f in enumerate(frames):
        now = time.perf_counter() - t0
        if i + 1 < len(frames) and now > stamps[i + 1]:
            continue  # the camera has already delivered a newer frame
        if stamps[i] > now:
            time.sleep(stamps[i] - now)
        session.send(f.rgb_HW3, f.depth_HW, camera, index=f.index, timestamp=f.timestamp)
        for pose in session.poll():
            if on_pose:
                on_pose(pose)
