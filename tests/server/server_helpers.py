"""Helpers of the server tests (fixtures in conftest.py): tiny maps, test apps, a uvicorn subprocess."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import torch
from fastapi.testclient import TestClient

from aceslam.artifact import build_artifact, generate_keypair, load_private_key, serialize
from aceslam.config import HeadConfig
from aceslam.features.extractors import XFeatDense, sha256_file, xfeat_weights_path
from aceslam.io.sequence import RGBDSequence
from aceslam.io.synthetic import SyntheticSequence
from aceslam.reloc.heads import build_head
from aceslam_server.app import create_app
from aceslam_server.auth import create_key
from aceslam_server.settings import Settings

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
if str(EXAMPLES) not in sys.path:
    sys.path.insert(0, str(EXAMPLES))
from _common import die_with_parent, stop_process_group  # noqa: E402  (examples/_common.py: one launcher)

ALL_SCOPES = frozenset({"maps:write", "maps:read", "localize", "sessions"})


class EveryOther(RGBDSequence):
    """Frames ``offset, offset + 2, ...`` of a sequence: the map is built from the even frames and
    queried with the odd (held-out) ones."""

    def __init__(self, base: RGBDSequence, offset: int) -> None:
        self.base, self.offset = base, offset
        self.name = f"{base.name}[{offset}::2]"

    @property
    def intrinsics(self):
        return self.base.intrinsics

    @property
    def timestamps_F(self):
        return self.base.timestamps_F[self.offset :: 2]

    def frame(self, i: int):
        return self.base.frame(self.offset + 2 * i)


@dataclass(frozen=True)
class Signer:
    private_key: object
    pub_path: Path


def _signer(folder: Path) -> Signer:
    priv, pub = generate_keypair(folder)
    return Signer(load_private_key(priv), pub)


@dataclass(frozen=True)
class TrainedMap:
    sequence: SyntheticSequence
    artifact: object
    data: bytes  # signed .acemap bytes
    extractor: object
    held_out: dict  # frame index → FrameFeatures of the odd (held-out) frames
    first_held_out_frame: object  # the RGBDFrame of frame 1


def tiny_map(signing_key=None, descriptor_dim: int = 64, seed: int = 0) -> bytes:
    """A valid artifact with a random small head (untrained): fast, for API tests."""
    torch.manual_seed(seed)
    head = build_head(descriptor_dim, HeadConfig(hidden=32, layers=2, grid=8))
    art = build_artifact(head, XFeatDense.extractor_id, sha256_file(xfeat_weights_path()), descriptor_dim, {"feature_scale": 0.5})
    return serialize(art, signing_key)


def random_query_arrays(n: int, d: int = 64, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pts = rng.uniform([-1, -1, 0.5], [1, 1, 4], size=(n, 3)).astype(np.float32)
    return rng.standard_normal((n, d)).astype(np.float16), pts


@dataclass
class Env:
    """An app on a fresh data dir (or PostgreSQL database) with keys: ``a`` (tenant A, all scopes),
    ``a_read`` (A, maps:read only), ``b`` (tenant B, all scopes)."""

    client: TestClient
    settings: Settings
    keys: dict[str, str]

    @property
    def storage(self):
        return self.client.app.state.services.storage

    def h(self, who: str = "a") -> dict[str, str]:
        return {"Authorization": f"Bearer {self.keys[who]}"}

    def trust(self, pub_path: Path) -> str:
        """Trust a signer the way ``aceslam-server trust add`` does (the folder, or the database)."""
        return self.storage.add_trusted_key(pub_path.read_bytes())

    def close(self) -> None:
        self.client.__exit__(None, None, None)
        self.storage.close()

    def upload(self, data: bytes, who: str = "a"):
        return self.client.post("/v1/maps", content=data, headers={**self.h(who), "Content-Type": "application/octet-stream"})


def make_env(tmp_path: Path, signer: Signer, database_url: str | None = None, **overrides) -> Env:
    """An :class:`Env`; ``database_url`` (a ``postgresql://`` URL) selects the PostgreSQL backend."""
    data_dir = tmp_path / "data"
    settings = Settings(data_dir=data_dir, device="cpu", database_url=database_url, **overrides)
    app = create_app(settings)
    storage = app.state.services.storage
    storage.add_trusted_key(signer.pub_path.read_bytes())
    keys = {
        "a": create_key(storage, "tenant-a", ALL_SCOPES),
        "a_read": create_key(storage, "tenant-a", frozenset({"maps:read"})),
        "b": create_key(storage, "tenant-b", ALL_SCOPES),
    }
    client = TestClient(app)
    client.__enter__()  # one event loop for all requests (as under uvicorn); Env.close() leaves it
    return Env(client, settings, keys)


# ---- a real uvicorn server in a subprocess ---------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def server_cli(*args: str, env: dict | None = None, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "aceslam_server.cli", *args], capture_output=True, text=True, env=env, check=True, **kw
    )


@dataclass
class ServerProcess:
    proc: subprocess.Popen
    url: str
    log_path: Path

    def stop(self) -> None:
        stop_process_group(self.proc)


def start_server(data_dir: Path, log_path: Path, extra_env: dict | None = None, timeout_s: float = 900.0) -> ServerProcess:
    """``aceslam-server serve`` on a free port; returns once ``/v1/health`` answers.

    The server runs in its own process group and dies with the test process, even a killed one
    (``die_with_parent``). ``timeout_s`` is only a guard against a server that never answers.
    """
    port = free_port()
    env = {**os.environ, "ACESLAM_DEVICE": "cpu", "ACESLAM_TORCH_THREADS": "1", **(extra_env or {})}
    with open(log_path, "ab") as log:  # the child keeps its own copy of the descriptor
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "aceslam_server.cli",
                "serve",
                "--port",
                str(port),
                "--data-dir",
                str(data_dir),
                "--access-log",
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
            preexec_fn=die_with_parent(),
        )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}: {log_path.read_text()[-2000:]}")
        try:
            if httpx.get(url + "/v1/health", timeout=1.0).status_code == 200:
                return ServerProcess(proc, url, log_path)
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    stop_process_group(proc)
    raise RuntimeError(f"server did not start in {timeout_s} s: {log_path.read_text()[-2000:]}")
