"""Writing maps: :func:`serialize` an artifact to bytes, :func:`save_map` and :func:`sign_file`.

Files are written with :func:`aceslam.fileio.atomic_write_bytes` (temp file in the same folder,
fsync, ``os.replace``): a reader sees the old map or the whole new one.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Mapping
from pathlib import Path

import torch
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from aceslam.artifact.format import (
    MAGIC,
    MAX_FILE_BYTES,
    MAX_HEADER_BYTES,
    MAX_TENSORS,
    MAX_TRAILER_BYTES,
    U32,
    U64,
    canonical_json,
)
from aceslam.artifact.keys import key_id
from aceslam.artifact.model import MapArtifact
from aceslam.artifact.read import parse_full, read_map_bytes
from aceslam.artifact.signing import with_trailer
from aceslam.errors import ArtifactBadHeaderError, ArtifactBadTensorsError, ArtifactTooLargeError, ArtifactWriteError
from aceslam.fileio import atomic_write_bytes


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


def serialize(artifact: MapArtifact, signing_key: Ed25519PrivateKey | None) -> bytes:
    """The artifact's bytes, signed with ``signing_key`` (``None``: unsigned, zero-length trailer).

    Does not re-validate the artifact (build it with :func:`~aceslam.artifact.build_artifact`); it
    checks only that the tensors are fp16 and the limits hold.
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
    prefix = MAGIC + U32.pack(len(header_bytes)) + header_bytes + U64.pack(len(blob)) + blob
    if len(prefix) + 4 + MAX_TRAILER_BYTES > MAX_FILE_BYTES:
        raise ArtifactTooLargeError(f"map would be {len(prefix)} bytes, the limit is {MAX_FILE_BYTES}")
    return with_trailer(prefix, signing_key)


def _write(path: Path, data: bytes) -> None:
    """The atomic write, its ``OSError`` as :class:`ArtifactWriteError` (one line)."""
    try:
        atomic_write_bytes(path, data)
    except OSError as e:
        raise ArtifactWriteError(f"cannot write map {path}: {e.strerror or e}") from None


def save_map(path: str | Path, artifact: MapArtifact, signing_key: Ed25519PrivateKey | None) -> Path:
    """Serialize and write atomically (temp file in the same folder, fsync, ``os.replace``)."""
    p = Path(path)
    _write(p, serialize(artifact, signing_key))
    return p


def sign_file(path: str | Path, signing_key: Ed25519PrivateKey) -> MapArtifact:
    """(Re-)sign an existing map in place, atomically; its header and weights are kept byte for byte.

    The file must pass every structural check (digest, version, tensors); any existing
    signature is replaced, not verified — signing vouches for the content as it now is.
    """
    p = Path(path)
    data = read_map_bytes(p)
    artifact, _, layout = parse_full(data, None, allow_unsigned=True)
    _write(p, with_trailer(data[: layout.prefix_end], signing_key))
    return dataclasses.replace(artifact, signer_key_id=key_id(signing_key), signature_verified=True)
