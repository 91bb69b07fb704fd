"""Localize against a real (trained) map over HTTP: parity with the SDK's in-process relocalize,
RGB-only PnP queries, and micro-batching giving the same poses."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch

from aceslam.artifact.maps import SceneMap, pose_errors
from aceslam.eval.ate import pose_aligned_errors, recall
from aceslam.io.synthetic import SyntheticSequence, preset
from aceslam.io.trajectory import Trajectory
from aceslam.reloc.query import features_to_query, frame_to_query
from aceslam_client.protocol import LocalizeResponse

OCTET = {"Content-Type": "application/octet-stream"}


@pytest.fixture()
def served(env_factory, trained_map):
    env = env_factory("served")
    r = env.upload(trained_map.data)
    assert r.status_code == 201, r.text
    return env, r.json()["map_id"]


def _post(env, map_id, body) -> LocalizeResponse:
    r = env.client.post(f"/v1/maps/{map_id}/localize", content=body, headers={**env.h(), **OCTET})
    assert r.status_code == 200, r.text
    return LocalizeResponse.model_validate(r.json())


def _gt_from_map(seq, poses: dict[int, np.ndarray]) -> np.ndarray:
    """``gt_from_map``: the one rigid transform between the map's frame and the ground truth's,
    fitted by the SDK's evaluation to relocalized poses ``{frame index: world_from_cam}``."""
    idx = sorted(poses)
    gt = seq.ground_truth
    est = Trajectory(gt.timestamps_F[idx], np.stack([poses[i] for i in idx]))
    return pose_aligned_errors(gt, est)[2]


def _errors(seq, gt_from_map, i, map_from_cam) -> tuple[float, float]:
    return pose_errors(gt_from_map @ map_from_cam, seq.ground_truth.world_from_cam_F44[i])


def _recall(seq, gt_from_map, poses: dict[int, np.ndarray | None], max_m: float = 0.05, max_deg: float = 5.0) -> float:
    errs = [_errors(seq, gt_from_map, i, T) if T is not None else (np.inf, np.inf) for i, T in poses.items()]
    te, re = np.array(errs).T
    return recall(te, re, max_m, max_deg)


def test_http_recall_equals_in_process_relocalize(served, trained_map):
    env, map_id = served
    seq = trained_map.sequence
    sdk_poses, http_poses = {}, {}
    for i, feats in trained_map.held_out.items():
        # SDK, in process, float32 descriptors, fresh seed-0 generator (the server's per-query seed)
        r_sdk = SceneMap(trained_map.artifact, torch.device("cpu"), seed=0).relocalize_features(feats)
        sdk_poses[i] = r_sdk.world_from_cam if r_sdk.success else None
        out = _post(env, map_id, features_to_query(feats))
        http_poses[i] = out.world_from_cam_44() if out.success else None
        assert out.num_features == len(feats)
        # the same query rounded to fp16 in process gives exactly the server's answer
        r16 = SceneMap(trained_map.artifact, torch.device("cpu"), seed=0).relocalize_points(
            feats.descriptors_ND.half().float(), feats.points_cam_N3
        )
        assert out.success == r16.success and out.inliers == r16.inliers
        assert np.allclose(out.world_from_cam_44(), r16.world_from_cam, atol=1e-5)
    gt_from_map = _gt_from_map(seq, {i: T for i, T in sdk_poses.items() if T is not None})
    sdk_recall, http_recall = _recall(seq, gt_from_map, sdk_poses), _recall(seq, gt_from_map, http_poses)
    # this small, briefly trained map is coarse (2-20 cm): at 25 cm / 10° it relocalizes every frame
    assert _recall(seq, gt_from_map, sdk_poses, 0.25, 10.0) >= 0.9
    assert abs(http_recall - sdk_recall) <= 0.02, (http_recall, sdk_recall)
    assert abs(_recall(seq, gt_from_map, http_poses, 0.25, 10.0) - _recall(seq, gt_from_map, sdk_poses, 0.25, 10.0)) <= 0.02


def test_a_query_from_another_room_is_not_found(served, trained_map):
    """Frames of a different room (other size, other textures) against the map: every answer is
    "no pose" (success false, 200), never a pose with confidence."""
    env, map_id = served
    other = SyntheticSequence(
        preset("demo", num_frames=40, width=320, height=240, fx=262.5, fy=262.5, seed=5, room_size_m=(6.5, 2.8, 5.5))
    )
    for i in range(0, 40, 8):
        feats = trained_map.extractor.extract(other.frame(i), other.intrinsics)
        out = _post(env, map_id, features_to_query(feats))
        assert not out.success and out.inlier_ratio < 0.1, (i, out.inlier_ratio)
        assert np.array_equal(out.world_from_cam_44(), np.eye(4))  # a failed answer carries no pose (protocol)


def test_rgb_only_query_is_solved_by_pnp(served, trained_map):
    env, map_id = served
    seq, ex = trained_map.sequence, trained_map.extractor
    rgbd, rgb = {}, {}
    for i, feats in list(trained_map.held_out.items())[::3]:
        rgbd[i] = _post(env, map_id, features_to_query(feats))
        rgb[i] = _post(env, map_id, features_to_query(feats, seq.intrinsics, rgb_only=True))
    assert sum(r.success for r in rgb.values()) >= len(rgb) - 1
    gt_from_map = _gt_from_map(seq, {i: r.world_from_cam_44() for i, r in rgbd.items() if r.success})
    agree = []
    for i, r in rgb.items():
        if r.success:  # PnP from 2D keypoints agrees with the ground truth and with the RGB-D answer
            t_err, r_err = _errors(seq, gt_from_map, i, r.world_from_cam_44())
            assert t_err < 0.25 and r_err < 10.0, (i, t_err, r_err)  # the map itself is good to 2-20 cm
            t_d, r_d = pose_errors(r.world_from_cam_44(), rgbd[i].world_from_cam_44())
            assert t_d < 0.20 and r_d < 5.0, (i, t_d, r_d)  # measured 5-17 cm
            agree.append(t_d)
    assert np.median(agree) < 0.10  # measured 9 cm
    # the frame-level helper builds the same request as extracting then encoding
    frame_body = frame_to_query(ex, trained_map.first_held_out_frame, seq.intrinsics, rgb_only=True)
    assert frame_body == features_to_query(trained_map.held_out[1], seq.intrinsics, rgb_only=True)


def test_micro_batched_queries_give_the_same_poses(env_factory, trained_map):
    env = env_factory("batched", batching="on", batch_window_ms=20.0)
    map_id = env.upload(trained_map.data).json()["map_id"]
    bodies = [features_to_query(f) for f in list(trained_map.held_out.values())[:8]]
    results: dict[int, LocalizeResponse] = {}

    def worker(k: int) -> None:
        results[k] = _post(env, map_id, bodies[k])

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(len(bodies))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    serial = env_factory("serial")
    serial_id = serial.upload(trained_map.data).json()["map_id"]
    for k, body in enumerate(bodies):
        ref = _post(serial, serial_id, body)
        assert results[k].success == ref.success
        assert np.allclose(results[k].world_from_cam_44(), ref.world_from_cam_44(), atol=1e-4)
    text = env.client.get("/metrics").text
    count = float(next(line.split()[-1] for line in text.splitlines() if line.startswith("aceslam_localize_batch_size_count")))
    total = float(next(line.split()[-1] for line in text.splitlines() if line.startswith("aceslam_localize_batch_size_sum")))
    assert total == len(bodies) and count < len(bodies)  # some queries shared a forward pass


def test_the_server_gates_queries_as_the_sdk_does():
    """RGB-D answers use the SDK's query gate on λ (docs/design.md#query_min_inlier_ratio);
    RGB-only PnP keeps its own, since its λ counts reprojection inliers."""
    from aceslam.config import QUERY_MIN_INLIER_RATIO
    from aceslam_server.compute import Localizer
    from aceslam_server.settings import Settings

    settings = Settings()
    assert settings.min_inlier_ratio == QUERY_MIN_INLIER_RATIO and settings.pnp_min_inlier_ratio == 0.10
    assert Localizer(settings, torch.device("cpu")).ransac.min_inlier_ratio == QUERY_MIN_INLIER_RATIO
