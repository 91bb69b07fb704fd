import numpy as np
import torch

from aceslam.geometry import invert_pose, kabsch_batched, make_pose, matrix_to_quat_xyzw, quat_xyzw_to_matrix, umeyama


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
