"""Camera-rate poses: flow from the newest SLAM-tracked frame, checked against ground truth."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from slowed import Slowed

from aceslam.config import FlowConfig, SlamConfig
from aceslam.errors import ConfigError
from aceslam.eval.ate import ate_rmse
from aceslam.eval.report import camera_rate_summary
from aceslam.geometry import rotation_angle_deg
from aceslam.io.synthetic import SyntheticSequence, preset
from aceslam.slam.flow import FlowTracker, corners_with_depth, to_gray
from aceslam.slam.runner import run_slam


@pytest.fixture(scope="module")
def scene():
    return SyntheticSequence(preset("demo", num_frames=6, width=320, height=240, fx=262.5, fy=262.5))


def _reference(tracker, scene, i):
    f = scene.frame(i)
    gray = to_gray(f.rgb_HW3)
    points = corners_with_depth(gray, f.depth_HW, scene.intrinsics)
    return tracker.set_reference(gray, points, scene.ground_truth.world_from_cam_F44[i], f.timestamp)


def _error(pose, gt):
    return 100 * np.linalg.norm(pose[:3, 3] - gt[:3, 3]), rotation_angle_deg(np.linalg.inv(gt[:3, :3]) @ pose[:3, :3])


def test_flow_poses_every_frame_with_late_slam_poses(scene):
    """SLAM poses arrive two frames late, as in real time: frames 1-5 are posed from flow, the
    rotation and the centre measured (the bounds are the constant-velocity prediction's, which the
    measured centre must keep: test_flow_centre_measured_by_pnp holds it to 0.5 cm)."""
    gt = scene.ground_truth.world_from_cam_F44
    tracker = FlowTracker(FlowConfig(), scene.intrinsics)
    assert _reference(tracker, scene, 0) >= 100
    for i in range(1, 6):
        f = scene.frame(i)
        if i == 3:  # frame 1's SLAM pose arrives now: its keypoints join, the velocity is known
            assert _reference(tracker, scene, 1) > 0
        r = tracker.track(to_gray(f.rgb_HW3), f.timestamp)
        assert r.success and r.inliers >= 30, i
        err_cm, err_deg = _error(r.world_from_cam, gt[i])
        # before the velocity is known the centre stays at frame 0's (the orbit moves ~1.3 cm a frame,
        # and the centre's error tilts the points' directions in this 1-2 m room)
        max_cm, max_deg = (1.5 * i, 1.0) if i < 3 else (1.0, 0.5)
        assert err_cm < max_cm and err_deg < max_deg, (i, err_cm, err_deg)


@pytest.mark.parametrize("measure", [True, False])
def test_flow_centre_measured_by_pnp(scene, measure):
    """One SLAM pose (frame 0) and none after: the prediction can only hold frame 0's centre while
    the camera orbits on (~1.3 cm a frame); PnP on the followed points measures where it went."""
    gt = scene.ground_truth.world_from_cam_F44
    tracker = FlowTracker(FlowConfig(measure_centre=measure), scene.intrinsics)
    _reference(tracker, scene, 0)
    errors_cm = []
    for i in range(1, 6):
        f = scene.frame(i)
        r = tracker.track(to_gray(f.rgb_HW3), f.timestamp)
        assert r.success, i
        errors_cm.append(_error(r.world_from_cam, gt[i])[0])
    if measure:
        assert max(errors_cm) < 0.5, errors_cm
    else:
        assert errors_cm[-1] > 3.0, errors_cm  # the held centre: what PnP removes


@pytest.mark.parametrize("smoothing_s", [0.0, 1.0])
def test_a_reference_jump_is_spread_over_smoothing_s(scene, smoothing_s):
    """SLAM's frame-2 pose arrives 3 cm off (its real-time poses jitter so): without smoothing the
    next flow pose jumps by 3 cm; with a 1 s time constant it moves by a frame's share of the jump
    (1/30 s of 1 s: ~0.1 cm), and the offset then decays towards the new reference."""
    gt = scene.ground_truth.world_from_cam_F44
    tracker = FlowTracker(FlowConfig(smoothing_s=smoothing_s), scene.intrinsics)
    _reference(tracker, scene, 0)
    for i in (1, 2):
        f = scene.frame(i)
        assert tracker.track(to_gray(f.rgb_HW3), f.timestamp).success
    f2 = scene.frame(2)
    off = gt[2].copy()
    off[:3, 3] += [0.03, 0.0, 0.0]
    gray2 = to_gray(f2.rgb_HW3)
    tracker.set_reference(gray2, corners_with_depth(gray2, f2.depth_HW, scene.intrinsics), off, f2.timestamp)
    f3 = scene.frame(3)
    r = tracker.track(to_gray(f3.rgb_HW3), f3.timestamp)
    err_cm = _error(r.world_from_cam, gt[3])[0]
    if smoothing_s == 0:
        assert err_cm > 2.5, err_cm
    else:
        assert err_cm < 0.5, err_cm
        before = np.linalg.norm(tracker._offset_c_3)
        assert 2.5 < 100 * before < 3.0  # the jump, carried
        tracker._decay_offset(tracker._last_time + smoothing_s)
        assert np.linalg.norm(tracker._offset_c_3) == pytest.approx(before / np.e, rel=1e-6)


def test_flow_without_reference_or_texture_is_no_pose(scene):
    tracker = FlowTracker(FlowConfig(), scene.intrinsics)
    f = scene.frame(0)
    gray = to_gray(f.rgb_HW3)
    assert not tracker.track(gray, f.timestamp).success  # no SLAM pose yet
    _reference(tracker, scene, 0)
    r = tracker.track(np.full_like(gray, 128), f.timestamp + 0.1)  # nothing to follow
    assert not r.success and r.world_from_cam is None


def test_realtime_run_poses_frames_between_slam_frames():
    seq = Slowed(SyntheticSequence(preset("tiny")), 8.0)  # 30 frames over 8 s of wall clock
    cfg = SlamConfig(mode="realtime", realtime_max_fps=3.0 / 8).with_overrides(
        mapping={"bootstrap_steps": 1}, finalize={"steps": 0}
    )
    seen = []  # on_camera_pose: on the camera thread, as each frame is posed
    run = run_slam(seq, cfg, on_camera_pose=lambda p: seen.append((p, threading.current_thread().name)))
    # every frame was posed on arrival, found without a pose, or passed while the camera was busy
    assert len(run.camera_poses) + run.camera_late == len(seq)
    assert [p for p, _ in seen] == run.camera_poses and {t for _, t in seen} == {"aceslam-camera"}
    stamps = [p.timestamp for p in run.camera_poses]
    assert stamps == sorted(stamps) and all(p.latency_ms >= 0 for p in run.camera_poses)
    flow = [p for p in run.camera_poses if p.source == "flow"]
    slam_stamps = {r.timestamp for r in run.online}
    assert flow and any(p.timestamp not in slam_stamps for p in flow)  # frames SLAM never took got poses
    posed = run.posed_trajectory
    assert len(posed) > len(run.online)
    # each frame keeps the pose it got on arrival (the one an app drew it with), SLAM's later one
    # only where it got none
    arrived = {p.timestamp: p.world_from_cam for p in run.camera_poses if p.world_from_cam is not None}
    by_time = dict(zip(posed.timestamps_F.tolist(), posed.world_from_cam_F44))
    assert all(np.array_equal(by_time[t], pose) for t, pose in arrived.items())
    assert set(by_time) == set(arrived) | {r.timestamp for r in run.online}
    slam_ate = ate_rmse(seq.ground_truth, run.online_trajectory).rmse_m
    # arrival poses come before SLAM's own and follow real time's variance (docs/experiments.md#arrival-poses):
    # bounded by twice SLAM's error, not by it (one CI run: 16.6 cm against SLAM's 12.5)
    assert ate_rmse(seq.ground_truth, posed).rmse_m < 2 * slam_ate + 0.02
    summary = camera_rate_summary(run, seq.ground_truth)
    assert summary is not None and summary["frames_posed"] == len(flow)
    assert 0 < summary["share_posed"] <= 1 and summary["latency_ms_p95"] >= summary["latency_ms_p50"]


def test_flow_off_poses_only_slam_frames():
    seq = Slowed(SyntheticSequence(preset("tiny")), 4.0)
    cfg = SlamConfig(mode="realtime", realtime_max_fps=3.0 / 4).with_overrides(
        mapping={"bootstrap_steps": 1}, finalize={"steps": 0}, flow={"enabled": False}
    )
    run = run_slam(seq, cfg)
    assert run.camera_poses and all(p.world_from_cam is None for p in run.camera_poses)
    assert len(run.posed_trajectory) == len(run.online_trajectory)


def test_centre_fitted_to_jittery_slam_centres(scene):
    """SLAM's centres jitter by ~1 cm: the constant-velocity fit over the window predicts the
    centre 0.2 s ahead far better than the velocity of the newest two; older centres leave the
    window; a jump beyond max_speed_mps holds the centre instead of flying off."""
    cfg = FlowConfig(velocity_window_s=0.35)
    rng = np.random.default_rng(3)
    v_true = np.array([0.3, -0.1, 0.05])  # m/s
    times = np.arange(0.0, 1.0, 0.1)  # SLAM's 10 poses a second
    fit_err, pair_err = [], []
    for _ in range(50):
        tracker = FlowTracker(cfg, scene.intrinsics)
        centres = [v_true * t + rng.normal(0, 0.01, 3) for t in times]
        for t, c in zip(times, centres):
            tracker._fit_motion(c, t)
        ahead = times[-1] + 0.2
        fit_err.append(np.linalg.norm(tracker._centre(ahead) - v_true * ahead))
        pair_v = (centres[-1] - centres[-2]) / 0.1
        pair_err.append(np.linalg.norm(centres[-1] + pair_v * 0.2 - v_true * ahead))
    assert len(tracker._centres) == 4  # 0.6 .. 0.9 s: the last 0.35 s
    assert np.median(fit_err) < 0.5 * np.median(pair_err), (np.median(fit_err), np.median(pair_err))
    tracker._fit_motion(np.array([2.0, 0.0, 0.0]), 1.0)  # 1.9 m in 0.1 s: a tracking jump
    assert np.allclose(tracker._velocity_3, 0) and np.allclose(tracker._centre(1.5), [2.0, 0.0, 0.0])


@pytest.mark.parametrize(
    "bad",
    [
        {"scale": 0.0},
        {"max_points": 2},
        {"worker_nice": 25},
        {"reprojection_px": -1.0},
        {"velocity_window_s": -0.1},
        {"pnp_reprojection_px": 0.0},
        {"max_centre_shift_m": -1.0},
        {"smoothing_s": -0.5},
        {"measure_centre": "false"},
    ],
)
def test_bad_flow_config_is_a_config_error(bad):
    with pytest.raises(ConfigError, match="flow"):
        FlowConfig(**bad)
