"""Pose conventions: known axes of OpenCV / OpenGL (ARKit) / Unity, round trips, helpers."""

from __future__ import annotations

import numpy as np
import pytest

from aceslam.geometry import quat_xyzw_to_matrix  # the SDK as reference (tests may use torch)
from aceslam_client import poses


def _random_pose(rng) -> np.ndarray:
    R = quat_xyzw_to_matrix(rng.standard_normal(4))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, rng.uniform(-3, 3, 3)
    return T


CONVENTIONS = ["opencv", "opengl", "arkit", "unity"]


@pytest.mark.parametrize("src", CONVENTIONS)
@pytest.mark.parametrize("dst", CONVENTIONS)
def test_round_trips(src, dst):
    rng = np.random.default_rng(1)
    for _ in range(20):
        T = _random_pose(rng)
        back = poses.convert_pose(poses.convert_pose(T, src, dst), dst, src)
        np.testing.assert_allclose(back, T, atol=1e-12)
        out = poses.convert_pose(T, src, dst)
        assert np.isclose(np.linalg.det(out[:3, :3]), 1.0)  # still a proper rotation


def test_identity_stays_identity():
    for c in CONVENTIONS:
        np.testing.assert_allclose(poses.convert_pose(np.eye(4), "opencv", c), np.eye(4))


def test_known_axes_opengl():
    # OpenCV camera moved 1 m forward (its +z) and 0.5 m down (its +y) from the first camera
    T = np.eye(4)
    T[:3, 3] = [0.2, 0.5, 1.0]
    gl = poses.opencv_to_opengl(T)
    # OpenGL world: y up, z back → forward is -z, down is -y
    np.testing.assert_allclose(gl[:3, 3], [0.2, -0.5, -1.0])
    # a camera yawed to look along OpenCV world +x: its optical axis (cv +z) = world +x
    R_cv = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float)  # columns: cam x, y, z in world
    T = np.eye(4)
    T[:3, :3] = R_cv
    gl = poses.opencv_to_opengl(T)
    forward_gl = -gl[:3, 2]  # OpenGL cameras look along their -z
    up_gl = gl[:3, 1]
    np.testing.assert_allclose(forward_gl, [1, 0, 0], atol=1e-12)  # world +x is the same axis in both
    np.testing.assert_allclose(up_gl, [0, 1, 0], atol=1e-12)  # up is world +y in OpenGL


def test_known_axes_unity():
    T = np.eye(4)
    T[:3, 3] = [0.2, 0.5, 1.0]  # right, down, forward in OpenCV
    u = poses.opencv_to_unity(T)
    np.testing.assert_allclose(u[:3, 3], [0.2, -0.5, 1.0])  # Unity: y up, z forward
    R_cv = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float)  # looking along world +x
    T = np.eye(4)
    T[:3, :3] = R_cv
    u = poses.opencv_to_unity(T)
    np.testing.assert_allclose(u[:3, 2], [1, 0, 0], atol=1e-12)  # Unity cameras look along +z
    np.testing.assert_allclose(u[:3, 1], [0, 1, 0], atol=1e-12)  # and y is up
    pos, q = poses.unity_position_rotation(T)
    # a +90° yaw about Unity's y (left-handed: +x forward from +z) is quaternion (0, sin45, 0, cos45)
    np.testing.assert_allclose(q, [0, np.sqrt(0.5), 0, np.sqrt(0.5)], atol=1e-12)
    np.testing.assert_allclose(pos, [0, 0, 0])


def test_points_follow_poses():
    rng = np.random.default_rng(2)
    T = _random_pose(rng)
    p_cam = np.array([0.1, -0.2, 2.0])
    p_world = poses.transform_point(T, p_cam)
    for c in ("opengl", "unity"):
        Tc = poses.convert_pose(T, "opencv", c)
        p_cam_c = poses.convert_point(p_cam, "opencv", c)  # camera axes flip like world axes
        np.testing.assert_allclose(poses.transform_point(Tc, p_cam_c), poses.convert_point(p_world, "opencv", c), atol=1e-12)


def test_invert_and_map_from_local():
    rng = np.random.default_rng(3)
    A, B = _random_pose(rng), _random_pose(rng)
    np.testing.assert_allclose(poses.invert(A) @ A, np.eye(4), atol=1e-12)
    map_from_local = poses.map_from_local(A @ B, B)  # same camera: map_from_cam = A · local_from_cam
    np.testing.assert_allclose(map_from_local, A, atol=1e-12)
    assert len(poses.column_major(A)) == 16 and poses.column_major(A)[12:15] == A[:3, 3].tolist()


def test_bad_input():
    with pytest.raises(ValueError, match="convention"):
        poses.convert_pose(np.eye(4), "opencv", "directx")
    with pytest.raises(ValueError, match="4x4"):
        poses.convert_pose(np.eye(3), "opencv", "unity")
    with pytest.raises(ValueError, match="finite"):
        poses.invert(np.full((4, 4), np.nan))
