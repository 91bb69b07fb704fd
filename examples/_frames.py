"""Frames for the examples: a TUM-layout folder read with numpy + OpenCV only (works where only
the client is installed), or the SDK's synthetic demo room, rendered frame by frame on demand.

Both sources offer ``name``, ``camera`` (:class:`aceslam_client.CameraModel`), ``timestamps_F``
(seconds), ``world_from_cam_F44`` (ground truth ``(F, 4, 4)``, OpenCV axes, metres; NaN where
unknown; None without ground truth), ``len()`` and ``frame(i)`` → an object with ``index``,
``timestamp``, ``rgb_HW3`` (uint8 RGB) and ``depth_HW`` (float32 metres, 0 = invalid).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from _common import ExampleError
from aceslam_client import CameraModel

# What `aceslam demo` renders: the synthetic preset "demo" (300 frames at 640x480, fx = fy = 525)
# with the CLI's default --seed 0, into OUT/DEMO_FRAMES_DIR (TUM layout) next to OUT/map.acemap.
DEMO_FRAMES, DEMO_WIDTH, DEMO_SEED = 300, 640, 0
DEMO_FRAMES_DIR = "synthetic-orbit-s0"
MAX_RGB_DEPTH_DT_S = 0.02  # colour-depth association, as the SDK's reader (DESIGN.md §5)


@dataclass(frozen=True)
class Frame:
    index: int
    timestamp: float
    rgb_HW3: np.ndarray
    depth_HW: np.ndarray


def _read_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """A TUM ``timestamp filename`` list → ``(timestamps_N, filenames_N)``."""
    if not path.is_file():
        raise ExampleError(f"{path} not found (not a TUM-layout folder?)")
    stamps, names = [], []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        try:
            stamps.append(float(parts[0]))
            names.append(parts[1])
        except (ValueError, IndexError):
            raise ExampleError(f"{path}:{n}: expected 'timestamp filename', got {line.strip()!r}") from None
    return np.asarray(stamps, dtype=np.float64), names


def _read_camera(path: Path) -> tuple[CameraModel, tuple[int, int], float]:
    """``camera.txt`` → ``(camera, (width, height), depth units per metre)``."""
    if not path.is_file():
        raise ExampleError(
            f"{path} not found: this reader needs one line 'width height fx fy cx cy [k1 k2 p1 p2 k3] depth_scale'"
        )
    rows = [ln.split() for ln in path.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    try:
        v = [float(x) for x in rows[0]] if len(rows) == 1 and len(rows[0]) in (7, 12) else None
    except ValueError:
        v = None
    if v is None or v[-1] <= 0:
        raise ExampleError(
            f"{path}: expected one line of 7 or 12 numbers (width height fx fy cx cy [k1 k2 p1 p2 k3] depth_scale)"
        )
    dist = tuple(v[6:11]) if len(v) == 12 else ()
    return CameraModel(v[2], v[3], v[4], v[5], dist), (int(v[0]), int(v[1])), v[-1]


def _quaternion_xyzw_to_rotation(q_4: np.ndarray) -> np.ndarray:
    x, y, z, w = q_4 / np.linalg.norm(q_4)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _ground_truth_at(path: Path, stamps_F: np.ndarray) -> np.ndarray | None:
    """``world_from_cam`` of ``groundtruth.txt`` (``t tx ty tz qx qy qz qw``) at the nearest time
    within 20 ms of each frame, NaN elsewhere; None without the file."""
    if not path.is_file():
        return None
    rows = [ln.split() for ln in path.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    try:
        gt = np.array([[float(x) for x in r[:8]] for r in rows if len(r) >= 8], dtype=np.float64).reshape(-1, 8)
    except ValueError:
        raise ExampleError(f"{path}: expected lines 't tx ty tz qx qy qz qw'") from None
    out = np.full((len(stamps_F), 4, 4), np.nan)
    if len(gt) == 0:
        return out
    gt = gt[np.argsort(gt[:, 0])]
    for i, t in enumerate(stamps_F):
        j = int(np.argmin(np.abs(gt[:, 0] - t)))
        if abs(gt[j, 0] - t) <= MAX_RGB_DEPTH_DT_S:
            out[i] = np.eye(4)
            out[i, :3, :3] = _quaternion_xyzw_to_rotation(gt[j, 4:8])
            out[i, :3, 3] = gt[j, 1:4]
    return out


class TumFrames:
    """A TUM-layout folder (DESIGN.md §5): ``rgb.txt``, ``depth.txt``, ``camera.txt`` and an optional
    ``groundtruth.txt``; each colour image is paired with the nearest depth image within 20 ms.
    Images are decoded on demand."""

    def __init__(self, folder: str | Path, max_frames: int | None = None) -> None:
        import cv2  # opencv-python-headless, a dependency of the client

        self._cv2 = cv2
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise ExampleError(f"frames folder not found: {self.folder}")
        self.name = self.folder.resolve().name
        self.camera, self.size, self.depth_scale = _read_camera(self.folder / "camera.txt")
        t_rgb, rgb = _read_list(self.folder / "rgb.txt")
        t_depth, depth = _read_list(self.folder / "depth.txt")
        if len(t_rgb) == 0 or len(t_depth) == 0:
            raise ExampleError(f"{self.folder}: rgb.txt or depth.txt lists no images")
        order = np.argsort(t_depth)
        pairs = []
        for i in np.argsort(t_rgb, kind="stable"):
            k = np.searchsorted(t_depth[order], t_rgb[i])
            near = [order[c] for c in (k - 1, k) if 0 <= c < len(order)]
            j = min(near, key=lambda c: abs(t_depth[c] - t_rgb[i]))
            if abs(t_depth[j] - t_rgb[i]) <= MAX_RGB_DEPTH_DT_S:
                pairs.append((i, j))
        if not pairs:
            raise ExampleError(f"{self.folder}: no colour image has a depth image within 20 ms")
        pairs = pairs[:max_frames] if max_frames else pairs
        self._rgb = [self.folder / rgb[i] for i, _ in pairs]
        self._depth = [self.folder / depth[j] for _, j in pairs]
        self.timestamps_F = np.array([t_rgb[i] for i, _ in pairs])
        self.world_from_cam_F44 = _ground_truth_at(self.folder / "groundtruth.txt", self.timestamps_F)

    def __len__(self) -> int:
        return len(self.timestamps_F)

    def frame(self, i: int) -> Frame:
        cv2 = self._cv2
        bgr = cv2.imread(str(self._rgb[i]), cv2.IMREAD_COLOR)
        raw = cv2.imread(str(self._depth[i]), cv2.IMREAD_UNCHANGED)
        if bgr is None or raw is None or raw.ndim != 2:
            raise ExampleError(f"cannot decode {self._rgb[i]} / {self._depth[i]} (colour, 16-bit depth)")
        if bgr.shape[:2] != raw.shape or raw.shape[::-1] != self.size:
            raise ExampleError(
                f"{self._rgb[i]}: colour {bgr.shape[1]}x{bgr.shape[0]}, depth {raw.shape[1]}x{raw.shape[0]}, "
                f"camera.txt {self.size[0]}x{self.size[1]}: they must agree"
            )
        depth = (raw.astype(np.float32) / np.float32(self.depth_scale)).astype(np.float32)
        return Frame(i, float(self.timestamps_F[i]), cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth)


def demo_sequence(frames: int, width: int, seed: int):
    """The SDK's synthetic demo room (preset ``demo``): ``frames`` at ``width`` x 3/4 of it, focal
    length scaled with the width (at 640 exactly what ``aceslam demo`` renders)."""
    try:
        from aceslam.io.synthetic import SyntheticSequence, preset
    except ModuleNotFoundError as e:
        raise ExampleError(
            f"rendering the synthetic room needs the SDK (aceslam; missing: {e.name}): pass --frames-dir "
            f"DIR, a TUM-layout folder such as OUT/{DEMO_FRAMES_DIR} written by `aceslam demo --out OUT`"
        ) from None
    f = 525.0 * width / 640
    return SyntheticSequence(preset("demo", num_frames=frames, width=width, height=width * 3 // 4, fx=f, fy=f, seed=seed))


class SyntheticFrames:
    """:func:`demo_sequence` as a frame source (``sequence`` is the SDK sequence, for mapping)."""

    def __init__(self, frames: int, width: int, seed: int) -> None:
        self.sequence = demo_sequence(frames, width, seed)
        self.name = self.sequence.name
        K = self.sequence.intrinsics
        self.camera = CameraModel(K.fx, K.fy, K.cx, K.cy, tuple(K.dist))
        self.timestamps_F = self.sequence.timestamps_F
        self.world_from_cam_F44 = self.sequence.ground_truth.world_from_cam_F44

    def __len__(self) -> int:
        return len(self.sequence)

    def frame(self, i: int):
        return self.sequence.frame(i)


def synthetic(frames: int, width: int, seed: int):
    """The demo room as ``(SDK sequence, every frame rendered, client camera)``."""
    source = SyntheticFrames(frames, width, seed)
    return source.sequence, [source.frame(i) for i in range(len(source))], source.camera
