"""The world of a synthetic sequence: boxes and their textured faces, object placement, the people's lanes.

World frame: metres, y up, floor at y = 0 (see :mod:`aceslam.io.synthetic`). A face is
``(origin_3, u_3, v_3, normal_3, size_u, size_v)``; texture coordinates are affine in the world
point (:func:`face_coefs`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from aceslam.io.camera import Intrinsics
from aceslam.io.synthetic.config import (
    CLEARANCE_M,
    LEVELS,
    PERSON_HALF_3,
    RNG_OBJECTS,
    RNG_PERSON,
    RNG_WALKERS,
    SyntheticConfig,
)

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Box:
    """A world box: centre and half sizes in metres, rotated by ``yaw`` radians about world +y."""

    centre_3: tuple[float, float, float]
    half_3: tuple[float, float, float]
    yaw: float = 0.0

    @property
    def rotation_33(self) -> np.ndarray:
        """``world_from_box`` rotation (box axis k is column k)."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])

    def distance_to(self, points_N3: np.ndarray) -> np.ndarray:
        """Distances ``(N,)`` in metres (0 inside) from world points ``(N, 3)`` to the box."""
        local = (np.asarray(points_N3) - self.centre_3) @ self.rotation_33
        return np.linalg.norm(np.maximum(np.abs(local) - self.half_3, 0.0), axis=1)


def _overlap(a: Box, b: Box, margin: float = 0.05) -> bool:
    """Whether two yawed boxes grown by ``margin`` intersect (y interval, then 2-D separating axes)."""
    d = np.subtract(b.centre_3, a.centre_3)
    if abs(d[1]) >= a.half_3[1] + b.half_3[1] + margin:
        return False
    Ra, Rb = a.rotation_33, b.rotation_33
    for ax in (Ra[:, 0], Ra[:, 2], Rb[:, 0], Rb[:, 2]):
        r = sum(abs(ax @ R[:, k]) * box.half_3[k] for box, R in ((a, Ra), (b, Rb)) for k in (0, 2))
        if abs(d @ ax) >= r + margin:
            return False
    return True


def box_faces(box: Box, inward: bool) -> list[tuple]:
    """Faces in cast order ``2 * axis + side`` (side 0 at -half): ``(origin_3, u_3, v_3, normal_3,
    size_u, size_v)``; the normal faces the viewer, ``v`` points down on vertical faces."""
    R, c, h = box.rotation_33, np.asarray(box.centre_3), np.asarray(box.half_3)
    faces = []
    for a in range(3):
        for sign in (-1.0, 1.0):
            n = R[:, a] * (-sign if inward else sign)
            v = np.array([0.0, -1.0, 0.0]) if abs(n[1]) < 0.5 else R[:, 2]
            u = np.cross(v, -n)  # (u, v, -n) right-handed: texture not mirrored seen from the viewer
            su, sv = (2 * np.sum(np.abs(R.T @ w) * h) for w in (u, v))
            faces.append((c + sign * h[a] * R[:, a] - su / 2 * u - sv / 2 * v, u, v, n, su, sv))
    return faces


def face_coefs(faces: list[tuple], texel_m: float) -> np.ndarray:
    """``(F * L, 8)`` float32 affine maps, row ``face * L + level``: world point ``p`` → texel
    ``(col, row) = (A_u·p + b_u, A_v·p + b_v)`` at mip ``level`` (texel ``texel_m * 2**level``)."""
    rows = np.array([[*u, -u @ o, *v, -v @ o] for o, u, v, *_ in faces])
    scale = 1.0 / (texel_m * 2.0 ** np.arange(LEVELS))
    return (rows[:, None, :] * scale[None, :, None]).reshape(-1, 8).astype(np.float32)


def person_path(cfg: SyntheticConfig, t: np.ndarray, poses: np.ndarray, K: Intrinsics):
    """Walking lane ``(A_3, B_3, period_s, phase)`` 1-3 m in front of the camera at some frame,
    ``CLEARANCE_M`` from the camera at all times, seen in ~60% of frames (best of 200), or None."""
    rng = np.random.default_rng([cfg.seed, RNG_PERSON])
    lim = np.array([cfg.room_size_m[0], cfg.room_size_m[2]]) / 2 - 0.45
    best, best_score = None, np.inf
    for _ in range(200):
        f = int(rng.integers(len(poses)))
        ahead = poses[f, [0, 2], 2] / max(np.linalg.norm(poses[f, [0, 2], 2]), 1e-6)
        mid = np.clip(poses[f, [0, 2], 3] + rng.uniform(1.0, 3.0) * ahead, 0.5 - lim, lim - 0.5)
        d = np.array([np.cos(a := rng.uniform(0, np.pi)), np.sin(a)])
        half = min(np.min((lim - np.abs(mid)) / np.maximum(np.abs(d), 1e-6)), 1.8)
        if half < 0.5:
            continue
        A, B = (np.array([m[0], 0.0, m[1]]) for m in (mid - half * d, mid + half * d))
        path = (A, B, np.pi * 2 * half / 1.2, rng.uniform(0, 2 * np.pi))  # peak speed 1.2 m/s
        centres = _person_centres(path, t)
        yaw = person_box(path, 0.0).yaw
        if Box((0.0, 0.0, 0.0), PERSON_HALF_3, yaw).distance_to(poses[:, :3, 3] - centres).min() < CLEARANCE_M:
            continue
        c_cam = np.einsum("fji,fj->fi", poses[:, :3, :3], centres - poses[:, :3, 3])
        uv = c_cam[:, :2] / np.maximum(c_cam[:, 2:], 1e-6) * [K.fx, K.fy]
        seen = (c_cam[:, 2] > 0.5) & (np.abs(uv) < [0.45 * K.width, 0.45 * K.height]).all(1)
        if abs(seen.mean() - 0.6) < best_score:
            best, best_score = path, abs(seen.mean() - 0.6)
    if cfg.moving_object and best is None:
        logger.warning("synthetic: no clear lane for the moving object; it is left out")
    elif cfg.moving_object and best_score > 0.35:
        logger.warning("synthetic: moving object visible in only %.0f%% of frames", 100 * (0.6 - best_score))
    return best


def walker_paths(cfg: SyntheticConfig, t: np.ndarray, poses: np.ndarray) -> list[tuple]:
    """``cfg.walkers`` crossings ``(A_3, B_3, t_start_s, duration_s)``: walker ``k`` walks once
    from A to B across the camera's view, passing 0.8–1.8 m ahead of the camera at a frame spread
    over the sequence, at 0.8–1.4 m/s, and is gone before and after; never within ``CLEARANCE_M``
    of the camera (lanes that would be are redrawn, 100 tries)."""
    rng = np.random.default_rng([cfg.seed, RNG_WALKERS])
    lim = np.array([cfg.room_size_m[0], cfg.room_size_m[2]]) / 2 - PERSON_HALF_3[0] - 0.05
    walks: list[tuple] = []
    for k in range(cfg.walkers):
        for _ in range(100):
            f = int(np.clip((k + rng.uniform(0.2, 0.8)) / cfg.walkers * len(poses), 0, len(poses) - 1))
            ahead = poses[f, [0, 2], 2] / max(np.linalg.norm(poses[f, [0, 2], 2]), 1e-6)
            mid = poses[f, [0, 2], 3] + rng.uniform(0.8, 1.8) * ahead
            if np.any(np.abs(mid) > lim - 0.3):
                continue
            across = np.array([-ahead[1], ahead[0]]) * rng.choice([-1.0, 1.0])
            half = min(float(np.min((lim - np.abs(mid)) / np.maximum(np.abs(across), 1e-6))), rng.uniform(1.0, 1.8))
            A, B = (np.array([m[0], 0.0, m[1]]) for m in (mid - half * across, mid + half * across))
            duration = 2 * half / rng.uniform(0.8, 1.4)
            walk = (A, B, float(t[f]) - duration / 2, duration)
            boxes = [(i, b) for i in range(len(t)) if (b := walker_box(walk, float(t[i]))) is not None]
            if all(b.distance_to(poses[i : i + 1, :3, 3])[0] >= CLEARANCE_M for i, b in boxes):
                walks.append(walk)
                break
        else:
            logger.warning("synthetic: no clear lane for walker %d; it is left out", k)
    return walks


def walker_box(walk, t: float) -> Box | None:
    """Where walker ``walk`` (:func:`walker_paths`) is at time ``t``, or None outside its crossing."""
    s = (t - walk[2]) / walk[3]
    return walker_at(walk, s) if 0.0 <= s <= 1.0 else None


def walker_at(walk, s: float) -> Box:
    """Walker ``walk``'s box at the share ``s`` (0–1) of its crossing from A to B."""
    A, B = walk[:2]
    return Box(tuple(A + s * (B - A) + [0.0, PERSON_HALF_3[1], 0.0]), PERSON_HALF_3, _lane_yaw(A, B))


def _lane_yaw(A_3: np.ndarray, B_3: np.ndarray) -> float:
    """Yaw (radians about +y) of a person walking from A to B: shoulders across the lane."""
    return float(np.arctan2(*(B_3 - A_3)[[0, 2]]))


def lane_box(path) -> Box:
    """The whole lane ``A → B`` a person walks (with 10 cm to spare): static objects keep out of it."""
    A, B = path[:2]
    half = (PERSON_HALF_3[0] + 0.1, PERSON_HALF_3[1], float(np.linalg.norm(B - A)) / 2 + PERSON_HALF_3[2] + 0.1)
    return Box(tuple((A + B) / 2 + [0, PERSON_HALF_3[1], 0]), half, _lane_yaw(A, B))


def _person_centres(path, t_F) -> np.ndarray:
    """Centres ``(F, 3)`` of the person going back and forth along A→B (cosine gait, smooth)."""
    A, B, period, phase = path
    s = 0.5 - 0.5 * np.cos(2 * np.pi * np.asarray(t_F)[:, None] / period + phase)
    return A + s * (B - A) + [0.0, PERSON_HALF_3[1], 0.0]


def person_box(path, t: float) -> Box:
    A, B = path[:2]
    return Box(tuple(_person_centres(path, [t])[0]), PERSON_HALF_3, _lane_yaw(A, B))


def _random_box(rng, room) -> Box:
    """A floor box, a cabinet against a wall, or a wall-mounted shelf/frame, inside the room."""
    X, Y, Z = room
    kind = rng.choice(3, p=[0.4, 0.35, 0.25])
    if kind == 0:
        hx, hy, hz = rng.uniform(0.15, 0.5), rng.uniform(0.15, 0.65), rng.uniform(0.15, 0.5)
        r = np.hypot(hx, hz)
        c = (rng.uniform(-X / 2 + r, X / 2 - r), hy, rng.uniform(-Z / 2 + r, Z / 2 - r))
        return Box(c, (hx, hy, hz), float(rng.choice([0.0, rng.uniform(0, np.pi)])))
    hw, hd = rng.uniform(0.25, 0.75), rng.uniform(0.12, 0.25) if kind == 1 else rng.uniform(0.015, 0.12)
    hy = rng.uniform(0.2, 1.0) if kind == 1 else rng.uniform(0.1, 0.4)
    y = hy if kind == 1 else rng.uniform(0.8 + hy, Y - 0.3 - hy)
    wall, s = rng.integers(2), rng.choice([-1.0, 1.0])
    if wall == 0:
        return Box((s * (X / 2 - hd), y, rng.uniform(-Z / 2 + hw, Z / 2 - hw)), (hd, hy, hw))
    return Box((rng.uniform(-X / 2 + hw, X / 2 - hw), y, s * (Z / 2 - hd)), (hw, hy, hd))


def place_objects(cfg: SyntheticConfig, cams_F3: np.ndarray, keep_out: list[Box]) -> list[Box]:
    """Rejection-sample ``num_objects`` non-overlapping boxes ≥ ``CLEARANCE_M`` from the camera."""
    rng = np.random.default_rng([cfg.seed, RNG_OBJECTS])
    boxes: list[Box] = []
    for _ in range(100 * cfg.num_objects):
        if len(boxes) == cfg.num_objects:
            break
        b = _random_box(rng, cfg.room_size_m)
        if b.distance_to(cams_F3).min() >= CLEARANCE_M and not any(_overlap(b, o) for o in boxes + keep_out):
            boxes.append(b)
    if len(boxes) < cfg.num_objects:
        logger.warning("synthetic: placed %d of %d objects", len(boxes), cfg.num_objects)
    return boxes
