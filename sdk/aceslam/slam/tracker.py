"""Tracking is relocalization: a frame's pose against the current map, from scratch (paper §3.1).

RANSAC over 3-point Kabsch hypotheses on the map's predicted world points of the frame's (static)
features, joined by two optional aids: the frame's tracking-keypoint matches to its reference
keyframe (extra correspondences, so a young or coarse map does not drag poses), and pose priors
(the last pose and its constant-velocity extrapolation) as extra hypotheses.
"""

from __future__ import annotations

import numpy as np
import torch

from aceslam.config import SlamConfig
from aceslam.features.extractors import FrameFeatures
from aceslam.features.matching import mutual_matches
from aceslam.geometry import extrapolate_pose
from aceslam.reloc.heads import SceneHead
from aceslam.reloc.ransac import RelocResult, ransac_pose
from aceslam.slam.frames import Keyframe, static_part, to_world


class Tracker:
    """Poses and inlier ratios of frames against ``head`` (the map, shared with the mapper).

    ``generator`` is the default random stream (a caller on another thread passes its own).
    """

    def __init__(self, config: SlamConfig, head: SceneHead, generator: torch.Generator) -> None:
        self.config = config
        self.head = head
        self.generator = generator

    def relocalize(
        self,
        feats: FrameFeatures,
        prior_world_from_cam: np.ndarray | None = None,
        generator: torch.Generator | None = None,
        frame: Keyframe | None = None,
        matches: bool = True,
    ) -> RelocResult:
        """Pose of a frame against the current map (``prior`` (4, 4) or (P, 4, 4), best guess first,
        joins the hypotheses). ``frame``: when given, only its static features are scored and (when
        matching is on and ``matches``) its matches to its reference keyframe join the map's
        correspondences."""
        cfg = self.config.ransac
        generator = generator or self.generator
        desc, pts = static_part(feats, frame)
        if len(desc) > cfg.max_points:  # score a random subset: the MLP pass is the cost
            keep = torch.randperm(len(desc), generator=generator)[: cfg.max_points].to(desc.device)
            desc, pts = desc[keep], pts[keep]
        with torch.no_grad():
            world = self.head(desc)
        extra_cam, extra_world = self._reference_correspondences(frame) if matches else (None, None)
        return ransac_pose(pts, world, cfg, generator, prior_world_from_cam, extra_cam, extra_world)

    def inlier_ratio_at(
        self,
        feats: FrameFeatures,
        world_from_cam: np.ndarray,
        generator: torch.Generator | None = None,
        frame: Keyframe | None = None,
    ) -> float:
        """λ of a frame at a fixed pose: the share of (up to ``anchor_ratio_points``) features whose
        map prediction lies within τ of their observed world point. For anchors, whose poses do
        not move: no RANSAC, fewer points (λ to ±3%)."""
        cfg = self.config.ransac
        n = min(cfg.max_points, self.config.mapping.anchor_ratio_points)
        desc, pts = static_part(feats, frame)
        if len(desc) > n:
            keep = torch.randperm(len(desc), generator=generator or self.generator)[:n].to(desc.device)
            desc, pts = desc[keep], pts[keep]
        if len(desc) == 0:
            return 0.0
        with torch.no_grad():
            err2 = (self.head(desc) - to_world(pts, world_from_cam)).square().sum(-1)
        return float((err2 < cfg.inlier_threshold_m**2).float().mean())

    def matches(self, a: FrameFeatures, b: FrameFeatures) -> tuple[torch.Tensor, torch.Tensor]:
        """Mutual nearest-neighbour matches of two frames' tracking keypoints (indices in a, in b)."""
        assert a.track_descriptors_KD is not None and b.track_descriptors_KD is not None
        return mutual_matches(a.track_descriptors_KD, b.track_descriptors_KD, self.config.tracking.match_min_similarity)

    def priors(self, latest: Keyframe | None, previous: Keyframe | None, timestamp: float) -> np.ndarray | None:
        """Pose hypotheses for a frame at ``timestamp``, best guess first, (P, 4, 4): the
        constant-velocity prediction from the last two usable frames (when on and they are close
        in time), then the last pose itself."""
        if latest is None:
            return None
        last = latest.world_from_cam
        tcfg = self.config.tracking
        if previous is None or tcfg.motion_model_max_gap_s <= 0:
            return last[None]
        gap = latest.features.timestamp - previous.features.timestamp
        if not 0.0 < gap <= tcfg.motion_model_max_gap_s:
            return last[None]
        # clamped: a stream whose timestamps step back must not extrapolate backwards
        ratio = float(np.clip((timestamp - latest.features.timestamp) / gap, 0.0, tcfg.motion_model_max_ratio))
        return np.stack([extrapolate_pose(previous.world_from_cam, last, ratio), last])

    def _reference_correspondences(self, frame: Keyframe | None) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """``frame``'s matches to its reference keyframe as (camera points, world points at the
        reference's current pose), or (None, None). With a check keyframe, a match is dropped when
        the same keypoint, matched there too, lands on another world point (when enough remain)."""
        tcfg = self.config.tracking
        if frame is None or frame.ref is None or tcfg.match_min_similarity >= 1.0:
            return None, None
        a = frame.features
        if a.track_descriptors_KD is None or a.track_points_K3 is None or frame.ref.features.track_descriptors_KD is None:
            return None, None  # only sub-cell keypoints: matched 8x8 cells bias motion toward zero
        if frame.ref_matches is None:
            frame.ref_matches = self.matches(a, frame.ref.features)
        ia, world = _matched_world(frame.ref, *frame.ref_matches)
        if frame.moving_K is not None:
            keep = ~frame.moving_K[ia]
            ia, world = ia[keep], world[keep]
        check = frame.check
        if check is not None and tcfg.match_consistency_m > 0 and check.features.track_descriptors_KD is not None:
            if frame.check_matches is None:
                frame.check_matches = self.matches(a, check.features)
            ja, world_check = _matched_world(check, *frame.check_matches)
            # frame keypoint -> its world point through the check keyframe (NaN: not matched there)
            through_check = torch.full((len(a.track_descriptors_KD), 3), float("nan"), device=world.device)
            through_check[ja] = world_check
            # dropped only when contradicted: unmatched there (NaN distance) is no evidence
            keep = ~((world - through_check[ia]).square().sum(-1) >= tcfg.match_consistency_m**2)
            if int(keep.sum()) >= tcfg.match_consistency_min:
                ia, world = ia[keep], world[keep]
        return a.track_points_K3[ia], world


def _matched_world(kf: Keyframe, ia: torch.Tensor, ib: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Matched indices in the frame, and the matched keypoints of ``kf`` in world coordinates (its current pose)."""
    assert kf.features.track_points_K3 is not None
    return ia, to_world(kf.features.track_points_K3[ib], kf.world_from_cam)
