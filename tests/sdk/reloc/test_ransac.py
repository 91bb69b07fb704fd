import numpy as np
import torch

from aceslam.config import RansacConfig
from aceslam.geometry import invert_pose, make_pose, quat_xyzw_to_matrix, rotation_angle_deg
from aceslam.reloc.ransac import ransac_pose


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


def test_several_priors_join_the_hypotheses():
    cam, world, T = _scene(5, outlier_frac=0.9)
    cfg = RansacConfig(hypotheses=1, refine_iterations=1)
    far = T @ make_pose(np.eye(3), [1.0, 0.0, 0.0])
    r = ransac_pose(cam, world, cfg, torch.Generator().manual_seed(0), prior_world_from_cam=np.stack([far, T]))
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


def test_extra_correspondences_rescue_a_frame_the_map_cannot_explain_and_lambda_stays_the_maps():
    cam, world, T = _scene(11, n=1000, outlier_frac=0.97)  # a young map: 3% right
    cfg = RansacConfig(min_inlier_ratio=0.1)
    alone = ransac_pose(cam, world, cfg, torch.Generator().manual_seed(0))
    assert not alone.success
    extra_cam, extra_world, _ = _scene(11, n=400, outlier_frac=0.1, noise=0.002)  # matches: precise
    r = ransac_pose(cam, world, cfg, torch.Generator().manual_seed(0), None, extra_cam, extra_world)
    d = invert_pose(T) @ r.world_from_cam
    assert r.success and np.linalg.norm(d[:3, 3]) < 0.005
    assert r.num_points == 1000 and r.inlier_ratio < 0.06  # λ counts the map's points only


def test_tight_refinement_ignores_near_misses_of_moving_content():
    extra_cam, extra_world, T = _scene(12, n=600, outlier_frac=0.0, noise=0.002)
    extra_world[:150] += torch.tensor([0.06, 0.0, 0.0])  # a quarter moved 6 cm: inside τ = 10 cm
    cam, world, _ = _scene(12, n=200, outlier_frac=1.0)  # no help from the map
    errs = {}
    for refine in (0.0, 0.03):
        cfg = RansacConfig(refine_threshold_m=refine, min_inlier_ratio=0.0, min_inliers=0)
        r = ransac_pose(cam, world, cfg, torch.Generator().manual_seed(0), None, extra_cam, extra_world)
        errs[refine] = np.linalg.norm((invert_pose(T) @ r.world_from_cam)[:3, 3])
    assert errs[0.0] > 0.01 and errs[0.03] < 0.003


def test_tight_map_refinement_leans_on_the_maps_precise_points_and_lambda_stays_at_tau():
    cam, world, T = _scene(13, n=1000, outlier_frac=0.2, noise=0.003)
    world[200:400] += torch.tensor([0.0, 0.05, 0.03])  # coarse predictions: biased inside τ = 10 cm
    errs, ratios = {}, {}
    for refine in (0.0, 0.02):
        cfg = RansacConfig(map_refine_threshold_m=refine, refine_iterations=5)
        r = ransac_pose(cam, world, cfg, torch.Generator().manual_seed(0))
        errs[refine] = np.linalg.norm((invert_pose(T) @ r.world_from_cam)[:3, 3])
        ratios[refine] = r.inlier_ratio
    assert errs[0.0] > 0.01 and errs[0.02] < 0.002, errs
    assert abs(ratios[0.02] - 0.8) < 0.02  # λ counts every inlier at τ, the coarse ones too
    cam_x, world_x, _ = _scene(13, n=100, outlier_frac=0.0, noise=0.003)
    with_matches = RansacConfig(map_refine_threshold_m=0.02, refine_threshold_m=0.0)
    r = ransac_pose(cam, world, with_matches, torch.Generator().manual_seed(0), None, cam_x, world_x)
    assert np.linalg.norm((invert_pose(T) @ r.world_from_cam)[:3, 3]) > 0.01  # with matches: refine_threshold_m (τ)


def test_negative_refine_iterations_is_a_config_error():
    import pytest

    from aceslam.errors import ConfigError

    with pytest.raises(ConfigError):
        RansacConfig(refine_iterations=-1)


def test_ray_weights_follow_the_depth_noise_of_the_frame():
    """The fitted noise model: ~1 everywhere for exact depth; with depth noise growing as d²
    (matches carry it), far points weigh less along their rays than near ones."""
    from aceslam.reloc.ransac import _ray_weights

    g = torch.Generator().manual_seed(0)
    n = 600
    d = 1.0 + 4.0 * torch.rand(n, generator=g)
    dirs = torch.nn.functional.normalize(torch.cat([torch.rand(n, 2, generator=g) - 0.5, torch.ones(n, 1)], 1), dim=1)
    cam = dirs * d[:, None]
    lateral = 0.01 * torch.randn(n, 3, generator=g)
    pose = torch.eye(4)
    mask = torch.ones(n, dtype=torch.bool)
    exact = _ray_weights(pose, cam, cam + lateral, mask, n_map=300)
    assert float(exact.min()) > 0.6  # isotropic noise: (nearly) plain Kabsch
    noisy = cam + lateral + dirs * (0.004 * d**2 * torch.randn(n, generator=g))[:, None]
    w = _ray_weights(pose, cam, noisy, mask, n_map=300)
    near, far = w[d < 1.5].mean(), w[d > 4.0].mean()
    assert far < 0.2 < 0.5 < near, (float(near), float(far))


def test_ransac_with_ray_refinement_still_recovers_the_pose():
    cam, world, T = _scene(5, noise=0.02)
    for iters in (0, 3):
        r = ransac_pose(cam, world, RansacConfig(ray_iterations=iters), torch.Generator().manual_seed(5))
        d = invert_pose(T) @ r.world_from_cam
        assert r.success and np.linalg.norm(d[:3, 3]) < 0.02 and rotation_angle_deg(d[:3, :3]) < 1.0


def test_inflated_depth_noise_resists_a_fixed_depth_error_pattern():
    """A far wall (3–5 m) whose depth carries, besides d²-growing scatter, an error that grows
    across the image (here +4 cm from the left edge to the right: the wall looks turned, as
    Bonn's structured-light depth does). Plain Kabsch and the fitted weights read it as a
    rotation; counting the depth term 30x (the default) keeps the rotation to the pixels'."""
    g = torch.Generator().manual_seed(3)
    n = 800
    d = 3.0 + 2.0 * torch.rand(n, generator=g)
    xy = (torch.rand(n, 2, generator=g) - 0.5) * torch.tensor([1.2, 0.9])  # ~60° × 48° field of view
    dirs = torch.nn.functional.normalize(torch.cat([xy, torch.ones(n, 1)], 1), dim=1)
    world_cam = dirs * d[:, None]  # exact points, camera frame
    T = make_pose(quat_xyzw_to_matrix(np.array([0.02, -0.1, 0.01, 1.0])), [0.3, -0.1, 0.2])
    Tt = torch.tensor(T, dtype=torch.float32)
    world = world_cam @ Tt[:3, :3].T + Tt[:3, 3] + 0.01 * torch.randn(n, 3, generator=g)
    bias = 0.04 * (xy[:, 0] / 1.2)  # fixed pattern: -2 cm at the left edge, +2 cm at the right
    scatter = 0.002 * d**2 * torch.randn(n, generator=g)
    cam = world_cam + dirs * (bias + scatter)[:, None]
    errs = {}
    for c in (1.0, 30.0):
        r = ransac_pose(cam, world, RansacConfig(ray_noise_inflation=c), torch.Generator().manual_seed(3), prior_world_from_cam=T)
        assert r.success
        errs[c] = rotation_angle_deg((invert_pose(T) @ r.world_from_cam)[:3, :3])
    assert RansacConfig().ray_noise_inflation == 30.0
    assert errs[30.0] < 0.5 * errs[1.0], errs

    import pytest

    from aceslam.errors import ConfigError

    with pytest.raises(ConfigError):
        RansacConfig(ray_noise_inflation=0.0)


def test_queries_gate_lambda_above_tracking_so_a_weakly_explained_view_is_not_found():
    """docs/design.md#query_min_inlier_ratio: 15% right correspondences is a pose for SLAM's
    RANSAC (gate 0.10) and "not found" for a query against a finished map (gate 0.20)."""
    import dataclasses

    from aceslam.artifact.maps import SceneMap
    from aceslam.artifact.model import build_artifact
    from aceslam.config import QUERY_MIN_INLIER_RATIO, HeadConfig
    from aceslam.reloc.heads import build_head

    cam, world, T = _scene(21, n=1000, outlier_frac=0.85)
    tracking = ransac_pose(cam, world, RansacConfig(hypotheses=2048), torch.Generator().manual_seed(0))
    d = invert_pose(T) @ tracking.world_from_cam
    assert tracking.success and 0.12 < tracking.inlier_ratio < 0.18 and np.linalg.norm(d[:3, 3]) < 0.02
    art = build_artifact(build_head(8, HeadConfig()), "xfeat-dense", "0" * 64, 8, {"feature_scale": 0.5})
    query_cfg = SceneMap(art, torch.device("cpu")).ransac
    assert query_cfg.min_inlier_ratio == QUERY_MIN_INLIER_RATIO > RansacConfig().min_inlier_ratio
    query = ransac_pose(cam, world, dataclasses.replace(query_cfg, hypotheses=2048), torch.Generator().manual_seed(0))
    assert not query.success and abs(query.inlier_ratio - tracking.inlier_ratio) < 0.03
