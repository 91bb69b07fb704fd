"""Camera-rate poses: flow from the newest SLAM-tracked frame, checked against ground truth."""

from __future__ import annotations

import numpy as np
import pytest
from slowed import Slowed

from aceslam.config import FlowConfig, SlamConfig
from aceslam.eval.ate import ate_rmse
from aceslam.eval.report import camera_rate_summary
from aceslam.geometry import rotation_angle_deg
from aceslam.io.synthetic import SyntheticSequence, preset
from aceslam.slam.flow import FlowTracker, corners_with_depth, to_gray
from aceslam.slam.runner import run_slam


@pytest.fixture(scope="module")
def scene():
    return SyntheticSequence(preset("demo", num_frames=6, width=320, height=240, fx=262.5, fy=262.5))


@pytest.mark.parametrize(("model", "max_cm", "max_deg"), [("rotation", 1.0, 1.0), ("pnp", 0.5, 0.3)])
def test_flow_poses_the_next_frames(scene, model, max_cm, max_deg):
    gt = scene.ground_truth.world_from_cam_F44
    tracker = FlowTracker(FlowConfig(model=model), scene.intrinsics)
    # two references in a row (frames 0 and 1) give the velocity the rotation model moves the centre by
    for i in (0, 1):
        f = scene.frame(i)
        gray = to_gray(f.rgb_HW3)
        assert tracker.set_reference(gray, corners_with_depth(gray, f.depth_HW, scene.intrinsics), gt[i], f.timestamp) >= 100
    for i in (2, 3):  # 1/30 and 1/15 s past the reference
        f = scene.frame(i)
        r = tracker.track(to_gray(f.rgb_HW3), f.timestamp)
        assert r.success and r.inliers >= 30
        err_cm = 100 * np.linalg.norm(r.world_from_cam[:3, 3] - gt[i][:3, 3])
        err_deg = rotation_angle_deg(np.linalg.inv(gt[i][:3, :3]) @ r.world_from_cam[:3, :3])
        assert err_cm < max_cm and err_deg < max_deg, (i, err_cm, err_deg)


def test_flow_without_reference_or_texture_is_no_pose(scene):
    tracker = FlowTracker(FlowConfig(), scene.intrinsics)
    f = scene.frame(0)
    assert not tracker.track(to_gray(f.rgb_HW3), f.timestamp).success  # no reference yet
    gray = to_gray(f.rgb_HW3)
    tracker.set_reference(gray, corners_with_depth(gray, f.depth_HW, scene.intrinsics), np.eye(4), f.timestamp)
    blank = np.full_like(gray, 128)
    r = tracker.track(blank, f.timestamp + 0.1)
    assert not r.success and r.world_from_cam is None


def test_realtime_run_poses_frames_between_slam_frames():
    seq = Slowed(SyntheticSequence(preset("tiny")), 8.0)  # 30 frames over 8 s of wall clock
    cfg = SlamConfig(mode="realtime", realtime_max_fps=3.0 / 8).with_overrides(
        mapping={"bootstrap_steps": 1}, finalize={"steps": 0}
    )
    run = run_slam(seq, cfg)
    # every frame was posed on arrival, found without a pose, or passed while the camera was busy
    assert len(run.camera_poses) + run.camera_late == len(seq)
    stamps = [p.timestamp for p in run.camera_poses]
    assert stamps == sorted(stamps) and all(p.latency_ms >= 0 for p in run.camera_poses)
    flow = [p for p in run.camera_poses if p.source == "flow"]
    slam_stamps = {r.timestamp for r in run.online}
    assert flow and any(p.timestamp not in slam_stamps for p in flow)  # frames SLAM never took got poses
    posed = run.posed_trajectory
    assert len(posed) > len(run.online)
    slam_ate = ate_rmse(seq.ground_truth, run.online_trajectory).rmse_m
    assert ate_rmse(seq.ground_truth, posed).rmse_m < slam_ate + 0.02  # flow adds at most 2 cm to SLAM's own error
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
