"""On-device features: the exported extractor (ONNX) through onnxruntime, numpy + OpenCV only.

Reproduces the SDK's ``FeatureExtractor.extract`` exactly (``aceslam.features.extractors``, recorded in the
model's sidecar JSON): RGB → gray (``cv2.cvtColor``), resize with ``INTER_AREA`` to
``(round(W·s), round(H·s))``, crop to multiples of 8, ``/ 255``; descriptor cell ``(i, j)`` sits
at resized pixel ``(8j + 3.5, 8i + 3.5)``, i.e. original pixel ``(p + 0.5) / s − 0.5``; depth is
read at the nearest pixel, kept when finite and in (0.1, 10) m, and unprojected with the
intrinsics (undistorted with OpenCV when the camera has distortion).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

from .errors import FeatureError
from .geometry import CELL, cell_centres, unproject
from .protocol.models import ExtractorInfo
from .protocol.wire import MAX_FEATURES, CameraModel, encode_rgb_query, encode_rgbd_query

log = logging.getLogger(__name__)

MIN_DEPTH_M = 0.1
MAX_DEPTH_M = 10.0
DEFAULT_SCALE = 0.5


@dataclass(frozen=True)
class Features:
    """Features of one frame (only those with valid depth).

    ``descriptors_ND`` float32 unit vectors; ``points_cam_N3`` float32 camera-frame points (OpenCV
    axes, metres); ``pixels_N2`` float32 (x, y) in the original image; ``colors_N3`` uint8 RGB.
    """

    index: int
    timestamp: float
    descriptors_ND: np.ndarray
    points_cam_N3: np.ndarray
    pixels_N2: np.ndarray
    colors_N3: np.ndarray

    def __len__(self) -> int:
        return int(self.descriptors_ND.shape[0])

    def subset(self, max_features: int, seed: int = 0) -> Features:
        """At most ``max_features`` of them (a seeded random subset, order kept)."""
        if len(self) <= max_features:
            return self
        keep = np.sort(np.random.default_rng(seed).permutation(len(self))[:max_features])
        return Features(
            self.index,
            self.timestamp,
            self.descriptors_ND[keep],
            self.points_cam_N3[keep],
            self.pixels_N2[keep],
            self.colors_N3[keep],
        )

    def to_rgbd_query(self, max_features: int = MAX_FEATURES, seed: int = 0) -> bytes:
        """A localize request (descriptors + local points), subsampled to ``max_features``."""
        f = self.subset(max_features, seed)
        return encode_rgbd_query(f.descriptors_ND, f.points_cam_N3, max_features=max_features)

    def to_rgb_query(self, camera: CameraModel, max_features: int = MAX_FEATURES, seed: int = 0) -> bytes:
        """An RGB-only localize request (descriptors + pixels + intrinsics; solved by PnP)."""
        f = self.subset(max_features, seed)
        return encode_rgb_query(
            f.descriptors_ND, f.pixels_N2, camera.fx, camera.fy, camera.cx, camera.cy, camera.dist, max_features=max_features
        )


def _session(model_path: Path, num_threads: int, providers: list[str] | None) -> ort.InferenceSession:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = num_threads  # 0 = onnxruntime's choice (all cores)
    opts.inter_op_num_threads = 1
    # idle pool threads sleep instead of spinning: spinning ones took the cores from the app's next
    # step (measured: a torch RANSAC after extraction 12 → 21 ms on 2 cores), for no gain here
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.log_severity_level = 3  # warnings about unused initialisers are noise here
    try:
        return ort.InferenceSession(str(model_path), sess_options=opts, providers=providers or ["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own untyped errors for unreadable models
        raise FeatureError(f"cannot load the extractor model {model_path}: {type(e).__name__}: {e}") from None


def _read_sidecar(model_path: Path) -> ExtractorInfo | None:
    sidecar = model_path.with_suffix(".json")
    if not sidecar.is_file():
        return None
    raw = json.loads(sidecar.read_text())
    raw.setdefault("size_bytes", model_path.stat().st_size)
    return ExtractorInfo.model_validate(raw)


class FeatureExtractor:
    """Dense descriptors of RGB-D frames with the exported ONNX extractor (same outputs as the SDK).

    ``model_path``: ``<extractor_id>.onnx`` (its sidecar ``.json`` is read when ``info`` is not
    given). ``scale``: resize factor before the network (default: the model info's, else 0.5;
    use the map's ``training_stats["feature_scale"]``). ``num_threads``: onnxruntime intra-op
    threads (1 keeps an AR app's other work responsive; 0 = all cores).
    """

    def __init__(
        self,
        model_path: str | Path,
        *,
        info: ExtractorInfo | None = None,
        scale: float | None = None,
        num_threads: int = 1,
        providers: list[str] | None = None,
    ) -> None:
        self.model_path = Path(model_path)
        if not self.model_path.is_file():
            raise FeatureError(f"extractor model not found: {self.model_path}")
        self.info = info or _read_sidecar(self.model_path)
        self.scale = float(scale if scale is not None else (self.info.scale if self.info else DEFAULT_SCALE))
        if not 0.1 <= self.scale <= 1.0:
            raise FeatureError(f"scale must be in [0.1, 1], got {self.scale}")
        self._session = _session(self.model_path, num_threads, providers)
        self._input = self._session.get_inputs()[0].name
        self.extractor_id = self.info.extractor_id if self.info else self.model_path.stem
        self.weights_sha256 = self.info.weights_sha256 if self.info else None
        out_shape = self._session.get_outputs()[0].shape
        self.descriptor_dim = int(self.info.descriptor_dim if self.info else out_shape[1])

    def preprocess(self, rgb_HW3: np.ndarray) -> np.ndarray:
        """uint8 RGB ``(H, W, 3)`` → the model input ``(1, 1, h, w)`` float32 in [0, 1], h, w multiples of 8."""
        if rgb_HW3.ndim != 3 or rgb_HW3.shape[2] != 3 or rgb_HW3.dtype != np.uint8:
            raise FeatureError(f"rgb must be H x W x 3 uint8, got {rgb_HW3.shape} {rgb_HW3.dtype}")
        h, w = rgb_HW3.shape[:2]
        gray = cv2.cvtColor(rgb_HW3, cv2.COLOR_RGB2GRAY)
        if self.scale != 1.0:
            gray = cv2.resize(gray, (int(round(w * self.scale)), int(round(h * self.scale))), interpolation=cv2.INTER_AREA)
        gh, gw = gray.shape[0] // CELL * CELL, gray.shape[1] // CELL * CELL
        if gh == 0 or gw == 0:
            raise FeatureError(f"a {w}x{h} image at scale {self.scale} is smaller than one {CELL}x{CELL} cell")
        return (gray[:gh, :gw].astype(np.float32) / np.float32(255.0))[None, None]

    def descriptor_map(self, gray_11HW: np.ndarray) -> np.ndarray:
        """Model input ``(1, 1, h, w)`` → descriptors ``(1, D, h/8, w/8)`` float32."""
        return self._session.run(None, {self._input: np.ascontiguousarray(gray_11HW, dtype=np.float32)})[0]

    def extract(
        self, rgb_HW3: np.ndarray, depth_HW: np.ndarray, camera: CameraModel, index: int = 0, timestamp: float = 0.0
    ) -> Features:
        """Features of one RGB-D frame: ``depth_HW`` float32 metres (0 = invalid), same size as ``rgb_HW3``."""
        if depth_HW.shape != rgb_HW3.shape[:2]:
            raise FeatureError(f"depth {depth_HW.shape} does not match rgb {rgb_HW3.shape[:2]}")
        desc = self.descriptor_map(self.preprocess(rgb_HW3))[0]  # (D, gh, gw)
        d, gh, gw = desc.shape
        desc_ND = desc.reshape(d, -1).T
        pix = ((cell_centres(gh, gw) + 0.5) / self.scale - 0.5).astype(np.float32)  # as the SDK computes it
        h, w = depth_HW.shape
        xi = np.clip(np.rint(pix[:, 0]).astype(np.int64), 0, w - 1)
        yi = np.clip(np.rint(pix[:, 1]).astype(np.int64), 0, h - 1)
        depth, color = depth_HW[yi, xi].astype(np.float32), rgb_HW3[yi, xi]
        valid = np.isfinite(depth) & (depth > MIN_DEPTH_M) & (depth < MAX_DEPTH_M)
        pix, depth = pix[valid], depth[valid]
        return Features(
            index=int(index),
            timestamp=float(timestamp),
            descriptors_ND=np.ascontiguousarray(desc_ND[valid], dtype=np.float32),
            points_cam_N3=unproject(pix, depth, camera),
            pixels_N2=pix,
            colors_N3=color[valid],
        )
