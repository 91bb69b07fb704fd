"""RerunLogger on synthetic FrameResults, the run-folder reader and the viewer's input errors (fast, no SLAM)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from aceslam.errors import InputError
from aceslam.eval.outputs import write_ply
from aceslam.io.camera import Intrinsics
from aceslam.io.trajectory import poses_from_list
from aceslam.slam.frames import FrameResult
from aceslam.slam.realtime import CameraPose
from aceslam.viz import logger as L
from aceslam.viz.recording import import_rerun, open_recording
from aceslam.viz.run_outputs import nearest_indices, read_ply

pytest.importorskip("rerun", reason="the viz extra (rerun-sdk) is not installed")

K = Intrinsics(640, 480, 500.0, 500.0, 319.5, 239.5)
N_FRAMES, KEYFRAMES = 10, (0, 4, 8)


def _pose(i: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [0.05 * i, 0.0, 0.01 * i]
    return T


MASKED = (3, 5)  # frames whose moving-content mask ran
# a dense feature grid of 16-px cells (their centres), the left quarter of the image moving
GRID_N2 = np.stack(np.meshgrid(np.arange(8.0, 640, 16), np.arange(8.0, 480, 16)), -1).reshape(-1, 2).astype(np.float32)
STATIC_N = GRID_N2[:, 0] >= 160


def _results() -> list[FrameResult]:
    return [
        FrameResult(
            i,
            100.0 + i / 30,
            _pose(i),
            0.5 + 0.01 * i,
            200 + i,
            True,
            i in KEYFRAMES,
            1.0 - 0.02 * i,
            GRID_N2 if i in MASKED else None,
            STATIC_N if i in MASKED else None,
        )
        for i in range(N_FRAMES)
    ]


def _camera_poses() -> list[CameraPose]:
    """Three camera frames per SLAM frame; every fourth had no pose."""
    return [
        CameraPose(j, 100.0 + j / 90, None if j % 4 == 3 else _pose(j // 3), 5.0 + j, "none" if j % 4 == 3 else "flow")
        for j in range(3 * N_FRAMES)
    ]


def test_logger_writes_the_expected_entities(tmp_path: Path, rrd_rows, entities_with) -> None:
    path = tmp_path / "run.rrd"
    logger = L.RerunLogger(open_recording("synthetic", save_path=path), K, t0=100.0)
    gt = poses_from_list([100.0 + i / 30 for i in range(N_FRAMES)], [_pose(i) for i in range(N_FRAMES)])
    assert logger.log_ground_truth(gt, 100.0)
    assert not logger.log_ground_truth(gt, 5.0)  # no pose near that time: not shown
    for r in _results():
        logger.on_result(r)
    for p in _camera_poses():
        logger.on_camera_pose(p)
    logger.log_keyframes(np.array(KEYFRAMES), np.stack([_pose(i) for i in KEYFRAMES]))
    rgb = np.full((480, 640, 3), 128, np.uint8)
    assert logger.log_keyframe_images((i, rgb) for i in KEYFRAMES) == len(KEYFRAMES)
    points = np.random.default_rng(0).random((50, 3)).astype(np.float32)
    logger.log_map_points(points, np.zeros((50, 3), np.uint8))
    logger.log_summary({"sequence": "synthetic", "ate_rmse_m": 0.01, "frames_processed": N_FRAMES})
    logger.close()

    rows = rrd_rows(path)
    assert rows["/world", "ViewCoordinates:xyz"] == 1
    assert rows["/world/online/camera", "Transform3D:translation"] == N_FRAMES
    assert rows["/world/online/camera/image", "Pinhole:image_from_camera"] == 1
    assert rows["/world/online/trajectory", "LineStrips3D:strips"] == N_FRAMES
    for name in ("inlier_ratio", "inliers", "static_share"):
        assert rows[f"/metrics/{name}", "Scalars:scalars"] == N_FRAMES, name
    posed = sum(p.world_from_cam is not None for p in _camera_poses())
    assert rows["/metrics/pose_latency_ms", "Scalars:scalars"] == posed == 23
    assert rows["/moving_mask", "SegmentationImage:buffer"] == len(MASKED)
    assert rows["/moving_mask", "AnnotationContext:context"] == 1
    assert rows["/world/ground_truth", "LineStrips3D:strips"] == 1
    kf_paths = {f"/{L.keyframe_path(i)}" for i in KEYFRAMES}
    assert entities_with(rows, "/world/keyframes/kf_", "Transform3D:translation") == kf_paths
    for p in kf_paths:
        # at insertion, then the final pose; one pinhole (the 320-px image's intrinsics) and one image each
        assert rows[p, "Transform3D:translation"] == 2
        assert rows[f"{p}/image", "Pinhole:image_from_camera"] == 1
        assert rows[f"{p}/image", "EncodedImage:blob"] == 1
    assert rows["/world/keyframes/trajectory", "LineStrips3D:strips"] == 1
    assert rows["/world/map/points", "Points3D:positions"] == 1
    assert rrd_rows(path, instances=True)["/world/map/points", "Points3D:positions"] == 50
    assert rows["/summary", "TextDocument:text"] == 1
    from rerun.chunk import RrdReader

    assert len(RrdReader(path).blueprints()) == 1  # the default layout travels with the recording


def test_moving_mask_is_the_feature_grid(tmp_path: Path) -> None:
    logger = L.RerunLogger(open_recording("mask", save_path=tmp_path / "m.rrd"), K, t0=100.0)
    mask = logger._mask(GRID_N2, STATIC_N)
    assert mask.shape == (30, 40)  # 480 / 16, 640 / 16: the cell is read off the pixels
    assert (mask[:, :10] == 2).all() and (mask[:, 10:] == 1).all()
    holes = logger._mask(GRID_N2[::2], STATIC_N[::2])  # every other feature (no depth elsewhere)
    assert (holes == 0).sum() == len(GRID_N2) // 2
    logger.close()


def test_ply_round_trip_and_bad_files(tmp_path: Path) -> None:
    pts = np.arange(12, dtype=np.float32).reshape(4, 3)
    cols = np.arange(12, dtype=np.uint8).reshape(4, 3)
    write_ply(tmp_path / "p.ply", pts, cols)
    back_pts, back_cols = read_ply(tmp_path / "p.ply")
    np.testing.assert_array_equal(back_pts, pts)
    np.testing.assert_array_equal(back_cols, cols)
    (tmp_path / "bad.ply").write_bytes(b"not a ply")
    with pytest.raises(InputError, match="not a PLY"):
        read_ply(tmp_path / "bad.ply")
    (tmp_path / "short.ply").write_bytes((tmp_path / "p.ply").read_bytes()[:-5])
    with pytest.raises(InputError, match="truncated"):
        read_ply(tmp_path / "short.ply")


def test_nearest_indices() -> None:
    ref = np.array([0.3, 0.0, 0.1, 0.2])
    np.testing.assert_array_equal(nearest_indices(np.array([0.0, 0.12, 0.29, 9.0, -1.0]), ref), [1, 2, 0, 0, 1])


def test_missing_rerun_names_the_extra(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "rerun", None)  # import fails as if not installed
    with pytest.raises(InputError, match=r"pip install 'aceslam\[viz\]'"):
        import_rerun()


def test_viewer_without_a_display_is_an_input_error(monkeypatch, tmp_path: Path) -> None:
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(InputError, match="--viz-save"):
        open_recording("x", spawn=True)
    with pytest.raises(InputError, match="needs a viewer"):
        open_recording("x")


@pytest.mark.parametrize(
    ("latency", "moving_mask", "extra"),
    [(False, False, []), (True, False, ["pose latency (ms)"]), (True, True, ["pose latency (ms)", "moving content"])],
)
def test_layout_shows_the_views_a_run_has(latency: bool, moving_mask: bool, extra: list[str]) -> None:
    from aceslam.viz.recording import default_blueprint

    side = default_blueprint(import_rerun(), latency, moving_mask).root_container.contents[1]
    assert [v.name for v in side.contents] == ["inlier ratio λ, static share", "inliers", *extra, "summary"]
