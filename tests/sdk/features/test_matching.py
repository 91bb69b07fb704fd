"""Descriptor matching for tracking and the extractor's tracking keypoints."""

import numpy as np
import torch
import torch.nn.functional as F

from aceslam.config import FeatureConfig
from aceslam.features.matching import mutual_matches


def test_mutual_matches_recover_a_permutation_and_drop_dissimilar_pairs():
    g = torch.Generator().manual_seed(0)
    a = F.normalize(torch.randn(200, 64, generator=g), dim=1)
    perm = torch.randperm(200, generator=g)
    b = F.normalize(a[perm] + 0.05 * torch.randn(200, 64, generator=g), dim=1)
    b[:20] = F.normalize(torch.randn(20, 64, generator=g), dim=1)  # these have no partner
    ia, ib = mutual_matches(a, b, min_similarity=0.8)
    assert len(ia) == 180
    assert torch.equal(perm[ib], ia)  # every kept pair is right
    empty = mutual_matches(a, b[:0], 0.8)
    assert len(empty[0]) == 0


def test_dense_extractor_adds_subcell_tracking_keypoints_with_depth():
    from aceslam.features.extractors import build_extractor
    from aceslam.io.synthetic import SyntheticSequence, preset

    seq = SyntheticSequence(preset("demo", num_frames=2))  # 640x480: the tiny scene is too coarse
    on = build_extractor(FeatureConfig(track_keypoints=128), torch.device("cpu"))
    f = on.extract(seq.frame(0), seq.intrinsics)
    assert f.track_descriptors_KD is not None and 32 <= len(f.track_descriptors_KD) <= 128
    assert f.track_points_K3.shape == (len(f.track_descriptors_KD), 3)
    assert torch.isfinite(f.track_points_K3).all() and (f.track_points_K3[:, 2] > 0).all()
    assert torch.allclose(f.track_descriptors_KD.norm(dim=1), torch.ones(1), atol=1e-4)
    # the map's dense features are the same with or without tracking keypoints
    off = build_extractor(FeatureConfig(track_keypoints=0), torch.device("cpu")).extract(seq.frame(0), seq.intrinsics)
    assert off.track_descriptors_KD is None
    assert torch.allclose(off.descriptors_ND, f.descriptors_ND, atol=1e-5)
    # consecutive frames match, and matched keypoints are the same world points
    g = seq.ground_truth.world_from_cam_F44
    f1 = on.extract(seq.frame(1), seq.intrinsics)
    ia, ib = mutual_matches(f1.track_descriptors_KD, f.track_descriptors_KD, 0.7)
    w1 = f1.track_points_K3[ia].numpy() @ g[1][:3, :3].T + g[1][:3, 3]
    w0 = f.track_points_K3[ib].numpy() @ g[0][:3, :3].T + g[0][:3, 3]
    err = np.linalg.norm(w1 - w0, axis=1)
    assert len(ia) > 20 and np.median(err) < 0.03


def test_tracking_settings_out_of_range_are_config_errors():
    import pytest

    from aceslam.config import MappingConfig, RansacConfig, TrackingConfig
    from aceslam.errors import ConfigError

    for make in (
        lambda: FeatureConfig(track_keypoints=-1),
        lambda: TrackingConfig(match_keyframes_back=0),
        lambda: TrackingConfig(match_min_similarity=1.5),
        lambda: MappingConfig(anchor_ratio_points=0),
        lambda: RansacConfig(refine_threshold_m=-0.01),
    ):
        with pytest.raises(ConfigError):
            make()
    assert TrackingConfig(match_min_similarity=1.0).match_min_similarity == 1.0  # 1.0 = matching off


def _tracked(points_K3: torch.Tensor, desc_KD: torch.Tensor, i: int):
    from aceslam.features.extractors import FrameFeatures

    return FrameFeatures(
        index=i,
        timestamp=0.2 * i,
        descriptors_ND=torch.zeros(1, 8),
        points_cam_N3=torch.zeros(1, 3),
        pixels_N2=np.zeros((1, 2), np.float32),
        colors_N3=np.zeros((1, 3), np.uint8),
        track_descriptors_KD=desc_KD,
        track_points_K3=points_K3,
    )


def test_consistency_check_drops_matches_that_an_older_keyframe_contradicts():
    from aceslam.config import SlamConfig
    from aceslam.slam.frames import Keyframe
    from aceslam.slam.system import AceSlam

    g = torch.Generator().manual_seed(1)
    desc = F.normalize(torch.randn(100, 16, generator=g), dim=1)
    world = torch.rand(100, 3, generator=g) * 2 + torch.tensor([0.0, 0.0, 2.0])  # all poses identity
    moved = world.clone()
    moved[:40, 0] += 0.3  # 40 keypoints on a person who walked 30 cm between the two keyframes
    # the check keyframe sees the person and 40 of the 60 static keypoints (no evidence on 20)
    check = Keyframe(_tracked(moved[:80], desc[:80], 0), np.eye(4), 0.5)
    ref = Keyframe(_tracked(world, desc, 1), np.eye(4), 0.5)
    frame = Keyframe(_tracked(world, desc, 2), np.eye(4), 0.5, ref=ref, check=check)

    def correspondences(consistency_m: float, minimum: int = 30) -> torch.Tensor:
        cfg = SlamConfig().with_overrides(tracking={"match_consistency_m": consistency_m, "match_consistency_min": minimum})
        system = AceSlam(cfg, descriptor_dim=8, device=torch.device("cpu"))
        frame.ref_matches = frame.check_matches = None
        cam, world_k3 = system.tracker._reference_correspondences(frame)
        assert torch.allclose(cam, world_k3)  # identity poses: every kept match is exact
        return cam

    assert len(correspondences(0.0)) == 100  # off: every match
    kept = correspondences(0.05)
    assert len(kept) == 60 and torch.equal(kept, world[40:])  # the contradicted 40 are dropped
    assert len(correspondences(0.05, minimum=61)) == 100  # too few agree: the check is skipped
