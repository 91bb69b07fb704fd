"""Fixtures of the client tests: an exported extractor, a synthetic sequence, one real server
(uvicorn subprocess on 127.0.0.1) with keys made by the server CLI, a trusted signer, and a fresh
venv with only the client distribution installed."""

from __future__ import annotations

import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from client_helpers import camera_of, create_key, local_server, tiny_map, trust


@pytest.fixture(scope="session")
def onnx_model(tmp_path_factory) -> Path:
    """The SDK's ONNX export of XFeat dense (the file a server serves)."""
    from aceslam.features.onnx_export import export_extractor

    path, _ = export_extractor(tmp_path_factory.mktemp("onnx"))
    return path


@pytest.fixture(scope="session")
def small_sequence():
    """60 frames of the demo room at 320x240, 30 Hz."""
    from aceslam.io.synthetic import SyntheticSequence, preset

    return SyntheticSequence(preset("demo", num_frames=60, width=320, height=240, fx=262.5, fy=262.5, seed=3))


@pytest.fixture(scope="session")
def small_frames(small_sequence) -> list:
    return [small_sequence.frame(i) for i in range(len(small_sequence))]


@pytest.fixture(scope="session")
def small_camera(small_sequence):
    return camera_of(small_sequence.intrinsics)


@dataclass(frozen=True)
class Live:
    url: str
    keys: dict[str, str]  # "all", "read" (maps:read), "localize", "other" (tenant B)
    data_dir: Path
    signing_key: object
    map_bytes: bytes


@pytest.fixture(scope="session")
def live(tmp_path_factory) -> Live:
    from aceslam.artifact.keys import generate_keypair, load_private_key

    root = tmp_path_factory.mktemp("client-live")
    priv, pub = generate_keypair(root / "signer")
    data_dir = root / "data"
    data_dir.mkdir()
    # sessions finish with a 500-step refit, not the preset's 4000 (their maps are 20-60 frames)
    with local_server(data_dir, extra_env={"ACESLAM_SESSION_FINAL_STEPS": "500"}) as server:
        trust(data_dir, pub)
        keys = {
            "all": server.api_key,
            "read": create_key(data_dir, "demo", "maps:read"),
            "localize": create_key(data_dir, "demo", "localize,maps:read"),
            "other": create_key(data_dir, "tenant-b", "maps:write,maps:read,localize,sessions"),
        }
        key = load_private_key(priv)
        yield Live(server.url, keys, data_dir, key, tiny_map(key))


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("client-cache")


CLIENT_DIR = Path(__file__).resolve().parents[2] / "client"


@pytest.fixture(scope="session")
def client_only_venv(tmp_path_factory) -> Path:
    """The python of a fresh venv holding only the ``aceslam-client`` distribution (and its
    dependencies): ``pip install client/`` as a user would, not editable, not the root project.

    pip uses its configured index as is; its own network timeout and retries bound the install.
    It installs from a copy of ``client/``, so a build never writes into the working tree (and
    never ships a stale ``build/lib`` module).
    """
    root = tmp_path_factory.mktemp("client-only")
    source = root / "client"
    shutil.copytree(CLIENT_DIR, source, ignore=shutil.ignore_patterns("build", "dist", "*.egg-info", "__pycache__"))
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, capture_output=True)
    python = venv / "bin" / "python"
    r = subprocess.run(
        [str(python), "-m", "pip", "install", "-q", str(source)],
        capture_output=True,
        text=True,
        cwd=root,
    )
    if r.returncode != 0:
        pytest.fail(f"pip install {source} failed ({r.returncode}):\n{(r.stdout + r.stderr)[-3000:]}")
    return python
