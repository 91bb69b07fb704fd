"""Saved maps as a user sees them: write a run's map, load a signed map, relocalize frames.

``load_map(path, trusted_keys=[...])`` returns a :class:`SceneMap` that relocalizes an RGB-D frame
from scratch (features + RANSAC, no prior) and returns a typed :class:`RelocResult`.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from aceslam.artifact.keys import default_user_key, load_private_key, load_trusted_keys
from aceslam.artifact.model import MapArtifact, build_artifact
from aceslam.artifact.read import check_extractor, load_map_file
from aceslam.artifact.write import save_map
from aceslam.config import (
    QUERY_MIN_INLIER_RATIO,
    QUERY_RAY_ITERATIONS,
    QUERY_REFINE_ITERATIONS,
    FeatureConfig,
    FeatureKind,
    RansacConfig,
)
from aceslam.device import resolve_device
from aceslam.features.extractors import Extractor, FrameFeatures, build_extractor
from aceslam.io.camera import Intrinsics, RGBDFrame
from aceslam.io.depth_correction import DepthCorrection
from aceslam.reloc.ransac import RelocResult, ransac_pose

log = logging.getLogger(__name__)

_EXTRACTOR_KIND: dict[str, FeatureKind] = {"xfeat-dense": "xfeat", "xfeat-sparse": "xfeat-sparse", "ace-encoder": "ace"}


def signing_key_for(path: Path | None):
    """The key to sign with: ``path`` when given, else the per-user key (created on first use).

    Returns ``(private_key, note)``; ``note`` tells the user where a new per-user key was made.
    """
    if path is not None:
        return load_private_key(path), None
    key, key_path, created = default_user_key()
    note = f"created your signing key at {key_path} (maps you write are signed with it)" if created else None
    return key, note


def run_training_stats(run) -> dict[str, int | float]:
    """What a map records of the run that made it (numbers only), its depth correction included."""
    stats: dict[str, int | float] = {
        "frames_total": run.frames_total,
        "frames_processed": run.frames_processed,
        "keyframes": len(run.system.keyframes),
        "map_steps": run.system.map_steps_done,
        "samples": run.system.samples_seen,
        "feature_scale": run.config.features.scale,
    }
    if run.system.depth_correction is not None:
        stats |= run.system.depth_correction.to_stats()
    return stats


def write_map_file(run, path: Path, signing_key) -> int:
    """Write the run's map as a signed artifact; returns its size in bytes."""
    ex = run.extractor
    art = build_artifact(run.system.head, ex.extractor_id, ex.weights_sha256, ex.descriptor_dim, run_training_stats(run))
    save_map(path, art, signing_key)
    return path.stat().st_size


class SceneMap:
    """A loaded, verified map that relocalizes frames of its scene."""

    def __init__(
        self,
        artifact: MapArtifact,
        device: torch.device,
        feature_config: FeatureConfig | None = None,
        ransac: RansacConfig | None = None,
        seed: int = 0,
    ) -> None:
        self.artifact = artifact
        self.device = device
        self.head = artifact.to_head(device).eval()
        kind = _EXTRACTOR_KIND.get(artifact.extractor.id, "xfeat")
        scale = float(artifact.training_stats.get("feature_scale", 0.5))
        self.feature_config = feature_config or FeatureConfig(kind=kind, scale=scale)
        self.ransac = ransac or RansacConfig(
            refine_iterations=QUERY_REFINE_ITERATIONS,
            ray_iterations=QUERY_RAY_ITERATIONS,
            min_inlier_ratio=QUERY_MIN_INLIER_RATIO,
        )
        self.generator = torch.Generator().manual_seed(seed)
        # the depth sensor's fixed pattern, as the map's keyframes were corrected (queries from that sensor)
        self.depth_correction = DepthCorrection.from_stats(artifact.training_stats)
        self._extractor: Extractor | None = None

    @property
    def map_id(self) -> str:
        return self.artifact.map_id

    def extractor(self) -> Extractor:
        """The extractor the map was built with (checked against the map's id and weights hash).

        Without tracking keypoints: a query uses the dense descriptors only, and the keypoint heads
        cost more than the rest of the query (measured 46 → 29 ms per query, synthetic, 2 cores).
        """
        if self._extractor is None:
            ex = build_extractor(replace(self.feature_config, track_keypoints=0), self.device)
            check_extractor(self.artifact, ex.extractor_id, ex.weights_sha256, ex.descriptor_dim)
            self._extractor = ex
        return self._extractor

    def relocalize_features(self, feats: FrameFeatures) -> RelocResult:
        """Pose from precomputed features (descriptor dim must match the map)."""
        return self.relocalize_points(feats.descriptors_ND, feats.points_cam_N3)

    def relocalize_points(self, descriptors_ND: torch.Tensor, points_cam_N3: torch.Tensor) -> RelocResult:
        from aceslam.errors import InputError

        if descriptors_ND.ndim != 2 or descriptors_ND.shape[1] != self.artifact.descriptor_dim:
            raise InputError(f"descriptors must be N x {self.artifact.descriptor_dim}, got {tuple(descriptors_ND.shape)}")
        if points_cam_N3.shape != (descriptors_ND.shape[0], 3):
            raise InputError(f"points must be N x 3 matching the descriptors, got {tuple(points_cam_N3.shape)}")
        if not (torch.isfinite(descriptors_ND).all() and torch.isfinite(points_cam_N3).all()):
            raise InputError("descriptors and points must be finite")
        desc = descriptors_ND.to(self.device, torch.float32)
        pts = points_cam_N3.to(self.device, torch.float32)
        n = len(desc)
        if n > self.ransac.max_points:
            keep = torch.randperm(n, generator=self.generator)[: self.ransac.max_points].to(self.device)
            desc, pts = desc[keep], pts[keep]
        if self.depth_correction is not None:
            pts = self.depth_correction.apply(pts)
        with torch.no_grad():
            world = self.head(desc)
        return ransac_pose(pts, world, self.ransac, self.generator)

    def relocalize(self, frame: RGBDFrame, intrinsics: Intrinsics) -> RelocResult:
        """Relocalize an RGB-D frame from scratch (no pose prior)."""
        return self.relocalize_features(self.extractor().extract(frame, intrinsics))


def load_map(
    path: str | Path,
    trusted_keys: Iterable[str | Path] | None = None,
    allow_unsigned: bool = False,
    device: str = "auto",
    feature_config: FeatureConfig | None = None,
) -> SceneMap:
    """Load and verify a map. Unsigned or unknown-signer maps are refused unless ``allow_unsigned``."""
    trusted = load_trusted_keys(list(trusted_keys)) if trusted_keys else {}
    art = load_map_file(path, trusted, allow_unsigned=allow_unsigned)
    return SceneMap(art, resolve_device(device), feature_config)


def pose_errors(estimate_44: np.ndarray, reference_44: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (deg) error between two world_from_cam poses."""
    from aceslam.geometry import invert_pose, rotation_angle_deg

    d = invert_pose(reference_44) @ estimate_44
    return float(np.linalg.norm(d[:3, 3])), rotation_angle_deg(d[:3, :3])
