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


class FeatureError(AceSlamError):
    """The feature extractor cannot be built or run (e.g. missing user-supplied weights)."""

    code = "feature_error"


class ExtractorMismatchError(InputError):
    """Features from one extractor were given to a map trained with another."""

    code = "extractor_mismatch"


class ArtifactError(AceSlamError):
    """A map artifact is corrupt, truncated, tampered with, or of an unknown version."""

    code = "bad_artifact"
