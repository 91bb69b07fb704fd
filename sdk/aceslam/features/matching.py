"""Descriptor matching between two frames: extra 3D–3D correspondences for tracking.

The map's scene coordinates are coarse where it is still learning (a new region, a frame seen
for the first time), which is exactly where tracking errors become drift. A frame overlaps a
recent keyframe whose pose is already estimated: mutual nearest neighbours of their tracking
keypoints, with each side's depth, give correspondences ``cam point → ref.world_from_cam · ref
point`` that RANSAC scores together with the map's (see ``AceSlam._reference_correspondences``).
"""

from __future__ import annotations

import torch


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
