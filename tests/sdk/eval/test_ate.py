"""ATE (evo-compatible), relocalization errors and recall."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from aceslam.errors import InputError
from aceslam.eval.ate import associate_like_evo, ate_rmse, pose_aligned_errors, recall, relocalization_errors
from aceslam.geometry import make_pose, quat_xyzw_to_matrix
from aceslam.io.trajectory import Trajectory, read_tum_trajectory, write_tum_trajectory

DATA = Path(__file__).resolve().parents[3].parent / "shared" / "data"


def _random_rotation(rng: np.random.Generator, scale: float = np.pi) -> np.ndarray:
    q = np.append(rng.normal(size=3) * scale / 2, 1.0)
    return quat_xyzw_to_matrix(q)


def _random_trajectory(rng: np.random.Generator, n: int, hz: float = 30.0, jitter_s: float = 0.0) -> Trajectory:
    t = 100.0 + np.arange(n) / hz + rng.uniform(-jitter_s, jitter_s, n)
    steps = np.cumsum(rng.normal(scale=0.03, size=(n, 3)), axis=0)
    poses = np.stack([make_pose(_random_rotation(rng, 0.5), p) for p in steps])
    return Trajectory(np.sort(t), poses)


def _noisy_copy(
    rng: np.random.Generator, traj: Trajectory, sigma_m: float, world_T_44: np.ndarray, stamps: np.ndarray | None = None
) -> Trajectory:
    """``traj`` resampled (nearest pose) at ``stamps``, moved by ``world_T`` with position noise."""
    if stamps is None:
        idx = np.arange(len(traj))
        stamps = traj.timestamps_F.copy()
    else:
        idx = np.argmin(np.abs(traj.timestamps_F[None] - stamps[:, None]), axis=1)
    poses = np.einsum("ij,fjk->fik", world_T_44, traj.world_from_cam_F44[idx])
    poses[:, :3, 3] += rng.normal(scale=sigma_m, size=(len(idx), 3))
    return Trajectory(np.asarray(stamps, dtype=np.float64), poses)


def _rigid(rng: np.random.Generator) -> np.ndarray:
    return make_pose(_random_rotation(rng), rng.normal(scale=2.0, size=3))


def test_identical_is_zero() -> None:
    traj = _random_trajectory(np.random.default_rng(0), 50)
    res = ate_rmse(traj, traj)
    assert res.num_pairs == 50 and res.rmse_m < 1e-9 and res.max_m < 1e-9
    np.testing.assert_allclose(res.world_from_est_44, np.eye(4), atol=1e-9)


def test_invariant_to_rigid_transform_of_estimate() -> None:
    rng = np.random.default_rng(1)
    ref = _random_trajectory(rng, 80)
    est = _noisy_copy(rng, ref, 0.02, np.eye(4))
    moved = _noisy_copy(rng, est, 0.0, _rigid(rng))
    a, b = ate_rmse(ref, est), ate_rmse(ref, moved)
    assert a.rmse_m == pytest.approx(b.rmse_m, abs=1e-9)
    np.testing.assert_allclose(b.aligned_estimate.positions_F3, a.aligned_estimate.positions_F3, atol=1e-8)
    assert len(b.aligned_estimate) == len(est)


def test_known_value_for_offset_pattern() -> None:
    """Alternating ±d offsets along a fixed axis, zero mean: alignment cannot remove them."""
    rng = np.random.default_rng(2)
    ref = _random_trajectory(rng, 40)
    poses = ref.world_from_cam_F44.copy()
    d = 0.05
    signs = np.where(np.arange(40) % 2 == 0, 1.0, -1.0)
    # a rigid motion cannot undo an alternating pattern on a random walk: error ≈ d
    poses[:, :3, 3] += d * signs[:, None] * np.array([0.0, 0.0, 1.0])
    res = ate_rmse(ref, Trajectory(ref.timestamps_F, poses))
    assert res.rmse_m == pytest.approx(d, rel=0.1)
    assert res.mean_m <= res.rmse_m <= res.max_m


def test_constant_offset_is_removed_by_alignment() -> None:
    ref = _random_trajectory(np.random.default_rng(3), 30)
    est = _noisy_copy(np.random.default_rng(0), ref, 0.0, make_pose(np.eye(3), [0.3, -0.2, 1.0]))
    res = ate_rmse(ref, est)
    assert res.rmse_m < 1e-9
    np.testing.assert_allclose(res.world_from_est_44[:3, 3], [-0.3, 0.2, -1.0], atol=1e-9)


def test_too_few_pairs() -> None:
    ref = _random_trajectory(np.random.default_rng(4), 10)
    est = Trajectory(ref.timestamps_F + 1.0, ref.world_from_cam_F44)
    with pytest.raises(InputError, match="at least 3"):
        ate_rmse(ref, est)


def _traj(stamps: list[float]) -> Trajectory:
    return Trajectory(np.asarray(stamps, dtype=np.float64), np.tile(np.eye(4), (len(stamps), 1, 1)))


def test_association_follows_evo_rules() -> None:
    ref = _traj([0.0, 1.0, 2.0, 3.0])
    # equal counts: the estimate is walked; ties go to the earlier stamp, two estimate poses may
    # share one reference pose (not one-to-one), a stamp past the end still matches within max_dt
    ref_idx, est_idx = associate_like_evo(ref, _traj([0.5, 0.75, 1.25, 3.5]), 0.5)
    assert ref_idx.tolist() == [0, 1, 1, 3] and est_idx.tolist() == [0, 1, 2, 3]
    # longer estimate: the reference is walked instead
    ref_idx, est_idx = associate_like_evo(ref, _traj([0.1, 0.2, 0.9, 2.6, 2.7, 3.9]), 0.5)
    assert ref_idx.tolist() == [0, 1, 3] and est_idx.tolist() == [0, 2, 4]


def test_association_equals_evo_matching_time_indices() -> None:
    sync = pytest.importorskip("evo.core.sync")
    rng = np.random.default_rng(9)
    for _ in range(20):
        a = np.sort(rng.uniform(0, 3, rng.integers(1, 60)))
        b = np.sort(rng.uniform(0, 3, rng.integers(1, 60)))
        if rng.random() < 0.3:
            b = rng.permutation(b)  # evo's linear fallback for unsorted stamps
        ref, est = Trajectory(a, np.tile(np.eye(4), (len(a), 1, 1))), Trajectory(b, np.tile(np.eye(4), (len(b), 1, 1)))
        ours = associate_like_evo(ref, est, 0.03)
        if len(b) > len(a):
            i_ref, i_est = sync.matching_time_indices(a, b, 0.03)
        else:
            i_est, i_ref = sync.matching_time_indices(b, a, 0.03)
        assert ours[0].tolist() == list(i_ref) and ours[1].tolist() == list(i_est)


def _evo_ape_rmse(ref: Trajectory, est: Trajectory, max_dt: float) -> tuple[float, int]:
    sync = pytest.importorskip("evo.core.sync")
    from evo.core.metrics import PoseRelation
    from evo.core.trajectory import PoseTrajectory3D
    from evo.main_ape import ape

    def to_evo(t: Trajectory) -> PoseTrajectory3D:
        return PoseTrajectory3D(poses_se3=list(t.world_from_cam_F44), timestamps=t.timestamps_F.copy())

    r, e = sync.associate_trajectories(to_evo(ref), to_evo(est), max_diff=max_dt)
    res = ape(r, e, pose_relation=PoseRelation.translation_part, align=True)
    return float(res.stats["rmse"]), r.num_poses


@pytest.mark.parametrize("n_ref,n_est,hz_est", [(120, 90, 30.0), (90, 300, 100.0), (100, 100, 30.0)])
def test_equals_evo_random(n_ref: int, n_est: int, hz_est: float) -> None:
    rng = np.random.default_rng(n_ref + n_est)
    ref = _random_trajectory(rng, n_ref, jitter_s=0.01)
    stamps = np.sort(100.0 + np.arange(n_est) / hz_est + rng.uniform(-0.012, 0.012, n_est))
    est = _noisy_copy(rng, ref, 0.03, _rigid(rng), stamps)
    evo_rmse, evo_pairs = _evo_ape_rmse(ref, est, 0.02)
    ours = ate_rmse(ref, est, 0.02)
    assert ours.num_pairs == evo_pairs
    assert abs(ours.rmse_m - evo_rmse) < 1e-3
    assert abs(ours.rmse_m - evo_rmse) < 1e-9  # in fact identical


@pytest.mark.data
def test_equals_evo_on_fr1_rpy_groundtruth() -> None:
    folder = DATA / "tum_fr1_rpy"
    if not folder.is_dir():
        pytest.skip(f"{folder} absent")
    rng = np.random.default_rng(7)
    gt = read_tum_trajectory(folder / "groundtruth.txt")
    rgb_t = np.array(
        [float(ln.split()[0]) for ln in (folder / "rgb.txt").read_text().splitlines() if ln and not ln.startswith("#")]
    )
    est = _noisy_copy(rng, gt, 0.02, _rigid(rng), rgb_t[::3] + 0.004)
    evo_rmse, evo_pairs = _evo_ape_rmse(gt, est, 0.02)
    ours = ate_rmse(gt, est)
    assert ours.num_pairs == evo_pairs > 100
    assert abs(ours.rmse_m - evo_rmse) < 1e-3


def test_equals_evo_ape_cli(tmp_path: Path) -> None:
    pytest.importorskip("evo")
    sibling = Path(sys.executable).with_name("evo_ape")  # the evo of this interpreter first
    exe = str(sibling) if sibling.exists() else shutil.which("evo_ape")
    if exe is None:
        pytest.skip("evo_ape not installed")
    rng = np.random.default_rng(11)
    ref = _random_trajectory(rng, 60, jitter_s=0.005)
    est = _noisy_copy(rng, ref, 0.02, _rigid(rng), ref.timestamps_F[::2] + 0.015)
    write_tum_trajectory(tmp_path / "ref.txt", ref)
    write_tum_trajectory(tmp_path / "est.txt", est)
    env = dict(os.environ, HOME=str(tmp_path))  # evo writes ~/.evo settings on first use
    out = subprocess.run(
        [
            exe,
            "tum",
            str(tmp_path / "ref.txt"),
            str(tmp_path / "est.txt"),
            "-a",
            "--t_max_diff",
            "0.02",
            "--save_results",
            str(tmp_path / "res.zip"),
            "--no_warnings",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    from evo.tools import file_interface

    evo_rmse = file_interface.load_res_file(str(tmp_path / "res.zip")).stats["rmse"]
    ours = ate_rmse(read_tum_trajectory(tmp_path / "ref.txt"), read_tum_trajectory(tmp_path / "est.txt"))
    assert abs(ours.rmse_m - evo_rmse) < 1e-3


def test_relocalization_errors_and_recall() -> None:
    rng = np.random.default_rng(5)
    ref = _random_trajectory(rng, 20)
    poses = ref.world_from_cam_F44.copy()
    poses[0, :3, 3] += [0.03, 0.0, 0.04]  # 5 cm exactly
    poses[1, :3, 3] += [0.1, 0.0, 0.0]
    R10 = quat_xyzw_to_matrix(np.array([np.sin(np.radians(5)), 0, 0, np.cos(np.radians(5))]))
    poses[2, :3, :3] = poses[2, :3, :3] @ R10  # 10 degrees
    trans, rot = relocalization_errors(ref, Trajectory(ref.timestamps_F, poses), 0.02)
    assert len(trans) == 20
    assert trans[0] == pytest.approx(0.05) and trans[1] == pytest.approx(0.1)
    assert rot[2] == pytest.approx(10.0, abs=1e-6) and rot[0] < 1e-5
    assert recall(trans, rot, 0.05 + 1e-9, 5.0) == pytest.approx(18 / 20)
    assert recall(np.append(trans, np.inf), np.append(rot, 0.0), 0.06, 5.0) == pytest.approx(18 / 21)
    assert recall(np.zeros(0), np.zeros(0)) == 0.0
    with pytest.raises(InputError):
        recall(np.zeros(2), np.zeros(3))


def test_pose_aligned_errors_recover_a_map_frame_with_outliers() -> None:
    """Poses in another rigid frame, 1 cm / 0.3° noise, 20% wild: the fit ignores the wild ones."""
    rng = np.random.default_rng(4)
    ref = _random_trajectory(rng, 60)
    map_from_ref = make_pose(_random_rotation(rng), rng.normal(size=3))
    est_poses = np.einsum("ij,fjk->fik", map_from_ref, ref.world_from_cam_F44)
    for k in range(60):
        est_poses[k] = est_poses[k] @ make_pose(_random_rotation(rng, np.radians(0.3)), rng.normal(scale=0.006, size=3))
    wild = rng.choice(60, 12, replace=False)
    for k in wild:
        est_poses[k] = make_pose(_random_rotation(rng), rng.normal(size=3))
    te, re, ref_from_map = pose_aligned_errors(ref, Trajectory(ref.timestamps_F.copy(), est_poses))
    good = np.setdiff1d(np.arange(60), wild)
    assert np.allclose(ref_from_map, np.linalg.inv(map_from_ref), atol=0.02)
    assert np.median(te[good]) < 0.015 and np.median(re[good]) < 0.5
    assert recall(te, re) == pytest.approx(48 / 60, abs=0.02)


def test_position_only_alignment_misses_rotation_on_a_rotating_trajectory() -> None:
    """A camera that mostly rotates in place: positions constrain the frame poorly, poses do not."""
    rng = np.random.default_rng(5)
    n = 40
    t = np.arange(n) / 30.0
    poses = np.stack(
        [
            make_pose(quat_xyzw_to_matrix(np.array([0.0, np.sin(a) / 2, 0.0, 1.0])), [0.01 * np.cos(a), 0, 0.01 * np.sin(a)])
            for a in np.linspace(0, 1.5, n)
        ]
    )
    ref = Trajectory(t, poses)
    offset = make_pose(quat_xyzw_to_matrix(np.array([0.0, 0.0, 0.05, 1.0])), [0.3, 0.0, 0.0])  # ~5.7°
    noisy = np.einsum("ij,fjk->fik", offset, poses)
    noisy[:, :3, 3] += rng.normal(scale=0.003, size=(n, 3))
    te, re, _ = pose_aligned_errors(ref, Trajectory(t, noisy))
    assert np.median(re) < 0.5 and recall(te, re) > 0.9
