"""Rigid-body and camera geometry in numpy, shared by the light client, the server and the SDK.

Poses are ``world_from_cam`` style 4×4 float64 matrices, ``p_world = T[:3, :3] @ p_cam + T[:3, 3]``
(metres, OpenCV camera axes: x right, y down, z forward). Quaternions are scalar-last
``(qx, qy, qz, qw)`` as in the TUM format and the localize response.

numpy only at import time: OpenCV is imported by :func:`unproject` for distorted cameras alone, so
the wire protocol (which needs the quaternion) stays numpy + pydantic. The SDK re-exports these
from ``aceslam.geometry`` next to its torch versions.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

#: descriptor stride of the dense extractors, pixels of the resized image
CELL = 8


class Pinhole(Protocol):
    """Intrinsics in pixels: the client's ``CameraModel`` and the SDK's ``Intrinsics`` both fit."""

    @property
    def fx(self) -> float: ...
    @property
    def fy(self) -> float: ...
    @property
    def cx(self) -> float: ...
    @property
    def cy(self) -> float: ...
    @property
    def dist(self) -> tuple[float, ...]: ...  # OpenCV (k1, k2, p1, p2[, k3]) or empty

    @property
    def K_33(self) -> np.ndarray: ...


def quat_xyzw_to_matrix(q_4: np.ndarray) -> np.ndarray:
    """Quaternion(s) ``(..., 4)`` scalar-last (normalised here) → rotation matrices ``(..., 3, 3)``."""
    q = np.asarray(q_4, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat_xyzw(R_33: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` → unit quaternion ``(4,)`` scalar-last with ``qw >= 0``.

    Shepperd's method: the branch of the largest diagonal term keeps the square root away from 0.
    """
    R = np.asarray(R_33, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 1e-12))
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(max(1.0 + R[1, 1] - R[0, 0] - R[2, 2], 1e-12))
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(max(1.0 + R[2, 2] - R[0, 0] - R[1, 1], 1e-12))
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q_4 = np.asarray(q, dtype=np.float64)
    q_4 /= np.linalg.norm(q_4)
    return -q_4 if q_4[3] < 0 else q_4


def make_pose(R_33: np.ndarray, t_3: np.ndarray) -> np.ndarray:
    """4×4 rigid transform from a rotation ``(3, 3)`` and a translation ``(3,)`` (metres)."""
    T = np.eye(4)
    T[:3, :3] = R_33
    T[:3, 3] = t_3
    return T


def invert_pose(T_44: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4×4 transform (``cam_from_world`` from ``world_from_cam``); exact: Rᵀ."""
    R, t = T_44[:3, :3], T_44[:3, 3]
    return make_pose(R.T, -R.T @ t)


def transform_points(T_44: np.ndarray, points_N3: np.ndarray) -> np.ndarray:
    """Points ``(N, 3)`` in frame b → frame a, for ``T_44`` = ``a_from_b``."""
    return points_N3 @ T_44[:3, :3].T + T_44[:3, 3]


def unproject(pixels_N2: np.ndarray, depth_N: np.ndarray, camera: Pinhole) -> np.ndarray:
    """Pixels (x, y) + depth (metres along z) → camera-frame points ``(N, 3)`` float32.

    Undistorts with OpenCV when the camera has non-zero distortion coefficients.
    """
    if any(abs(d) > 0.0 for d in camera.dist):
        import cv2  # only here: the protocol and pose helpers need numpy alone

        pts = cv2.undistortPoints(
            pixels_N2.reshape(-1, 1, 2).astype(np.float64), camera.K_33, np.asarray(camera.dist, np.float64)
        ).reshape(-1, 2)
    else:
        pts = np.stack([(pixels_N2[:, 0] - camera.cx) / camera.fx, (pixels_N2[:, 1] - camera.cy) / camera.fy], axis=1)
    return np.concatenate([pts * depth_N[:, None], depth_N[:, None]], axis=1).astype(np.float32)


def cell_centres(gh: int, gw: int) -> np.ndarray:
    """Resized-image pixel (x, y) of every descriptor cell of a ``gh × gw`` grid, row-major
    ``(gh·gw, 2)`` float32: cell ``(i, j)`` sits at ``(8j + 3.5, 8i + 3.5)``."""
    ys, xs = np.meshgrid(np.arange(gh), np.arange(gw), indexing="ij")
    return (np.stack([xs.reshape(-1), ys.reshape(-1)], axis=1) * CELL + 3.5).astype(np.float32)
