"""Record3D .r3d reader: a real zip with metadata, LZFSE depth and confidence, ARKit poses."""

from __future__ import annotations

import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from source_files import R3D_K, write_r3d

from aceslam.errors import SequenceError
from aceslam.io.sources.record3d import CV_FROM_ARKIT_CAM_44, Record3dSequence

pytest.importorskip("lzfse")


def _expected_depth(marked_hw: np.ndarray) -> np.ndarray:
    d = np.where(np.isnan(marked_hw), 0.0, marked_hw).astype(np.float32)
    return cv2.resize(d, (64, 48), interpolation=cv2.INTER_NEAREST)


@pytest.mark.parametrize("compress", [True, False])
def test_frames_intrinsics_timestamps_and_reference_poses(tmp_path: Path, compress: bool) -> None:
    path = tmp_path / "room.r3d"
    written = write_r3d(path, n=3, compress=compress)
    seq = Record3dSequence(path)
    assert seq.name == "room" and len(seq) == 3
    K = seq.intrinsics
    assert (K.width, K.height, K.fx, K.fy, K.cx, K.cy) == (64, 48, R3D_K[0, 0], R3D_K[1, 1], R3D_K[0, 2], R3D_K[1, 2])
    np.testing.assert_allclose(seq.timestamps_F, np.arange(3) / 60)  # fps 60, no frameTimestamps
    f = seq.frame(1)
    assert f.rgb_HW3.shape == (48, 64, 3) and np.abs(f.rgb_HW3.astype(int) - written.rgb_NHW3[1]).mean() < 3
    np.testing.assert_array_equal(f.depth_HW, _expected_depth(written.depth_raw[1]))  # metres, low confidence → 0
    assert f.depth_HW[0, 0] == 0.0 and f.depth_HW.dtype == np.float32
    assert seq.ground_truth is None  # ARKit's poses are an estimate, not ground truth
    ref = seq.reference_trajectory
    assert ref is not None
    np.testing.assert_allclose(ref.world_from_cam_F44, written.world_from_cam_N44 @ CV_FROM_ARKIT_CAM_44, atol=1e-9)
    # the OpenCV camera looks along ARKit's -z: its z axis in the world is minus ARKit's
    np.testing.assert_allclose(ref.world_from_cam_F44[:, :3, 2], -written.world_from_cam_N44[:, :3, 2], atol=1e-9)


def test_frame_timestamps_and_max_frames(tmp_path: Path) -> None:
    path = tmp_path / "a.r3d"
    write_r3d(path, n=3, timestamps=[100.0, 100.02, 100.05])
    seq = Record3dSequence(path, max_frames=2)
    np.testing.assert_allclose(seq.timestamps_F, [100.0, 100.02])
    assert seq.reference_trajectory is not None and len(seq.reference_trajectory) == 2
    seq.close()


def test_truncated_archive_is_a_one_line_error(tmp_path: Path) -> None:
    path = tmp_path / "room.r3d"
    write_r3d(path, n=3)
    data = path.read_bytes()
    cut = tmp_path / "cut.r3d"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(SequenceError, match=r"not a readable \.r3d archive \(truncated\?\)"):
        Record3dSequence(cut)
    with pytest.raises(SequenceError, match="Record3D file not found"):
        Record3dSequence(tmp_path / "none.r3d")


def _rewrite(src: Path, dst: Path, drop: str | None = None, replace: dict[str, bytes] | None = None) -> None:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            if name != drop:
                zout.writestr(name, (replace or {}).get(name, zin.read(name)))


def test_missing_or_bad_members(tmp_path: Path) -> None:
    path = tmp_path / "room.r3d"
    write_r3d(path, n=2)
    bad = tmp_path / "bad.r3d"
    _rewrite(path, bad, drop="rgbd/1.depth")
    with pytest.raises(SequenceError, match=r"no depth for frame 1 \(rgbd/1\.depth missing\)"):
        Record3dSequence(bad)
    _rewrite(path, bad, drop="metadata")
    with pytest.raises(SequenceError, match="metadata missing from the archive"):
        Record3dSequence(bad)
    _rewrite(path, bad, replace={"metadata": b'{"w": 64, "h": 48, "dw": 16, "dh": 12}'})
    with pytest.raises(SequenceError, match="metadata has no 'K'"):
        Record3dSequence(bad)
    _rewrite(path, bad, replace={"rgbd/0.depth": b"bvx2" + b"\0" * 20})
    with pytest.raises(SequenceError, match="cannot LZFSE-decompress"):
        Record3dSequence(bad).frame(0)


def test_without_lzfse_a_compressed_depth_says_what_to_install(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "room.r3d"
    write_r3d(path, n=1)
    monkeypatch.setitem(__import__("sys").modules, "lzfse", None)  # import lzfse → ImportError
    with pytest.raises(SequenceError, match=r"LZFSE-compressed: install the lzfse package"):
        Record3dSequence(path).frame(0)


def test_unusable_frame_timestamps_fall_back_to_fps(tmp_path: Path, caplog) -> None:
    path = tmp_path / "a.r3d"
    write_r3d(path, n=3, timestamps=[1.0, 0.5, 2.0])
    with caplog.at_level("WARNING"):
        seq = Record3dSequence(path)
    np.testing.assert_allclose(seq.timestamps_F, np.arange(3) / 60)
    assert "frameTimestamps unusable" in caplog.text
