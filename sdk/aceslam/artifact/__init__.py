"""The map artifact (``.acemap``): one signed, tamper-evident file holding a trained head.

Modules, each importing only those above it (and of the rest of the SDK only ``config``,
``errors``, ``fileio`` and ``reloc.heads``, none of which imports the artifact back):

* :mod:`~aceslam.artifact.format` — byte layout, limits, canonical JSON, header field checks;
* :mod:`~aceslam.artifact.keys` — Ed25519 key files, key ids, the per-user signing key;
* :mod:`~aceslam.artifact.model` — :class:`MapArtifact` and its parts, :func:`build_artifact`;
* :mod:`~aceslam.artifact.signing` — the signature trailer: sign, check, verify;
* :mod:`~aceslam.artifact.read` — :func:`parse`, :func:`load_map_file`, :func:`verify_file`,
  :func:`inspect_file`, :func:`check_extractor`;
* :mod:`~aceslam.artifact.write` — :func:`serialize`, :func:`save_map`, :func:`sign_file`;
* :mod:`~aceslam.artifact.maps` — a loaded map as a user sees it (:func:`~aceslam.artifact.maps.load_map`
  → a relocalizing ``SceneMap``); it needs the feature extractors and RANSAC, so it is not
  re-exported here and the format stays importable on its own.

Errors (all in :mod:`aceslam.errors`, each with a stable ``code``; byte-level failures are
``ArtifactError`` subclasses, listed with their codes in ``docs/artifact.md``)::

    AceSlamError
    ├── ArtifactError                      bad_artifact — parse() raises nothing else for any bytes
    │   ├── ArtifactUnreadableError        artifact_unreadable
    │   ├── ArtifactTruncatedError         artifact_truncated
    │   ├── ArtifactBadMagicError          artifact_bad_magic
    │   ├── ArtifactTooLargeError          artifact_too_large
    │   ├── ArtifactMalformedError         artifact_malformed
    │   ├── ArtifactUnsignedError          artifact_unsigned
    │   ├── ArtifactUnknownSignerError     artifact_unknown_signer
    │   ├── ArtifactBadSignatureError      artifact_bad_signature
    │   ├── ArtifactDigestMismatchError    artifact_digest_mismatch
    │   ├── ArtifactBadHeaderError         artifact_bad_header
    │   ├── ArtifactUnsupportedVersionError artifact_unsupported_version
    │   ├── ArtifactBadTensorsError        artifact_bad_tensors
    │   ├── ArtifactNonFiniteError         artifact_nonfinite (also build_artifact: fp16 overflow)
    │   └── ArtifactWriteError             artifact_unwritable
    └── InputError                         bad_input — build_artifact's arguments
        ├── KeyFileError                   bad_key — every key-file failure (keys)
        └── ExtractorMismatchError         extractor_mismatch — check_extractor, build_artifact
"""

from __future__ import annotations

from aceslam.artifact.format import (
    FILE_SUFFIX,
    FORMAT_VERSION,
    MAGIC,
    MAX_FILE_BYTES,
    MAX_HEADER_BYTES,
    MAX_TENSORS,
    MAX_TRAILER_BYTES,
    SIGNATURE_ALG,
    SUPPORTED_VERSIONS,
    canonical_json,
)
from aceslam.artifact.keys import (
    PRIVATE_KEY_NAME,
    PUBLIC_KEY_NAME,
    default_key_dir,
    default_user_key,
    generate_keypair,
    key_id,
    load_private_key,
    load_public_key,
    load_trusted_keys,
    private_key_pem,
    public_key_pem,
)
from aceslam.artifact.model import Bounds, ExtractorIdentity, KeyframeRecord, MapArtifact, build_artifact
from aceslam.artifact.read import check_extractor, inspect_file, load_map_file, parse, verify_file
from aceslam.artifact.write import save_map, serialize, sign_file

__all__ = [
    "FILE_SUFFIX",
    "FORMAT_VERSION",
    "MAGIC",
    "MAX_FILE_BYTES",
    "MAX_HEADER_BYTES",
    "MAX_TENSORS",
    "MAX_TRAILER_BYTES",
    "PRIVATE_KEY_NAME",
    "PUBLIC_KEY_NAME",
    "SIGNATURE_ALG",
    "SUPPORTED_VERSIONS",
    "Bounds",
    "ExtractorIdentity",
    "KeyframeRecord",
    "MapArtifact",
    "build_artifact",
    "canonical_json",
    "check_extractor",
    "default_key_dir",
    "default_user_key",
    "generate_keypair",
    "inspect_file",
    "key_id",
    "load_map_file",
    "load_private_key",
    "load_public_key",
    "load_trusted_keys",
    "parse",
    "private_key_pem",
    "public_key_pem",
    "save_map",
    "serialize",
    "sign_file",
    "verify_file",
]
