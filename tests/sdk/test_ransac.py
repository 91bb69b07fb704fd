import numpy as np
import torch

from aceslam.config import RansacConfig
from aceslam.geometry import invert_pose, make_pose, quat_xyzw_to_matrix, rotation_angle_deg
from aceslam.ransac import ransac_pose


def _scene(seed, n=2000, outlier_frac=0.5, noise=0.01):
    g = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    T = make_pose(quat_xyzw_to_matrix(q / np.linalg.norm(q)), rng.normal(size=3))
    cam = torch.rand(n, 3, generator=g) * torch.tensor([4.0, 3.0, 4.0]) + torch.tensor([-2.0, -1.5, 0.5])
    Tt = torch.tensor(T, dtype=torch.float32)
    world = cam @ Tt[:3, :3].T + Tt[:3, 3] + noise * torch.randn(n, 3, generator=g)
    k = int(n * outlier_frac)
    world[:k] = torch.rand(k, 3, generator=g) * 6 - 3  # gross outliers
    return cam, world, T


def test_ransac_recovers_pose_with_50_percent_outliers():
    for seed in range(3):
        cam, world, T = _scene(seed)
        r = ransac_pose(cam, world, RansacConfig(), torch.Generator().manual_seed(seed))
        d = invert_pose(T) @ r.world_from_cam
        assert r.success
        assert np.linalg.norm(d[:3, 3]) < 0.01 and rotation_angle_deg(d[:3, :3]) < 0.5
        assert 0.45 < r.inlier_ratio < 0.55


def test_ransac_reports_failure_on_pure_noise():
    g = torch.Generator().manual_seed(0)
    cam = torch.rand(500, 3, generator=g) * 4
    world = torch.rand(500, 3, generator=g) * 4
    r = ransac_pose(cam, world, RansacConfig(min_inlier_ratio=0.3), g)
    assert not r.success and r.inlier_ratio < 0.3


def test_ransac_too_few_points_is_a_result_not_an_error():
    r = ransac_pose(torch.zeros(2, 3), torch.zeros(2, 3), RansacConfig())
    assert not r.success and r.inliers == 0


def test_prior_hypothesis_is_kept_when_best():
    cam, world, T = _scene(5, outlier_frac=0.9)
    cfg = RansacConfig(hypotheses=1, refine_iterations=1)
    r = ransac_pose(cam, world, cfg, torch.Generator().manual_seed(0), prior_world_from_cam=T)
    assert r.inlier_ratio > 0.08
    assert np.linalg.norm(r.world_from_cam[:3, 3] - T[:3, 3]) < 0.01


def test_prior_first_keeps_a_good_prior_and_falls_back_on_a_bad_one():
    cam, world, T = _scene(7)
    cfg = RansacConfig(prior_accept_ratio=0.3)
    near = T @ make_pose(np.eye(3), [0.03, 0.0, -0.02])  # 3.6 cm off: most inliers still within τ
    r = ransac_pose(cam, world, cfg, torch.Generator().manual_seed(0), prior_world_from_cam=near)
    d = invert_pose(T) @ r.world_from_cam
    assert r.success and np.linalg.norm(d[:3, 3]) < 0.01 and r.inlier_ratio > 0.45
    far = T @ make_pose(quat_xyzw_to_matrix(np.array([0.0, 0.3, 0.0, 1.0])), [1.0, 0.0, 0.0])  # useless prior
    r = ransac_pose(cam, world, cfg, torch.Generator().manual_seed(0), prior_world_from_cam=far)
    d = invert_pose(T) @ r.world_from_cam
    assert r.success and np.linalg.norm(d[:3, 3]) < 0.01  # recovered by the random hypotheses
