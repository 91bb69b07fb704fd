"""Reading maps: :func:`parse` bytes, and the file-level load, verify, inspect and extractor check.

Nothing here uses pickle: the header is JSON, the weights are safetensors, and :func:`parse`
checks magic and size limits → signature → digest → format version → header fields → tensor
names, shapes, dtype and finiteness before any weight is used. :func:`parse` raises only
:class:`~aceslam.errors.ArtifactError` subclasses, whatever bytes it is given; each carries a
stable ``code``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import uuid
from collections.abc import Callable, Mapping
from datetime import datetime
from pathlib import Path
from typing import Any

import torch
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

from aceslam import __version__
from aceslam.artifact.format import (
    DERIVED_BUFFERS,
    HEADER_OPTIONAL,
    HEADER_REQUIRED,
    HEX64,
    MAX_DESCRIPTOR_DIM,
    MAX_FILE_BYTES,
    MAX_GRID,
    MAX_HIDDEN,
    MAX_LAYERS,
    MAX_STATS,
    MAX_STR,
    MAX_TENSORS,
    SIGNATURE_ALG,
    SUPPORTED_VERSIONS,
    U64,
    Layout,
    bad_header,
    finite,
    h_dict,
    h_float,
    h_int,
    h_str,
    read_canonical_object,
    reject_constant,
    split_layout,
)
from aceslam.artifact.model import Bounds, ExtractorIdentity, KeyframeRecord, MapArtifact, fresh_head
from aceslam.artifact.signing import check_signature, check_trusted
from aceslam.config import HEAD_KINDS, HeadConfig
from aceslam.errors import (
    ArtifactBadHeaderError,
    ArtifactBadTensorsError,
    ArtifactDigestMismatchError,
    ArtifactError,
    ArtifactMalformedError,
    ArtifactNonFiniteError,
    ArtifactTooLargeError,
    ArtifactUnreadableError,
    ArtifactUnsupportedVersionError,
    ConfigError,
    ExtractorMismatchError,
    InputError,
)
from aceslam.fileio import read_bounded
from aceslam.io.depth_correction import DepthCorrection

# -- header fields, one reader each (run in this order: the first bad field is the one reported) --


def _read_map_id(h: Mapping[str, Any]) -> str:
    map_id = h_str(h, "map_id")
    try:
        canonical = str(uuid.UUID(map_id))
    except ValueError:
        canonical = None
    if canonical != map_id:
        raise bad_header("map_id must be a lowercase UUID string")
    return map_id


def _read_created_utc(h: Mapping[str, Any]) -> str:
    created = h_str(h, "created_utc")
    try:
        datetime.fromisoformat(created)
    except ValueError:
        raise bad_header("created_utc must be an ISO-8601 date and time") from None
    return created


def _read_producer(h: Mapping[str, Any]) -> str:
    return h_str(h, "producer")


def _read_extractor(h: Mapping[str, Any]) -> ExtractorIdentity:
    ex = h_dict(h, "extractor", ("id", "weights_sha256", "descriptor_dim"))
    extractor = ExtractorIdentity(
        id=h_str(ex, "id", "extractor."),
        weights_sha256=h_str(ex, "weights_sha256", "extractor."),
        descriptor_dim=h_int(ex, "descriptor_dim", 1, MAX_DESCRIPTOR_DIM, "extractor."),
    )
    if not HEX64.fullmatch(extractor.weights_sha256):
        raise bad_header("extractor.weights_sha256 must be 64 lowercase hex digits")
    return extractor


def _read_head(h: Mapping[str, Any]) -> HeadConfig:
    hd = h_dict(h, "head", [f.name for f in dataclasses.fields(HeadConfig)])
    if hd["kind"] not in HEAD_KINDS:
        raise bad_header(f"head.kind must be one of {HEAD_KINDS}")
    try:
        return HeadConfig(
            kind=hd["kind"],
            hidden=h_int(hd, "hidden", 8, MAX_HIDDEN, "head."),
            layers=h_int(hd, "layers", 1, MAX_LAYERS, "head."),
            grid=h_int(hd, "grid", 2, MAX_GRID, "head."),
            basis_half_extent_m=h_float(hd["basis_half_extent_m"], "head.basis_half_extent_m", positive=True),
        )
    except ConfigError as e:
        raise bad_header(f"invalid head config ({e})") from None


def _read_bounds(h: Mapping[str, Any]) -> Bounds:
    bd = h_dict(h, "bounds", ("centre_3", "half_extent_m"))
    c = bd["centre_3"]
    if not isinstance(c, list) or len(c) != 3:
        raise bad_header("bounds.centre_3 must be a list of 3 numbers")
    return Bounds(
        centre_3=tuple(h_float(v, "bounds.centre_3") for v in c),  # type: ignore[arg-type]
        half_extent_m=h_float(bd["half_extent_m"], "bounds.half_extent_m", positive=True),
    )


def _read_training_stats(h: Mapping[str, Any]) -> dict[str, int | float]:
    ts = h["training_stats"]
    if not isinstance(ts, dict) or len(ts) > MAX_STATS:
        raise bad_header(f"training_stats must be an object of at most {MAX_STATS} numbers")
    stats: dict[str, int | float] = {}
    for k, v in ts.items():
        if not 0 < len(k) <= MAX_STR or not finite(v):
            raise bad_header("training_stats must map non-empty names to finite numbers")
        stats[k] = v
    try:  # a map records its depth correction whole or not at all
        DepthCorrection.from_stats(stats)
    except InputError as e:
        raise bad_header(str(e)) from None
    return stats


def _read_keyframe_poses(h: Mapping[str, Any]) -> tuple[KeyframeRecord, ...] | None:
    if "keyframe_poses" not in h:
        return None
    kp = h["keyframe_poses"]
    if not isinstance(kp, list):
        raise bad_header("keyframe_poses must be a list")
    out = []
    for item in kp:
        if not isinstance(item, dict) or set(item) != {"t", "world_from_cam"}:
            raise bad_header('each keyframe pose must be {"t", "world_from_cam"}')
        m = item["world_from_cam"]
        if not isinstance(m, list) or len(m) != 16:
            raise bad_header("keyframe_poses[].world_from_cam must be 16 numbers (4x4 row-major)")
        out.append(
            KeyframeRecord(
                t=h_float(item["t"], "keyframe_poses[].t"),
                world_from_cam=tuple(h_float(v, "keyframe_poses[].world_from_cam") for v in m),
            )
        )
    return tuple(out)


# MapArtifact field → its reader
_FIELD_READERS: dict[str, Callable[[Mapping[str, Any]], Any]] = {
    "map_id": _read_map_id,
    "created_utc": _read_created_utc,
    "producer": _read_producer,
    "extractor": _read_extractor,
    "head": _read_head,
    "bounds": _read_bounds,
    "training_stats": _read_training_stats,
    "keyframe_poses": _read_keyframe_poses,
}


def _read_header_fields(h: Mapping[str, Any]) -> dict[str, Any]:
    unknown = set(h) - HEADER_REQUIRED - HEADER_OPTIONAL
    missing = HEADER_REQUIRED - set(h)
    if unknown:
        raise bad_header(f"unknown field(s) {sorted(unknown)[:5]}")
    if missing:
        raise bad_header(f"missing field(s) {sorted(missing)}")
    return {name: read(h) for name, read in _FIELD_READERS.items()}


# -- tensors ----------------------------------------------------------------------------------


def _read_tensors(blob: bytes, descriptor_dim: int, config: HeadConfig, bounds: Bounds) -> dict[str, torch.Tensor]:
    # 1. the safetensors header, read by hand: names, dtypes and shapes before anything is allocated
    if len(blob) < 8:
        raise ArtifactBadTensorsError("map tensor blob is too short to be safetensors")
    (meta_len,) = U64.unpack_from(blob, 0)
    if meta_len > len(blob) - 8:
        raise ArtifactBadTensorsError("map tensor blob has an invalid safetensors header length")
    try:
        meta = json.loads(blob[8 : 8 + meta_len].decode("utf-8"), parse_constant=reject_constant)
    except (ValueError, RecursionError):
        raise ArtifactBadTensorsError("map tensor blob has an invalid safetensors header") from None
    if not isinstance(meta, dict):
        raise ArtifactBadTensorsError("map tensor blob has an invalid safetensors header")
    if len(meta) > MAX_TENSORS:
        raise ArtifactTooLargeError(f"map holds {len(meta)} tensors, the limit is {MAX_TENSORS}")

    expected = {k: tuple(v.shape) for k, v in fresh_head(descriptor_dim, config, "meta").state_dict().items()}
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
    fresh = fresh_head(descriptor_dim, config)
    want = {
        "centre_3": torch.tensor(bounds.centre_3, dtype=torch.float32),
        "half_extent": torch.tensor(bounds.half_extent_m, dtype=torch.float32),
    }
    for name, value in want.items():
        if not torch.equal(tensors[name], value.to(torch.float16)):
            raise ArtifactBadTensorsError(f"map buffer {name} disagrees with the header's bounds")
    for name in DERIVED_BUFFERS:
        # fixed by the config; compared within fp16 rounding (linspace may differ by an ulp across devices)
        if name in expected and not torch.allclose(tensors[name].float(), fresh.get_buffer(name), rtol=0.0, atol=1e-3):
            raise ArtifactBadTensorsError(f"map buffer {name} disagrees with the header's head config")
    return tensors


# -- parsing ----------------------------------------------------------------------------------


def parse_full(
    data: bytes | bytearray | memoryview,
    trusted_keys: Mapping[str, Ed25519PublicKey] | None,
    allow_unsigned: bool,
) -> tuple[MapArtifact, dict[str, Any], Layout]:
    """:func:`parse`, also returning the header as stored and the byte layout."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise TypeError(f"parse() takes bytes, got {type(data).__name__}")
    trusted = check_trusted(trusted_keys)
    if len(data) > MAX_FILE_BYTES:  # before copying a memoryview/bytearray
        raise ArtifactTooLargeError(f"map is {len(data)} bytes, the limit is {MAX_FILE_BYTES}")
    raw = bytes(data)
    try:
        layout = split_layout(raw)
        signer, verified = check_signature(raw, layout, trusted, allow_unsigned)
        header = read_canonical_object(layout.header, "header", ArtifactBadHeaderError)
        digest = header.get("tensors_sha256")
        if not isinstance(digest, str) or not HEX64.fullmatch(digest):
            raise bad_header("tensors_sha256 must be 64 lowercase hex digits")
        if hashlib.sha256(layout.blob).hexdigest() != digest:
            raise ArtifactDigestMismatchError(
                "map tensor blob does not match the header's tensors_sha256: the weights were modified or corrupted"
            )
        version = header.get("format_version")
        if type(version) is not int:
            raise bad_header("format_version must be an integer")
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
    return parse_full(data, trusted_keys, allow_unsigned)[0]


# -- files ------------------------------------------------------------------------------------


def read_map_bytes(path: str | Path) -> bytes:
    """A map file's bytes (at most ``MAX_FILE_BYTES``); :class:`ArtifactUnreadableError` when it cannot be read."""
    return read_bounded(path, MAX_FILE_BYTES, "map", ArtifactUnreadableError, ArtifactTooLargeError)


def load_map_file(
    path: str | Path,
    trusted_keys: Mapping[str, Ed25519PublicKey] | None,
    allow_unsigned: bool = False,
) -> MapArtifact:
    """Read and :func:`parse` a ``.acemap`` file."""
    return parse(read_map_bytes(path), trusted_keys, allow_unsigned)


def verify_file(path: str | Path, trusted_keys: Mapping[str, Ed25519PublicKey]) -> MapArtifact:
    """Full check of a map file, requiring a valid signature by one of ``trusted_keys``."""
    return load_map_file(path, trusted_keys, allow_unsigned=False)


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
    data = read_map_bytes(p)
    artifact, header, _ = parse_full(data, trusted_keys, allow_unsigned=True)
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
