"""Trajectories: timestamped ``world_from_cam`` poses, TUM text format read/write, association."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aceslam.errors import InputError
from aceslam.geometry import make_pose, matrix_to_quat_xyzw, quat_xyzw_to_matrix


@dataclass(frozen=True)
class Trajectory:
    """Poses ``world_from_cam_F44`` (camera-to-world, metres) at ``timestamps_F`` (seconds)."""

    timestamps_F: np.ndarray
    world_from_cam_F44: np.ndarray

    def __post_init__(self) -> None:
        if self.timestamps_F.ndim != 1 or self.world_from_cam_F44.shape != (len(self.timestamps_F), 4, 4):
            raise InputError(f"trajectory shapes mismatch: {self.timestamps_F.shape} vs {self.world_from_cam_F44.shape}")

    def __len__(self) -> int:
        return len(self.timestamps_F)

    @property
    def positions_F3(self) -> np.ndarray:
        return self.world_from_cam_F44[:, :3, 3]

    def pose_near(self, t: float, max_dt: float) -> np.ndarray | None:
        """Pose whose timestamp is nearest to ``t`` if within ``max_dt`` seconds, else None."""
        if len(self) == 0:
            return None
        i = int(np.argmin(np.abs(self.timestamps_F - t)))
        return self.world_from_cam_F44[i] if abs(self.timestamps_F[i] - t) <= max_dt else None


def associate(t_a: np.ndarray, t_b: np.ndarray, max_dt: float) -> list[tuple[int, int]]:
    """Greedy one-to-one nearest-timestamp association (as TUM's ``associate.py``).

    Returns index pairs ``(i, j)`` sorted by ``i`` with ``|t_a[i] - t_b[j]| <= max_dt``.
    """
    t_a = np.asarray(t_a, dtype=np.float64)
    t_b = np.asarray(t_b, dtype=np.float64)
    if len(t_a) == 0 or len(t_b) == 0:
        return []
    # candidate pairs: for each a, its two neighbours in sorted b
    order = np.argsort(t_b)
    tb_sorted = t_b[order]
    pos = np.searchsorted(tb_sorted, t_a)
    cands = []
    for i, p in enumerate(pos):
        for q in (p - 1, p):
            if 0 <= q < len(tb_sorted):
                dt = abs(t_a[i] - tb_sorted[q])
                if dt <= max_dt:
                    cands.append((dt, i, int(order[q])))
    cands.sort()
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in cands:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    pairs.sort()
    return pairs


def read_tum_trajectory(path: str | Path) -> Trajectory:
    """Read ``t tx ty tz qx qy qz qw`` lines (``#`` comments allowed)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise InputError(f"cannot read trajectory {path}: {e.strerror}") from None
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise InputError(f"{path}:{n}: expected 8 numbers (t tx ty tz qx qy qz qw), got {len(parts)}")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise InputError(f"{path}:{n}: not a number in {line!r}") from None
        if not np.all(np.isfinite(vals)):
            raise InputError(f"{path}:{n}: non-finite value")
        rows.append(vals)
    if not rows:
        return Trajectory(np.zeros(0), np.zeros((0, 4, 4)))
    a = np.asarray(rows)
    R = quat_xyzw_to_matrix(a[:, 4:8])
    T = np.tile(np.eye(4), (len(a), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = a[:, 1:4]
    return Trajectory(a[:, 0], T)


def write_tum_trajectory(path: str | Path, traj: Trajectory) -> None:
    """Write TUM format (camera-to-world, scalar-last quaternion)."""
    lines = ["# timestamp tx ty tz qx qy qz qw (world_from_cam)"]
    for t, T in zip(traj.timestamps_F, traj.world_from_cam_F44):
        q = matrix_to_quat_xyzw(T[:3, :3])
        p = T[:3, 3]
        lines.append(f"{t:.6f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {q[0]:.7f} {q[1]:.7f} {q[2]:.7f} {q[3]:.7f}")
    Path(path).write_text("\n".join(lines) + "\n")


def poses_from_list(timestamps: list[float], poses: list[np.ndarray]) -> Trajectory:
    if not poses:
        return Trajectory(np.zeros(0), np.zeros((0, 4, 4)))
    return Trajectory(np.asarray(timestamps, dtype=np.float64), np.stack(poses).astype(np.float64))


__all__ = ["Trajectory", "associate", "read_tum_trajectory", "write_tum_trajectory", "poses_from_list", "make_pose"]
