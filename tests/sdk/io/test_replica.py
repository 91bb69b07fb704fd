"""Replica (NICE-SLAM layout) reader: cam_params.json or the default camera, 6553.5 depth, traj.txt."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from source_files import write_replica

from aceslam.errors import SequenceError
from aceslam.io.sources.replica import REPLICA_DEPTH_SCALE, REPLICA_INTRINSICS, ReplicaSequence

CAM = {"w": 60, "h": 34, "fx": 30.0, "fy": 30.0, "cx": 29.5, "cy": 16.5, "scale": 6553.5}


def test_frames_intrinsics_from_cam_params_and_ground_truth(tmp_path: Path) -> None:
    written = write_replica(tmp_path / "Replica" / "room0", n=3, cam=CAM)
    seq = ReplicaSequence(tmp_path / "Replica" / "room0")
    K = seq.intrinsics
    assert (K.width, K.height, K.fx, K.fy, K.cx, K.cy) == (60, 34, 30.0, 30.0, 29.5, 16.5)
    assert seq.depth_scale == 6553.5
    np.testing.assert_allclose(seq.timestamps_F, np.arange(3) / 30)
    f = seq.frame(2)
    assert np.abs(f.rgb_HW3.astype(int) - written.rgb_NHW3[2]).mean() < 4  # JPEG
    np.testing.assert_array_equal(f.depth_HW, written.depth_raw[2].astype(np.float32) / np.float32(6553.5))
    gt = seq.ground_truth
    assert gt is not None
    np.testing.assert_allclose(gt.world_from_cam_F44, written.world_from_cam_N44, atol=1e-12)
    assert len(ReplicaSequence(tmp_path / "Replica" / "room0", max_frames=1)) == 1


def test_default_camera_without_cam_params(tmp_path: Path) -> None:
    write_replica(tmp_path / "office0", n=1)
    seq = ReplicaSequence(tmp_path / "office0")
    assert seq.intrinsics == REPLICA_INTRINSICS and seq.depth_scale == REPLICA_DEPTH_SCALE
    assert (REPLICA_INTRINSICS.width, REPLICA_INTRINSICS.height, REPLICA_INTRINSICS.cx) == (1200, 680, 599.5)
    with pytest.raises(SequenceError, match="but the camera is 1200x680"):
        seq.frame(0)  # the tiny test images are not the default size


def test_errors(tmp_path: Path) -> None:
    folder = tmp_path / "room1"
    write_replica(folder, n=3)
    (folder / "traj.txt").write_text("1 0 0 0\n")
    with pytest.raises(SequenceError, match=r"traj\.txt:1: expected 16 numbers"):
        ReplicaSequence(folder)
    (folder / "traj.txt").write_text(" ".join(["1"] * 16) + "\n")
    with pytest.raises(SequenceError, match="has 1 poses but frame 2 exists"):
        ReplicaSequence(folder)
    (folder / "cam_params.json").write_text(json.dumps({"camera": {"w": 10}}))
    with pytest.raises(SequenceError, match="cam_params.json: expected"):
        ReplicaSequence(folder)
    (folder / "cam_params.json").unlink()
    (folder / "traj.txt").unlink()
    with pytest.raises(SequenceError, match="Replica trajectory not found"):
        ReplicaSequence(folder)
    (folder / "results" / "depth000001.png").unlink()
    with pytest.raises(SequenceError, match=r"Replica depth not found: .*depth000001\.png"):
        ReplicaSequence(folder)
