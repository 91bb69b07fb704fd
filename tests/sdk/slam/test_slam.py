"""End-to-end SLAM on short synthetic sequences: real trajectories checked against ground truth."""

import numpy as np
import pytest

from aceslam.config import SlamConfig
from aceslam.eval.ate import ate_rmse
from aceslam.io.synthetic import SyntheticSequence, preset
from aceslam.slam.runner import run_slam

pytestmark = pytest.mark.slow


def _short_scene(**kw):
    return SyntheticSequence(preset("demo", num_frames=60, width=320, height=240, fx=262.5, fy=262.5, **kw))


def _offline(seed=0, **over):
    return SlamConfig(mode="offline", seed=seed).with_overrides(features={"scale": 1.0}, **over)


# A quarter of the default final refit (4000 steps take ~40 s of a test here; 64 cycles of 16):
# 60 frames, seed 0, keyframe ATE 0.63 cm at 1024 steps, 0.39 at 4000; moving scene seed 1 0.83 /
# 0.46 cm (measured 2026-12-18).
FINAL_STEPS = 1024


def test_offline_slam_tracks_a_synthetic_sequence():
    seq = _short_scene()
    run = run_slam(seq, _offline(finalize={"steps": FINAL_STEPS}))
    assert run.frames_processed == len(seq)
    ate = ate_rmse(seq.ground_truth, run.keyframe_trajectory)
    assert ate.num_pairs == len(run.system.keyframes) >= 5
    # 60 frames, seed 0: 0.63 cm (1.01 before finalizing; measured 2026-12-18)
    assert ate.rmse_m < 0.07, ate.rmse_m
    online = ate_rmse(seq.ground_truth, run.online_trajectory)
    assert online.num_pairs == len(seq)
    # poses as emitted, in the map frame of their time: 1.4 cm (seed 0, 2026-12-18)
    assert online.rmse_m < 0.12, online.rmse_m
    # a map that does nothing would leave every point at the centre: check it explains the frames
    assert np.mean([r.inlier_ratio for _, r in run.final]) > 0.3
    # finalizing refits the map to every keyframe: it explains them better than right after the
    # last frame, and the evaluated trajectory is no worse (measured 60 frames, seed 0: λ 0.83 → 0.99)
    assert run.extra["final_steps"] == FINAL_STEPS
    lam_before = np.mean([r.inlier_ratio for _, r in run.final_before_finalize])
    assert np.mean([r.inlier_ratio for _, r in run.final]) > lam_before + 0.05
    assert ate.rmse_m < ate_rmse(seq.ground_truth, run.keyframe_trajectory_before_finalize).rmse_m + 0.005


def test_offline_mode_is_deterministic_for_a_seed():
    seq = SyntheticSequence(preset("demo", num_frames=12, width=320, height=240, fx=262.5, fy=262.5))
    # with the live graph, as the offline presets run (its RANSAC is seeded too)
    cfg = _offline(seed=3, mapping={"bootstrap_steps": 10}, finalize={"steps": 48}, backend={"live": True})
    a = run_slam(seq, cfg).online_trajectory.world_from_cam_F44
    b = run_slam(seq, cfg).online_trajectory.world_from_cam_F44
    assert np.array_equal(a, b)


def test_the_live_graph_removes_drift_from_the_online_poses():
    """The offline presets' live pose graph (docs/design.md#backend.live): the same stream's emitted
    poses with and without it, against ground truth; the map's own poses are not its business."""
    seq = SyntheticSequence(preset("demo", num_frames=40, width=320, height=240, fx=262.5, fy=262.5))
    online = {}
    for live in (False, True):  # one cycle per frame and a token refit: the online poses are the point
        cfg = _offline(mapping={"offline_cycles_per_frame": 1}, finalize={"steps": 16}, backend={"live": live})
        run = run_slam(seq, cfg)
        online[live] = ate_rmse(seq.ground_truth, run.online_trajectory).rmse_m
        assert len(run.online_trajectory.timestamps_F) == len(seq)
    graph = run.extra["live_graph"]
    assert graph["solves"] > 0 and graph["loop_edges"] > 0, graph
    # 40 frames, seed 0: 1.55 -> 0.66 cm, 28 loop edges, 7 solves (measured 2026-12-22)
    assert online[True] < 0.8 * online[False], online


def test_moving_content_is_masked_out_of_the_map():
    """Walking person: the features flagged as moving lie mostly on the person (measured 60
    frames, scene seeds 0 / 1 / 2: precision 69 / 61 / 60%, recall 94 / 96 / 56%), twice the
    share of the person in those frames (22%), and the trajectory stays accurate."""
    seq = SyntheticSequence(preset("dynamic", num_frames=60, width=320, height=240, fx=262.5, fy=262.5, seed=1))
    run = run_slam(seq, _offline(finalize={"steps": FINAL_STEPS}))
    gt = seq.ground_truth
    on_person, flagged = [], []
    for kf in run.system.keyframes:
        box = seq.moving_box(kf.features.index)
        if box is None:
            continue
        T = gt.world_from_cam_F44[kf.features.index]
        world = kf.features.points_cam_N3.numpy() @ T[:3, :3].T + T[:3, 3]
        on_person.append(box.distance_to(world) < 0.05)
        flagged.append(np.zeros(len(world), bool) if kf.static_N is None else ~kf.static_N.numpy())
    on, flag = np.concatenate(on_person), np.concatenate(flagged)
    precision, recall = (on & flag).sum() / max(flag.sum(), 1), (on & flag).sum() / max(on.sum(), 1)
    # the person covers ~22% of the features of the frames it is in
    assert precision > max(0.4, 2 * on.mean()) and recall > 0.5, (precision, recall, on.mean())
    assert ate_rmse(gt, run.keyframe_trajectory).rmse_m < 0.05
    # the results say how much of each frame moved, and where (for viewers)
    assert any(r.static_share < 1.0 for r in run.online)
    for r in run.online:
        if r.static_N is None:
            assert r.static_share == 1.0 and r.feature_pixels_N2 is None
        else:
            assert r.feature_pixels_N2 is not None and r.feature_pixels_N2.shape == (len(r.static_N), 2)
            assert r.static_share == pytest.approx(r.static_N.mean())


def test_an_injected_pose_source_sets_the_poses_the_map_trains_on():
    """The oracle benchmark's pose source: keyframes keep their ground-truth poses (the mapper
    does not move them), the online results stay the tracked poses, and finalize reports progress."""
    from aceslam.geometry import invert_pose

    seq = SyntheticSequence(preset("demo", num_frames=12, width=320, height=240, fx=262.5, fy=262.5))
    gt = seq.ground_truth.world_from_cam_F44
    first_from_world = invert_pose(gt[0])

    class GroundTruth:
        moves_poses = False

        def pose(self, feats, tracked_world_from_cam):
            return first_from_world @ gt[feats.index]

    steps = []
    cfg = _offline(mapping={"bootstrap_steps": 10}, finalize={"steps": 48})
    run = run_slam(seq, cfg, poses=GroundTruth(), finalize_progress=lambda done, total: steps.append((done, total)))
    assert len(run.system.keyframes) >= 3
    for kf in run.system.keyframes:
        assert np.allclose(kf.world_from_cam, first_from_world @ gt[kf.features.index])
    tracked = np.stack([r.world_from_cam for r in run.online])
    assert not np.allclose(tracked[1:], np.stack([first_from_world @ g for g in gt[1:]]))  # tracking is not exact
    assert steps[-1] == (48, 48) and [d for d, _ in steps] == sorted(d for d, _ in steps)
