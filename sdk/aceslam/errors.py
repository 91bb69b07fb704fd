"""One error tree for the whole SDK.

Every error the SDK raises on purpose derives from :class:`AceSlamError` and carries a stable
``code`` (used by the CLI for its one-line messages and, later, by the server for problem+json).
An expected failure such as "no pose found" is *not* an error: it is a result with
``success=False``.
"""

from __future__ import annotations


class AceSlamError(Exception):
    """Base of every error raised on purpose by the SDK."""

    code = "aceslam_error"


class InputError(AceSlamError):
    """Bad user input: a missing folder, an unreadable image, a wrong shape, a NaN."""

    code = "bad_input"


class SequenceError(InputError):
    """An RGB-D sequence on disk is missing, empty, incomplete or inconsistent."""

    code = "bad_sequence"


class ConfigError(InputError):
    """An invalid configuration value or combination."""

    code = "bad_config"


class ExtractorError(AceSlamError):
    """The feature extractor cannot be built or run (e.g. missing user-supplied weights)."""

    code = "feature_error"


class ExtractorMismatchError(InputError):
    """Features from one extractor were given to a map trained with another."""

    code = "extractor_mismatch"


class ArtifactError(AceSlamError):
    """A map artifact is corrupt, truncated, tampered with, or of an unknown version."""

    code = "bad_artifact"


class KeyFileError(InputError):
    """A signing or public key file is missing, unreadable, not PEM, or not an Ed25519 key."""

    code = "bad_key"


# --- map artifact (.acemap) failures: one class, one stable code each (see docs/artifact.md) ---


class ArtifactUnreadableError(ArtifactError):
    """The artifact file cannot be read (missing, a folder, permission denied)."""

    code = "artifact_unreadable"


class ArtifactTruncatedError(ArtifactError):
    """The data ends before a length field, the header, the tensor blob or the trailer does."""

    code = "artifact_truncated"


class ArtifactBadMagicError(ArtifactError):
    """The data does not start with the ``.acemap`` magic bytes."""

    code = "artifact_bad_magic"


class ArtifactTooLargeError(ArtifactError):
    """The file, the header, the trailer or the tensor count exceeds its limit."""

    code = "artifact_too_large"


class ArtifactMalformedError(ArtifactError):
    """The byte layout is inconsistent (e.g. trailing bytes after the trailer)."""

    code = "artifact_malformed"


class ArtifactUnsignedError(ArtifactError):
    """The artifact carries no signature and unsigned maps were not allowed."""

    code = "artifact_unsigned"


class ArtifactUnknownSignerError(ArtifactError):
    """The artifact is signed by a key that is not among the trusted keys."""

    code = "artifact_unknown_signer"


class ArtifactBadSignatureError(ArtifactError):
    """The signature trailer is malformed or does not verify with the signer's key."""

    code = "artifact_bad_signature"


class ArtifactDigestMismatchError(ArtifactError):
    """The tensor blob does not hash to the header's ``tensors_sha256``."""

    code = "artifact_digest_mismatch"


class ArtifactBadHeaderError(ArtifactError):
    """The header is not canonical JSON or a field is missing, unknown, or of the wrong type."""

    code = "artifact_bad_header"


class ArtifactUnsupportedVersionError(ArtifactError):
    """The header's ``format_version`` is not one this SDK reads."""

    code = "artifact_unsupported_version"


class ArtifactBadTensorsError(ArtifactError):
    """Tensor names, shapes or dtypes differ from what the header's head config implies."""

    code = "artifact_bad_tensors"


class ArtifactNonFiniteError(ArtifactError):
    """A weight or buffer is NaN or infinite."""

    code = "artifact_nonfinite"


class ArtifactWriteError(ArtifactError):
    """The artifact file cannot be written (folder missing and not creatable, disk full, ...)."""

    code = "artifact_unwritable"
