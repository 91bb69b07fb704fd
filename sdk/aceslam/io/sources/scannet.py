"""ScanNet frames as exported by the dataset's SensReader (``reader.py --export_*``).

Layout::

    color/0.jpg ...               colour, 1296x968 (or already resized by the export)
    depth/0.png ...               uint16 millimetres, 640x480, 0 = invalid
    pose/0.txt ...                4x4 camera-to-world (world_from_cam, metres, OpenCV axes); rows of
                                  -inf where tracking was lost (left out of the ground truth)
    intrinsic/intrinsic_depth.txt 4x4, the depth camera's K in the top-left 3x3
    intrinsic/intrinsic_color.txt 4x4 (not used: colour is brought to the depth grid)

Frames come at the depth resolution with the depth intrinsics: colour images of another size are
resized to it, and the pair is used as is, as common ScanNet RGB-D pipelines do (any residual
misregistration between the two cameras is not corrected). No timestamps are stored: frame ``N``
is at ``N / 30`` s.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import cv2
import numpy as np

from aceslam.errors import InputError, SequenceError
from aceslam.io.camera import Intrinsics
from aceslam.io.sources.files import (
    DATASET_FPS,
    FileListSequence,
    check_max_frames,
    read_matrix_txt,
    require_file,
    trajectory_of_valid,
)
from aceslam.io.trajectory import Trajectory

logger = logging.getLogger(__name__)

#: Depth units per metre (millimetres).
SCANNET_DEPTH_SCALE = 1000.0
_NUMBERED_RE = re.compile(r"^(\d+)\.(jpg|png)$")


def is_scannet_folder(folder: Path) -> bool:
    return all((folder / sub).is_dir() for sub in ("color", "depth", "intrinsic"))


def _numbered(folder: Path) -> dict[int, Path]:
    """``{N: folder/N.ext}`` for the ``N.jpg`` / ``N.png`` files of ``folder``."""
    return {int(m.group(1)): p for p in folder.iterdir() if (m := _NUMBERED_RE.match(p.name))}


class ScanNetSequence(FileListSequence):
    """A ScanNet SensReader export, decoded lazily at the depth resolution.

    ``ground_truth`` holds the valid ``pose/N.txt`` poses at ``N / 30`` s; without a ``pose/``
    folder there is none. ``max_frames`` keeps only the first frames.
    """

    depth_scale = SCANNET_DEPTH_SCALE
    _resize_rgb = True

    def __init__(self, folder: str | Path, max_frames: int | None = None) -> None:
        check_max_frames(max_frames)
        self.folder = Path(folder)
        if not is_scannet_folder(self.folder):
            raise SequenceError(f"{self.folder} is not a ScanNet export: color/, depth/ and intrinsic/ are needed")
        self.name = self.folder.resolve().name
        colors, depths = _numbered(self.folder / "color"), _numbered(self.folder / "depth")
        numbers = sorted(colors)
        if not numbers:
            raise SequenceError(f"no N.jpg colour images in {self.folder / 'color'}")
        if max_frames is not None:
            numbers = numbers[:max_frames]
        missing = [n for n in numbers if n not in depths]
        if missing:
            raise SequenceError(f"ScanNet depth missing for frame {missing[0]}: {self.folder / 'depth' / f'{missing[0]}.png'}")
        self._rgb_paths = [colors[n] for n in numbers]
        self._depth_paths = [depths[n] for n in numbers]
        self._stamps = np.asarray(numbers, dtype=np.float64) / DATASET_FPS
        self._intrinsics = self._load_intrinsics(self._depth_paths[0])
        self._gt = self._load_ground_truth(numbers)
        logger.info("ScanNet export %s: %d frames, gt=%s", self.name, len(numbers), self._gt is not None)

    def _load_intrinsics(self, first_depth: Path) -> Intrinsics:
        K_44 = read_matrix_txt(require_file(self.folder / "intrinsic" / "intrinsic_depth.txt", "ScanNet depth intrinsics"))
        depth = cv2.imread(str(first_depth), cv2.IMREAD_UNCHANGED)
        if depth is None or depth.ndim != 2:
            raise SequenceError(f"cannot decode depth image {first_depth}")
        h, w = depth.shape
        try:
            return Intrinsics(w, h, K_44[0, 0], K_44[1, 1], K_44[0, 2], K_44[1, 2])
        except InputError as e:
            raise SequenceError(f"{self.folder / 'intrinsic' / 'intrinsic_depth.txt'}: {e}") from None

    def _load_ground_truth(self, numbers: list[int]) -> Trajectory | None:
        pose_dir = self.folder / "pose"
        if not pose_dir.is_dir():
            logger.info("%s has no pose/ folder: no ground truth", self.folder)
            return None
        poses = [read_matrix_txt(require_file(pose_dir / f"{n}.txt", "ScanNet pose")) for n in numbers]
        return trajectory_of_valid(self._stamps, poses, self.name)
