"""TUM RGB-D folder layout: reader (:class:`TumSequence`) and writer (:func:`write_tum_sequence`).

Layout (DESIGN.md §5)::

    rgb.txt          "timestamp filename" lines (# comments), colour images (PNG or JPEG)
    depth.txt        "timestamp filename" lines, 16-bit PNG depth, depth_scale units per metre
    groundtruth.txt  optional, "t tx ty tz qx qy qz qw" (world_from_cam, metres)
    camera.txt       optional, one line of 7 or 12 numbers:
                     "width height fx fy cx cy depth_scale" or
                     "width height fx fy cx cy k1 k2 p1 p2 k3 depth_scale" (OpenCV order)

Colour and depth are associated one-to-one by nearest timestamp within 20 ms. Without camera.txt
the standard TUM calibration is chosen from the folder name (``freiburg1``/``fr1``, ...).
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import cv2
import numpy as np

from aceslam.errors import InputError, SequenceError
from aceslam.io.camera import Intrinsics, RGBDFrame
from aceslam.io.sequence import LoadedSequence, RGBDSequence
from aceslam.io.trajectory import Trajectory, associate, read_tum_trajectory, write_tum_trajectory

logger = logging.getLogger(__name__)

#: Maximum colour–depth timestamp difference for association, seconds.
MAX_RGB_DEPTH_DT_S = 0.02
#: Depth units per metre of the TUM layout.
TUM_DEPTH_SCALE = 5000.0

# Calibrated colour intrinsics from the TUM RGB-D "file formats" page (640x480, distortion d0..d4
# in OpenCV order k1 k2 p1 p2 k3). fr3 images are already undistorted.
_TUM_STANDARD = {
    "1": (517.3, 516.5, 318.6, 255.3, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "2": (520.9, 521.0, 325.1, 249.7, (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    "3": (535.4, 539.2, 320.1, 247.6, ()),
}
_FREIBURG_RE = re.compile(r"(?:freiburg|fr)_?([123])(?![0-9])", re.IGNORECASE)


def read_file_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """Parse a TUM ``timestamp filename`` list. Returns ``(timestamps_N seconds, filenames_N)``."""
    try:
        text = path.read_text()
    except OSError as e:
        raise SequenceError(f"cannot read {path}: {e.strerror or e}") from None
    stamps, names = [], []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) < 2:
            raise SequenceError(f"{path}:{n}: expected 'timestamp filename', got {line!r}")
        try:
            t = float(parts[0])
        except ValueError:
            raise SequenceError(f"{path}:{n}: timestamp {parts[0]!r} is not a number") from None
        if not np.isfinite(t):
            raise SequenceError(f"{path}:{n}: non-finite timestamp")
        stamps.append(t)
        names.append(parts[1])
    return np.asarray(stamps, dtype=np.float64), names


def read_camera_txt(path: Path) -> tuple[Intrinsics, float]:
    """Parse ``camera.txt`` (7 or 12 numbers). Returns ``(intrinsics, depth_scale units/metre)``."""
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise SequenceError(f"cannot read {path}: {e.strerror or e}") from None
    rows = [ln.split() for ln in lines if ln.strip() and not ln.strip().startswith("#")]
    if len(rows) != 1 or len(rows[0]) not in (7, 12):
        raise SequenceError(
            f"{path}: expected one line of 7 or 12 numbers (width height fx fy cx cy [k1 k2 p1 p2 k3] depth_scale)"
        )
    try:
        v = [float(x) for x in rows[0]]
    except ValueError:
        raise SequenceError(f"{path}: not a number in {' '.join(rows[0])!r}") from None
    if not np.all(np.isfinite(v)) or v[0] != int(v[0]) or v[1] != int(v[1]) or v[-1] <= 0:
        raise SequenceError(f"{path}: width/height must be integers and depth_scale positive")
    dist = tuple(v[6:11]) if len(v) == 12 else ()
    try:
        K = Intrinsics(int(v[0]), int(v[1]), v[2], v[3], v[4], v[5], dist)
    except InputError as e:
        raise SequenceError(f"{path}: {e}") from None
    return K, v[-1]


def standard_tum_intrinsics(folder_name: str) -> Intrinsics | None:
    """Standard TUM 640x480 colour intrinsics for a folder named like ``*freiburg2*``/``*fr2*``."""
    m = _FREIBURG_RE.search(folder_name)
    if m is None:
        return None
    fx, fy, cx, cy, dist = _TUM_STANDARD[m.group(1)]
    return Intrinsics(640, 480, fx, fy, cx, cy, dist)


class TumSequence(LoadedSequence):
    """An RGB-D sequence in TUM folder layout, decoded lazily frame by frame.

    ``timestamps_F`` are the colour timestamps (seconds, increasing) of the associated pairs.
    ``ground_truth`` is the full ``groundtruth.txt`` trajectory (world_from_cam, metres), not
    resampled: evaluation associates it by time. ``max_frames`` keeps only the first frames.
    """

    def __init__(self, folder: str | Path, max_frames: int | None = None) -> None:
        self.folder = Path(folder)
        if max_frames is not None and max_frames <= 0:
            raise InputError(f"max_frames must be positive, got {max_frames}")
        if not self.folder.is_dir():
            raise SequenceError(f"sequence folder not found: {self.folder}")
        self.name = self.folder.resolve().name
        self._intrinsics, self.depth_scale = self._load_intrinsics()
        self._rgb_paths, self._depth_paths, self._stamps = self._load_pairs(max_frames)
        self._gt = self._load_ground_truth()
        logger.info("TUM sequence %s: %d frames, gt=%s", self.name, len(self._stamps), self._gt is not None)

    # -- construction helpers -------------------------------------------------------------------
    def _load_intrinsics(self) -> tuple[Intrinsics, float]:
        cam = self.folder / "camera.txt"
        if cam.is_file():
            return read_camera_txt(cam)
        K = standard_tum_intrinsics(self.name)
        if K is None:
            raise SequenceError(
                f"{cam} missing and folder name {self.name!r} names no TUM camera (freiburg1/2/3 or fr1/2/3): add a camera.txt"
            )
        logger.info("no camera.txt in %s: using standard TUM intrinsics %s", self.folder, K)
        return K, TUM_DEPTH_SCALE

    def _load_list(self, name: str) -> tuple[np.ndarray, list[str]]:
        path = self.folder / name
        if not path.is_file():
            raise SequenceError(f"{path} not found (not a TUM-layout folder?)")
        return read_file_list(path)

    def _load_pairs(self, max_frames: int | None) -> tuple[list[Path], list[Path], np.ndarray]:
        t_rgb, rgb_names = self._load_list("rgb.txt")
        t_depth, depth_names = self._load_list("depth.txt")
        if len(t_rgb) == 0:
            raise SequenceError(f"{self.folder / 'rgb.txt'} lists no images (empty sequence)")
        if len(t_depth) == 0:
            raise SequenceError(f"{self.folder / 'depth.txt'} lists no images (no depth)")
        pairs = associate(t_rgb, t_depth, MAX_RGB_DEPTH_DT_S)
        if not pairs:
            raise SequenceError(
                f"no depth: no image in {self.folder / 'rgb.txt'} has a depth.txt entry within {MAX_RGB_DEPTH_DT_S * 1000:.0f} ms"
            )
        if len(pairs) < len(t_rgb):
            logger.info(
                "%s: %d of %d colour frames have no depth and are skipped", self.name, len(t_rgb) - len(pairs), len(t_rgb)
            )
        pairs.sort(key=lambda p: (t_rgb[p[0]], p[0]))
        if max_frames is not None:
            pairs = pairs[:max_frames]
        rgb = [self.folder / rgb_names[i] for i, _ in pairs]
        depth = [self.folder / depth_names[j] for _, j in pairs]
        for p in (*rgb, *depth):
            if not p.is_file():
                raise SequenceError(f"image listed but not found: {p}")
        return rgb, depth, np.asarray([t_rgb[i] for i, _ in pairs], dtype=np.float64)

    def _load_ground_truth(self) -> Trajectory | None:
        path = self.folder / "groundtruth.txt"
        if not path.is_file():
            return None
        try:
            gt = read_tum_trajectory(path)
        except InputError as e:
            raise SequenceError(str(e)) from None
        if len(gt) == 0:
            logger.warning("%s has no poses: no ground truth", path)
            return None
        return gt

    # -- RGBDSequence ---------------------------------------------------------------------------
    def frame(self, i: int) -> RGBDFrame:
        """Decode frame ``i``: RGB uint8 ``(H, W, 3)`` and depth float32 metres ``(H, W)``."""
        if not -len(self) <= i < len(self):
            raise InputError(f"frame index {i} out of range for {len(self)} frames")
        i = i % len(self)
        rgb = self._read_rgb(self._rgb_paths[i])
        depth = self._read_depth(self._depth_paths[i])
        if rgb.shape[:2] != depth.shape:
            raise SequenceError(
                f"colour {self._rgb_paths[i]} is {rgb.shape[1]}x{rgb.shape[0]} but depth "
                f"{self._depth_paths[i]} is {depth.shape[1]}x{depth.shape[0]}"
            )
        K = self._intrinsics
        if rgb.shape[:2] != (K.height, K.width):
            raise SequenceError(f"{self._rgb_paths[i]} is {rgb.shape[1]}x{rgb.shape[0]} but the camera is {K.width}x{K.height}")
        return RGBDFrame(index=i, timestamp=float(self._stamps[i]), rgb_HW3=rgb, depth_HW=depth)

    def gray(self, i: int) -> np.ndarray:
        """Frame ``i``'s colour decoded straight to grey (no depth): the camera-rate path's read."""
        if not -len(self) <= i < len(self):
            raise InputError(f"frame index {i} out of range for {len(self)} frames")
        path = self._rgb_paths[i % len(self)]
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise SequenceError(f"cannot decode colour image {path}")
        return gray

    @staticmethod
    def _read_rgb(path: Path) -> np.ndarray:
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise SequenceError(f"cannot decode colour image {path}")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def _read_depth(self, path: Path) -> np.ndarray:
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise SequenceError(f"cannot decode depth image {path}")
        if raw.ndim != 2 or raw.dtype != np.uint16:
            raise SequenceError(f"depth image {path} must be 16-bit single-channel, got {raw.dtype} {raw.shape}")
        return (raw.astype(np.float32) / np.float32(self.depth_scale)).astype(np.float32)


# -- writer ---------------------------------------------------------------------------------------
def _camera_line(K: Intrinsics, depth_scale: float) -> str:
    nums = [K.width, K.height, K.fx, K.fy, K.cx, K.cy]
    if K.dist:
        nums += list(K.dist) + [0.0] * (5 - len(K.dist))
    return " ".join(f"{x:.10g}" for x in (*nums, depth_scale))


def _depth_to_u16(depth_HW: np.ndarray) -> np.ndarray:
    """Float metres → uint16 at 5000/m; invalid, negative or beyond 13.1 m → 0."""
    d = np.nan_to_num(depth_HW.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0) * TUM_DEPTH_SCALE
    d = np.rint(d)
    bad = (d < 0) | (d > 65535)
    if bad.any():
        logger.warning("%d depth pixels out of the 16-bit range written as invalid", int(bad.sum()))
        d[bad] = 0
    return d.astype(np.uint16)


def _write_image(path: Path, img: np.ndarray) -> None:
    if not cv2.imwrite(str(path), img):
        raise SequenceError(f"cannot write image {path}")


def write_tum_sequence(seq: RGBDSequence, out_dir: str | Path, max_frames: int | None = None, jpeg: bool = False) -> Path:
    """Write ``seq`` as a TUM-layout folder readable by :class:`TumSequence`; returns the folder.

    Colour goes to ``rgb/<t>.png`` (or ``.jpg`` when ``jpeg``), depth to ``depth/<t>.png`` (uint16,
    5000 per metre, 0 = invalid), plus ``rgb.txt``, ``depth.txt``, ``camera.txt`` and, when the
    sequence has ground truth, ``groundtruth.txt``. Colour and depth share the frame timestamp.
    """
    out = Path(out_dir)
    (out / "rgb").mkdir(parents=True, exist_ok=True)
    (out / "depth").mkdir(parents=True, exist_ok=True)
    n = len(seq) if max_frames is None else min(len(seq), max_frames)
    ext = "jpg" if jpeg else "png"
    rgb_lines = ["# color images", "# timestamp filename"]
    depth_lines = ["# depth maps (16-bit PNG, 5000 units per metre, 0 = invalid)", "# timestamp filename"]
    for i in range(n):
        f = seq.frame(i)
        stamp = f"{float(seq.timestamps_F[i]):.6f}"
        rgb_name, depth_name = f"rgb/{stamp}.{ext}", f"depth/{stamp}.png"
        _write_image(out / rgb_name, cv2.cvtColor(f.rgb_HW3, cv2.COLOR_RGB2BGR))
        _write_image(out / depth_name, _depth_to_u16(f.depth_HW))
        rgb_lines.append(f"{stamp} {rgb_name}")
        depth_lines.append(f"{stamp} {depth_name}")
    (out / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (out / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    header = "# width height fx fy cx cy " + ("k1 k2 p1 p2 k3 " if seq.intrinsics.dist else "") + "depth_scale"
    (out / "camera.txt").write_text(f"{header}\n{_camera_line(seq.intrinsics, TUM_DEPTH_SCALE)}\n")
    if seq.ground_truth is not None and len(seq.ground_truth) > 0:
        write_tum_trajectory(out / "groundtruth.txt", seq.ground_truth)
    logger.info("wrote %d frames of %s to %s", n, seq.name, out)
    return out
