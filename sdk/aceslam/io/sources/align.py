"""Depth-to-colour registration: resample a depth image into another camera's pixel grid.

Each valid depth pixel is unprojected with the depth camera's pinhole intrinsics, moved into the
colour camera by ``color_from_depth`` (4x4, metres), and projected with the colour intrinsics. The
colour pixels whose centres fall inside the bounding box of the depth pixel's projected corners
receive its depth (at least the pixel nearest to the projected centre), so neither upsampling nor
a small rotation leaves holes; where several depth pixels land on one colour pixel the nearest
wins (a z-buffer). The depth written is
the point's z in the colour camera. Lens distortion is not modelled (RealSense depth streams are
distortion-free; see the bag reader for the colour stream).
"""

from __future__ import annotations

import numpy as np

from aceslam.io.camera import Intrinsics


def _pixels(p_color_N3: np.ndarray, K_color: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Colour-image coordinates ``(u, v)`` of points in the colour camera (NaN/inf behind it)."""
    z = p_color_N3[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return K_color.fx * p_color_N3[:, 0] / z + K_color.cx, K_color.fy * p_color_N3[:, 1] / z + K_color.cy


def _footprint(corners_4N: np.ndarray, centre_N: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Inclusive pixel range ``[first, last]`` of the centres within ``[min, max)`` of the corner
    coordinates, or the pixel nearest to ``centre`` when that range is empty; clipped to ``[0, size)``."""
    first = np.ceil(corners_4N.min(axis=0))
    last = np.ceil(corners_4N.max(axis=0)) - 1
    empty = last < first
    first[empty] = last[empty] = np.round(centre_N[empty])
    return np.clip(first, 0, size - 1).astype(np.int64), np.clip(last, -1, size - 1).astype(np.int64)


def align_depth_to_color(
    depth_HW: np.ndarray, K_depth: Intrinsics, K_color: Intrinsics, color_from_depth_44: np.ndarray
) -> np.ndarray:
    """Depth ``(H_d, W_d)`` float metres (0 = invalid) of the depth camera → float32 metres
    ``(K_color.height, K_color.width)`` in the colour camera's grid, 0 where no depth lands."""
    v, u = np.nonzero(depth_HW > 0)
    z = depth_HW[v, u].astype(np.float64)
    T = np.asarray(color_from_depth_44, dtype=np.float64)
    R = T[:3, :3]
    p_depth_N3 = np.stack([(u - K_depth.cx) / K_depth.fx * z, (v - K_depth.cy) / K_depth.fy * z, z], axis=1)
    p_color_N3 = p_depth_N3 @ R.T + T[:3, 3]
    z_c = p_color_N3[:, 2]
    u_c, v_c = _pixels(p_color_N3, K_color)
    # a depth pixel's corner (u ± 0.5, v ± 0.5) at the same depth is p ± z/2 (x/fx ± y/fy) in the depth camera
    step_x_N3, step_y_N3 = np.outer(z / (2 * K_depth.fx), R[:, 0]), np.outer(z / (2 * K_depth.fy), R[:, 1])
    corners = [_pixels(p_color_N3 + sx * step_x_N3 + sy * step_y_N3, K_color) for sx in (-1, 1) for sy in (-1, 1)]
    u_4N, v_4N = np.stack([c[0] for c in corners]), np.stack([c[1] for c in corners])
    W, H = K_color.width, K_color.height
    ok = (z_c > 0) & np.isfinite(u_4N.sum(0) + v_4N.sum(0) + u_c + v_c)
    ok &= (u_4N.max(0) > -0.5) & (u_4N.min(0) < W - 0.5) & (v_4N.max(0) > -0.5) & (v_4N.min(0) < H - 0.5)
    x0, x1 = _footprint(u_4N[:, ok], u_c[ok], W)
    y0, y1 = _footprint(v_4N[:, ok], v_c[ok], H)
    z_c = z_c[ok]
    zbuf = np.full((H, W), np.inf)
    for dy in range(int((y1 - y0).max(initial=-1)) + 1):
        for dx in range(int((x1 - x0).max(initial=-1)) + 1):
            sel = (y0 + dy <= y1) & (x0 + dx <= x1)
            np.minimum.at(zbuf, (y0[sel] + dy, x0[sel] + dx), z_c[sel])
    zbuf[np.isinf(zbuf)] = 0.0
    return zbuf.astype(np.float32)
