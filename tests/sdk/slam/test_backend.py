"""The keyframe pose graph: edges from real keypoint matches pull drifted poses back to the truth."""

from dataclasses import replace

import numpy as np
import pytest
import torch
from drifted import drift

from aceslam.config import BackendConfig, RansacConfig
from aceslam.errors import ConfigError
from aceslam.eval.ate import ate_rmse
from aceslam.io.depth_correction import DepthCorrection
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


def _sensor_depth(feats, radial_bias: float, sigma_inv_depth_per_m: float, seed: int = 0):
    """The features with their tracking keypoints' depths perturbed as a sensor's are: a bias that
    grows towards the image corners (depth × (1 + ``radial_bias`` · r²), r the normalized image
    radius; the same in every frame, so it does not average out) and inverse-depth noise of
    ``sigma_inv_depth_per_m`` (σ); each point moved along its ray."""
    rng = np.random.default_rng(seed)
    out = []
    for f in feats:
        p = f.track_points_K3.double().numpy()
        r2 = (p[:, 0] ** 2 + p[:, 1] ** 2) / p[:, 2] ** 2
        inv = 1 / (p[:, 2] * (1 + radial_bias * r2)) + rng.normal(0, sigma_inv_depth_per_m, len(p))
        scale = (1 / np.clip(inv, 0.05, None)) / p[:, 2]
        out.append(replace(f, track_points_K3=torch.from_numpy(p * scale[:, None]).float()))
    return out


def _edge_errors_m(backend, keyframes, truth) -> np.ndarray:
    errors = []
    for i, j, _ in backend.candidates(keyframes):
        e = backend.edge(keyframes, i, j)
        if e is not None:
            d = np.linalg.inv(np.linalg.inv(truth[i]) @ truth[j]) @ e.i_from_j
            errors.append(np.linalg.norm(d[:3, 3]))
    return np.array(errors)


def test_edges_refined_on_pixels_are_closer_to_the_truth_with_sensor_depth(keyframes_and_truth):
    feats, truth = keyframes_and_truth
    noisy = _sensor_depth(feats, 0.03, 0.001)  # up to 5 cm at 3 m in the corners; noise 9 mm at 3 m
    keyframes = _keyframes(noisy, truth)
    refined = _edge_errors_m(PoseGraphBackend(BackendConfig(), RansacConfig(), 0.8, seed=0), keyframes, truth)
    fitted = _edge_errors_m(
        PoseGraphBackend(BackendConfig(edge_refine_iterations=0), RansacConfig(), 0.8, seed=0), keyframes, truth
    )
    assert len(refined) == len(fitted) > 20
    assert np.median(refined) < 0.8 * np.median(fitted), (np.median(refined), np.median(fitted))


def test_edges_taken_as_3d_fits_are_refined_when_the_final_graph_asks(keyframes_and_truth):
    """Real time's live graph takes the 3D–3D fits; the graph after the last frame gets them
    refined on pixels from the kept matches, as if it had fitted them itself."""
    feats, truth = keyframes_and_truth
    keyframes = _keyframes(_sensor_depth(feats, 0.03, 0.001), truth)
    pairs = [(i, j) for i, j, _ in PoseGraphBackend(BackendConfig(), RansacConfig(), 0.8, 0).candidates(keyframes)][:12]
    live = PoseGraphBackend(BackendConfig(), RansacConfig(), 0.8, seed=0)
    fits = [live.cached_edge(keyframes, i, j, refine=False) for i, j in pairs]
    later = [live.cached_edge(keyframes, i, j) for i, j in pairs]
    fresh = PoseGraphBackend(BackendConfig(), RansacConfig(), 0.8, seed=0)
    refined = [fresh.edge(keyframes, i, j) for i, j in pairs]
    assert sum(e is not None for e in fits) >= 8
    assert all((a is None) == (b is None) for a, b in zip(later, refined))
    assert all(np.allclose(a.i_from_j, b.i_from_j) for a, b in zip(later, refined) if a is not None)
    moved = [not np.allclose(f.i_from_j, a.i_from_j) for f, a in zip(fits, later) if f is not None and a is not None]
    assert sum(moved) >= 0.8 * len(moved), moved


def test_rendered_depth_keeps_the_3d_fit(keyframes_and_truth):
    """Exact depth (the synthetic room's) agrees between views as no sensor's does: the edges stay
    the 3D–3D fits, identical to the backend without refinement."""
    feats, truth = keyframes_and_truth
    keyframes = _keyframes(feats, truth)
    pairs = [(i, j) for i, j, _ in PoseGraphBackend(BackendConfig(), RansacConfig(), 0.8, 0).candidates(keyframes)][:12]
    a = PoseGraphBackend(BackendConfig(), RansacConfig(), 0.8, seed=0)
    b = PoseGraphBackend(BackendConfig(edge_refine_iterations=0), RansacConfig(), 0.8, seed=0)
    edges = [(a.edge(keyframes, i, j), b.edge(keyframes, i, j)) for i, j in pairs]
    assert sum(x is not None for x, _ in edges) >= 8
    assert all((x is None) == (y is None) and (x is None or np.array_equal(x.i_from_j, y.i_from_j)) for x, y in edges)


@pytest.mark.parametrize("field", ["edge_refine_iterations", "edge_depth_baseline_m", "edge_exact_depth_per_m"])
def test_negative_edge_refinement_settings_are_config_errors_naming_the_field(field):
    with pytest.raises(ConfigError, match=field):
        BackendConfig(**{field: -1})


@pytest.mark.parametrize("rounds", [BackendConfig().depth_calibration_rounds, 3])
def test_a_fixed_depth_pattern_is_found_and_corrected(keyframes_and_truth, rounds):
    """Depth with a fixed pattern over the image (as Bonn's structured-light sensor has), plus
    noise: the pose graph fits the pattern from its own matches, with no ground truth, and its
    keyframes land closer to the truth than without the fit (the default's rounds, and more)."""
    assert rounds >= 1  # the default fits the pattern
    feats, truth = keyframes_and_truth
    pattern = DepthCorrection((0.02, -0.02, 0.1, 0.08, -0.05))  # log depth scale: ~6% in the corners
    sensed = [pattern.applied_to(f) for f in _sensor_depth(feats, 0.0, 0.001)]
    start = [truth[0]] + [t @ drift(i) for i, t in enumerate(truth) if i > 0]
    ates, fits = {}, {}
    for on in (True, False):
        keyframes = _keyframes(sensed, start)
        result = PoseGraphBackend(
            BackendConfig(depth_calibration_rounds=rounds if on else 0), RansacConfig(), 0.8, seed=0
        ).optimize(keyframes)
        assert result is not None
        ates[on], fits[on] = _ate(feats, truth, keyframes), result.depth
    assert fits[False] is None and fits[True] is not None
    # (this short sweep of 16 keyframes leaves much of the pattern unobservable, and what it
    # cannot see does not move the poses: tests/sdk/slam/test_depth_calibration.py checks the
    # coefficients on matches from varied poses)
    assert fits[True].sigma_after_per_m < 0.8 * fits[True].sigma_before_per_m
    assert ates[True] < 0.5 * ates[False], ates


def test_too_few_matches_leave_the_depth_as_measured(keyframes_and_truth):
    feats, truth = keyframes_and_truth
    keyframes = _keyframes(feats, truth)
    result = PoseGraphBackend(
        BackendConfig(depth_calibration_rounds=3, depth_calibration_min_points=10**9), RansacConfig(), 0.8, seed=0
    ).optimize(keyframes)
    assert result is not None and result.depth is None
    assert all(k.features is f for k, f in zip(keyframes, feats))


@pytest.mark.parametrize(
    ("field", "value"),
    [("depth_calibration_rounds", -1), ("depth_calibration_min_points", 10), ("depth_calibration_threshold_m", 0.0)],
)
def test_invalid_depth_calibration_settings_are_config_errors_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        BackendConfig(**{field: value})
