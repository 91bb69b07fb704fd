"""The baseline a user would pick instead of our map: a classic keypoint map.

XFeat sparse keypoints (descriptors + depth-lifted 3D points) of every ``stride``-th mapping frame,
placed in the world at the **ground-truth** poses (an upper bound on what a SLAM-built keypoint map
could do), kept as fp16 descriptors + fp32 points. A query is matched against every map point
(mutual nearest neighbours on cosine similarity) and solved by the same 3-point Kabsch RANSAC our
map uses. ``max_bytes`` shrinks the map the way one would: fewer mapped frames.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from aceslam.config import QUERY_REFINE_ITERATIONS, FeatureConfig, RansacConfig
from aceslam.features.extractors import build_extractor
from aceslam.features.matching import mutual_matches
from aceslam.io.sequence import RGBDSequence
from aceslam.reloc.ransac import RelocResult, ransac_pose

#: descriptor matches below this cosine similarity are not correspondences
MIN_SIMILARITY = 0.8


@dataclass
class KeypointMap:
    """World points ``points_world_N3`` (metres, ground-truth frame) with fp16 ``descriptors_ND``."""

    descriptors_ND: torch.Tensor
    points_world_N3: torch.Tensor
    frames_used: int

    @property
    def bytes(self) -> int:
        return self.descriptors_ND.numel() * 2 + self.points_world_N3.numel() * 4


class KeypointBaseline:
    """Build a keypoint map from a sequence's mapping frames and relocalize query frames against it."""

    def __init__(self, device: torch.device, max_keypoints: int = 1024, seed: int = 0) -> None:
        self.extractor = build_extractor(FeatureConfig(kind="xfeat-sparse", scale=0.5, max_keypoints=max_keypoints), device)
        self.ransac = RansacConfig(hypotheses=256, refine_iterations=QUERY_REFINE_ITERATIONS)
        self.generator = torch.Generator().manual_seed(seed)

    def build(self, sequence: RGBDSequence, frame_indices: np.ndarray, max_bytes: int | None = None) -> KeypointMap:
        """Map from ``sequence`` frames ``frame_indices`` (every one, or evenly thinned to ``max_bytes``)."""
        gt = sequence.ground_truth
        assert gt is not None, "the keypoint baseline places points at ground-truth poses"
        descs, points = [], []
        for i in frame_indices:
            frame = sequence.frame(int(i))
            pose = gt.pose_near(frame.timestamp, 0.02)
            if pose is None:
                continue
            f = self.extractor.extract(frame, sequence.intrinsics)
            R = torch.from_numpy(pose[:3, :3]).float()
            t = torch.from_numpy(pose[:3, 3]).float()
            points.append(f.points_cam_N3.cpu() @ R.T + t)
            descs.append(f.descriptors_ND.cpu().half())
        full = KeypointMap(torch.cat(descs), torch.cat(points), len(descs))
        if max_bytes is None or full.bytes <= max_bytes:
            return full
        keep_frames = max(1, int(len(descs) * max_bytes / full.bytes))
        pick = np.linspace(0, len(descs) - 1, keep_frames).round().astype(int)
        return KeypointMap(torch.cat([descs[k] for k in pick]), torch.cat([points[k] for k in pick]), keep_frames)

    def relocalize(self, kmap: KeypointMap, sequence: RGBDSequence, index: int) -> tuple[RelocResult, float]:
        """Pose of frame ``index`` in the map's (ground-truth) frame, and the seconds it took (extraction included)."""
        frame = sequence.frame(index)
        t0 = time.perf_counter()
        f = self.extractor.extract(frame, sequence.intrinsics)
        ia, ib = mutual_matches(f.descriptors_ND.float(), kmap.descriptors_ND.float(), MIN_SIMILARITY)
        if len(ia) < self.ransac.min_inliers:
            return RelocResult(False, np.eye(4), 0.0, 0, int(len(ia))), time.perf_counter() - t0
        r = ransac_pose(f.points_cam_N3[ia].float(), kmap.points_world_N3[ib], self.ransac, self.generator)
        return r, time.perf_counter() - t0
