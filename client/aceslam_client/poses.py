"""``world_from_cam`` poses in the conventions of AR engines, and the small algebra an AR app needs.

The server and the SDK speak **OpenCV**: camera x right, y down, z forward; the map's world frame
is the first mapped camera, with the same axes; right-handed; metres. Engines differ:

* **OpenGL / ARKit / ARCore** (``"opengl"``, alias ``"arkit"``): camera x right, y up, z back
  (the camera looks along −z); right-handed.
* **Unity** (``"unity"``): camera x right, y up, z forward; **left-handed**.

A conversion changes both the camera axes and the world axes with the same axis flip ``F``
(OpenGL: ``diag(1, −1, −1)``, Unity: ``diag(1, −1, 1)``), so ``world'_from_cam' = F · T · F``
(``F`` is its own inverse). The map's world is thereby re-expressed in the engine's axes: the first
mapped camera is still the identity. For Unity ``F`` is a reflection (the handedness change): the
result is a proper rotation in Unity's left-handed coordinates, as ``Matrix4x4.TRS`` expects.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from .geometry import invert_pose, matrix_to_quat_xyzw

Convention = Literal["opencv", "opengl", "arkit", "unity"]

_FLIPS: dict[str, np.ndarray] = {
    "opencv": np.diag([1.0, 1.0, 1.0, 1.0]),
    "opengl": np.diag([1.0, -1.0, -1.0, 1.0]),
    "arkit": np.diag([1.0, -1.0, -1.0, 1.0]),
    "unity": np.diag([1.0, -1.0, 1.0, 1.0]),
}


def _flip(convention: str) -> np.ndarray:
    try:
        return _FLIPS[convention]
    except KeyError:
        raise ValueError(f"unknown pose convention {convention!r}; choose from {sorted(_FLIPS)}") from None


def _pose(T_44: np.ndarray) -> np.ndarray:
    T = np.asarray(T_44, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"a pose must be a finite 4x4 matrix, got shape {T.shape}")
    return T


def convert_pose(world_from_cam_44: np.ndarray, src: Convention, dst: Convention) -> np.ndarray:
    """``world_from_cam`` 4×4 in convention ``src`` → the same pose in convention ``dst``."""
    T = _pose(world_from_cam_44)
    to_cv = _flip(src)
    from_cv = _flip(dst)
    return from_cv @ (to_cv @ T @ to_cv) @ from_cv


def opencv_to_opengl(world_from_cam_44: np.ndarray) -> np.ndarray:
    """OpenCV → OpenGL/ARKit (y up, z back)."""
    return convert_pose(world_from_cam_44, "opencv", "opengl")


def opengl_to_opencv(world_from_cam_44: np.ndarray) -> np.ndarray:
    """OpenGL/ARKit (y up, z back) → OpenCV."""
    return convert_pose(world_from_cam_44, "opengl", "opencv")


def opencv_to_unity(world_from_cam_44: np.ndarray) -> np.ndarray:
    """OpenCV → Unity (left-handed, y up, z forward)."""
    return convert_pose(world_from_cam_44, "opencv", "unity")


def unity_to_opencv(world_from_cam_44: np.ndarray) -> np.ndarray:
    """Unity (left-handed, y up, z forward) → OpenCV."""
    return convert_pose(world_from_cam_44, "unity", "opencv")


def convert_point(point_3: np.ndarray, src: Convention, dst: Convention) -> np.ndarray:
    """A world point (metres) from the axes of ``src`` to those of ``dst``."""
    p = np.asarray(point_3, dtype=np.float64)
    return _flip(dst)[:3, :3] @ (_flip(src)[:3, :3] @ p)


def unity_position_rotation(world_from_cam_44: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An OpenCV pose as Unity's ``transform.position`` (x, y, z) and ``transform.rotation``
    quaternion (x, y, z, w), ready for ``new Vector3(...)`` / ``new Quaternion(...)``."""
    T = opencv_to_unity(world_from_cam_44)
    return T[:3, 3].copy(), matrix_to_quat_xyzw(T[:3, :3])


def column_major(world_from_cam_44: np.ndarray) -> list[float]:
    """16 floats in column-major order (``simd_float4x4`` / ``GLKMatrix4`` / Unity ``Matrix4x4`` layout)."""
    return _pose(world_from_cam_44).T.reshape(-1).tolist()


def invert(a_from_b_44: np.ndarray) -> np.ndarray:
    """``b_from_a`` of a rigid transform (exact: transpose of the rotation)."""
    return invert_pose(_pose(a_from_b_44))


def map_from_local(map_from_cam_44: np.ndarray, local_from_cam_44: np.ndarray) -> np.ndarray:
    """The transform from an AR session's local world to the map's world, from one frame posed
    in both (``map_from_cam`` by relocalization, ``local_from_cam`` by the device's tracking)."""
    return _pose(map_from_cam_44) @ invert(local_from_cam_44)


def transform_point(a_from_b_44: np.ndarray, point_b_3: np.ndarray) -> np.ndarray:
    """A point in frame b → frame a (metres)."""
    T = _pose(a_from_b_44)
    return T[:3, :3] @ np.asarray(point_b_3, dtype=np.float64) + T[:3, 3]
