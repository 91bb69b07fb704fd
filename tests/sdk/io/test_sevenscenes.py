"""7-Scenes reader: intrinsics, millimetre depth with 65535 holes, index/30 timestamps, poses, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from source_files import write_seven_scenes

from aceslam.errors import InputError, SequenceError
from aceslam.io.sources.sevenscenes import SEVEN_SCENES_INTRINSICS, SevenScenesSequence
from aceslam.io.tum import TumSequence, write_tum_sequence


@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("chess") / "seq-01"


@pytest.fixture(scope="module")
def written(seq_dir: Path):
    return write_seven_scenes(seq_dir, n=3)


def test_frames_intrinsics_timestamps_and_ground_truth(seq_dir: Path, written) -> None:
    seq = SevenScenesSequence(seq_dir)
    assert len(seq) == 3 and seq.name.endswith("-seq-01")
    assert seq.intrinsics == SEVEN_SCENES_INTRINSICS
    assert (seq.intrinsics.fx, seq.intrinsics.fy, seq.intrinsics.cx, seq.intrinsics.cy) == (585.0, 585.0, 320.0, 240.0)
    np.testing.assert_allclose(seq.timestamps_F, [0.0, 1 / 30, 2 / 30])
    f = seq.frame(1)
    np.testing.assert_array_equal(f.rgb_HW3, written.rgb_NHW3[1])
    raw = written.depth_raw[1]
    expected = np.where(raw == 65535, 0, raw).astype(np.float32) / np.float32(1000.0)
    np.testing.assert_array_equal(f.depth_HW, expected)
    assert f.depth_HW[0, 0] == 0.0 and f.depth_HW[20].max() == 0.0
    assert f.timestamp == pytest.approx(1 / 30)
    gt = seq.ground_truth
    assert gt is not None
    np.testing.assert_allclose(gt.timestamps_F, seq.timestamps_F)
    np.testing.assert_allclose(gt.world_from_cam_F44, written.world_from_cam_N44, atol=1e-12)


def test_max_frames_and_index_checks(seq_dir: Path, written) -> None:
    seq = SevenScenesSequence(seq_dir, max_frames=2)
    assert len(seq) == 2 and seq.ground_truth is not None and len(seq.ground_truth) == 2
    with pytest.raises(InputError, match="out of range"):
        seq.frame(2)
    with pytest.raises(InputError, match="max_frames"):
        SevenScenesSequence(seq_dir, max_frames=0)


def test_missing_pose_or_depth_is_a_one_line_sequence_error(tmp_path: Path) -> None:
    folder = tmp_path / "seq-02"
    write_seven_scenes(folder, n=2)
    (folder / "frame-000001.pose.txt").unlink()
    with pytest.raises(SequenceError, match=r"7-Scenes pose file missing: .*frame-000001\.pose\.txt"):
        SevenScenesSequence(folder)
    (folder / "frame-000000.depth.png").unlink()
    with pytest.raises(SequenceError, match="7-Scenes depth file missing"):
        SevenScenesSequence(folder)
    with pytest.raises(SequenceError, match="not found"):
        SevenScenesSequence(tmp_path / "nope")
    with pytest.raises(SequenceError, match="no frame-XXXXXX.color.png"):
        SevenScenesSequence(tmp_path)


def test_bad_pose_file(tmp_path: Path) -> None:
    folder = tmp_path / "seq-03"
    write_seven_scenes(folder, n=1)
    (folder / "frame-000000.pose.txt").write_text("1 0 0\n")
    with pytest.raises(SequenceError, match="expected 4x4 numbers, got 3"):
        SevenScenesSequence(folder)


def test_same_frames_as_its_tum_conversion(seq_dir: Path, written, tmp_path: Path) -> None:
    """The native folder and the same frames converted to TUM layout give SLAM identical input
    (millimetres are exact at 5000 units per metre), so a run on either has the same ATE."""
    native = SevenScenesSequence(seq_dir)
    tum = TumSequence(write_tum_sequence(native, tmp_path / "tum"))
    assert tum.intrinsics == native.intrinsics and len(tum) == len(native)
    np.testing.assert_allclose(tum.timestamps_F, native.timestamps_F, atol=1e-6)
    for i in range(len(native)):
        a, b = native.frame(i), tum.frame(i)
        np.testing.assert_array_equal(a.rgb_HW3, b.rgb_HW3)
        np.testing.assert_array_equal(a.depth_HW, b.depth_HW)
    assert tum.ground_truth is not None and native.ground_truth is not None
    np.testing.assert_allclose(tum.ground_truth.world_from_cam_F44, native.ground_truth.world_from_cam_F44, atol=1e-5)
