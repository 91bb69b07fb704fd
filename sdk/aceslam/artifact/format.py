"""The ``.acemap`` byte layout: constants and limits, canonical JSON, framing, header field checks.

Layout (byte for byte in ``docs/artifact.md``)::

    magic b"ACEMAP\\x00\\x01" | u32 LE header length | header JSON (canonical)
    | u64 LE blob length | tensor blob (safetensors, fp16) | u32 LE trailer length | trailer JSON

:func:`split_layout` cuts bytes into those sections (checking magic, lengths and limits, and
interpreting nothing); the ``h_*`` helpers check one header field each and raise
:class:`~aceslam.errors.ArtifactBadHeaderError`. Nothing here touches torch or the weights.
"""

from __future__ import annotations

import json
import math
import re
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from aceslam.errors import (
    ArtifactBadHeaderError,
    ArtifactBadMagicError,
    ArtifactError,
    ArtifactMalformedError,
    ArtifactTooLargeError,
    ArtifactTruncatedError,
)

MAGIC = b"ACEMAP\x00\x01"
FORMAT_VERSION = 1
SUPPORTED_VERSIONS = (1,)
SIGNATURE_ALG = "ed25519"
FILE_SUFFIX = ".acemap"

MAX_FILE_BYTES = 64 * 1024 * 1024
MAX_HEADER_BYTES = 1024 * 1024
MAX_TRAILER_BYTES = 4096
MAX_TENSORS = 64

# sanity bounds on header values (a header is checked before any tensor is allocated)
MAX_DESCRIPTOR_DIM = 16384
MAX_HIDDEN = 16384
MAX_LAYERS = 64
MAX_GRID = 1024
MAX_STR = 256
MAX_STATS = 256

# buffers fixed by the head config (TriMLP's unit basis): rebuilt on load, the blob's copy is checked
DERIVED_BUFFERS = ("basis_r",)

HEADER_REQUIRED = frozenset(
    {"format_version", "map_id", "created_utc", "producer", "extractor", "head", "bounds", "training_stats", "tensors_sha256"}
)
HEADER_OPTIONAL = frozenset({"keyframe_poses"})
TRAILER_KEYS = frozenset({"alg", "key_id", "signature"})
HEX64 = re.compile(r"[0-9a-f]{64}")
HEX16 = re.compile(r"[0-9a-f]{16}")

U32 = struct.Struct("<I")
U64 = struct.Struct("<Q")


# -- canonical JSON ---------------------------------------------------------------------------


def canonical_json(obj: Any) -> bytes:
    """Sorted keys, no spaces, ASCII (``\\uXXXX`` escapes), no NaN/Infinity."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False).encode("ascii")


def reject_constant(name: str) -> Any:
    """``json.loads(parse_constant=...)``: NaN, Infinity and -Infinity are not JSON numbers here."""
    raise ValueError(f"{name} is not allowed")


def read_canonical_object(raw: bytes, what: str, error: type[ArtifactError]) -> dict[str, Any]:
    """Decode ``raw`` as a JSON object that must be byte-identical to its :func:`canonical_json`."""
    try:
        obj = json.loads(raw.decode("utf-8"), parse_constant=reject_constant)
        again = canonical_json(obj)
    except (ValueError, RecursionError, TypeError, OverflowError):  # JSON, unicode, nesting, 1e999
        raise error(f"map {what} is not valid JSON") from None
    if not isinstance(obj, dict):
        raise error(f"map {what} is not a JSON object")
    if again != raw:
        raise error(f"map {what} is not canonical JSON (sorted keys, no spaces, ASCII, no duplicate keys)")
    return obj


# -- framing ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Layout:
    """The sections of an artifact's bytes (uninterpreted)."""

    header: bytes
    blob: bytes
    prefix_end: int  # offset of the trailer length field = the signed byte count
    trailer: bytes


def _need(data: bytes, end: int, what: str) -> None:
    if end > len(data):
        raise ArtifactTruncatedError(f"map is truncated: {what} ends at byte {end} but the file has {len(data)} bytes")


def _section(data: bytes, pos: int, length: struct.Struct, limit: int, what: str) -> tuple[bytes, int]:
    """The length-prefixed section ``what`` at ``pos`` → ``(its bytes, the offset after it)``."""
    _need(data, pos + length.size, f"the {what} length")
    (n,) = length.unpack_from(data, pos)
    pos += length.size
    if n > limit:
        raise ArtifactTooLargeError(f"map {what} length is {n} bytes, the limit is {limit}")
    _need(data, pos + n, f"the {what}")
    return data[pos : pos + n], pos + n


def split_layout(data: bytes) -> Layout:
    """Magic, size limits and the length fields (no content is interpreted yet)."""
    n = len(data)
    if n > MAX_FILE_BYTES:
        raise ArtifactTooLargeError(f"map is {n} bytes, the limit is {MAX_FILE_BYTES}")
    if data[:8] != MAGIC[: min(n, 8)]:
        raise ArtifactBadMagicError("not an ACE-SLAM map: the file does not start with the .acemap magic bytes")
    if n == 0:
        raise ArtifactTruncatedError("map is empty (0 bytes)")
    _need(data, 8, "the magic")
    header, pos = _section(data, 8, U32, MAX_HEADER_BYTES, "header")
    blob, prefix_end = _section(data, pos, U64, MAX_FILE_BYTES, "tensor blob")
    trailer, pos = _section(data, prefix_end, U32, MAX_TRAILER_BYTES, "signature trailer")
    if pos != n:
        raise ArtifactMalformedError(f"map has {n - pos} unexpected byte(s) after the signature trailer")
    return Layout(header=header, blob=blob, prefix_end=prefix_end, trailer=trailer)


# -- header field checks ----------------------------------------------------------------------


def bad_header(msg: str) -> ArtifactBadHeaderError:
    return ArtifactBadHeaderError(f"map header: {msg}")


def finite(v: Any) -> bool:
    """A JSON number (int or float, not bool) that is a finite float."""
    if type(v) is int:
        return abs(v) < 2**1000
    return type(v) is float and math.isfinite(v)


def h_int(obj: Mapping[str, Any], key: str, lo: int, hi: int, where: str) -> int:
    v = obj.get(key)
    if type(v) is not int or not lo <= v <= hi:
        raise bad_header(f"{where}{key} must be an integer in [{lo}, {hi}]")
    return v


def h_float(v: Any, what: str, positive: bool = False) -> float:
    if not finite(v) or (positive and v <= 0):
        raise bad_header(f"{what} must be a finite{' positive' if positive else ''} number")
    return float(v)


def h_str(obj: Mapping[str, Any], key: str, where: str = "") -> str:
    v = obj.get(key)
    if not isinstance(v, str) or not 0 < len(v) <= MAX_STR:
        raise bad_header(f"{where}{key} must be a non-empty string of at most {MAX_STR} characters")
    return v


def h_dict(obj: Mapping[str, Any], key: str, keys: Iterable[str]) -> Mapping[str, Any]:
    v = obj.get(key)
    if not isinstance(v, dict) or set(v) != set(keys):
        raise bad_header(f"{key} must be an object with exactly the fields {sorted(keys)}")
    return v
