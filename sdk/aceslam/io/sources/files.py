"""Shared pieces of the dataset readers: image decoding, 4x4 pose text files, frame-index checks,
and :class:`FileListSequence`, a sequence backed by one colour and one depth file per frame.

Depth files are 16-bit single-channel PNGs holding ``depth_scale`` units per metre; decoded depth
is float32 metres with 0 = invalid.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np

from aceslam.errors import InputError, SequenceError
from aceslam.io.camera import Intrinsics, RGBDFrame
from aceslam.io.sequence import LoadedSequence
from aceslam.io.trajectory import Trajectory

logger = logging.getLogger(__name__)

#: Frame rate assumed for datasets that store no timestamps (7-Scenes, ScanNet, Replica), Hz.
DATASET_FPS = 30.0


def check_max_frames(max_frames: int | None) -> None:
    if max_frames is not None and max_frames <= 0:
        raise InputError(f"max_frames must be positive, got {max_frames}")


def check_index(i: int, n: int) -> int:
    """``i`` as an index in ``[0, n)`` (negative counts from the end); InputError when outside."""
    if not -n <= i < n:
        raise InputError(f"frame index {i} out of range for {n} frames")
    return i % n


def decode_rgb(data: bytes | np.ndarray, what: str) -> np.ndarray:
    """Decode an encoded colour image (JPEG/PNG bytes) into uint8 RGB ``(H, W, 3)``."""
    bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise SequenceError(f"cannot decode colour image {what}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def read_rgb(path: Path) -> np.ndarray:
    """Read a colour image file into uint8 RGB ``(H, W, 3)``."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise SequenceError(f"cannot decode colour image {path}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def read_depth_png(path: Path, depth_scale: float, invalid: int | None = None) -> np.ndarray:
    """Read a 16-bit depth PNG (``depth_scale`` units per metre) into float32 metres ``(H, W)``;
    0 and ``invalid`` (e.g. 65535) become 0."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise SequenceError(f"cannot decode depth image {path}")
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise SequenceError(f"depth image {path} must be 16-bit single-channel, got {raw.dtype} {raw.shape}")
    depth = raw.astype(np.float32) / np.float32(depth_scale)
    if invalid is not None:
        depth[raw == invalid] = 0.0
    return depth


def read_matrix_txt(path: Path, shape: tuple[int, int] = (4, 4)) -> np.ndarray:
    """Read a whitespace-separated matrix text file (e.g. a 4x4 pose) as float64 ``shape``.

    Non-finite entries (ScanNet's ``-inf`` rows for lost tracking) are kept: the caller decides."""
    try:
        text = path.read_text()
    except OSError as e:
        raise SequenceError(f"cannot read {path}: {e.strerror or e}") from None
    try:
        values = [float(x) for x in text.split()]
    except ValueError:
        raise SequenceError(f"{path}: not a number in the matrix") from None
    if len(values) != shape[0] * shape[1]:
        raise SequenceError(f"{path}: expected {shape[0]}x{shape[1]} numbers, got {len(values)}")
    return np.asarray(values, dtype=np.float64).reshape(shape)


def is_valid_pose(T_44: np.ndarray) -> bool:
    """A finite rigid 4x4 (rotation within 1e-3 of orthonormal, last row 0 0 0 1)."""
    if not np.all(np.isfinite(T_44)):
        return False
    R = T_44[:3, :3]
    return bool(np.allclose(R @ R.T, np.eye(3), atol=1e-3) and np.allclose(T_44[3], [0, 0, 0, 1]))


def trajectory_of_valid(timestamps_F: np.ndarray, world_from_cam_F44: list[np.ndarray], source: str) -> Trajectory | None:
    """Ground truth from per-frame poses, keeping only the valid ones (logged); None if none is."""
    keep = [k for k, T in enumerate(world_from_cam_F44) if is_valid_pose(T)]
    if len(keep) < len(world_from_cam_F44):
        logger.info(
            "%s: %d of %d poses invalid, left out of the ground truth",
            source,
            len(world_from_cam_F44) - len(keep),
            len(world_from_cam_F44),
        )
    if not keep:
        logger.warning("%s: no valid pose: no ground truth", source)
        return None
    return Trajectory(timestamps_F[keep].astype(np.float64), np.stack([world_from_cam_F44[k] for k in keep]))


def require_file(path: Path, what: str) -> Path:
    if not path.is_file():
        raise SequenceError(f"{what} not found: {path}")
    return path


class FileListSequence(LoadedSequence):
    """A sequence of per-frame colour and 16-bit depth PNG files, decoded on demand.

    Subclasses set ``_rgb_paths``, ``_depth_paths`` (one per frame), ``_stamps`` (seconds),
    ``_intrinsics`` (of the depth grid, which frames come at), ``depth_scale`` (units per metre),
    ``_invalid_depth`` (a raw value meaning "no depth", or None) and ``_gt``. With ``_resize_rgb``,
    colour images of another size are resized to the depth grid (``INTER_AREA``); otherwise a size
    mismatch is a SequenceError.
    """

    _rgb_paths: list[Path]
    _depth_paths: list[Path]
    _stamps: np.ndarray
    _intrinsics: Intrinsics
    _gt: Trajectory | None = None
    _invalid_depth: int | None = None
    _resize_rgb: bool = False
    depth_scale: float

    def frame(self, i: int) -> RGBDFrame:
        """Decode frame ``i``: RGB uint8 ``(H, W, 3)`` and depth float32 metres ``(H, W)``."""
        i = check_index(i, len(self))
        depth = read_depth_png(self._depth_paths[i], self.depth_scale, self._invalid_depth)
        K = self._intrinsics
        if depth.shape != (K.height, K.width):
            raise SequenceError(
                f"depth {self._depth_paths[i]} is {depth.shape[1]}x{depth.shape[0]} but the camera is {K.width}x{K.height}"
            )
        rgb = read_rgb(self._rgb_paths[i])
        if rgb.shape[:2] != depth.shape:
            if not self._resize_rgb:
                raise SequenceError(
                    f"colour {self._rgb_paths[i]} is {rgb.shape[1]}x{rgb.shape[0]} but depth {self._depth_paths[i]} is {K.width}x{K.height}"
                )
            rgb = cv2.resize(rgb, (K.width, K.height), interpolation=cv2.INTER_AREA)
        return RGBDFrame(index=i, timestamp=float(self._stamps[i]), rgb_HW3=rgb, depth_HW=depth)
