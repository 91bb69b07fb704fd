"""Moving content: which tracking keypoints and dense features of a frame lie on things that move.

A tracking keypoint matched to an earlier keyframe is *moved* when, with both frames at their
estimated poses, its two world points lie farther apart than a threshold (a walking person covers
~30 cm in the 0.3 s between a frame and its reference keyframe; a static point moves only by the
depth noise, a few cm at 4 m). A keypoint matched to one that was already moving inherits the flag,
so a person stays flagged while it stands still for a moment. Dense features (the ones that train
the map) are dynamic when moving keypoints outnumber the static matched ones within a 3D radius
around them: the radius is in metres in the camera frame, so the mask stops at the depth edge of
the person instead of bleeding into the wall behind.

All tensors are on the SLAM device; poses are ``world_from_cam`` (4, 4) float64 numpy arrays.
"""

from __future__ import annotations

import numpy as np
import torch


def _to_world(points_K3: torch.Tensor, world_from_cam: np.ndarray) -> torch.Tensor:
    T = torch.as_tensor(world_from_cam, dtype=points_K3.dtype, device=points_K3.device)
    return points_K3 @ T[:3, :3].T + T[:3, 3]


def moved_keypoints(
    points_a_K3: torch.Tensor,
    world_from_a: np.ndarray,
    points_b_M3: torch.Tensor,
    world_from_b: np.ndarray,
    ia: torch.Tensor,
    ib: torch.Tensor,
    threshold_m: float,
) -> torch.Tensor:
    """(K,) bool: keypoints of frame ``a`` matched (``ia`` ↔ ``ib``) to frame ``b`` whose world
    points at the two poses are more than ``threshold_m`` apart. Unmatched keypoints: False."""
    out = torch.zeros(len(points_a_K3), dtype=torch.bool, device=points_a_K3.device)
    if len(ia) == 0:
        return out
    wa = _to_world(points_a_K3[ia], world_from_a)
    wb = _to_world(points_b_M3[ib], world_from_b)
    out[ia] = (wa - wb).square().sum(-1) > threshold_m**2
    return out


def inherited_flags(flags_b_M: torch.Tensor | None, num_a: int, ia: torch.Tensor, ib: torch.Tensor) -> torch.Tensor:
    """(K,) bool: keypoints of frame ``a`` matched to a flagged keypoint of frame ``b``."""
    out = torch.zeros(num_a, dtype=torch.bool, device=ia.device)
    if flags_b_M is not None and len(ia):
        out[ia] = flags_b_M[ib]
    return out


def static_features(
    points_cam_N3: torch.Tensor,
    keypoints_cam_K3: torch.Tensor,
    moving_K: torch.Tensor,
    matched_K: torch.Tensor,
    radius_m: float,
) -> torch.Tensor | None:
    """(N,) bool, True where a dense feature is static: fewer moving keypoints than static matched
    ones lie within ``radius_m`` of it (camera frame, metres). None when nothing moves (all static)."""
    if not bool(moving_K.any()):
        return None
    # distances to the (few) moving keypoints first; to the static ones only where that matters
    n_moving = (torch.cdist(points_cam_N3, keypoints_cam_K3[moving_K]) < radius_m).sum(1)
    static_N = n_moving == 0
    near = ~static_N
    static_K = matched_K & ~moving_K
    if bool(static_K.any()) and bool(near.any()):
        n_static = (torch.cdist(points_cam_N3[near], keypoints_cam_K3[static_K]) < radius_m).sum(1)
        static_N[near] = n_moving[near] < n_static
    return static_N
