"""What the SLAM system keeps per frame and what it emits for each inserted frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from aceslam.features.extractors import FrameFeatures
from aceslam.io.trajectory import Trajectory, poses_from_list
from aceslam.reloc.ransac import RelocResult


@dataclass
class Keyframe:
    """A tracked frame: its features, pose and inlier ratio (mutable by design: the mapper
    moves poses and refreshes λ). The latest frame is one too, until a newer one replaces it.

    ``world_from_cam`` (4, 4) float64; the tensors are on the SLAM device.
    """

    features: FrameFeatures
    world_from_cam: np.ndarray
    inlier_ratio: float
    # the keyframe that was newest when this frame came in, and the tracking-keypoint matches to it
    # (indices here, indices there; computed once: descriptors never change)
    ref: Keyframe | None = None
    ref_matches: tuple[torch.Tensor, torch.Tensor] | None = None
    # an older keyframe that checks the matches to ``ref`` (moving content disagrees), and the matches to it
    check: Keyframe | None = None
    check_matches: tuple[torch.Tensor, torch.Tensor] | None = None
    # moving content (see :mod:`aceslam.slam.moving`): tracking keypoints on it (K,), and the dense
    # features that are static (N,) (None: all), which alone are scored and train the map
    moving_K: torch.Tensor | None = None
    moved_K: torch.Tensor | None = None  # those seen moving here (the others inherited the flag)
    static_N: torch.Tensor | None = None

    @property
    def static_share(self) -> float:
        """Share of the dense features not on moving content (1.0 when nothing moves)."""
        n = len(self.features)
        return 1.0 if self.static_N is None or n == 0 else float(self.static_N.sum()) / n


@dataclass(frozen=True)
class FrameResult:
    """What the system emits for a frame as it is inserted (the online pose)."""

    index: int
    timestamp: float
    world_from_cam: np.ndarray
    inlier_ratio: float
    inliers: int
    success: bool
    is_keyframe: bool
    static_share: float = 1.0  # share of the dense features not on moving content
    # where the moving-content mask ran (None otherwise): the dense features' pixels (N, 2) in the
    # input image and which of them are static (N,) bool; for viewers, never used by SLAM
    feature_pixels_N2: np.ndarray | None = None
    static_N: np.ndarray | None = None


def static_part(feats: FrameFeatures, frame: Keyframe | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Descriptors ``(N', D)`` and camera points ``(N', 3)`` of the features not on moving content."""
    if frame is None or frame.static_N is None:
        return feats.descriptors_ND, feats.points_cam_N3
    return feats.descriptors_ND[frame.static_N], feats.points_cam_N3[frame.static_N]


def to_world(points_N3: torch.Tensor, world_from_cam: np.ndarray) -> torch.Tensor:
    """Camera-frame points ``(N, 3)`` moved to the world by a (4, 4) pose (float32, their device)."""
    T = torch.as_tensor(world_from_cam, dtype=torch.float32, device=points_N3.device)
    return points_N3 @ T[:3, :3].T + T[:3, 3]


def keyframe_trajectory(final: list[tuple[Keyframe, RelocResult]]) -> Trajectory:
    """Keyframes relocalized against the final map (their last pose where that failed)."""
    return poses_from_list(
        [kf.features.timestamp for kf, _ in final],
        [r.world_from_cam if r.success else kf.world_from_cam for kf, r in final],
    )
