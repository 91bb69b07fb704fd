"""The binary localize request, encoded by the client and the SDK, decoded by the server.

numpy only: no torch, no ``aceslam``, no server imports. Byte-for-byte layout in
``docs/protocol.md``; in short, all little-endian::

    header   16 B   magic b"ACEQ" | version u16 (=1) | kind u16 | N u32 | D u32
    camera          kind 2 only: fx fy cx cy f32 | n_dist u32 (0, 4 or 5) | n_dist × f32
    geometry        kind 1: points_cam f32 N×3 (metres, OpenCV camera axes)
                    kind 2: keypoints f32 N×2 (pixels, x right, y down)
    descriptors     fp16 N×D (row-major)

Every block is a multiple of 4 bytes long except the descriptors, which come last, so every
float32 array starts 4-byte aligned. The total length must match exactly.

:func:`decode_query` raises only :class:`WireError`, whose ``code`` is one of :data:`WIRE_CODES`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from ..errors import WireError

MAGIC = b"ACEQ"
VERSION = 1
KIND_RGBD = 1
KIND_RGB = 2
MAX_FEATURES = 16384
MAX_DESCRIPTOR_DIM = 4096
CONTENT_TYPE = "application/x-aceslam-query"

_HEADER = struct.Struct("<4sHHII")  # 16 bytes
_CAMERA = struct.Struct("<ffffI")  # 20 bytes
_DIST_COUNTS = (0, 4, 5)

#: stable error codes of :class:`WireError`
WIRE_CODES = (
    "bad_magic",
    "bad_version",
    "bad_kind",
    "truncated",
    "length_mismatch",
    "too_many_features",
    "bad_descriptor_dim",
    "bad_intrinsics",
    "non_finite",
    "bad_shape",
)


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics in pixels plus OpenCV distortion ``(k1, k2, p1, p2[, k3])`` (may be empty)."""

    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...] = ()

    @property
    def K_33(self) -> np.ndarray:
        """The 3×3 intrinsic matrix (float64, pixels)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Query:
    """A decoded localize request.

    ``descriptors_ND`` float16 (N, D); for RGB-D (kind 1) ``points_cam_N3`` float32 camera-frame
    points in metres and ``keypoints_N2``/``camera`` None; for RGB-only (kind 2) ``keypoints_N2``
    float32 pixels and ``camera`` set, ``points_cam_N3`` None.
    """

    kind: int
    descriptors_ND: np.ndarray
    points_cam_N3: np.ndarray | None = None
    keypoints_N2: np.ndarray | None = None
    camera: CameraModel | None = None

    @property
    def num_features(self) -> int:
        return int(self.descriptors_ND.shape[0])

    @property
    def descriptor_dim(self) -> int:
        return int(self.descriptors_ND.shape[1])

    @property
    def geometry(self) -> np.ndarray:
        """What is sent with the descriptors: ``points_cam_N3`` (kind 1) or ``keypoints_N2`` (kind 2)."""
        geometry = self.points_cam_N3 if self.kind == KIND_RGBD else self.keypoints_N2
        if geometry is None:  # decode_query always sets the one of its kind
            raise WireError("bad_shape", f"a kind {self.kind} query without its geometry")
        return geometry


# ------------------------------------------------------------------------------------------
# encoding
# ------------------------------------------------------------------------------------------


def _check_descriptors(descriptors_ND: np.ndarray, max_features: int) -> np.ndarray:
    d = np.asarray(descriptors_ND)
    if d.ndim != 2 or d.shape[1] < 1:
        raise WireError("bad_shape", f"descriptors must be N x D with D >= 1, got shape {d.shape}")
    if d.shape[0] > max_features:
        raise WireError("too_many_features", f"{d.shape[0]} features, at most {max_features}")
    if d.shape[1] > MAX_DESCRIPTOR_DIM:
        raise WireError("bad_descriptor_dim", f"D = {d.shape[1]}, at most {MAX_DESCRIPTOR_DIM}")
    with np.errstate(over="ignore", invalid="ignore"):
        d16 = np.ascontiguousarray(d, dtype="<f2")
    if not np.isfinite(d16).all():
        raise WireError("non_finite", "descriptors must be finite in float16 (|x| < 65504)")
    return d16


def _check_geometry(arr: np.ndarray, n: int, cols: int, what: str) -> np.ndarray:
    a = np.ascontiguousarray(arr, dtype="<f4")
    if a.shape != (n, cols):
        raise WireError("bad_shape", f"{what} must be {n} x {cols}, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise WireError("non_finite", f"{what} must be finite")
    return a


def _check_camera(camera: CameraModel) -> None:
    vals = np.array([camera.fx, camera.fy, camera.cx, camera.cy, *camera.dist], dtype=np.float64)
    if not np.isfinite(vals).all() or not np.isfinite(vals.astype(np.float32)).all():
        raise WireError("non_finite", "intrinsics must be finite float32 values")
    if camera.fx <= 0 or camera.fy <= 0:
        raise WireError("bad_intrinsics", f"focal lengths must be positive, got fx={camera.fx} fy={camera.fy}")
    if len(camera.dist) not in _DIST_COUNTS:
        raise WireError("bad_intrinsics", f"distortion needs 0, 4 or 5 coefficients, got {len(camera.dist)}")


def encode_rgbd_query(descriptors_ND: np.ndarray, points_cam_N3: np.ndarray, *, max_features: int = MAX_FEATURES) -> bytes:
    """Bytes of an RGB-D localize request (kind 1).

    ``descriptors_ND`` (N, D) any float dtype, sent as fp16; ``points_cam_N3`` (N, 3) camera-frame
    points in metres (OpenCV axes), sent as float32. Raises :class:`WireError` for bad shapes,
    non-finite values or more than ``max_features`` rows.
    """
    d16 = _check_descriptors(descriptors_ND, max_features)
    n, dim = d16.shape
    pts = _check_geometry(points_cam_N3, n, 3, "points_cam_N3")
    return _HEADER.pack(MAGIC, VERSION, KIND_RGBD, n, dim) + pts.tobytes() + d16.tobytes()


def encode_rgb_query(
    descriptors_ND: np.ndarray,
    keypoints_N2: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    dist: tuple[float, ...] | list[float] = (),
    *,
    max_features: int = MAX_FEATURES,
) -> bytes:
    """Bytes of an RGB-only localize request (kind 2), solved by the server with PnP-RANSAC.

    ``keypoints_N2`` (N, 2) pixel positions (x, y) of the descriptors in the image the intrinsics
    describe (pixels); ``dist`` OpenCV ``(k1, k2, p1, p2[, k3])`` or empty.
    """
    d16 = _check_descriptors(descriptors_ND, max_features)
    n, dim = d16.shape
    kps = _check_geometry(keypoints_N2, n, 2, "keypoints_N2")
    camera = CameraModel(float(fx), float(fy), float(cx), float(cy), tuple(float(x) for x in dist))
    _check_camera(camera)
    cam = _CAMERA.pack(camera.fx, camera.fy, camera.cx, camera.cy, len(camera.dist))
    cam += np.asarray(camera.dist, dtype="<f4").tobytes()
    return _HEADER.pack(MAGIC, VERSION, KIND_RGB, n, dim) + cam + kps.tobytes() + d16.tobytes()


# ------------------------------------------------------------------------------------------
# decoding
# ------------------------------------------------------------------------------------------


def _read_header(buf: memoryview, max_features: int) -> tuple[int, int, int]:
    if len(buf) < _HEADER.size:
        if bytes(buf[:4]) != MAGIC[: len(buf[:4])]:
            raise WireError("bad_magic", "not a localize request (magic must be b'ACEQ')")
        raise WireError("truncated", f"request is {len(buf)} bytes, the header alone is {_HEADER.size}")
    magic, version, kind, n, dim = _HEADER.unpack_from(buf, 0)
    if magic != MAGIC:
        raise WireError("bad_magic", "not a localize request (magic must be b'ACEQ')")
    if version != VERSION:
        raise WireError("bad_version", f"wire version {version} is not supported (this side reads {VERSION})")
    if kind not in (KIND_RGBD, KIND_RGB):
        raise WireError("bad_kind", f"query kind {kind} is unknown (1 = RGB-D, 2 = RGB-only)")
    if n > max_features:
        raise WireError("too_many_features", f"{n} features, at most {max_features}")
    if not 1 <= dim <= MAX_DESCRIPTOR_DIM:
        raise WireError("bad_descriptor_dim", f"D = {dim}, must be in [1, {MAX_DESCRIPTOR_DIM}]")
    return kind, n, dim


def _read_camera(buf: memoryview, offset: int) -> tuple[CameraModel, int]:
    if len(buf) < offset + _CAMERA.size:
        raise WireError("truncated", "request ends inside the camera block")
    fx, fy, cx, cy, n_dist = _CAMERA.unpack_from(buf, offset)
    offset += _CAMERA.size
    if n_dist not in _DIST_COUNTS:
        raise WireError("bad_intrinsics", f"distortion count {n_dist}, must be 0, 4 or 5")
    if len(buf) < offset + 4 * n_dist:
        raise WireError("truncated", "request ends inside the distortion coefficients")
    dist = tuple(float(x) for x in np.frombuffer(buf, "<f4", n_dist, offset))
    camera = CameraModel(float(fx), float(fy), float(cx), float(cy), dist)
    _check_camera(camera)
    return camera, offset + 4 * n_dist


def _expect_length(buf: memoryview, expected: int) -> None:
    if len(buf) < expected:
        raise WireError("truncated", f"request is {len(buf)} bytes, its header implies {expected}")
    if len(buf) > expected:
        raise WireError("length_mismatch", f"request is {len(buf)} bytes, its header implies {expected}")


def decode_query(data: bytes | bytearray | memoryview, *, max_features: int = MAX_FEATURES) -> Query:
    """Parse and check a localize request; raises only :class:`WireError`.

    Checks, in order: magic, version, kind, N ≤ ``max_features``, 1 ≤ D ≤ 4096, the camera block
    (kind 2), the exact total length, then finiteness of every array. The returned arrays are
    read-only views into ``data`` (no copy).
    """
    buf = memoryview(data).cast("B")
    kind, n, dim = _read_header(buf, max_features)
    offset = _HEADER.size
    camera = None
    if kind == KIND_RGB:
        camera, offset = _read_camera(buf, offset)
    cols = 3 if kind == KIND_RGBD else 2
    _expect_length(buf, offset + 4 * cols * n + 2 * n * dim)
    geom = np.frombuffer(buf, "<f4", n * cols, offset).reshape(n, cols)
    desc = np.frombuffer(buf, "<f2", n * dim, offset + 4 * cols * n).reshape(n, dim)
    if not np.isfinite(geom).all():
        raise WireError("non_finite", "points / keypoints must be finite")
    if not np.isfinite(desc).all():
        raise WireError("non_finite", "descriptors must be finite")
    if kind == KIND_RGBD:
        return Query(kind, desc, points_cam_N3=geom)
    return Query(kind, desc, keypoints_N2=geom, camera=camera)
