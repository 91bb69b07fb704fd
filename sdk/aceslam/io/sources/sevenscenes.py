"""Microsoft 7-Scenes: one sequence folder ``seq-NN/`` of a scene.

Layout::

    frame-000000.color.png   640x480 RGB
    frame-000000.depth.png   640x480 uint16 millimetres, 65535 = invalid
    frame-000000.pose.txt    4x4 camera-to-world (world_from_cam, metres, OpenCV axes), ground truth

Intrinsics are the dataset's nominal 585/585/320/240 (no calibration file ships). The depth comes
from the Kinect's depth camera and is **not registered** to the colour image; it is used as is
(a few pixels of parallax at object edges). The dataset stores no timestamps: frame number ``i``
(from the file name) is at ``i / 30`` s.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from aceslam.errors import SequenceError
from aceslam.io.camera import Intrinsics
from aceslam.io.sources.files import DATASET_FPS, FileListSequence, check_max_frames, read_matrix_txt, trajectory_of_valid

logger = logging.getLogger(__name__)

SEVEN_SCENES_INTRINSICS = Intrinsics(640, 480, 585.0, 585.0, 320.0, 240.0)
#: Depth units per metre (millimetres).
SEVEN_SCENES_DEPTH_SCALE = 1000.0
#: Raw depth value of pixels without a measurement.
SEVEN_SCENES_INVALID_DEPTH = 65535
_COLOR_RE = re.compile(r"^frame-(\d+)\.color\.png$")


def is_seven_scenes_folder(folder: Path) -> bool:
    return (folder / "frame-000000.color.png").is_file()


class SevenScenesSequence(FileListSequence):
    """A 7-Scenes sequence folder, decoded lazily; ``ground_truth`` from the ``.pose.txt`` files at
    the frame timestamps (``index / 30`` s). ``max_frames`` keeps only the first frames."""

    depth_scale = SEVEN_SCENES_DEPTH_SCALE
    _invalid_depth = SEVEN_SCENES_INVALID_DEPTH

    def __init__(self, folder: str | Path, max_frames: int | None = None) -> None:
        check_max_frames(max_frames)
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise SequenceError(f"7-Scenes sequence folder not found: {self.folder}")
        scene = self.folder.resolve().parent.name
        self.name = f"{scene}-{self.folder.resolve().name}" if scene else self.folder.resolve().name
        indices = sorted(int(m.group(1)) for p in self.folder.iterdir() if (m := _COLOR_RE.match(p.name)))
        if not indices:
            raise SequenceError(f"no frame-XXXXXX.color.png in {self.folder} (not a 7-Scenes sequence folder?)")
        if max_frames is not None:
            indices = indices[:max_frames]
        stems = [self.folder / f"frame-{k:06d}" for k in indices]
        self._rgb_paths = [s.with_name(s.name + ".color.png") for s in stems]
        self._depth_paths = [s.with_name(s.name + ".depth.png") for s in stems]
        pose_paths = [s.with_name(s.name + ".pose.txt") for s in stems]
        for p in (*self._depth_paths, *pose_paths):
            if not p.is_file():
                kind = "depth" if p.name.endswith(".depth.png") else "pose"
                raise SequenceError(f"7-Scenes {kind} file missing: {p}")
        self._stamps = np.asarray(indices, dtype=np.float64) / DATASET_FPS
        self._intrinsics = SEVEN_SCENES_INTRINSICS
        poses = [read_matrix_txt(p) for p in pose_paths]
        self._gt = trajectory_of_valid(self._stamps, poses, self.name)
        logger.info("7-Scenes sequence %s: %d frames", self.name, len(indices))
