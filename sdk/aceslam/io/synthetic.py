"""Synthetic RGB-D sequences: a textured room with boxes, ray cast in numpy on the CPU.

The embedded default scene for the demo and the tests. World frame: metres, y **up**, the room
spans ``x ∈ [-X/2, X/2]``, ``y ∈ [0, Y]`` (floor at 0), ``z ∈ [-Z/2, Z/2]``. Poses are
``world_from_cam`` with OpenCV camera axes. Every face carries its own procedural texture, fixed in
world space (``texel_m`` per texel, 3 mip levels, Lambertian shading baked in). Frames are rendered
on demand and are a pure function of ``(config, index)``; depth is the camera-frame z of the hit.
"""

from __future__ import annotations

import logging
import string
import threading
import time
from dataclasses import dataclass, replace

import cv2
import numpy as np

from aceslam.io.camera import Intrinsics, RGBDFrame
from aceslam.errors import ConfigError, InputError
from aceslam.io.sequence import RGBDSequence
from aceslam.io.trajectory import Trajectory

logger = logging.getLogger(__name__)

TRAJECTORIES = ("orbit", "sweep", "random")
PERSON_HALF_3 = (0.25, 0.85, 0.2)  # the moving object: half shoulder width, height, depth (m)
CLEARANCE_M = 0.5  # minimum distance from the camera to any object, at all times
_LEVELS = 3  # mip levels
_RNG_POSES, _RNG_PERSON, _RNG_OBJECTS, _RNG_TEXTURES, _RNG_NOISE = range(5)  # independent streams


@dataclass(frozen=True)
class SyntheticConfig:
    """Scene, camera path and sensor of a synthetic sequence (world frame: module docstring).

    ``trajectory``: ``orbit`` (handheld walk around the room looking at its centre), ``sweep``
    (rotations in place, like TUM fr1/rpy) or ``random`` (smooth random walk); ``motion_scale``
    scales its speed. ``depth_noise_m``: Gaussian depth sigma at 1 m, growing as z². ``depth_max_m``
    > 0 invalidates farther depth. ``jpeg_quality`` > 0 round-trips colour through JPEG.
    ``texel_m``: texture resolution on the surfaces (~27 MB of textures at 4 mm for the default room).
    """

    seed: int = 0
    num_frames: int = 300
    fps: float = 30.0
    width: int = 640
    height: int = 480
    fx: float = 525.0
    fy: float = 525.0
    room_size_m: tuple[float, float, float] = (5.0, 3.0, 4.0)
    num_objects: int = 6
    moving_object: bool = False
    trajectory: str = "orbit"
    motion_scale: float = 1.0
    depth_noise_m: float = 0.0
    depth_max_m: float = 0.0
    jpeg_quality: int = 0
    texel_m: float = 0.004

    def __post_init__(self) -> None:
        room = tuple(self.room_size_m)
        checks = [
            (isinstance(self.seed, (int, np.integer)) and self.seed >= 0, "seed must be an int >= 0"),
            (self.num_frames >= 1 and self.fps > 0, "need num_frames >= 1 and fps > 0"),
            (min(self.width, self.height) >= 8 and min(self.fx, self.fy) > 0, "need width, height >= 8, fx, fy > 0"),
            (len(room) == 3 and 2.5 <= min(room) and max(room) <= 20, "room_size_m needs 3 sizes in [2.5, 20] m"),
            (self.trajectory in TRAJECTORIES, f"trajectory must be one of {TRAJECTORIES}"),
            (0 <= self.num_objects <= 50 and 0 < self.motion_scale <= 10, "need num_objects in [0, 50], "
             "motion_scale in (0, 10]"),
            (min(self.depth_noise_m, self.depth_max_m) >= 0, "depth_noise_m and depth_max_m must be >= 0"),
            (0 <= self.jpeg_quality <= 100 and 0.001 <= self.texel_m <= 0.05, "need jpeg_quality in [0, 100], "
             "texel_m in [0.001, 0.05] m"),
        ]
        bad = [msg for ok, msg in checks if not ok]
        if bad:
            raise ConfigError("invalid SyntheticConfig: " + "; ".join(bad))


def preset(name: str, **overrides) -> SyntheticConfig:
    """Named configs (``overrides`` replace fields): ``demo`` (static orbit, 300 frames),
    ``dynamic`` (the demo room plus a walking person), ``sweep`` (rotations in place), ``tiny``
    (30 frames at 160×120, intrinsics scaled, 1 cm texels: for tests)."""
    presets = {
        "demo": SyntheticConfig(),
        "dynamic": SyntheticConfig(moving_object=True),
        "sweep": SyntheticConfig(trajectory="sweep"),
        "tiny": SyntheticConfig(num_frames=30, width=160, height=120, fx=131.25, fy=131.25, texel_m=0.01),
    }
    if name not in presets:
        raise ConfigError(f"unknown synthetic preset {name!r}; choose from {sorted(presets)}")
    return replace(presets[name], **overrides)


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


def _box_faces(box: Box, inward: bool) -> list[tuple]:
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


def _face_coefs(faces: list[tuple], texel_m: float) -> np.ndarray:
    """``(F * L, 8)`` float32 affine maps, row ``face * L + level``: world point ``p`` → texel
    ``(col, row) = (A_u·p + b_u, A_v·p + b_v)`` at mip ``level`` (texel ``texel_m * 2**level``)."""
    rows = np.array([[*u, -u @ o, *v, -v @ o] for o, u, v, *_ in faces])
    scale = 1.0 / (texel_m * 2.0 ** np.arange(_LEVELS))
    return (rows[:, None, :] * scale[None, :, None]).reshape(-1, 8).astype(np.float32)


# ---------------------------------------------------------------- camera paths (t in seconds)
def _wave(rng, amp: float, freq_hz: float, n: int = 3):
    """A smooth random signal ``f(t_F, k=1) -> (F,)``: ``n`` sines near ``freq_hz`` (× ``k``)."""
    a = rng.uniform(0.5, 1.0, n)
    a *= amp / a.sum()
    f, ph = freq_hz * rng.uniform(0.6, 1.4, n), rng.uniform(0, 2 * np.pi, n)
    return lambda t, k=1.0: (a * np.sin(2 * np.pi * f * k * np.asarray(t)[:, None] + ph)).sum(1)


def _look(forward_F3: np.ndarray, roll_F: np.ndarray) -> np.ndarray:
    """``world_from_cam`` rotations ``(F, 3, 3)`` looking along ``forward`` (y up), then rolled."""
    z = forward_F3 / np.linalg.norm(forward_F3, axis=1, keepdims=True)
    x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    c, s, zero, one = np.cos(roll_F), np.sin(roll_F), np.zeros_like(roll_F), np.ones_like(roll_F)
    Rz = np.stack([c, -s, zero, s, c, zero, zero, zero, one], 1).reshape(-1, 3, 3)
    return np.stack([x, np.cross(z, x), z], axis=-1) @ Rz


def _yaw_pitch(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    return np.stack([np.sin(yaw) * np.cos(pitch), np.sin(pitch), np.cos(yaw) * np.cos(pitch)], 1)


def _orbit(rng, t: np.ndarray, room) -> tuple[np.ndarray, np.ndarray]:
    """Walk on an ellipse (0.3 × room) at ~0.35 m/s with hand jitter, looking near the centre."""
    X, Y, Z = room
    rx, rz = 0.3 * X, 0.3 * Z
    w = rng.uniform(0.3, 0.4) / (0.5 * (rx + rz)) * rng.choice([-1.0, 1.0])
    th = rng.uniform(0, 2 * np.pi) + w * t + _wave(rng, 0.15, 0.1)(t)
    pos = np.stack([rx * np.cos(th), 0.45 * Y + _wave(rng, 0.12, 0.08)(t), rz * np.sin(th)], 1)
    pos += np.stack([_wave(rng, 0.01, 1.2)(t) for _ in range(3)], 1)
    target = np.stack([_wave(rng, 0.4, 0.05)(t), 0.33 * Y + _wave(rng, 0.2, 0.07)(t), _wave(rng, 0.4, 0.05)(t)], 1)
    return pos, _look(target - pos, _wave(rng, np.radians(4), 0.2)(t))


def _sweep(rng, t: np.ndarray, room) -> tuple[np.ndarray, np.ndarray]:
    """Yaw/pitch/roll oscillations (peak rates ~45/30/25 °/s) with a few cm of translation."""
    X, Y, Z = room
    p0 = np.array([rng.uniform(-0.15, 0.15) * X, 0.45 * Y, rng.uniform(-0.15, 0.15) * Z])
    pos = p0 + np.stack([_wave(rng, 0.05, 0.3)(t) for _ in range(3)], 1)
    yaw, pitch, roll = (np.radians(A) * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
                        for A, f in ((55, 0.13), (18, 0.25), (12, 0.3)))
    return pos, _look(_yaw_pitch(rng.uniform(0, 2 * np.pi) + yaw, pitch), roll)


def _random_walk(rng, t: np.ndarray, room) -> tuple[np.ndarray, np.ndarray]:
    """Smooth random walk, time-scaled to ~0.35 m/s RMS (≤ 0.7) speed, ~25 °/s RMS (≤ 50) yaw rate."""
    X, Y, Z = room
    waves = [_wave(rng, X / 2 - 0.9, 0.05), _wave(rng, 0.15, 0.05), _wave(rng, Z / 2 - 0.9, 0.05)]
    yaw, pitch, roll = _wave(rng, np.radians(100), 0.03), _wave(rng, np.radians(12), 0.1), _wave(rng, np.radians(5), 0.15)
    tt = np.arange(0, 600, 1 / 30)  # rates measured on a long fixed grid: stationary statistics
    pos = lambda k, t: np.stack([wv(t, k) for wv in waves], 1) + [0.0, 0.45 * Y, 0.0]
    speed, yaw_rate = np.linalg.norm(np.diff(pos(1.0, tt), axis=0), axis=1) * 30, np.abs(np.diff(yaw(tt))) * 30
    k_pos = min(0.35 / np.sqrt(np.mean(speed**2)), 0.7 / speed.max())
    k_yaw = min(np.radians(25) / np.sqrt(np.mean(yaw_rate**2)), np.radians(50) / yaw_rate.max())
    return pos(k_pos, t), _look(_yaw_pitch(rng.uniform(0, 2 * np.pi) + yaw(t, k_yaw), pitch(t)), roll(t))


def _camera_poses(cfg: SyntheticConfig, t: np.ndarray) -> np.ndarray:
    """``world_from_cam`` ``(F, 4, 4)`` at times ``t`` (s) for ``cfg.trajectory``."""
    rng = np.random.default_rng([cfg.seed, _RNG_POSES])
    make = {"orbit": _orbit, "sweep": _sweep, "random": _random_walk}[cfg.trajectory]
    pos, R = make(rng, t * cfg.motion_scale, cfg.room_size_m)
    T = np.tile(np.eye(4), (len(t), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, pos
    return T


# ---------------------------------------------------------------- scene layout
def _person_path(cfg: SyntheticConfig, t: np.ndarray, poses: np.ndarray, K: Intrinsics):
    """Walking lane ``(A_3, B_3, period_s, phase)`` 1-3 m in front of the camera at some frame,
    ``CLEARANCE_M`` from the camera at all times, seen in ~60% of frames (best of 200), or None."""
    rng = np.random.default_rng([cfg.seed, _RNG_PERSON])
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
        yaw = _person_box(path, 0.0).yaw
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


def _person_centres(path, t_F) -> np.ndarray:
    """Centres ``(F, 3)`` of the person going back and forth along A→B (cosine gait, smooth)."""
    A, B, period, phase = path
    s = 0.5 - 0.5 * np.cos(2 * np.pi * np.asarray(t_F)[:, None] / period + phase)
    return A + s * (B - A) + [0.0, PERSON_HALF_3[1], 0.0]


def _person_box(path, t: float) -> Box:
    A, B = path[:2]
    return Box(tuple(_person_centres(path, [t])[0]), PERSON_HALF_3, float(np.arctan2(*(B - A)[[0, 2]])))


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


def _place_objects(cfg: SyntheticConfig, cams_F3: np.ndarray, keep_out: list[Box]) -> list[Box]:
    """Rejection-sample ``num_objects`` non-overlapping boxes ≥ ``CLEARANCE_M`` from the camera."""
    rng = np.random.default_rng([cfg.seed, _RNG_OBJECTS])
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


# ---------------------------------------------------------------- textures (float32 RGB, ~[0, 1])
def _fbm(rng, h: int, w: int, s: float, cells_m, amp: float, ch: int) -> np.ndarray:
    """Zero-mean multi-octave value noise ``(h, w, ch)``; octave k has cells of ``cells_m[k]`` m."""
    out = np.zeros((h, w, ch), np.float32)
    for k, cell in enumerate(cells_m):
        n = max(cell / s, 1.0)
        g = rng.random((int(h / n) + 2, int(w / n) + 2, ch), dtype=np.float32) - 0.5
        out += (amp * 0.75**k) * cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC).reshape(h, w, ch)
    return out


def _pattern(rng, h: int, w: int, s: float) -> np.ndarray:
    """A poster fill ``(h, w, 3)``: colour noise, random-width stripes, random grid, or gradient."""
    kind = rng.integers(4)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32) * s
    cuts = lambda x, lo, hi: np.searchsorted(np.cumsum(rng.uniform(lo, hi, int(x.max() / lo) + 2)), x)
    if kind in (1, 2):
        a = rng.uniform(0, np.pi)
        x = xx * np.cos(a) + yy * np.sin(a)
        cell = cuts(x - x.min(), 0.005, 0.06) if kind == 1 else cuts(yy, 0.02, 0.3) * 1000 + cuts(xx, 0.02, 0.3)
        img = rng.random((8, 3), dtype=np.float32)[(cell * 2654435761 % 2**31) % 8]  # hashed palette
    elif kind == 3:
        c0, c1, a = rng.random(3), rng.random(3), rng.uniform(0, 2 * np.pi)
        g = xx * np.cos(a) + yy * np.sin(a)
        g = ((g - g.min()) / max(np.ptp(g), 1e-6))[..., None]
        img = (c0 * (1 - g) + c1 * g).astype(np.float32)
    else:
        img = rng.random(3).astype(np.float32) + _fbm(rng, h, w, s, (0.3, 0.1, 0.03, 0.01), 0.8, 3)
    return img + _fbm(rng, h, w, s, (0.05, 0.01), 0.1, 1)


def _text(rng, img: np.ndarray, x: int, y: int, size: int, thick: int, col) -> None:
    """Random letters ``size`` texels high at ``(x, y)``, in place (cv2 text needs uint8: a mask)."""
    text = "".join(rng.choice(list(string.ascii_uppercase + string.digits), int(rng.integers(2, 9))))
    font, scale = int(rng.choice([0, 2, 3, 6])), size / 22
    (tw, th), base = cv2.getTextSize(text, font, scale, thick)
    mask = np.zeros((th + base + 2 * thick, tw + 2 * thick), np.uint8)
    cv2.putText(mask, text, (thick, th + thick), font, scale, 255, thick, cv2.LINE_AA)
    roi = img[y:y + mask.shape[0], x:x + mask.shape[1]]
    a = mask[: roi.shape[0], : roi.shape[1], None].astype(np.float32) / 255
    roi[:] = roi * (1 - a) + a * np.float32(col)


def _decorate(rng, img: np.ndarray, s: float, n: int) -> None:
    """Draw ``n`` posters, blobs, text and scribbles in place (sizes in metres)."""
    h, w = img.shape[:2]
    px = lambda m: max(1, int(m / s))
    for _ in range(n):
        kind, col = rng.choice(4, p=[0.35, 0.3, 0.2, 0.15]), tuple(float(c) for c in rng.random(3))
        x, y = int(rng.integers(w)), int(rng.integers(h))
        if kind == 0:
            ph, pw = min(px(rng.uniform(0.1, 0.9)), h - 1), min(px(rng.uniform(0.1, 0.9)), w - 1)
            y, x = min(y, h - ph), min(x, w - pw)
            img[y:y + ph, x:x + pw] = _pattern(rng, ph, pw, s)
            cv2.rectangle(img, (x, y), (x + pw - 1, y + ph - 1), col, px(rng.uniform(0.005, 0.03)))
        elif kind == 1:
            axes = (px(rng.uniform(0.02, 0.3)), px(rng.uniform(0.02, 0.3)))
            cv2.ellipse(img, (x, y), axes, float(rng.uniform(0, 180)), 0, 360, col, -1, cv2.LINE_AA)
        elif kind == 2:
            _text(rng, img, x, y, px(rng.uniform(0.03, 0.15)), px(rng.uniform(0.004, 0.02)), col)
        else:
            steps = rng.normal(0, px(0.15), (int(rng.integers(3, 7)), 2))
            pts = (np.array([x, y]) + np.cumsum(steps, 0)).astype(np.int32)
            cv2.polylines(img, [pts], False, col, px(rng.uniform(0.005, 0.03)), cv2.LINE_AA)


def _planks(rng, img: np.ndarray, s: float) -> None:
    """Wooden floor, in place: rows of random width, staggered planks of random length and tint."""
    h, w = img.shape[:2]
    y = 0
    while y < h:
        ph = max(2, int(rng.uniform(0.1, 0.22) / s))
        ends = (np.cumsum(rng.uniform(0.4, 1.6, int(w * s / 0.4) + 2)) / s).astype(int) - int(rng.integers(int(0.8 / s)))
        tint = rng.uniform(0.7, 1.2, (len(ends) + 1, 3)).astype(np.float32)
        img[y:y + ph] *= tint[np.searchsorted(ends, np.arange(w))][None]
        img[y:y + ph, np.clip(ends, 0, w - 1)] *= 0.5
        img[y] *= 0.5
        y += ph
    grain = rng.random((max(2, int(h * s / 0.01)), max(2, int(w * s / 0.3))), dtype=np.float32)
    img *= 0.85 + 0.3 * cv2.resize(grain, (w, h), interpolation=cv2.INTER_CUBIC)[..., None]


def _surface_texture(rng, face: tuple, s: float, kind: str) -> np.ndarray:
    """Texture ``(h, w, 3)`` of a face (rows along ``v``): base colour, large-scale colour and
    brightness drift, grain, decorations. ``kind``: wall, floor, ceiling, object or person."""
    w, h = max(2, int(np.ceil(face[4] / s))), max(2, int(np.ceil(face[5] / s)))
    pale = kind in ("wall", "ceiling")
    base = (0.55 + 0.4 * rng.random(3) if pale else 0.15 + 0.7 * rng.random(3)).astype(np.float32)
    img = base + _fbm(rng, h, w, s, (1.5, 0.6), 0.2, 3) + _fbm(rng, h, w, s, (1.0, 0.4), 0.2, 1)
    if kind == "floor" and rng.random() < 0.6:
        _planks(rng, img, s)
    img += _fbm(rng, h, w, s, (0.2, 0.06, 0.02, 0.008), 0.16 if pale else 0.2, 1)
    density = {"wall": 2.0, "floor": 0.6, "ceiling": 0.4}.get(kind, 6.0)  # per m²
    _decorate(rng, img, s, max(1, int(rng.poisson(density * face[4] * face[5]))))
    if kind == "person" and abs(face[3][1]) < 0.5:  # face/skin band on top, dark trousers below
        img[: int(0.25 / s)] = 0.6 * img[: int(0.25 / s)] + np.float32([0.34, 0.26, 0.2])
        img[int(0.9 / s):] *= 0.35
    return img


def _bake_shading(img: np.ndarray, face: tuple, s: float, light_3: np.ndarray) -> np.ndarray:
    """``img`` times ambient + a point light with falloff + a directional light from above."""
    o, u, v, n, su, sv = face
    h, w = img.shape[:2]
    gu, gv = np.meshgrid(np.linspace(0, su, max(2, w // 16)), np.linspace(0, sv, max(2, h // 16)))
    to_l = light_3 - (o + gu[..., None] * u + gv[..., None] * v)
    dist = np.linalg.norm(to_l, axis=-1)
    shade = 0.45 + 0.5 * np.maximum(to_l @ n / dist, 0) / (1 + 0.08 * dist**2) + 0.2 * max(n @ [0.27, 0.9, 0.35], 0)
    return img * cv2.resize(shade.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)[..., None]


def _atlas(textures: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Mip levels of all uint8 textures packed as one ``(M, 3)`` array, and an int32 ``(F * L, 3)``
    table ``(offset, width, height)`` with row ``face * L + level``."""
    chunks, table, off = [], [], 0
    for img in textures:
        for _ in range(_LEVELS):
            chunks.append(img.reshape(-1, 3))
            table.append((off, img.shape[1], img.shape[0]))
            off += img.shape[0] * img.shape[1]
            size = ((img.shape[1] + 1) // 2, (img.shape[0] + 1) // 2)
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA).reshape(size[1], size[0], 3)
    return np.concatenate(chunks), np.asarray(table, np.int32)


# ---------------------------------------------------------------- ray casting (d: camera z = 1)
def _cast_room(o: np.ndarray, d: list[np.ndarray], room) -> tuple[np.ndarray, np.ndarray]:
    """Exit depth ``(H, W)`` float32 and face id int32 of the rays ``o + t d`` leaving the room."""
    lo, hi = np.array([-room[0] / 2, 0.0, -room[2] / 2]), np.array([room[0] / 2, room[1], room[2] / 2])
    with np.errstate(divide="ignore"):
        ts = [np.where(dk > 0, np.float32(hi[k] - o[k]), np.float32(o[k] - lo[k])) / np.abs(dk) for k, dk in enumerate(d)]
    m12 = np.minimum(ts[1], ts[2])
    fid = np.where(ts[0] <= m12, d[0] > 0, np.where(ts[1] <= ts[2], 2 + (d[1] > 0), 4 + (d[2] > 0)))
    return np.minimum(ts[0], m12), fid.astype(np.int32)


def _image_rect(box: Box, R: np.ndarray, o: np.ndarray, K: Intrinsics) -> tuple[slice, slice] | None:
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


def _cast_box(box: Box, first_face: int, o: np.ndarray, d, t: np.ndarray, fid: np.ndarray, rect) -> None:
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


class SyntheticSequence(RGBDSequence):
    """A synthetic RGB-D sequence of a textured room (world frame: see the module docstring).

    ``frame(i)`` renders on demand. Textures are generated on the first frame and kept (~27 MB at
    4 mm texels); nothing else big is cached. ``objects``: the static boxes; ``moving_box(i)``: the
    walking person at frame ``i`` or None. The static layout ignores ``moving_object``, so the
    static and dynamic configs of one seed render the same images except where the person is.
    """

    def __init__(self, config: SyntheticConfig = SyntheticConfig()) -> None:
        self.config = cfg = config
        self.name = f"synthetic-{cfg.trajectory}{'-dyn' if cfg.moving_object else ''}-s{cfg.seed}"
        self._K = Intrinsics(cfg.width, cfg.height, cfg.fx, cfg.fy, (cfg.width - 1) / 2, (cfg.height - 1) / 2)
        self._t = np.arange(cfg.num_frames) / cfg.fps
        self._poses = _camera_poses(cfg, self._t)
        self._path = _person_path(cfg, self._t, self._poses, self._K)
        keep_out = []  # the person's whole lane, whether or not the person is shown
        if self._path is not None:
            A, B = self._path[:2]
            half = (PERSON_HALF_3[0] + 0.1, PERSON_HALF_3[1], np.linalg.norm(B - A) / 2 + PERSON_HALF_3[2] + 0.1)
            keep_out = [Box(tuple((A + B) / 2 + [0, PERSON_HALF_3[1], 0]), half, _person_box(self._path, 0).yaw)]
        self.objects: tuple[Box, ...] = tuple(_place_objects(cfg, self._poses[:, :3, 3], keep_out))
        room = Box((0.0, cfg.room_size_m[1] / 2, 0.0), tuple(np.divide(cfg.room_size_m, 2)))
        self._faces = _box_faces(room, inward=True) + [f for b in self.objects for f in _box_faces(b, False)]
        self._coefs = _face_coefs(self._faces, cfg.texel_m)
        self._ru = ((np.arange(cfg.width) - self._K.cx) / cfg.fx).astype(np.float32)
        self._rv = ((np.arange(cfg.height) - self._K.cy) / cfg.fy).astype(np.float32)
        self._atlas: tuple[np.ndarray, np.ndarray] | None = None
        self._lock = threading.Lock()

    @property
    def intrinsics(self) -> Intrinsics:
        return self._K

    @property
    def timestamps_F(self) -> np.ndarray:
        return self._t.copy()

    @property
    def ground_truth(self) -> Trajectory:
        return Trajectory(self._t.copy(), self._poses.copy())

    def moving_box(self, i: int) -> Box | None:
        """The moving object at frame ``i`` (a world box), or None when there is none."""
        if not self.config.moving_object or self._path is None:
            return None
        return _person_box(self._path, float(self._t[i]))

    def frame(self, i: int) -> RGBDFrame:
        """Frame ``i``: ``rgb_HW3`` uint8 RGB, ``depth_HW`` float32 camera-z metres (0 invalid)."""
        if not 0 <= i < len(self._t):
            raise InputError(f"frame index {i} out of range [0, {len(self._t)})")
        cfg = self.config
        rgb, depth = self._render(self._poses[i], self.moving_box(i))
        if cfg.depth_noise_m > 0:
            noise = np.random.default_rng([cfg.seed, _RNG_NOISE, i]).standard_normal(depth.shape, np.float32)
            depth = np.maximum(depth + noise * np.float32(cfg.depth_noise_m) * depth**2, 0)
        if cfg.depth_max_m > 0:
            depth[depth > cfg.depth_max_m] = 0.0
        if cfg.jpeg_quality > 0:
            _, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
            rgb = np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])
        return RGBDFrame(i, float(self._t[i]), rgb, depth)

    def _textures(self) -> tuple[np.ndarray, np.ndarray]:
        """The texture atlas and its table (see ``_atlas``), generated once from the seed."""
        with self._lock:
            if self._atlas is None:
                t0, cfg = time.perf_counter(), self.config
                rng = np.random.default_rng([cfg.seed, _RNG_TEXTURES])
                X, Y, Z = cfg.room_size_m
                light = np.array([rng.uniform(-0.2, 0.2) * X, Y - 0.2, rng.uniform(-0.2, 0.2) * Z])
                kinds = ["wall", "wall", "floor", "ceiling", "wall", "wall"] + ["object"] * 6 * len(self.objects)
                faces = self._faces + (_box_faces(_person_box(self._path, 0), False) if self._path else [])
                kinds += ["person"] * (len(faces) - len(kinds))
                texs = [_bake_shading(_surface_texture(rng, f, cfg.texel_m, k), f, cfg.texel_m, light)
                        for f, k in zip(faces, kinds)]
                self._atlas = _atlas([(np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8) for x in texs])
                logger.debug("synthetic textures: %d faces, %.1f MB, %.2f s", len(faces),
                             self._atlas[0].nbytes / 1e6, time.perf_counter() - t0)
            return self._atlas

    def _render(self, T: np.ndarray, mover: Box | None) -> tuple[np.ndarray, np.ndarray]:
        """Ray cast the view of ``world_from_cam`` ``T``: ``(rgb_HW3 uint8, depth_HW float32 m)``."""
        atlas, table = self._textures()
        K, R, o = self._K, T[:3, :3], T[:3, 3]
        Rf = R.astype(np.float32)
        d = [Rf[k, 0] * self._ru[None, :] + (Rf[k, 1] * self._rv[:, None] + Rf[k, 2]) for k in range(3)]
        t, fid = _cast_room(o, d, self.config.room_size_m)
        boxes, coefs = list(self.objects), self._coefs
        if mover is not None:
            boxes.append(mover)
            coefs = np.concatenate([coefs, _face_coefs(_box_faces(mover, False), self.config.texel_m)])
        for b, box in enumerate(boxes):
            if (rect := _image_rect(box, R, o, K)) is not None:
                _cast_box(box, 6 + 6 * b, o, d, t, fid, rect)
        p = [np.float32(o[k]) + t * d[k] for k in range(3)]  # world hit points
        z1 = np.float32(1.2 * K.fx * self.config.texel_m)  # depth where a pixel covers 1.2 texels
        key = fid * _LEVELS + (t > z1) + (t > 2 * z1)
        c = np.take(coefs, key, axis=0)  # (H, W, 8); np.take is ~4x faster than fancy indexing
        off, w, h = np.moveaxis(np.take(table, key, axis=0), -1, 0)
        col = np.clip((c[..., 0] * p[0] + c[..., 1] * p[1] + c[..., 2] * p[2] + c[..., 3]).astype(np.int32), 0, w - 1)
        row = np.clip((c[..., 4] * p[0] + c[..., 5] * p[1] + c[..., 6] * p[2] + c[..., 7]).astype(np.int32), 0, h - 1)
        return np.take(atlas, off + row * w + col, axis=0), t
