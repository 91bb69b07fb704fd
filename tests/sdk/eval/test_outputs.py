"""PLY point cloud and trajectory plot writers."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from aceslam.errors import InputError
from aceslam.eval.outputs import choose_plot_axes, plot_trajectory_png, write_ply
from aceslam.geometry import make_pose
from aceslam.io.trajectory import Trajectory


def _read_ply(path: Path) -> tuple[list[str], np.ndarray]:
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    dtype = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    return header, np.frombuffer(data[end:], dtype=dtype)


def test_ply_header_count_and_readback(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(123, 3)).astype(np.float64)
    cols = rng.integers(0, 256, (123, 3), dtype=np.uint8)
    path = tmp_path / "sub" / "cloud.ply"
    write_ply(path, pts, cols)
    header, v = _read_ply(path)
    assert header[0] == "ply" and header[1] == "format binary_little_endian 1.0"
    assert "element vertex 123" in header
    assert [h for h in header if h.startswith("property")] == [
        "property float x",
        "property float y",
        "property float z",
        "property uchar red",
        "property uchar green",
        "property uchar blue",
    ]
    assert len(v) == 123
    np.testing.assert_allclose(np.stack([v["x"], v["y"], v["z"]], 1), pts, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(np.stack([v["red"], v["green"], v["blue"]], 1), cols)
    assert [p.name for p in path.parent.iterdir()] == ["cloud.ply"]  # no temp file left behind


def test_ply_empty_and_invalid(tmp_path: Path) -> None:
    write_ply(tmp_path / "empty.ply", np.zeros((0, 3)), np.zeros((0, 3), np.uint8))
    header, v = _read_ply(tmp_path / "empty.ply")
    assert "element vertex 0" in header and len(v) == 0
    with pytest.raises(InputError):
        write_ply(tmp_path / "a.ply", np.zeros((3, 2)), np.zeros((3, 2), np.uint8))
    with pytest.raises(InputError):
        write_ply(tmp_path / "a.ply", np.zeros((3, 3)), np.zeros((3, 3), np.float32))
    with pytest.raises(InputError):
        write_ply(tmp_path / "a.ply", np.full((3, 3), np.nan), np.zeros((3, 3), np.uint8))
    assert not (tmp_path / "a.ply").exists()


def _circle(n: int = 60, radius: float = 2.0) -> Trajectory:
    a = np.linspace(0, 2 * np.pi, n)
    poses = np.stack([make_pose(np.eye(3), [radius * np.cos(t), 0.1 * np.sin(3 * t), radius * np.sin(t)]) for t in a])
    return Trajectory(10.0 + np.arange(n) / 30.0, poses)


def test_plot_with_reference(tmp_path: Path) -> None:
    ref = _circle()
    rng = np.random.default_rng(1)
    est_poses = ref.world_from_cam_F44.copy()
    est_poses[:, :3, 3] += rng.normal(scale=0.05, size=(len(ref), 3)) + [5.0, 1.0, -3.0]
    path = tmp_path / "traj.png"
    plot_trajectory_png(path, Trajectory(ref.timestamps_F, est_poses), ref)
    img = cv2.imread(str(path))
    assert img is not None and img.shape == (800, 800, 3)
    assert (img < 250).any()  # something was drawn


def test_plot_without_reference_and_errors(tmp_path: Path) -> None:
    path = tmp_path / "est.png"
    plot_trajectory_png(path, _circle())
    assert cv2.imread(str(path)).shape == (800, 800, 3)
    far = Trajectory(_circle().timestamps_F + 100.0, _circle().world_from_cam_F44)
    plot_trajectory_png(tmp_path / "unaligned.png", far, _circle())  # no matching stamps: drawn unaligned
    assert cv2.imread(str(tmp_path / "unaligned.png")).shape == (800, 800, 3)
    with pytest.raises(InputError):
        plot_trajectory_png(tmp_path / "none.png", Trajectory(np.zeros(0), np.zeros((0, 4, 4))))


def test_plot_axes_choice() -> None:
    assert choose_plot_axes(_circle().positions_F3) == (0, 2)  # x–z top view, y (down) ignored
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 0.01]])
    assert choose_plot_axes(pts) == (0, 1)
    assert choose_plot_axes(np.zeros((5, 3))) == (0, 2)
