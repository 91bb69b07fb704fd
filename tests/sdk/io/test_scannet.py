"""ScanNet export reader: depth intrinsics, colour resized to the depth grid, mm depth, -inf poses."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from source_files import SCANNET_K_DEPTH, write_scannet

from aceslam.errors import SequenceError
from aceslam.io.sources.scannet import ScanNetSequence


def test_frames_at_depth_resolution_with_depth_intrinsics(tmp_path: Path) -> None:
    written = write_scannet(tmp_path / "scene0000_00", n=4, lost=2)
    seq = ScanNetSequence(tmp_path / "scene0000_00")
    K = seq.intrinsics
    assert (K.width, K.height) == (64, 48)
    assert (K.fx, K.fy, K.cx, K.cy) == (
        SCANNET_K_DEPTH[0, 0],
        SCANNET_K_DEPTH[1, 1],
        SCANNET_K_DEPTH[0, 2],
        SCANNET_K_DEPTH[1, 2],
    )
    np.testing.assert_allclose(seq.timestamps_F, np.arange(4) / 30)
    f = seq.frame(3)
    assert f.rgb_HW3.shape == (48, 64, 3)
    resized = cv2.resize(written.rgb_NHW3[3], (64, 48), interpolation=cv2.INTER_AREA)
    assert np.abs(f.rgb_HW3.astype(int) - resized).mean() < 4  # JPEG
    np.testing.assert_array_equal(f.depth_HW, written.depth_raw[3].astype(np.float32) / np.float32(1000.0))
    gt = seq.ground_truth
    assert gt is not None and len(gt) == 3  # frame 2 lost tracking (-inf)
    np.testing.assert_allclose(gt.timestamps_F, [0, 1 / 30, 3 / 30])
    np.testing.assert_allclose(gt.world_from_cam_F44, written.world_from_cam_N44[[0, 1, 3]], atol=1e-12)


def test_frame_numbers_sort_numerically_and_max_frames(tmp_path: Path) -> None:
    folder = tmp_path / "scene"
    write_scannet(folder, n=12, lost=None)
    seq = ScanNetSequence(folder, max_frames=11)
    np.testing.assert_allclose(seq.timestamps_F, np.arange(11) / 30)  # 10 after 9, not after 1


def test_no_pose_folder_means_no_ground_truth(tmp_path: Path) -> None:
    folder = tmp_path / "scene"
    write_scannet(folder, n=2)
    for p in (folder / "pose").iterdir():
        p.unlink()
    (folder / "pose").rmdir()
    assert ScanNetSequence(folder).ground_truth is None


def test_missing_pieces_are_sequence_errors(tmp_path: Path) -> None:
    folder = tmp_path / "scene"
    write_scannet(folder, n=2)
    (folder / "pose" / "1.txt").unlink()
    with pytest.raises(SequenceError, match=r"ScanNet pose not found: .*1\.txt"):
        ScanNetSequence(folder)
    (folder / "depth" / "0.png").unlink()
    with pytest.raises(SequenceError, match="ScanNet depth missing for frame 0"):
        ScanNetSequence(folder)
    (folder / "intrinsic" / "intrinsic_depth.txt").unlink()
    (folder / "depth" / "0.png").write_bytes((folder / "depth" / "1.png").read_bytes())
    with pytest.raises(SequenceError, match="ScanNet depth intrinsics not found"):
        ScanNetSequence(folder)
    with pytest.raises(SequenceError, match="color/, depth/ and intrinsic/ are needed"):
        ScanNetSequence(tmp_path)
