"""The localize wire format and the JSON models shared by the server and the light client.

numpy and pydantic only: no torch, no ``aceslam``, no server imports (the light client imports
this module). Byte-for-byte layout in ``docs/protocol.md``; in short, all little-endian::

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
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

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


class WireError(ValueError):
    """A localize request that cannot be encoded or decoded; ``code`` is one of :data:`WIRE_CODES`."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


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


# ------------------------------------------------------------------------------------------
# JSON models (responses)
# ------------------------------------------------------------------------------------------


class _Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class Timings(_Model):
    """Server-side milliseconds: wire decode, head prediction, RANSAC / PnP, and the whole request."""

    decode: float
    predict: float
    ransac: float
    total: float


class LocalizeResponse(_Model):
    """Result of one localize request. ``success=False`` (no pose found) is a 200, not an error.

    ``world_from_cam`` 4×4 row-major (camera-to-world, metres, OpenCV camera axes);
    ``quaternion_xyzw`` and ``translation`` are the same pose (rotation scalar-last, metres).
    On failure the pose is the identity.
    """

    success: bool
    world_from_cam: list[list[float]] = Field(min_length=4, max_length=4)
    quaternion_xyzw: list[float] = Field(min_length=4, max_length=4)
    translation: list[float] = Field(min_length=3, max_length=3)
    inlier_ratio: float = Field(ge=0.0, le=1.0)
    inliers: int = Field(ge=0)
    num_features: int = Field(ge=0)
    map_id: str
    timings_ms: Timings

    def world_from_cam_44(self) -> np.ndarray:
        return np.asarray(self.world_from_cam, dtype=np.float64)


class ExtractorModel(_Model):
    id: str
    weights_sha256: str
    descriptor_dim: int


class MapInfo(_Model):
    """A registered map's metadata (no weights)."""

    map_id: str
    size_bytes: int
    sha256: str
    created_utc: str
    uploaded_utc: str
    producer: str
    signer_key_id: str | None
    extractor: ExtractorModel
    head_kind: str
    training_stats: dict[str, float | int]


class MapList(_Model):
    maps: list[MapInfo]
    total: int


class Problem(_Model):
    """RFC 9457 problem details (``application/problem+json``) with a stable machine ``code``."""

    model_config = ConfigDict(frozen=True, extra="allow")

    type: str = "about:blank"
    title: str
    status: int
    detail: str = ""
    code: str


class Health(_Model):
    status: Literal["ok"] = "ok"
    version: str


class Ready(_Model):
    ready: bool
    checks: dict[str, bool]


def pose_fields(world_from_cam_44: np.ndarray) -> dict[str, list]:
    """``world_from_cam`` (4×4 list), ``quaternion_xyzw`` and ``translation`` of a pose, as JSON lists."""
    T = np.asarray(world_from_cam_44, dtype=np.float64)
    return {
        "world_from_cam": T.tolist(),
        "quaternion_xyzw": rotation_to_quaternion_xyzw(T[:3, :3]).tolist(),
        "translation": T[:3, 3].tolist(),
    }


def rotation_to_quaternion_xyzw(R_33: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w ≥ 0, of a rotation matrix (Shepperd's method, numerically safe)."""
    R = np.asarray(R_33, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 1e-12))
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(max(1.0 + R[1, 1] - R[0, 0] - R[2, 2], 1e-12))
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(max(1.0 + R[2, 2] - R[0, 0] - R[1, 1], 1e-12))
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q = np.asarray(q, dtype=np.float64)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q
