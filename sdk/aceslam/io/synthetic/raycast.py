"""Ray casting of a synthetic view (rays ``d`` with camera z = 1): the room's walls, then each box."""

from __future__ import annotations

import numpy as np

from aceslam.io.camera import Intrinsics
from aceslam.io.synthetic.scene import Box


def cast_room(o: np.ndarray, d: list[np.ndarray], room) -> tuple[np.ndarray, np.ndarray]:
    """Exit depth ``(H, W)`` float32 and face id int32 of the rays ``o + t d`` leaving the room."""
    lo, hi = np.array([-room[0] / 2, 0.0, -room[2] / 2]), np.array([room[0] / 2, room[1], room[2] / 2])
    with np.errstate(divide="ignore"):
        ts = [np.where(dk > 0, np.float32(hi[k] - o[k]), np.float32(o[k] - lo[k])) / np.abs(dk) for k, dk in enumerate(d)]
    m12 = np.minimum(ts[1], ts[2])
    fid = np.where(ts[0] <= m12, d[0] > 0, np.where(ts[1] <= ts[2], 2 + (d[1] > 0), 4 + (d[2] > 0)))
    return np.minimum(ts[0], m12), fid.astype(np.int32)


def image_rect(box: Box, R: np.ndarray, o: np.ndarray, K: Intrinsics) -> tuple[slice, slice] | None:
    """Pixel rectangle bounding the projected box; all pixels if it crosses the camera plane."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * box.half_3
    cam = (corners @ box.rotation_33.T + box.centre_3 - o) @ R
    if np.all(cam[:, 2] <= 0):
        return None
    if np.any(cam[:, 2] < 0.05):
        return slice(None), slice(None)
    u, v = cam[:, 0] / cam[:, 2] * K.fx + K.cx, cam[:, 1] / cam[:, 2] * K.fy + K.cy
    u0, u1 = max(int(u.min()), 0), min(int(np.ceil(u.max())) + 1, K.width)
    v0, v1 = max(int(v.min()), 0), min(int(np.ceil(v.max())) + 1, K.height)
    return (slice(v0, v1), slice(u0, u1)) if u0 < u1 and v0 < v1 else None


def cast_box(box: Box, first_face: int, o: np.ndarray, d, t: np.ndarray, fid: np.ndarray, rect) -> None:
    """Slab test on the pixels in ``rect``; writes depth and face id into ``t``, ``fid`` if nearer."""
    R, h = box.rotation_33, box.half_3
    d = [dk[rect] for dk in d]
    dl = [R[0, 0] * d[0] + R[2, 0] * d[2], d[1], R[0, 2] * d[0] + R[2, 2] * d[2]]  # box frame
    ol = R.T @ (o - box.centre_3)
    near, far = [], []
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            inv = np.float32(1.0) / dl[k]
            a, b = np.float32((-h[k] - ol[k]) or 1e-9) * inv, np.float32((h[k] - ol[k]) or 1e-9) * inv
            near.append(np.minimum(a, b))
            far.append(np.maximum(a, b))
    m12 = np.maximum(near[1], near[2])
    tn = np.maximum(near[0], m12)
    hit = (tn <= np.minimum(np.minimum(far[0], far[1]), far[2])) & (tn > 1e-4) & (tn < t[rect])
    if hit.any():
        face = np.where(near[0] >= m12, dl[0] < 0, np.where(near[1] >= near[2], 2 + (dl[1] < 0), 4 + (dl[2] < 0)))
        np.copyto(t[rect], tn, where=hit)
        np.copyto(fid[rect], face + first_face, where=hit)
