"""Binary frame messages of a streaming session (``docs/sessions.md``), little-endian::

    offset  size  field
    0       4     magic b"ACEF"
    4       2     version u16 (= 1)
    6       2     flags u16 (= 0, reserved)
    8       4     frame index u32
    12      4     reserved u32 (= 0)
    16      8     timestamp f64 (seconds, the camera's clock)
    24      ...   an RGB-D localize request (docs/protocol.md, kind 1): header, points, fp16 descriptors

The 24-byte header keeps the request's float32 arrays 4-byte aligned. numpy only.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from ..errors import WireError
from .wire import KIND_RGBD, MAX_FEATURES, decode_query, encode_rgbd_query

FRAME_MAGIC = b"ACEF"
FRAME_VERSION = 1
_FRAME_HEADER = struct.Struct("<4sHHIId")  # 24 bytes
FRAME_HEADER_BYTES = _FRAME_HEADER.size


@dataclass(frozen=True)
class StreamedFrame:
    """A decoded frame message: descriptors fp16 ``(N, D)``, camera-frame points float32 ``(N, 3)`` (metres)."""

    index: int
    timestamp: float
    descriptors_ND: np.ndarray
    points_cam_N3: np.ndarray


def encode_frame(
    index: int, timestamp: float, descriptors_ND: np.ndarray, points_cam_N3: np.ndarray, *, max_features: int = MAX_FEATURES
) -> bytes:
    """Bytes of one frame message; raises :class:`~aceslam_client.errors.WireError` on bad input."""
    if not 0 <= int(index) < 2**32:
        raise WireError("bad_shape", f"frame index must fit in u32, got {index}")
    if not math.isfinite(float(timestamp)):
        raise WireError("non_finite", "timestamp must be finite")
    body = encode_rgbd_query(descriptors_ND, points_cam_N3, max_features=max_features)
    return _FRAME_HEADER.pack(FRAME_MAGIC, FRAME_VERSION, 0, int(index), 0, float(timestamp)) + body


def decode_frame(data: bytes | bytearray | memoryview, *, max_features: int = MAX_FEATURES) -> StreamedFrame:
    """Parse a frame message; raises only :class:`~aceslam_client.errors.WireError` (codes of the
    localize request, plus ``bad_magic``/``bad_version``/``truncated`` for the frame header)."""
    buf = memoryview(data).cast("B")
    if len(buf) < FRAME_HEADER_BYTES:
        raise WireError("truncated", f"frame message is {len(buf)} bytes, its header alone is {FRAME_HEADER_BYTES}")
    magic, version, _flags, index, _reserved, timestamp = _FRAME_HEADER.unpack_from(buf, 0)
    if magic != FRAME_MAGIC:
        raise WireError("bad_magic", "not a frame message (magic must be b'ACEF')")
    if version != FRAME_VERSION:
        raise WireError("bad_version", f"frame version {version} is not supported (this side reads {FRAME_VERSION})")
    if not math.isfinite(timestamp):
        raise WireError("non_finite", "timestamp must be finite")
    query = decode_query(buf[FRAME_HEADER_BYTES:], max_features=max_features)
    if query.kind != KIND_RGBD or query.points_cam_N3 is None:
        raise WireError("bad_kind", "session frames carry RGB-D features (kind 1)")
    return StreamedFrame(int(index), float(timestamp), query.descriptors_ND, query.points_cam_N3)
