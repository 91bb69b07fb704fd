"""The keyframe pose graph: edges from real keypoint matches pull drifted poses back to the truth."""

import numpy as np
from drifted import drift

from aceslam.config import BackendConfig, RansacConfig
from aceslam.eval.ate import ate_rmse
from aceslam.io.trajectory import Trajectory
from aceslam.slam.backend import PoseGraphBackend
from aceslam.slam.frames import Keyframe


def _keyframes(feats, poses):
    return [Keyframe(f, p.copy(), 0.5) for f, p in zip(feats, poses)]


def _ate(feats, truth, keyframes) -> float:
    stamps = np.array([f.timestamp for f in feats])
    return ate_rmse(
        Trajectory(stamps, np.stack(truth)), Trajectory(stamps, np.stack([k.world_from_cam for k in keyframes]))
    ).rmse_m


def test_pose_graph_removes_drift(keyframes_and_truth):
    feats, truth = keyframes_and_truth
    # the first keyframe defines the world; the others drift more and more, as tracking does
    keyframes = _keyframes(feats, [truth[0]] + [t @ drift(i) for i, t in enumerate(truth) if i > 0])
    before = _ate(feats, truth, keyframes)
    result = PoseGraphBackend(BackendConfig(), RansacConfig(), min_similarity=0.8, seed=0).optimize(keyframes)
    after = _ate(feats, truth, keyframes)
    assert result is not None and result.loop_edges > 0 and result.error_after < result.error_before
    assert before > 0.03 and after < 0.1 * before, (before, after)
    assert np.allclose(keyframes[0].world_from_cam, truth[0])  # the anchor stays


def test_without_loop_edges_the_poses_stay(keyframes_and_truth):
    feats, truth = keyframes_and_truth
    keyframes = _keyframes(feats[:4], truth[:4])
    before = [k.world_from_cam.copy() for k in keyframes]
    assert (
        PoseGraphBackend(BackendConfig(loop_candidates=0), RansacConfig(), min_similarity=0.8, seed=0).optimize(keyframes) is None
    )
    assert all(np.array_equal(a, k.world_from_cam) for a, k in zip(before, keyframes))
