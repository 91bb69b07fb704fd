"""Camera paths of a synthetic sequence: ``world_from_cam`` at given times (seconds), smooth and seeded."""

from __future__ import annotations

import numpy as np

from aceslam.io.synthetic.config import RNG_POSES, SyntheticConfig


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
    yaw, pitch, roll = (
        np.radians(A) * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi)) for A, f in ((55, 0.13), (18, 0.25), (12, 0.3))
    )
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


def camera_poses(cfg: SyntheticConfig, t: np.ndarray) -> np.ndarray:
    """``world_from_cam`` ``(F, 4, 4)`` at times ``t`` (s) for ``cfg.trajectory``."""
    rng = np.random.default_rng([cfg.seed, RNG_POSES])
    make = {"orbit": _orbit, "sweep": _sweep, "random": _random_walk}[cfg.trajectory]
    pos, R = make(rng, t * cfg.motion_scale, cfg.room_size_m)
    T = np.tile(np.eye(4), (len(t), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, pos
    return T
