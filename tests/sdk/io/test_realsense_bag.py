"""RealSense .bag reader: a real ROS 1 bag written with rosbags' writer in librealsense's layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from source_files import BagSpec, write_realsense_bag

from aceslam.errors import SequenceError
from aceslam.geometry import make_pose
from aceslam.io.camera import Intrinsics
from aceslam.io.sources.align import align_depth_to_color

pytest.importorskip("rosbags")
from aceslam.io.sources.realsense_bag import RealSenseBagSequence  # noqa: E402


def test_registered_bag_frames_units_and_timestamps(tmp_path: Path) -> None:
    path = tmp_path / "room.bag"
    written = write_realsense_bag(path, BagSpec(n=3, depth_units=0.0001))
    seq = RealSenseBagSequence(path)
    assert seq.name == "room" and len(seq) == 3
    assert seq.intrinsics == Intrinsics(32, 24, 30.0, 30.0, 15.5, 11.5)
    np.testing.assert_allclose(seq.timestamps_F, 1700000000.0 + np.arange(3) / 30, atol=1e-6)  # header stamps
    f = seq.frame(2)
    np.testing.assert_array_equal(f.rgb_HW3, written.rgb_NHW3[2])
    np.testing.assert_allclose(f.depth_HW, written.depth_raw[2] * 0.0001, rtol=1e-6)  # depth units from the bag
    assert seq.ground_truth is None
    assert len(RealSenseBagSequence(path, max_frames=2)) == 2
    seq.close()


def test_default_depth_units_and_bgr(tmp_path: Path) -> None:
    path = tmp_path / "a.bag"
    written = write_realsense_bag(path, BagSpec(n=1, depth_units=None, encoding="bgr8"))
    f = RealSenseBagSequence(path).frame(0)
    np.testing.assert_array_equal(f.rgb_HW3, written.rgb_NHW3[0])
    np.testing.assert_allclose(f.depth_HW, written.depth_raw[0] * 0.001, rtol=1e-6)


def test_raw_depth_is_registered_to_colour_with_the_bag_extrinsics(tmp_path: Path) -> None:
    path = tmp_path / "raw.bag"
    color_from_depth = make_pose(np.eye(3), np.array([0.015, 0.0, 0.0]))
    spec = BagSpec(
        n=2,
        color_hw=(48, 64),
        depth_hw=(24, 32),
        K_color=(60.0, 60.0, 31.5, 23.5),
        K_depth=(28.0, 28.0, 15.5, 11.5),
        color_from_depth=color_from_depth,
    )
    depth_raw = np.full((2, 24, 32), 20000, dtype=np.uint16)  # a wall at 2 m (units 0.0001)
    write_realsense_bag(path, spec, depth_raw)
    seq = RealSenseBagSequence(path)
    np.testing.assert_allclose(seq.color_from_depth_44, color_from_depth, atol=1e-7)
    f = seq.frame(0)
    assert f.rgb_HW3.shape == (48, 64, 3) and f.depth_HW.shape == (48, 64)
    expected = align_depth_to_color(
        depth_raw[0] * 0.0001, Intrinsics(32, 24, 28.0, 28.0, 15.5, 11.5), seq.intrinsics, color_from_depth
    )
    np.testing.assert_array_equal(f.depth_HW, expected)
    covered = f.depth_HW > 0
    np.testing.assert_allclose(f.depth_HW[covered], 2.0, rtol=1e-6)  # pure translation: z unchanged
    # the depth camera sees less (fx 28 at 32 px ≈ 60 at 64 px) and sits 15 mm to the left: the
    # wall's image shifts right by fx * 0.015 / 2 ≈ 0.45 px, so the left column is uncovered
    assert covered[:, 2:-2].all() and 0.9 < covered.mean() <= 1.0


def test_bag_without_depth_stream_or_intrinsics(tmp_path: Path) -> None:
    path = tmp_path / "nodepth.bag"
    write_realsense_bag(path, BagSpec(n=1, with_depth=False))
    with pytest.raises(SequenceError, match=r"no depth stream \(no /device_0/sensor_N/Depth_0/image/data topic\)"):
        RealSenseBagSequence(path)
    not_a_bag = tmp_path / "x.bag"
    not_a_bag.write_bytes(b"hello")
    with pytest.raises(SequenceError, match="is not a readable ROS bag"):
        RealSenseBagSequence(not_a_bag)
    with pytest.raises(SequenceError, match="RealSense bag not found"):
        RealSenseBagSequence(tmp_path / "none.bag")


def test_missing_depth_camera_info_assumes_registered_depth(tmp_path: Path, caplog) -> None:
    path = tmp_path / "noinfo.bag"
    written = write_realsense_bag(path, BagSpec(n=1, K_depth=None))
    with caplog.at_level("WARNING"):
        f = RealSenseBagSequence(path).frame(0)
    assert "depth assumed registered to colour" in caplog.text
    np.testing.assert_allclose(f.depth_HW, written.depth_raw[0] * 0.0001, rtol=1e-6)
