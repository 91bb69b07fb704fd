import numpy as np
import torch

from aceslam.geometry import (
    extrapolate_pose,
    invert_pose,
    kabsch_batched,
    make_pose,
    matrix_to_quat_xyzw,
    quat_xyzw_to_matrix,
    ray_weighted_refine,
    reprojection_refine,
    rotation_exp,
    rotation_log,
    umeyama,
)


def _random_pose(rng):
    q = rng.normal(size=4)
    return make_pose(quat_xyzw_to_matrix(q / np.linalg.norm(q)), rng.normal(size=3))


def test_quaternion_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        R = _random_pose(rng)[:3, :3]
        assert np.allclose(quat_xyzw_to_matrix(matrix_to_quat_xyzw(R)), R, atol=1e-12)


def test_kabsch_exact_on_noiseless_correspondences():
    rng = np.random.default_rng(1)
    poses = np.stack([_random_pose(rng) for _ in range(8)])
    src = rng.normal(size=(8, 50, 3))
    dst = np.einsum("bij,bnj->bni", poses[:, :3, :3], src) + poses[:, None, :3, 3]
    T = kabsch_batched(torch.tensor(src), torch.tensor(dst)).numpy()
    assert np.abs(T - poses).max() < 1e-9


def test_kabsch_three_points_and_reflection_guard():
    rng = np.random.default_rng(2)
    T_true = _random_pose(rng)
    src = rng.normal(size=(1, 3, 3))
    dst = src @ T_true[:3, :3].T + T_true[:3, 3]
    T = kabsch_batched(torch.tensor(src), torch.tensor(dst))[0].numpy()
    assert np.abs(T - T_true).max() < 1e-9
    assert np.linalg.det(T[:3, :3]) > 0


def test_umeyama_matches_kabsch_and_inverse():
    rng = np.random.default_rng(3)
    T_true = _random_pose(rng)
    src = rng.normal(size=(40, 3))
    T, s = umeyama(src, src @ T_true[:3, :3].T + T_true[:3, 3])
    assert s == 1.0 and np.abs(T - T_true).max() < 1e-9
    assert np.allclose(invert_pose(T_true) @ T_true, np.eye(4), atol=1e-12)


def test_rotation_log_and_exp_round_trip_including_near_pi():
    rng = np.random.default_rng(4)
    for angle in [0.0, 1e-9, 0.3, 2.0, np.pi - 1e-6]:
        axis = rng.normal(size=3)
        w = angle * axis / np.linalg.norm(axis)
        R = rotation_exp(w)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
        assert np.allclose(rotation_exp(rotation_log(R)), R, atol=1e-6)


def test_extrapolate_pose_continues_a_constant_velocity():
    rng = np.random.default_rng(5)
    prev = _random_pose(rng)
    step = make_pose(rotation_exp(np.array([0.02, -0.1, 0.05])), [0.03, -0.01, 0.02])  # in the camera frame
    last = prev @ step
    assert np.allclose(extrapolate_pose(prev, last, 1.0), last @ step, atol=1e-12)
    assert np.allclose(extrapolate_pose(prev, last, 0.0), last, atol=1e-12)
    twice = extrapolate_pose(prev, last, 2.0)  # rotation: exactly two steps; translation: 2x the step
    assert np.allclose(twice[:3, :3], (last @ step @ step)[:3, :3], atol=1e-12)
    assert np.allclose(invert_pose(last) @ twice[:, 3], [0.06, -0.02, 0.04, 1.0], atol=1e-12)


def _far_scene(rng, n=400):
    """Points 3–5 m ahead in a 50° field of view (camera frame), and a ground-truth pose."""
    d = rng.uniform(3.0, 5.0, n)
    dirs = np.stack([rng.uniform(-0.45, 0.45, n), rng.uniform(-0.35, 0.35, n), np.ones(n)], 1)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    T = make_pose(rotation_exp(rng.normal(0, 0.2, 3)), rng.normal(0, 0.5, 3))
    return dirs * d[:, None], dirs, T


def test_ray_weighted_refine_is_exact_on_noiseless_points():
    rng = np.random.default_rng(0)
    cam, _, T = _far_scene(rng)
    world = cam @ T[:3, :3].T + T[:3, 3]
    start = T @ make_pose(rotation_exp(np.array([0.03, -0.02, 0.01])), np.array([0.05, -0.04, 0.02]))
    for w in (1.0, 0.1, torch.full((len(cam),), 0.3, dtype=torch.float64)):
        out = ray_weighted_refine(torch.tensor(start), torch.tensor(cam), torch.tensor(world), w, 5)
        assert np.abs(out.numpy() - T).max() < 1e-9


def test_ray_weighted_refine_beats_kabsch_under_depth_noise():
    """Depth noise along the rays (5 cm at 3–5 m), 5 mm across: down-weighting the along-ray
    residual recovers the pose far better than plain Kabsch, in every one of 20 trials."""
    rng = np.random.default_rng(1)
    worse = []
    for _ in range(20):
        cam, dirs, T = _far_scene(rng)
        noisy = cam + dirs * rng.normal(0, 0.05, (len(cam), 1)) + rng.normal(0, 0.005, cam.shape)
        world = torch.tensor(cam @ T[:3, :3].T + T[:3, 3])
        kabsch = kabsch_batched(torch.tensor(noisy)[None], world[None])[0]
        refined = ray_weighted_refine(kabsch, torch.tensor(noisy), world, 0.01, 5)
        err_k = np.linalg.norm(kabsch.numpy()[:3, 3] - T[:3, 3])
        err_r = np.linalg.norm(refined.numpy()[:3, 3] - T[:3, 3])
        worse.append(err_r / err_k)
    assert max(worse) < 1.0 and np.median(worse) < 0.5, worse


def test_reprojection_refine_is_exact_on_noiseless_points():
    rng = np.random.default_rng(2)
    a, _, T = _far_scene(rng)
    b = a @ T[:3, :3].T + T[:3, 3]  # the same points in camera b (b_from_a = T)
    start = T @ make_pose(rotation_exp(np.array([0.02, 0.01, -0.02])), np.array([0.04, 0.03, -0.05]))
    for baseline in (0.0, 0.3):
        assert np.abs(reprojection_refine(start, a, b, baseline, 10) - T).max() < 1e-9


def test_reprojection_refine_beats_kabsch_when_both_depths_are_noisy():
    """Two RGB-D views of points 3-5 m away, each side's depth off by 4 cm (sigma) along its rays and
    its pixels by ~0.5 px: the edge refined on the reprojection error is closer to the truth than
    the 3D-3D Kabsch fit it starts from: in most of 20 trials, and by half over them all."""
    rng = np.random.default_rng(3)
    err_kabsch, err_refined = [], []
    for _ in range(20):
        a, dirs_a, T = _far_scene(rng)
        b = a @ T[:3, :3].T + T[:3, 3]
        dirs_b = b / np.linalg.norm(b, axis=1, keepdims=True)
        noisy_a = a + dirs_a * rng.normal(0, 0.04, (len(a), 1)) + rng.normal(0, 0.004, a.shape) * [1, 1, 0]
        noisy_b = b + dirs_b * rng.normal(0, 0.04, (len(b), 1)) + rng.normal(0, 0.004, b.shape) * [1, 1, 0]
        kabsch = kabsch_batched(torch.tensor(noisy_a)[None], torch.tensor(noisy_b)[None])[0].numpy()
        refined = reprojection_refine(kabsch, noisy_a, noisy_b, 0.3, 10)
        err_kabsch.append(np.linalg.norm(kabsch[:3, 3] - T[:3, 3]))
        err_refined.append(np.linalg.norm(refined[:3, 3] - T[:3, 3]))
    k, r = np.array(err_kabsch), np.array(err_refined)
    assert (r < k).sum() >= 16 and r.mean() < 0.5 * k.mean(), (k, r)
