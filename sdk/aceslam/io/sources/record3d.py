"""Record3D (iPhone / iPad) ``.r3d`` exports: a zip archive.

Layout::

    metadata        JSON: "w", "h" colour size; "dw", "dh" depth size; "K" the colour camera's 3x3
                    (9 numbers, column-major, at w x h); "fps"; "poses" one [qx, qy, qz, qw, tx, ty, tz]
                    per frame (ARKit world_from_cam); optional "frameTimestamps" (seconds)
    rgbd/N.jpg      colour, w x h
    rgbd/N.depth    float32 metres, dw x dh, LZFSE-compressed (or raw float32, accepted too)
    rgbd/N.conf     optional, uint8 ARKit confidence 0 (low) / 1 / 2 (high), LZFSE-compressed

Frames come at the colour resolution with ``K``: the depth map (ARKit's ``sceneDepth``, already
registered to the colour camera) is upsampled with nearest-neighbour interpolation, so no depth is
mixed across edges. Pixels with confidence below :data:`MIN_CONFIDENCE`, non-finite or
non-positive depth become 0. Timestamps are ``frameTimestamps`` when present, else ``N / fps``.
A fixed ``K`` is used (a ``perFrameIntrinsicCoeffs`` entry, if any, is ignored).

The poses are ARKit's own visual-inertial estimate, not ground truth: they are converted to OpenCV
camera axes (ARKit's camera has y up and z backwards: y and z are flipped) and exposed as
:attr:`Record3dSequence.reference_trajectory`; ``ground_truth`` is None.

LZFSE-compressed files need the ``lzfse`` package (``pip install aceslam[capture]``); without it
only raw float32 ``.depth`` files are read, and a compressed one raises a SequenceError that says so.
"""

from __future__ import annotations

import json
import logging
import re
import threading
import zipfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from aceslam.errors import InputError, SequenceError
from aceslam.geometry import quat_xyzw_to_matrix
from aceslam.io.camera import Intrinsics, RGBDFrame
from aceslam.io.sequence import LoadedSequence
from aceslam.io.sources.files import check_index, check_max_frames, decode_rgb
from aceslam.io.trajectory import Trajectory

logger = logging.getLogger(__name__)

#: Depth pixels whose ARKit confidence is below this (0 low, 1 medium, 2 high) are invalid.
MIN_CONFIDENCE = 1
#: ARKit camera axes (x right, y up, z backwards) → OpenCV (x right, y down, z forward).
CV_FROM_ARKIT_CAM_44 = np.diag([1.0, -1.0, -1.0, 1.0])
#: Every LZFSE block starts with "bvx" (then "1", "2", "n" or "-", the block kind, "$" at the end).
LZFSE_MAGIC = b"bvx"
_JPG_RE = re.compile(r"^rgbd/(\d+)\.jpg$")


def decompress_lzfse(data: bytes, what: str) -> bytes:
    """LZFSE-decode ``data`` with the ``lzfse`` package; SequenceError when it is missing or fails."""
    try:
        import lzfse
    except ImportError:
        raise SequenceError(f"{what} is LZFSE-compressed: install the lzfse package (pip install aceslam[capture])") from None
    try:
        return lzfse.decompress(data)
    except lzfse.error as e:
        raise SequenceError(f"{what}: cannot LZFSE-decompress ({e}): truncated or corrupt .r3d?") from None


def _metadata_field(meta: dict[str, Any], key: str, path: Path) -> Any:
    if key not in meta:
        raise SequenceError(f"{path}: metadata has no {key!r}")
    return meta[key]


def _metadata_size(meta: dict[str, Any], w_key: str, h_key: str, path: Path) -> tuple[int, int]:
    w, h = _metadata_field(meta, w_key, path), _metadata_field(meta, h_key, path)
    if not (isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0):
        raise SequenceError(f"{path}: metadata {w_key!r}/{h_key!r} must be positive integers, got {w!r}/{h!r}")
    return w, h


class Record3dSequence(LoadedSequence):
    """A Record3D ``.r3d`` export, decoded lazily from the archive (open while in use; ``close()``).

    ``max_frames`` keeps only the first frames. ``reference_trajectory``: ARKit's poses
    (world_from_cam, OpenCV axes, metres, ARKit's gravity-aligned world), or None without poses.
    """

    def __init__(self, path: str | Path, max_frames: int | None = None) -> None:
        check_max_frames(max_frames)
        self.path = Path(path)
        if not self.path.is_file():
            raise SequenceError(f"Record3D file not found: {self.path}")
        self.name = self.path.stem
        try:
            self._zip = zipfile.ZipFile(self.path)
        except (zipfile.BadZipFile, OSError) as e:
            raise SequenceError(f"{self.path} is not a readable .r3d archive (truncated?): {e}") from None
        self._lock = threading.Lock()
        meta = self._read_metadata()
        self._rgb_size = _metadata_size(meta, "w", "h", self.path)
        self._depth_size = _metadata_size(meta, "dw", "dh", self.path)
        self._names = set(self._zip.namelist())
        self._intrinsics = self._parse_intrinsics(meta)
        self._numbers = self._frame_numbers(max_frames)
        self._stamps = self._parse_timestamps(meta)
        self._reference = self._parse_poses(meta)
        logger.info(
            "Record3D %s: %d frames, colour %dx%d, depth %dx%d", self.name, len(self._numbers), *self._rgb_size, *self._depth_size
        )

    # -- construction helpers -------------------------------------------------------------------
    def _read(self, member: str) -> bytes:
        with self._lock:
            try:
                return self._zip.read(member)
            except KeyError:
                raise SequenceError(f"{self.path}: {member} missing from the archive") from None
            except (zipfile.BadZipFile, OSError, EOFError) as e:
                raise SequenceError(f"{self.path}: cannot read {member} (truncated or corrupt .r3d?): {e}") from None

    def _read_metadata(self) -> dict[str, Any]:
        try:
            meta = json.loads(self._read("metadata"))
        except (ValueError, UnicodeDecodeError) as e:
            raise SequenceError(f"{self.path}: metadata is not JSON ({e})") from None
        if not isinstance(meta, dict):
            raise SequenceError(f"{self.path}: metadata is not a JSON object")
        return meta

    def _parse_intrinsics(self, meta: dict[str, Any]) -> Intrinsics:
        try:
            K_33 = np.asarray(_metadata_field(meta, "K", self.path), dtype=np.float64).reshape(3, 3).T  # column-major
            return Intrinsics(*self._rgb_size, K_33[0, 0], K_33[1, 1], K_33[0, 2], K_33[1, 2])
        except (ValueError, TypeError, InputError) as e:
            raise SequenceError(f"{self.path}: metadata 'K' must be 9 numbers (column-major 3x3): {e}") from None

    def _frame_numbers(self, max_frames: int | None) -> list[int]:
        numbers = sorted(int(m.group(1)) for n in self._names if (m := _JPG_RE.match(n)))
        if not numbers:
            raise SequenceError(f"{self.path}: no rgbd/N.jpg colour frames in the archive")
        if max_frames is not None:
            numbers = numbers[:max_frames]
        missing = [n for n in numbers if f"rgbd/{n}.depth" not in self._names]
        if missing:
            raise SequenceError(f"{self.path}: no depth for frame {missing[0]} (rgbd/{missing[0]}.depth missing)")
        return numbers

    def _parse_timestamps(self, meta: dict[str, Any]) -> np.ndarray:
        numbers = np.asarray(self._numbers)
        stamps = meta.get("frameTimestamps")
        if stamps is not None:
            try:
                t = np.asarray(stamps, dtype=np.float64)
            except (ValueError, TypeError):
                t = np.zeros(0)
            if t.ndim == 1 and len(t) > numbers.max() and np.all(np.isfinite(t)) and np.all(np.diff(t[numbers]) > 0):
                return t[numbers]
            logger.warning("%s: frameTimestamps unusable (not one increasing number per frame): using N / fps", self.path)
        fps = _metadata_field(meta, "fps", self.path)
        if not isinstance(fps, int | float) or not np.isfinite(fps) or fps <= 0:
            raise SequenceError(f"{self.path}: metadata 'fps' must be positive, got {fps}")
        return numbers.astype(np.float64) / fps

    def _parse_poses(self, meta: dict[str, Any]) -> Trajectory | None:
        poses = meta.get("poses")
        if not poses:
            return None
        try:
            p = np.asarray(poses, dtype=np.float64)
        except (ValueError, TypeError):
            p = np.zeros((0, 0))
        if p.ndim != 2 or p.shape[1] != 7 or len(p) <= max(self._numbers) or not np.all(np.isfinite(p)):
            raise SequenceError(f"{self.path}: metadata 'poses' must hold one [qx, qy, qz, qw, tx, ty, tz] per frame")
        p = p[self._numbers]
        world_from_arkit_F44 = np.tile(np.eye(4), (len(p), 1, 1))
        world_from_arkit_F44[:, :3, :3] = quat_xyzw_to_matrix(p[:, :4])
        world_from_arkit_F44[:, :3, 3] = p[:, 4:]
        return Trajectory(self._stamps.copy(), world_from_arkit_F44 @ CV_FROM_ARKIT_CAM_44)

    # -- RGBDSequence ---------------------------------------------------------------------------
    @property
    def reference_trajectory(self) -> Trajectory | None:
        """ARKit's poses at the frame timestamps (not ground truth)."""
        return self._reference

    def _depth_grid(self, member: str, dtype: type, what: str) -> np.ndarray:
        dw, dh = self._depth_size
        data = self._read(member)
        n_bytes = dw * dh * np.dtype(dtype).itemsize
        if data[:3] == LZFSE_MAGIC:
            data = decompress_lzfse(data, f"{self.path}:{member}")
        if len(data) != n_bytes:
            raise SequenceError(f"{self.path}:{member}: {what} has {len(data)} bytes, expected {n_bytes} ({dw}x{dh})")
        return np.frombuffer(data, dtype=dtype).reshape(dh, dw)

    def frame(self, i: int) -> RGBDFrame:
        """Decode frame ``i``: RGB uint8 ``(h, w, 3)`` and depth float32 metres ``(h, w)``."""
        i = check_index(i, len(self))
        n = self._numbers[i]
        rgb = decode_rgb(self._read(f"rgbd/{n}.jpg"), f"{self.path}:rgbd/{n}.jpg")
        w, h = self._rgb_size
        if rgb.shape[:2] != (h, w):
            raise SequenceError(f"{self.path}:rgbd/{n}.jpg is {rgb.shape[1]}x{rgb.shape[0]}, metadata says {w}x{h}")
        depth = self._depth_grid(f"rgbd/{n}.depth", np.float32, "depth").copy()
        depth[~np.isfinite(depth) | (depth < 0)] = 0.0
        if f"rgbd/{n}.conf" in self._names:
            conf = self._depth_grid(f"rgbd/{n}.conf", np.uint8, "confidence")
            depth[conf < MIN_CONFIDENCE] = 0.0
        depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
        return RGBDFrame(index=i, timestamp=float(self._stamps[i]), rgb_HW3=rgb, depth_HW=depth)

    def close(self) -> None:
        """Close the archive (frames cannot be decoded afterwards)."""
        self._zip.close()
