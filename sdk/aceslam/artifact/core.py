"""The map artifact (``.acemap``): one signed, tamper-evident file holding a trained head.

Layout (byte for byte in ``docs/artifact.md``)::

    magic b"ACEMAP\\x00\\x01" | u32 LE header length | header JSON (canonical)
    | u64 LE blob length | tensor blob (safetensors, fp16) | u32 LE trailer length | trailer JSON

The trailer is ``{"alg":"ed25519","key_id":...,"signature":base64}`` — an Ed25519 signature of
the SHA-256 digest of every byte before the trailer length — or nothing (length 0) when
unsigned. The header carries ``tensors_sha256``, the SHA-256 of the blob.

Nothing here uses pickle: the header is JSON, the weights are safetensors, and :func:`parse`
checks magic and size limits → signature → digest → format version → header fields → tensor
names, shapes, dtype and finiteness before any weight is used. :func:`parse` raises only
:class:`~aceslam.errors.ArtifactError` subclasses, whatever bytes it is given; each carries a
stable ``code``.

What the file holds: ids and hashes, the head's architecture, scene bounds, the head's fp16
weights and buffers, training statistics (numbers only), and — only when asked — keyframe poses.
It holds no images, no descriptors and no point cloud.
"""

from __future__ import annotations

import base64
import binascii
import dataclasses
import hashlib
import json
import math
import re
import struct
import uuid
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import torch
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from aceslam import __version__
from aceslam.config import HEAD_KINDS, HeadConfig
from aceslam.fileio import atomic_write_bytes, read_bounded
from aceslam.errors import (
    ArtifactBadHeaderError,
    ArtifactBadMagicError,
    ArtifactBadSignatureError,
    ArtifactBadTensorsError,
    ArtifactDigestMismatchError,
    ArtifactError,
    ArtifactMalformedError,
    ArtifactNonFiniteError,
    ArtifactTooLargeError,
    ArtifactTruncatedError,
    ArtifactUnknownSignerError,
    ArtifactUnreadableError,
    ArtifactUnsignedError,
    ArtifactUnsupportedVersionError,
    ArtifactWriteError,
    ConfigError,
    ExtractorMismatchError,
    InputError,
)
from aceslam.reloc.heads import SceneHead, build_head
from aceslam.artifact.keys import key_id as _key_id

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
_MAX_DESCRIPTOR_DIM = 16384
_MAX_HIDDEN = 16384
_MAX_LAYERS = 64
_MAX_GRID = 1024
_MAX_STR = 256
_MAX_STATS = 256

# buffers restored at full precision on load (the fp16 copies in the blob are checked against them)
_BOUNDS_BUFFERS = ("centre_3", "half_extent")
_DERIVED_BUFFERS = ("basis_r",)  # fixed by the head config (TriMLP's unit basis)

_HEADER_REQUIRED = frozenset(
    {"format_version", "map_id", "created_utc", "producer", "extractor", "head", "bounds", "training_stats", "tensors_sha256"}
)
_HEADER_OPTIONAL = frozenset({"keyframe_poses"})
_TRAILER_KEYS = frozenset({"alg", "key_id", "signature"})
_HEX64 = re.compile(r"[0-9a-f]{64}")
_HEX16 = re.compile(r"[0-9a-f]{16}")

_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")


# --------------------------------------------------------------------------------------------
# the typed artifact
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ExtractorIdentity:
    """The feature extractor a map was trained with."""

    id: str
    weights_sha256: str
    descriptor_dim: int


@dataclass(frozen=True)
class Bounds:
    """Basis / scene bounds, world frame, metres: the basis spans ``centre_3 ± half_extent_m``."""

    centre_3: tuple[float, float, float]
    half_extent_m: float


@dataclass(frozen=True)
class KeyframeRecord:
    """A keyframe's timestamp (seconds) and ``world_from_cam`` (4×4, row-major, 16 floats)."""

    t: float
    world_from_cam: tuple[float, ...]

    def matrix(self) -> np.ndarray:
        return np.asarray(self.world_from_cam, dtype=np.float64).reshape(4, 4)


@dataclass(frozen=True, eq=False)
class MapArtifact:
    """A map: header fields (typed) and the head's fp16 ``state_dict``.

    ``signer_key_id`` and ``signature_verified`` are filled in by :func:`parse` (they are not
    written by :func:`serialize`, which signs with whatever key it is given).
    """

    format_version: int
    map_id: str
    created_utc: str
    producer: str
    extractor: ExtractorIdentity
    head: HeadConfig
    bounds: Bounds
    training_stats: Mapping[str, int | float]
    state_dict: Mapping[str, torch.Tensor] = field(repr=False)
    keyframe_poses: tuple[KeyframeRecord, ...] | None = None
    signer_key_id: str | None = None
    signature_verified: bool = False

    @property
    def descriptor_dim(self) -> int:
        return self.extractor.descriptor_dim

    def header_dict(self) -> dict[str, Any]:
        """The header as written (less ``tensors_sha256``, which :func:`serialize` adds)."""
        header: dict[str, Any] = {
            "format_version": self.format_version,
            "map_id": self.map_id,
            "created_utc": self.created_utc,
            "producer": self.producer,
            "extractor": dataclasses.asdict(self.extractor),
            "head": dataclasses.asdict(self.head),
            "bounds": {"centre_3": list(self.bounds.centre_3), "half_extent_m": self.bounds.half_extent_m},
            "training_stats": dict(self.training_stats),
        }
        if self.keyframe_poses is not None:
            header["keyframe_poses"] = [{"t": k.t, "world_from_cam": list(k.world_from_cam)} for k in self.keyframe_poses]
        return header

    def to_head(self, device: str | torch.device = "cpu") -> SceneHead:
        """Rebuild the head (float32, on ``device``) with these weights; strict ``load_state_dict``.

        The scene bounds come from the header at full precision and the derived buffers from the
        head config (the blob's fp16 copies of both were checked against them by :func:`parse`).
        Building the head does not advance torch's global RNG.
        """
        head = _fresh_head(self.extractor.descriptor_dim, self.head)
        exact = {n: b.detach().clone() for n, b in head.named_buffers() if n in _DERIVED_BUFFERS}
        head.load_state_dict({k: v.to(torch.float32) for k, v in self.state_dict.items()}, strict=True)
        with torch.no_grad():
            head.centre_3.copy_(torch.tensor(self.bounds.centre_3, dtype=torch.float32))
            head.half_extent.fill_(float(self.bounds.half_extent_m))
            for name, value in exact.items():
                head.get_buffer(name).copy_(value)
        return head.to(device)


def _fresh_head(descriptor_dim: int, config: HeadConfig, device: str | torch.device = "cpu") -> SceneHead:
    """``build_head`` without touching the caller's RNG stream (init draws are discarded anyway)."""
    with torch.random.fork_rng(devices=[]):
        if str(device) == "meta":
            with torch.device("meta"):
                return build_head(descriptor_dim, config)
        return build_head(descriptor_dim, config)


# --------------------------------------------------------------------------------------------
# building
# --------------------------------------------------------------------------------------------


def _now_utc() -> str:
    return datetime.now(timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def _number(value: Any, what: str) -> int | float:
    """A finite Python int/float from an int/float/numpy scalar/0-d tensor (bools refused)."""
    if isinstance(value, torch.Tensor) and value.numel() == 1:
        value = value.item()
    if hasattr(value, "item") and not isinstance(value, (int, float)):
        value = value.item()  # numpy scalar
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{what} must be a number, got {type(value).__name__}")
    if isinstance(value, float) and not math.isfinite(value):
        raise InputError(f"{what} must be finite, got {value}")
    return int(value) if isinstance(value, int) else float(value)


def _normalise_poses(keyframe_poses: Any) -> tuple[KeyframeRecord, ...]:
    if hasattr(keyframe_poses, "timestamps_F") and hasattr(keyframe_poses, "world_from_cam_F44"):
        items: Iterable[Any] = zip(keyframe_poses.timestamps_F, keyframe_poses.world_from_cam_F44)
    else:
        items = keyframe_poses
    out = []
    for i, item in enumerate(items):
        if isinstance(item, KeyframeRecord):
            t, pose = item.t, item.world_from_cam
        elif isinstance(item, Mapping):
            t, pose = item["t"], item["world_from_cam"]
        else:
            t, pose = item
        flat = torch.as_tensor(pose).detach().to("cpu", torch.float64).reshape(-1)
        if flat.numel() != 16:
            raise InputError(f"keyframe pose {i} must be a 4x4 matrix (16 numbers), got {flat.numel()} numbers")
        values = tuple(_number(float(v), f"keyframe pose {i}") for v in flat.tolist())
        out.append(KeyframeRecord(t=float(_number(t, f"keyframe {i} timestamp")), world_from_cam=values))
    return tuple(out)


def build_artifact(
    head: SceneHead,
    extractor_id: str,
    extractor_sha256: str,
    descriptor_dim: int,
    training_stats: Mapping[str, Any],
    keyframe_poses: Any = None,
    *,
    map_id: str | None = None,
    created_utc: str | None = None,
) -> MapArtifact:
    """Snapshot a trained head into an artifact (fp16 weights and buffers, on the CPU).

    ``keyframe_poses`` (off by default): a :class:`~aceslam.io.trajectory.Trajectory`, or an iterable
    of ``(t, world_from_cam 4×4)`` pairs, ``{"t", "world_from_cam"}`` dicts or
    :class:`KeyframeRecord`. ``training_stats``: a flat dict of numbers (frames, keyframes,
    map_steps, samples, ...). Raises :class:`ArtifactNonFiniteError` when a weight is NaN/inf
    or overflows fp16.
    """
    if head.descriptor_dim != descriptor_dim:
        raise ExtractorMismatchError(
            f"the head takes {head.descriptor_dim}-d descriptors but the extractor gives {descriptor_dim}-d"
        )
    if not isinstance(extractor_id, str) or not 0 < len(extractor_id) <= _MAX_STR:
        raise InputError(f"extractor id must be a non-empty string, got {extractor_id!r}")
    if not isinstance(extractor_sha256, str) or not _HEX64.fullmatch(extractor_sha256):
        raise InputError(f"extractor weights sha256 must be 64 lowercase hex digits, got {extractor_sha256!r}")
    if not isinstance(training_stats, Mapping) or len(training_stats) > _MAX_STATS:
        raise InputError(f"training_stats must be a dict of at most {_MAX_STATS} numbers")
    stats = {}
    for k, v in training_stats.items():
        if not isinstance(k, str) or not 0 < len(k) <= _MAX_STR:
            raise InputError(f"training_stats keys must be non-empty strings, got {k!r}")
        stats[k] = _number(v, f"training_stats[{k!r}]")

    state: dict[str, torch.Tensor] = {}
    for name, tensor in head.state_dict().items():
        t16 = tensor.detach().to("cpu", torch.float16).contiguous().clone()
        bad = int((~torch.isfinite(t16)).sum())
        if bad:
            was_finite = bool(torch.isfinite(tensor.detach()).all())
            why = "overflow fp16 (|value| > 65504)" if was_finite else "are NaN or infinite"
            raise ArtifactNonFiniteError(f"cannot save the map: {bad} value(s) of {name} {why}")
        state[name] = t16

    centre = tuple(float(v) for v in head.centre_3.detach().to("cpu", torch.float32).tolist())
    half_extent = float(head.half_extent.detach().float().item())
    if not half_extent > 0:
        raise InputError(f"the head's half extent must be positive, got {half_extent}")
    if map_id is not None:
        try:
            ok = str(uuid.UUID(map_id)) == map_id
        except (ValueError, TypeError, AttributeError):
            ok = False
        if not ok:
            raise InputError(f"map_id must be a lowercase UUID string, got {map_id!r}")
    if created_utc is not None:
        try:
            datetime.fromisoformat(created_utc)
        except (ValueError, TypeError):
            raise InputError(f"created_utc must be an ISO-8601 date and time, got {created_utc!r}") from None
    try:
        poses = None if keyframe_poses is None else _normalise_poses(keyframe_poses)
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise InputError(f"keyframe_poses must be (t, 4x4 world_from_cam) pairs ({type(e).__name__}: {e})") from None
    cfg = dataclasses.replace(head.config, basis_half_extent_m=float(head.config.basis_half_extent_m))
    return MapArtifact(
        format_version=FORMAT_VERSION,
        map_id=map_id or str(uuid.uuid4()),
        created_utc=created_utc or _now_utc(),
        producer=f"aceslam {__version__}",
        extractor=ExtractorIdentity(id=extractor_id, weights_sha256=extractor_sha256, descriptor_dim=int(descriptor_dim)),
        head=cfg,
        bounds=Bounds(centre_3=centre, half_extent_m=half_extent),  # type: ignore[arg-type]
        training_stats=stats,
        state_dict=state,
        keyframe_poses=poses,
    )


# --------------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------------


def canonical_json(obj: Any) -> bytes:
    """Sorted keys, no spaces, ASCII (``\\uXXXX`` escapes), no NaN/Infinity."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False).encode("ascii")


def _tensor_blob(state_dict: Mapping[str, torch.Tensor]) -> bytes:
    from safetensors.torch import save

    if len(state_dict) > MAX_TENSORS:
        raise ArtifactTooLargeError(f"a map holds at most {MAX_TENSORS} tensors, this one has {len(state_dict)}")
    tensors = {}
    for name, t in state_dict.items():
        if not isinstance(t, torch.Tensor) or t.dtype != torch.float16:
            raise ArtifactBadTensorsError(f"tensor {name} must be an fp16 torch tensor")
        tensors[name] = t.detach().to("cpu").contiguous()
    return save(tensors)


def _trailer(prefix: bytes, signing_key: Ed25519PrivateKey) -> bytes:
    if not isinstance(signing_key, Ed25519PrivateKey):
        raise TypeError(f"signing_key must be an Ed25519PrivateKey, got {type(signing_key).__name__}")
    signature = signing_key.sign(hashlib.sha256(prefix).digest())
    return canonical_json(
        {"alg": SIGNATURE_ALG, "key_id": _key_id(signing_key), "signature": base64.b64encode(signature).decode("ascii")}
    )


def _with_trailer(prefix: bytes, signing_key: Ed25519PrivateKey | None) -> bytes:
    trailer = b"" if signing_key is None else _trailer(prefix, signing_key)
    return prefix + _U32.pack(len(trailer)) + trailer


def serialize(artifact: MapArtifact, signing_key: Ed25519PrivateKey | None) -> bytes:
    """The artifact's bytes, signed with ``signing_key`` (``None``: unsigned, zero-length trailer).

    Does not re-validate the artifact (build it with :func:`build_artifact`); it checks only
    that the tensors are fp16 and the limits hold.
    """
    blob = _tensor_blob(artifact.state_dict)
    header = artifact.header_dict()
    header["tensors_sha256"] = hashlib.sha256(blob).hexdigest()
    try:
        header_bytes = canonical_json(header)
    except (TypeError, ValueError) as e:
        raise ArtifactBadHeaderError(f"map header cannot be written as JSON: {e}") from None
    if len(header_bytes) > MAX_HEADER_BYTES:
        raise ArtifactTooLargeError(
            f"map header is {len(header_bytes)} bytes, the limit is {MAX_HEADER_BYTES} (too many keyframe poses?)"
        )
    prefix = MAGIC + _U32.pack(len(header_bytes)) + header_bytes + _U64.pack(len(blob)) + blob
    if len(prefix) + 4 + MAX_TRAILER_BYTES > MAX_FILE_BYTES:
        raise ArtifactTooLargeError(f"map would be {len(prefix)} bytes, the limit is {MAX_FILE_BYTES}")
    return _with_trailer(prefix, signing_key)


def _atomic_write(path: Path, data: bytes) -> None:
    try:
        atomic_write_bytes(path, data)
    except OSError as e:
        raise ArtifactWriteError(f"cannot write map {path}: {e.strerror or e}") from None


def save_map(path: str | Path, artifact: MapArtifact, signing_key: Ed25519PrivateKey | None) -> Path:
    """Serialize and write atomically (temp file in the same folder, fsync, ``os.replace``)."""
    p = Path(path)
    _atomic_write(p, serialize(artifact, signing_key))
    return p


# --------------------------------------------------------------------------------------------
# parsing
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Layout:
    header: bytes
    blob: bytes
    prefix_end: int  # offset of the trailer length field = the signed byte count
    trailer: bytes


def _split(data: bytes) -> _Layout:
    """Magic, size limits and the length fields (no content is interpreted yet)."""
    n = len(data)
    if n > MAX_FILE_BYTES:
        raise ArtifactTooLargeError(f"map is {n} bytes, the limit is {MAX_FILE_BYTES}")
    if data[:8] != MAGIC[: min(n, 8)]:
        raise ArtifactBadMagicError("not an ACE-SLAM map: the file does not start with the .acemap magic bytes")
    if n == 0:
        raise ArtifactTruncatedError("map is empty (0 bytes)")

    def need(end: int, what: str) -> None:
        if end > n:
            raise ArtifactTruncatedError(f"map is truncated: {what} ends at byte {end} but the file has {n} bytes")

    need(8, "the magic")
    pos = 8
    need(pos + 4, "the header length")
    (header_len,) = _U32.unpack_from(data, pos)
    pos += 4
    if header_len > MAX_HEADER_BYTES:
        raise ArtifactTooLargeError(f"map header length is {header_len} bytes, the limit is {MAX_HEADER_BYTES}")
    need(pos + header_len, "the header")
    header = data[pos : pos + header_len]
    pos += header_len
    need(pos + 8, "the tensor blob length")
    (blob_len,) = _U64.unpack_from(data, pos)
    pos += 8
    if blob_len > MAX_FILE_BYTES:
        raise ArtifactTooLargeError(f"map tensor blob length is {blob_len} bytes, the limit is {MAX_FILE_BYTES}")
    need(pos + blob_len, "the tensor blob")
    blob = data[pos : pos + blob_len]
    pos += blob_len
    prefix_end = pos
    need(pos + 4, "the signature trailer length")
    (trailer_len,) = _U32.unpack_from(data, pos)
    pos += 4
    if trailer_len > MAX_TRAILER_BYTES:
        raise ArtifactTooLargeError(f"map signature trailer length is {trailer_len} bytes, the limit is {MAX_TRAILER_BYTES}")
    need(pos + trailer_len, "the signature trailer")
    trailer = data[pos : pos + trailer_len]
    pos += trailer_len
    if pos != n:
        raise ArtifactMalformedError(f"map has {n - pos} unexpected byte(s) after the signature trailer")
    return _Layout(header=header, blob=blob, prefix_end=prefix_end, trailer=trailer)


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not allowed")


def _canonical_json_object(raw: bytes, what: str, error: type[ArtifactError]) -> dict[str, Any]:
    try:
        obj = json.loads(raw.decode("utf-8"), parse_constant=_reject_constant)
        again = canonical_json(obj)
    except (ValueError, RecursionError, TypeError, OverflowError):  # JSON, unicode, nesting, 1e999
        raise error(f"map {what} is not valid JSON") from None
    if not isinstance(obj, dict):
        raise error(f"map {what} is not a JSON object")
    if again != raw:
        raise error(f"map {what} is not canonical JSON (sorted keys, no spaces, ASCII, no duplicate keys)")
    return obj


def _read_trailer(trailer: bytes) -> tuple[str, bytes]:
    obj = _canonical_json_object(trailer, "signature trailer", ArtifactBadSignatureError)
    if set(obj) != _TRAILER_KEYS or not all(isinstance(v, str) for v in obj.values()):
        raise ArtifactBadSignatureError('map signature trailer must be {"alg", "key_id", "signature"} strings')
    if obj["alg"] != SIGNATURE_ALG:
        raise ArtifactBadSignatureError(f"map signature algorithm {obj['alg'][:32]!r} is not supported (only ed25519)")
    kid = obj["key_id"]
    if not _HEX16.fullmatch(kid):
        raise ArtifactBadSignatureError("map signature key id is not 16 lowercase hex digits")
    try:
        signature = base64.b64decode(obj["signature"].encode("ascii"), validate=True)
    except (binascii.Error, ValueError, UnicodeEncodeError):
        raise ArtifactBadSignatureError("map signature is not valid base64") from None
    if len(signature) != 64 or base64.b64encode(signature).decode("ascii") != obj["signature"]:
        raise ArtifactBadSignatureError("map signature is not a canonical base64 64-byte Ed25519 signature")
    return kid, signature


def _check_signature(
    data: bytes, layout: _Layout, trusted: Mapping[str, Ed25519PublicKey], allow_unsigned: bool
) -> tuple[str | None, bool]:
    if not layout.trailer:
        if not allow_unsigned:
            raise ArtifactUnsignedError("map is unsigned; refusing it (allow unsigned maps explicitly to load it)")
        return None, False
    kid, signature = _read_trailer(layout.trailer)
    public_key = trusted.get(kid)
    if public_key is None:
        if not allow_unsigned:
            raise ArtifactUnknownSignerError(
                f"map is signed by key {kid}, which is not trusted (add its .pub, or allow unsigned maps explicitly)"
            )
        return kid, False
    try:
        public_key.verify(signature, hashlib.sha256(data[: layout.prefix_end]).digest())
    except InvalidSignature:
        raise ArtifactBadSignatureError(
            f"map signature by key {kid} does not verify: the file was modified or corrupted after signing"
        ) from None
    return kid, True


# -- header fields ----------------------------------------------------------------------------


def _bad(msg: str) -> ArtifactBadHeaderError:
    return ArtifactBadHeaderError(f"map header: {msg}")


def _h_int(obj: Mapping[str, Any], key: str, lo: int, hi: int, where: str) -> int:
    v = obj.get(key)
    if type(v) is not int or not lo <= v <= hi:
        raise _bad(f"{where}{key} must be an integer in [{lo}, {hi}]")
    return v


def _finite(v: Any) -> bool:
    """A JSON number (int or float, not bool) that is a finite float."""
    if type(v) is int:
        return abs(v) < 2**1000
    return type(v) is float and math.isfinite(v)


def _h_float(v: Any, what: str, positive: bool = False) -> float:
    if not _finite(v) or (positive and v <= 0):
        raise _bad(f"{what} must be a finite{' positive' if positive else ''} number")
    return float(v)


def _h_str(obj: Mapping[str, Any], key: str, where: str = "") -> str:
    v = obj.get(key)
    if not isinstance(v, str) or not 0 < len(v) <= _MAX_STR:
        raise _bad(f"{where}{key} must be a non-empty string of at most {_MAX_STR} characters")
    return v


def _h_dict(obj: Mapping[str, Any], key: str, keys: Iterable[str]) -> Mapping[str, Any]:
    v = obj.get(key)
    if not isinstance(v, dict) or set(v) != set(keys):
        raise _bad(f"{key} must be an object with exactly the fields {sorted(keys)}")
    return v


def _read_header_fields(h: Mapping[str, Any]) -> dict[str, Any]:
    unknown = set(h) - _HEADER_REQUIRED - _HEADER_OPTIONAL
    missing = _HEADER_REQUIRED - set(h)
    if unknown:
        raise _bad(f"unknown field(s) {sorted(unknown)[:5]}")
    if missing:
        raise _bad(f"missing field(s) {sorted(missing)}")

    map_id = _h_str(h, "map_id")
    try:
        canonical = str(uuid.UUID(map_id))
    except ValueError:
        canonical = None
    if canonical != map_id:
        raise _bad("map_id must be a lowercase UUID string")
    created = _h_str(h, "created_utc")
    try:
        datetime.fromisoformat(created)
    except ValueError:
        raise _bad("created_utc must be an ISO-8601 date and time") from None
    producer = _h_str(h, "producer")

    ex = _h_dict(h, "extractor", ("id", "weights_sha256", "descriptor_dim"))
    extractor = ExtractorIdentity(
        id=_h_str(ex, "id", "extractor."),
        weights_sha256=_h_str(ex, "weights_sha256", "extractor."),
        descriptor_dim=_h_int(ex, "descriptor_dim", 1, _MAX_DESCRIPTOR_DIM, "extractor."),
    )
    if not _HEX64.fullmatch(extractor.weights_sha256):
        raise _bad("extractor.weights_sha256 must be 64 lowercase hex digits")

    hd = _h_dict(h, "head", [f.name for f in dataclasses.fields(HeadConfig)])
    if hd["kind"] not in HEAD_KINDS:
        raise _bad(f"head.kind must be one of {HEAD_KINDS}")
    try:
        head = HeadConfig(
            kind=hd["kind"],
            hidden=_h_int(hd, "hidden", 8, _MAX_HIDDEN, "head."),
            layers=_h_int(hd, "layers", 1, _MAX_LAYERS, "head."),
            grid=_h_int(hd, "grid", 2, _MAX_GRID, "head."),
            basis_half_extent_m=_h_float(hd["basis_half_extent_m"], "head.basis_half_extent_m", positive=True),
        )
    except ConfigError as e:
        raise _bad(f"invalid head config ({e})") from None

    bd = _h_dict(h, "bounds", ("centre_3", "half_extent_m"))
    c = bd["centre_3"]
    if not isinstance(c, list) or len(c) != 3:
        raise _bad("bounds.centre_3 must be a list of 3 numbers")
    bounds = Bounds(
        centre_3=tuple(_h_float(v, "bounds.centre_3") for v in c),  # type: ignore[arg-type]
        half_extent_m=_h_float(bd["half_extent_m"], "bounds.half_extent_m", positive=True),
    )

    ts = h["training_stats"]
    if not isinstance(ts, dict) or len(ts) > _MAX_STATS:
        raise _bad(f"training_stats must be an object of at most {_MAX_STATS} numbers")
    stats: dict[str, int | float] = {}
    for k, v in ts.items():
        if not 0 < len(k) <= _MAX_STR or not _finite(v):
            raise _bad("training_stats must map non-empty names to finite numbers")
        stats[k] = v

    poses = None
    if "keyframe_poses" in h:
        kp = h["keyframe_poses"]
        if not isinstance(kp, list):
            raise _bad("keyframe_poses must be a list")
        out = []
        for item in kp:
            if not isinstance(item, dict) or set(item) != {"t", "world_from_cam"}:
                raise _bad('each keyframe pose must be {"t", "world_from_cam"}')
            m = item["world_from_cam"]
            if not isinstance(m, list) or len(m) != 16:
                raise _bad("keyframe_poses[].world_from_cam must be 16 numbers (4x4 row-major)")
            out.append(
                KeyframeRecord(
                    t=_h_float(item["t"], "keyframe_poses[].t"),
                    world_from_cam=tuple(_h_float(v, "keyframe_poses[].world_from_cam") for v in m),
                )
            )
        poses = tuple(out)

    return dict(
        map_id=map_id,
        created_utc=created,
        producer=producer,
        extractor=extractor,
        head=head,
        bounds=bounds,
        training_stats=stats,
        keyframe_poses=poses,
    )


# -- tensors ----------------------------------------------------------------------------------


def _read_tensors(blob: bytes, descriptor_dim: int, config: HeadConfig, bounds: Bounds) -> dict[str, torch.Tensor]:
    # 1. the safetensors header, read by hand: names, dtypes and shapes before anything is allocated
    if len(blob) < 8:
        raise ArtifactBadTensorsError("map tensor blob is too short to be safetensors")
    (meta_len,) = _U64.unpack_from(blob, 0)
    if meta_len > len(blob) - 8:
        raise ArtifactBadTensorsError("map tensor blob has an invalid safetensors header length")
    try:
        meta = json.loads(blob[8 : 8 + meta_len].decode("utf-8"), parse_constant=_reject_constant)
    except (ValueError, RecursionError):
        raise ArtifactBadTensorsError("map tensor blob has an invalid safetensors header") from None
    if not isinstance(meta, dict):
        raise ArtifactBadTensorsError("map tensor blob has an invalid safetensors header")
    if len(meta) > MAX_TENSORS:
        raise ArtifactTooLargeError(f"map holds {len(meta)} tensors, the limit is {MAX_TENSORS}")

    expected = {k: tuple(v.shape) for k, v in _fresh_head(descriptor_dim, config, "meta").state_dict().items()}
    if set(meta) != set(expected):
        missing = sorted(set(expected) - set(meta))
        extra = sorted(set(meta) - set(expected))
        raise ArtifactBadTensorsError(
            f"map tensors do not match a {config.kind} head: missing {missing[:5]}, unexpected {[e[:64] for e in extra[:5]]}"
        )
    for name, shape in expected.items():
        entry = meta[name]
        if not isinstance(entry, dict) or entry.get("dtype") != "F16":
            raise ArtifactBadTensorsError(f"map tensor {name} must be fp16 (F16)")
        got = entry.get("shape")
        if not isinstance(got, list) or tuple(got) != shape:
            raise ArtifactBadTensorsError(f"map tensor {name} has shape {str(got)[:64]}, the head config implies {list(shape)}")

    # 2. the data (safetensors validates offsets and sizes)
    from safetensors.torch import load

    try:
        tensors = load(blob)
    except Exception as e:  # SafetensorError and friends
        reason = " ".join(str(e).split())[:120]
        raise ArtifactBadTensorsError(f"map tensor blob is not valid safetensors ({reason})") from None
    for name, shape in expected.items():
        t = tensors.get(name)
        if t is None or t.dtype != torch.float16 or tuple(t.shape) != shape:
            raise ArtifactBadTensorsError(f"map tensor {name} does not match its safetensors header")

    # 3. finiteness, then the buffers against the header and the head config
    for name, t in tensors.items():
        bad = int((~torch.isfinite(t)).sum())
        if bad:
            raise ArtifactNonFiniteError(f"map tensor {name} has {bad} NaN or infinite value(s)")
    fresh = _fresh_head(descriptor_dim, config)
    want = {
        "centre_3": torch.tensor(bounds.centre_3, dtype=torch.float32),
        "half_extent": torch.tensor(bounds.half_extent_m, dtype=torch.float32),
    }
    for name, value in want.items():
        if not torch.equal(tensors[name], value.to(torch.float16)):
            raise ArtifactBadTensorsError(f"map buffer {name} disagrees with the header's bounds")
    for name in _DERIVED_BUFFERS:
        # fixed by the config; compared within fp16 rounding (linspace may differ by an ulp across devices)
        if name in expected and not torch.allclose(tensors[name].float(), fresh.get_buffer(name), rtol=0.0, atol=1e-3):
            raise ArtifactBadTensorsError(f"map buffer {name} disagrees with the header's head config")
    return tensors


def _check_trusted(trusted_keys: Mapping[str, Ed25519PublicKey] | None) -> Mapping[str, Ed25519PublicKey]:
    if trusted_keys is None:
        return {}
    if not isinstance(trusted_keys, Mapping):
        raise TypeError("trusted_keys must be a mapping {key_id: Ed25519PublicKey} (see aceslam.artifact.keys.load_trusted_keys)")
    for k, v in trusted_keys.items():
        if not isinstance(v, Ed25519PublicKey):
            raise TypeError(f"trusted key {k!r} is a {type(v).__name__}, not an Ed25519PublicKey")
    return trusted_keys


def _parse_full(
    data: bytes | bytearray | memoryview,
    trusted_keys: Mapping[str, Ed25519PublicKey] | None,
    allow_unsigned: bool,
) -> tuple[MapArtifact, dict[str, Any], _Layout]:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise TypeError(f"parse() takes bytes, got {type(data).__name__}")
    trusted = _check_trusted(trusted_keys)
    if len(data) > MAX_FILE_BYTES:  # before copying a memoryview/bytearray
        raise ArtifactTooLargeError(f"map is {len(data)} bytes, the limit is {MAX_FILE_BYTES}")
    raw = bytes(data)
    try:
        layout = _split(raw)
        signer, verified = _check_signature(raw, layout, trusted, allow_unsigned)
        header = _canonical_json_object(layout.header, "header", ArtifactBadHeaderError)
        digest = header.get("tensors_sha256")
        if not isinstance(digest, str) or not _HEX64.fullmatch(digest):
            raise _bad("tensors_sha256 must be 64 lowercase hex digits")
        if hashlib.sha256(layout.blob).hexdigest() != digest:
            raise ArtifactDigestMismatchError(
                "map tensor blob does not match the header's tensors_sha256: the weights were modified or corrupted"
            )
        version = header.get("format_version")
        if type(version) is not int:
            raise _bad("format_version must be an integer")
        if version not in SUPPORTED_VERSIONS:
            raise ArtifactUnsupportedVersionError(
                f"map format version {version} is not supported by aceslam {__version__} (it reads {list(SUPPORTED_VERSIONS)})"
            )
        fields = _read_header_fields(header)
        tensors = _read_tensors(layout.blob, fields["extractor"].descriptor_dim, fields["head"], fields["bounds"])
        artifact = MapArtifact(
            format_version=version,
            state_dict=tensors,
            signer_key_id=signer,
            signature_verified=verified,
            **fields,
        )
    except ArtifactError:
        raise
    except Exception as e:  # a safety net: parse() raises nothing but ArtifactError for any bytes
        raise ArtifactMalformedError(f"map could not be parsed ({type(e).__name__})") from e
    return artifact, header, layout


def parse(
    data: bytes | bytearray | memoryview,
    trusted_keys: Mapping[str, Ed25519PublicKey] | None,
    allow_unsigned: bool = False,
) -> MapArtifact:
    """Check and decode an artifact; raises only :class:`ArtifactError` subclasses for bad bytes.

    Order: magic and size limits → signature (unsigned or unknown signer refused unless
    ``allow_unsigned``; a known signer's bad signature is always refused) → header JSON →
    ``tensors_sha256`` digest → format version → header fields → tensor names, shapes, fp16
    dtype, finiteness, and buffers against the header.
    """
    return _parse_full(data, trusted_keys, allow_unsigned)[0]


# --------------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------------


def _read_file(path: str | Path) -> bytes:
    return read_bounded(path, MAX_FILE_BYTES, "map", ArtifactUnreadableError, ArtifactTooLargeError)


def load_map_file(
    path: str | Path,
    trusted_keys: Mapping[str, Ed25519PublicKey] | None,
    allow_unsigned: bool = False,
) -> MapArtifact:
    """Read and :func:`parse` a ``.acemap`` file."""
    return parse(_read_file(path), trusted_keys, allow_unsigned)


def verify_file(path: str | Path, trusted_keys: Mapping[str, Ed25519PublicKey]) -> MapArtifact:
    """Full check of a map file, requiring a valid signature by one of ``trusted_keys``."""
    return load_map_file(path, trusted_keys, allow_unsigned=False)


def sign_file(path: str | Path, signing_key: Ed25519PrivateKey) -> MapArtifact:
    """(Re-)sign an existing map in place, atomically; its header and weights are kept byte for byte.

    The file must pass every structural check (digest, version, tensors); any existing
    signature is replaced, not verified — signing vouches for the content as it now is.
    """
    p = Path(path)
    data = _read_file(p)
    artifact, _, layout = _parse_full(data, None, allow_unsigned=True)
    _atomic_write(p, _with_trailer(data[: layout.prefix_end], signing_key))
    return dataclasses.replace(artifact, signer_key_id=_key_id(signing_key), signature_verified=True)


def inspect_file(path: str | Path, trusted_keys: Mapping[str, Ed25519PublicKey] | None = None) -> dict[str, Any]:
    """A JSON-able description of a map, without its weights.

    All structural checks run (limits, digest, version, header fields, tensor shapes,
    finiteness); the signature is verified only when its signer is in ``trusted_keys`` (a bad
    signature by a trusted signer still raises). Keys: ``path``, ``file_bytes``, ``file_sha256``,
    ``header`` (as stored, incl. ``tensors_sha256``), ``signature`` (``None`` when unsigned, else
    ``{"alg", "key_id", "verified"}``), ``tensors`` (``{name: {"dtype", "shape"}}``),
    ``parameters`` (total weight count).
    """
    p = Path(path)
    data = _read_file(p)
    artifact, header, layout = _parse_full(data, trusted_keys, allow_unsigned=True)
    return {
        "path": str(p),
        "file_bytes": len(data),
        "file_sha256": hashlib.sha256(data).hexdigest(),
        "header": header,
        "signature": None
        if artifact.signer_key_id is None
        else {"alg": SIGNATURE_ALG, "key_id": artifact.signer_key_id, "verified": artifact.signature_verified},
        "tensors": {k: {"dtype": "F16", "shape": list(v.shape)} for k, v in sorted(artifact.state_dict.items())},
        "parameters": int(sum(v.numel() for v in artifact.state_dict.values())),
    }


def check_extractor(artifact: MapArtifact, extractor_id: str, weights_sha256: str, descriptor_dim: int) -> None:
    """Raise :class:`ExtractorMismatchError` unless the features come from the map's extractor."""
    ex = artifact.extractor
    if (ex.id, ex.weights_sha256, ex.descriptor_dim) == (extractor_id, weights_sha256, descriptor_dim):
        return
    diffs = []
    if ex.id != extractor_id:
        diffs.append(f"extractor {extractor_id!r} instead of {ex.id!r}")
    if ex.descriptor_dim != descriptor_dim:
        diffs.append(f"{descriptor_dim}-d descriptors instead of {ex.descriptor_dim}-d")
    if ex.weights_sha256 != weights_sha256:
        diffs.append(f"weights sha256 {str(weights_sha256)[:12]}… instead of {ex.weights_sha256[:12]}…")
    raise ExtractorMismatchError(
        f"map {artifact.map_id} was trained with extractor {ex.id!r}, but the features come from "
        f"{'; '.join(diffs)}; use the map's extractor"
    )
