"""RGB-D frame → localize request bytes for the relocalization server (``docs/protocol.md``).

The frame's features are extracted on the caller's side with the map's extractor; only
descriptors and local geometry leave the device (never pixels). Encoding is
:mod:`aceslam_client.protocol.wire`, the same module the light client and the server use.
"""

from __future__ import annotations

import numpy as np
import torch

from aceslam.errors import InputError
from aceslam.features.extractors import Extractor, FrameFeatures
from aceslam.io.camera import Intrinsics, RGBDFrame
from aceslam_client.protocol.wire import MAX_FEATURES, encode_rgb_query, encode_rgbd_query


def _subset(n: int, max_features: int, seed: int) -> np.ndarray | None:
    """Indices of a random subset of ``max_features`` of ``n`` features (None: keep all)."""
    if n <= max_features:
        return None
    return np.sort(np.random.default_rng(seed).permutation(n)[:max_features])


def features_to_query(
    feats: FrameFeatures,
    intrinsics: Intrinsics | None = None,
    *,
    rgb_only: bool = False,
    max_features: int = MAX_FEATURES,
    seed: int = 0,
) -> bytes:
    """Request bytes from extracted features.

    RGB-D (default): descriptors (sent as fp16) + ``points_cam_N3`` (metres, camera frame).
    ``rgb_only=True``: descriptors + pixel positions + ``intrinsics`` (needed then); the server
    solves PnP-RANSAC. More than ``max_features`` features are subsampled (seeded).
    """
    if max_features < 1:
        raise InputError(f"max_features must be >= 1, got {max_features}")
    desc = feats.descriptors_ND.detach().to("cpu", torch.float32).numpy()
    keep = _subset(len(desc), max_features, seed)
    pick = (lambda a: a) if keep is None else (lambda a: a[keep])
    if not rgb_only:
        pts = feats.points_cam_N3.detach().to("cpu", torch.float32).numpy()
        return encode_rgbd_query(pick(desc), pick(pts), max_features=max_features)
    if intrinsics is None:
        raise InputError("an RGB-only query needs the camera intrinsics")
    return encode_rgb_query(
        pick(desc),
        pick(np.asarray(feats.pixels_N2, dtype=np.float32)),
        intrinsics.fx,
        intrinsics.fy,
        intrinsics.cx,
        intrinsics.cy,
        tuple(intrinsics.dist),
        max_features=max_features,
    )


def frame_to_query(
    extractor: Extractor,
    frame: RGBDFrame,
    intrinsics: Intrinsics,
    *,
    rgb_only: bool = False,
    max_features: int = MAX_FEATURES,
    seed: int = 0,
) -> bytes:
    """Extract features of ``frame`` with ``extractor`` (the map's: see ``SceneMap.extractor()``)
    and encode them as a localize request (see :func:`features_to_query`).

    RGB-only queries still use the depth image to choose features here (the extractor keeps only
    pixels with valid depth); the depth values themselves are not sent.
    """
    return features_to_query(
        extractor.extract(frame, intrinsics), intrinsics, rgb_only=rgb_only, max_features=max_features, seed=seed
    )
