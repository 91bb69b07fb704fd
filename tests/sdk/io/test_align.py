"""Depth-to-colour registration against analytic depth of a tilted plane seen by two cameras."""

from __future__ import annotations

import numpy as np

from aceslam.geometry import make_pose, rotation_exp
from aceslam.io.camera import Intrinsics
from aceslam.io.sources.align import align_depth_to_color

# the plane n·p = d in a camera's frame
N_WORLD = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
D_WORLD = 2.0


def plane_depth(K: Intrinsics, cam_from_world_44: np.ndarray) -> np.ndarray:
    """z of the plane (given in the depth camera's frame, here the world) at each pixel centre of ``K``."""
    R, t = cam_from_world_44[:3, :3], cam_from_world_44[:3, 3]
    n_cam = R @ N_WORLD
    d_cam = D_WORLD + n_cam @ t  # n·(R^T (p - t)) = D  →  n_cam·p = D + n_cam·t
    v, u = np.mgrid[0 : K.height, 0 : K.width]
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u, dtype=float)], -1)
    return d_cam / (rays @ n_cam)


def _seen_by(K_depth: Intrinsics, K_color: Intrinsics, color_from_depth: np.ndarray, z_color: np.ndarray, margin: float = 1.0):
    """Colour pixels whose surface point projects into the depth image, ``margin`` px inside its border."""
    v, u = np.mgrid[0 : K_color.height, 0 : K_color.width]
    p = np.stack([(u - K_color.cx) / K_color.fx * z_color, (v - K_color.cy) / K_color.fy * z_color, z_color], -1)
    depth_from_color = np.linalg.inv(color_from_depth)
    q = p @ depth_from_color[:3, :3].T + depth_from_color[:3, 3]
    ud = K_depth.fx * q[..., 0] / q[..., 2] + K_depth.cx
    vd = K_depth.fy * q[..., 1] / q[..., 2] + K_depth.cy
    lo = -0.5 + margin
    return (ud >= lo) & (ud <= K_depth.width - 0.5 - margin) & (vd >= lo) & (vd <= K_depth.height - 0.5 - margin)


def test_identity_keeps_the_depth_image() -> None:
    K = Intrinsics(32, 24, 30.0, 30.0, 15.5, 11.5)
    depth = np.random.default_rng(0).uniform(0.5, 3.0, (24, 32))
    depth[3, 4] = 0.0
    out = align_depth_to_color(depth, K, K, np.eye(4))
    np.testing.assert_array_equal(out, depth.astype(np.float32))


def test_plane_seen_from_an_offset_higher_resolution_camera() -> None:
    K_depth = Intrinsics(64, 48, 60.0, 60.0, 31.5, 23.5)
    K_color = Intrinsics(128, 96, 110.0, 112.0, 64.0, 47.0)
    color_from_depth = make_pose(rotation_exp(np.array([0.01, -0.02, 0.005])), np.array([0.015, 0.0005, -0.002]))
    depth = plane_depth(K_depth, np.eye(4))
    out = align_depth_to_color(depth, K_depth, K_color, color_from_depth)
    truth = plane_depth(K_color, color_from_depth)
    valid = out > 0
    seen = _seen_by(K_depth, K_color, color_from_depth, truth)
    assert 0.5 < seen.mean() < 1 and valid[seen].all()  # no holes, though the colour grid is finer
    assert not valid[~_seen_by(K_depth, K_color, color_from_depth, truth, margin=-1.0)].any()
    err = np.abs(out[valid] - truth[valid])
    assert np.median(err) < 2e-3 and err.max() < 2e-2  # metres: within the plane's slope over a depth pixel


def test_the_nearer_surface_wins() -> None:
    K = Intrinsics(16, 12, 20.0, 20.0, 7.5, 5.5)
    depth = np.full((12, 16), 3.0)
    depth[4:8, 6:10] = 1.0  # a box in front
    shifted = make_pose(np.eye(3), np.array([-0.1, 0.0, 0.0]))  # the colour camera is 10 cm to the right
    out = align_depth_to_color(depth, K, K, shifted)
    assert out.min() >= 0 and np.isclose(out[6], 1.0).sum() == 4  # the box keeps its width, in front
    assert np.isclose(out[6, :3], 3.0).all()
