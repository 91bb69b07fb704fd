"""Descriptor matching between two frames: extra 3D–3D correspondences for tracking.

The map's scene coordinates are coarse where it is still learning (a new region, a frame seen
for the first time), which is exactly where tracking errors become drift. A frame overlaps the
keyframe before it, whose pose is already fixed: mutual nearest neighbours of their descriptors,
with each side's depth, give correspondences ``cam point → ref.world_from_cam · ref point`` that
RANSAC scores together with the map's (see :meth:`aceslam.slam.AceSlam.relocalize`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .features import FrameFeatures


@dataclass(frozen=True)
class Correspondences:
    """Extra correspondences of one frame: ``points_cam_N3`` (its camera frame) → ``points_world_N3``."""

    points_cam_N3: torch.Tensor
    points_world_N3: torch.Tensor

    def __len__(self) -> int:
        return int(self.points_cam_N3.shape[0])


def mutual_matches(desc_a_ND: torch.Tensor, desc_b_MD: torch.Tensor, min_similarity: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices ``(ia_K, ib_K)`` of mutual nearest neighbours (cosine similarity of unit
    descriptors) whose similarity reaches ``min_similarity``."""
    if len(desc_a_ND) == 0 or len(desc_b_MD) == 0:
        empty = torch.zeros(0, dtype=torch.long, device=desc_a_ND.device)
        return empty, empty
    sim = desc_a_ND @ desc_b_MD.T
    best_b = sim.argmax(1)
    best_a = sim.argmax(0)
    ia = torch.arange(len(desc_a_ND), device=sim.device)
    keep = (best_a[best_b] == ia) & (sim[ia, best_b] >= min_similarity)
    return ia[keep], best_b[keep]


def correspondences_to(
    feats: FrameFeatures, ref: FrameFeatures, ref_world_from_cam: np.ndarray, min_similarity: float
) -> Correspondences:
    """Matches of ``feats`` against a reference frame with a known pose, as world targets."""
    ia, ib = mutual_matches(feats.descriptors_ND, ref.descriptors_ND, min_similarity)
    T = torch.as_tensor(ref_world_from_cam, dtype=torch.float32, device=ref.points_cam_N3.device)
    world = ref.points_cam_N3[ib] @ T[:3, :3].T + T[:3, 3]
    return Correspondences(feats.points_cam_N3[ia], world)
