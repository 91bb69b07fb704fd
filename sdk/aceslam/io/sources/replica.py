"""Replica renderings in the NICE-SLAM layout (``Replica/room0`` ...).

Layout::

    results/frame000000.jpg   colour, 1200x680
    results/depth000000.png   uint16, 6553.5 units per metre, 0 = invalid
    traj.txt                  one camera-to-world 4x4 per line, 16 numbers row-major
                              (world_from_cam, metres, OpenCV axes), ground truth
    cam_params.json           optional, in the sequence folder or its parent:
                              {"camera": {"w", "h", "fx", "fy", "cx", "cy", "scale"}}

Without ``cam_params.json`` the NICE-SLAM values apply: 1200x680, fx = fy = 600, cx = 599.5,
cy = 339.5, depth scale 6553.5. Renderings have no timestamps: frame ``i`` is at ``i / 30`` s.
"""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

import numpy as np

from aceslam.errors import InputError, SequenceError
from aceslam.io.camera import Intrinsics
from aceslam.io.sources.files import DATASET_FPS, FileListSequence, check_max_frames, require_file, trajectory_of_valid
from aceslam.io.trajectory import Trajectory

logger = logging.getLogger(__name__)

REPLICA_INTRINSICS = Intrinsics(1200, 680, 600.0, 600.0, 599.5, 339.5)
#: Depth units per metre of the NICE-SLAM renderings.
REPLICA_DEPTH_SCALE = 6553.5
_FRAME_RE = re.compile(r"^frame(\d+)\.(jpg|png)$")


def is_replica_folder(folder: Path) -> bool:
    return (folder / "results").is_dir() and (folder / "traj.txt").is_file()


def read_cam_params(path: Path) -> tuple[Intrinsics, float]:
    """Parse a NICE-SLAM ``cam_params.json``. Returns ``(intrinsics, depth_scale units/metre)``."""
    try:
        cam = json.loads(path.read_text())["camera"]
        K = Intrinsics(int(cam["w"]), int(cam["h"]), float(cam["fx"]), float(cam["fy"]), float(cam["cx"]), float(cam["cy"]))
        scale = float(cam["scale"])
    except OSError as e:
        raise SequenceError(f"cannot read {path}: {e.strerror or e}") from None
    except (ValueError, KeyError, TypeError, InputError) as e:
        raise SequenceError(f"{path}: expected {{'camera': {{w, h, fx, fy, cx, cy, scale}}}} ({e})") from None
    if not np.isfinite(scale) or scale <= 0:
        raise SequenceError(f"{path}: depth scale must be positive, got {scale}")
    return K, scale


def read_replica_traj(path: Path) -> list[np.ndarray]:
    """``traj.txt``: one row-major 4x4 world_from_cam per non-empty line."""
    try:
        lines = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
    except OSError as e:
        raise SequenceError(f"cannot read {path}: {e.strerror or e}") from None
    poses = []
    for n, parts in enumerate(lines, 1):
        if len(parts) != 16:
            raise SequenceError(f"{path}:{n}: expected 16 numbers (a row-major 4x4), got {len(parts)}")
        try:
            poses.append(np.asarray([float(x) for x in parts], dtype=np.float64).reshape(4, 4))
        except ValueError:
            raise SequenceError(f"{path}:{n}: not a number") from None
    return poses


class ReplicaSequence(FileListSequence):
    """A NICE-SLAM Replica folder, decoded lazily; ``ground_truth`` is ``traj.txt`` at ``i / 30`` s
    (one line per frame, in frame order). ``max_frames`` keeps only the first frames."""

    def __init__(self, folder: str | Path, max_frames: int | None = None) -> None:
        check_max_frames(max_frames)
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise SequenceError(f"Replica folder not found: {self.folder}")
        self.name = self.folder.resolve().name
        results = self.folder / "results"
        if not results.is_dir():
            raise SequenceError(f"{results} not found (not a NICE-SLAM Replica folder?)")
        colors = sorted((int(m.group(1)), p) for p in results.iterdir() if (m := _FRAME_RE.match(p.name)))
        if not colors:
            raise SequenceError(f"no frameXXXXXX.jpg in {results}")
        if max_frames is not None:
            colors = colors[:max_frames]
        numbers = [n for n, _ in colors]
        self._rgb_paths = [p for _, p in colors]
        self._depth_paths = [require_file(results / f"depth{n:06d}.png", "Replica depth") for n in numbers]
        self._stamps = np.asarray(numbers, dtype=np.float64) / DATASET_FPS
        self._intrinsics, self.depth_scale = self._load_camera()
        self._gt = self._load_ground_truth(numbers)
        logger.info("Replica sequence %s: %d frames", self.name, len(numbers))

    def _load_camera(self) -> tuple[Intrinsics, float]:
        for candidate in (self.folder / "cam_params.json", self.folder.resolve().parent / "cam_params.json"):
            if candidate.is_file():
                return read_cam_params(candidate)
        logger.info("no cam_params.json beside %s: using the NICE-SLAM Replica camera", self.folder)
        return REPLICA_INTRINSICS, REPLICA_DEPTH_SCALE

    def _load_ground_truth(self, numbers: list[int]) -> Trajectory | None:
        poses = read_replica_traj(require_file(self.folder / "traj.txt", "Replica trajectory"))
        if max(numbers) >= len(poses):
            raise SequenceError(f"{self.folder / 'traj.txt'} has {len(poses)} poses but frame {max(numbers)} exists")
        return trajectory_of_valid(self._stamps, [poses[n] for n in numbers], self.name)
