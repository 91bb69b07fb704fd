"""Helpers of the client tests: synthetic frames, tiny signed maps, the example server launcher."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
if str(EXAMPLES) not in sys.path:
    sys.path.insert(0, str(EXAMPLES))

from _common import LocalServer, create_key, local_server, trust  # noqa: E402  (examples/_common.py)

__all__ = ["LocalServer", "create_key", "local_server", "trust", "tiny_map", "camera_of", "free_port_url", "EXAMPLES"]


def free_port_url() -> str:
    """A URL on 127.0.0.1 where nothing listens (a port free a moment ago)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"http://127.0.0.1:{s.getsockname()[1]}"


def tiny_map(signing_key=None, descriptor_dim: int = 64, seed: int = 0) -> bytes:
    """A valid artifact with a random small (untrained) head: fast, for API tests."""
    import torch

    from aceslam.artifact import build_artifact, serialize
    from aceslam.config import HeadConfig
    from aceslam.features.extractors import XFeatDense, sha256_file, xfeat_weights_path
    from aceslam.reloc.heads import build_head

    torch.manual_seed(seed)
    head = build_head(descriptor_dim, HeadConfig(hidden=32, layers=2, grid=8))
    art = build_artifact(head, XFeatDense.extractor_id, sha256_file(xfeat_weights_path()), descriptor_dim, {"feature_scale": 0.5})
    return serialize(art, signing_key)


def camera_of(intrinsics):
    from aceslam_client import CameraModel

    return CameraModel(intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, tuple(intrinsics.dist))


def random_features(n: int, d: int = 64, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.standard_normal((n, d)).astype(np.float32), rng.uniform([-1, -1, 0.5], [1, 1, 4], (n, 3)).astype(np.float32)
