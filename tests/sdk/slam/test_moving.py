"""Moving content: moved keypoints, inherited flags, the static mask of dense features."""

import numpy as np
import torch

from aceslam.slam.moving import inherited_flags, moved_keypoints, static_features


def _pose(t):
    T = np.eye(4)
    T[:3, 3] = t
    return T


def test_moved_keypoints_flags_only_matches_whose_world_point_moved():
    pts_b = torch.tensor([[0.0, 0.0, 2.0], [1.0, 0.0, 3.0], [0.0, 1.0, 4.0]])
    # frame a is 10 cm to the right of b: static points appear 10 cm to the left
    pts_a = pts_b - torch.tensor([0.1, 0.0, 0.0])
    pts_a[1] += torch.tensor([0.3, 0.0, 0.0])  # this one walked 30 cm
    pts_a = torch.cat([pts_a, torch.tensor([[5.0, 5.0, 5.0]])])  # unmatched keypoint
    ia, ib = torch.tensor([0, 1, 2]), torch.tensor([0, 1, 2])
    moved = moved_keypoints(pts_a, _pose([0.1, 0, 0]), pts_b, _pose([0, 0, 0]), ia, ib, 0.15)
    assert moved.tolist() == [False, True, False, False]
    # the wrong relative pose makes everything look moved: the test does depend on the poses
    assert moved_keypoints(pts_a, _pose([0.5, 0, 0]), pts_b, _pose([0, 0, 0]), ia, ib, 0.15)[:3].all()


def test_flags_are_inherited_through_matches_only():
    flags_b = torch.tensor([True, False, True])
    out = inherited_flags(flags_b, 4, torch.tensor([3, 0]), torch.tensor([0, 1]))
    assert out.tolist() == [False, False, False, True]
    assert not inherited_flags(None, 2, torch.tensor([0]), torch.tensor([0])).any()


def test_static_mask_covers_the_mover_and_stops_at_its_depth_edge():
    # dense features: a person 1.5 m away (x in [-0.2, 0.2]) in front of a wall at 4 m
    xs = torch.linspace(-1.0, 1.0, 21)
    person = torch.stack([xs[8:13], torch.zeros(5), torch.full((5,), 1.5)], 1)
    wall = torch.stack([xs, torch.zeros(21), torch.full((21,), 4.0)], 1)
    dense = torch.cat([person, wall])
    kps = torch.tensor([[-0.1, 0.0, 1.5], [0.1, 0.0, 1.5], [0.0, 0.0, 4.0], [0.5, 0.0, 4.0]])
    moving = torch.tensor([True, True, False, False])
    matched = torch.ones(4, dtype=torch.bool)
    static = static_features(dense, kps, moving, matched, radius_m=0.2)
    assert not static[:5].any()  # the whole person, also the cells between its two keypoints
    assert static[5:].all()  # the wall behind it, at the same pixels, stays
    # where static matched keypoints outnumber moving ones (a mismatch), nothing is dropped
    crowd = torch.tensor([[0.0, 0.0, 4.0]] * 3 + [[0.02, 0.0, 4.0]])
    assert static_features(wall, crowd, torch.tensor([False, False, False, True]), torch.ones(4, dtype=torch.bool), 0.2).all()
    assert static_features(dense, kps, torch.zeros(4, dtype=torch.bool), matched, 0.2) is None


def test_crowd_gate_measures_the_camera_speed_from_median_positions():
    from aceslam.slam.moving import CrowdGate

    gate = CrowdGate(min_share=0.7, max_speed_mps=0.2, clear_s=1.0)
    assert gate.camera_speed(0.0) is None  # no history
    rng = np.random.default_rng(0)
    for i in range(60):  # 2 s at 30 Hz, 0.3 m/s along x, 2 cm of jitter
        pose = np.eye(4)
        pose[:3, 3] = [0.3 * i / 30, 0.0, 0.0] + rng.normal(0, 0.02, 3)
        gate.remember(i / 30, pose)
        if i == 5:
            assert gate.camera_speed(6 / 30) is None  # 0.2 s of history: too little
    assert abs(gate.camera_speed(2.0) - 0.3) < 0.05
    assert gate.update(2.0, share=0.5)  # fast when the view filled: no wait
