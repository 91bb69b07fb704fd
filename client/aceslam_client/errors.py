"""Every error the client raises (the tree is drawn in the package docstring), and the one mapping
from a server answer to its exception class.

HTTP errors arrive as ``application/problem+json`` with a stable ``code``; session errors arrive
as a WebSocket ``{"type": "error", "code": ...}`` message and a close code ``4000 + status``.
:func:`error_for` picks the class by ``code`` first (most specific), then by HTTP status.
"""

from __future__ import annotations


class AceSlamClientError(Exception):
    """Base class of everything this package raises."""


class TransportError(AceSlamClientError):
    """The server could not be reached, or the connection broke (after the retries)."""


class IntegrityError(AceSlamClientError):
    """Downloaded bytes do not match their announced SHA-256."""


class ApiError(AceSlamClientError):
    """The server refused a request: HTTP ``status``, stable ``code``, human ``detail``."""

    def __init__(self, status: int, code: str, detail: str = "", problem: dict | None = None) -> None:
        super().__init__(f"{status} {code}: {detail}" if detail else f"{status} {code}")
        self.status = status
        self.code = code
        self.detail = detail
        self.problem = problem or {}


class BadRequestError(ApiError):
    """400: the request is not well framed (bad magic, truncated body, ...)."""


class UnauthorizedError(ApiError):
    """401: missing, unknown or revoked API key."""


class ForbiddenError(ApiError):
    """403: the API key lacks the scope."""


class NotFoundError(ApiError):
    """404: no such resource for this tenant."""


class MapNotFoundError(NotFoundError):
    """404 ``map_not_found``."""


class ExtractorNotFoundError(NotFoundError):
    """404 ``extractor_not_found``: the server does not serve this extractor model."""


class ConflictError(ApiError):
    """409: e.g. ``map_exists``."""


class PayloadTooLargeError(ApiError):
    """413: the body is over the server's limit."""


class UnprocessableError(ApiError):
    """422: well framed but unacceptable (validation, non-finite values, bad artifact, ...)."""


class ArtifactRejectedError(UnprocessableError):
    """422 ``artifact_*``: the uploaded map is unsigned, tampered, from an unknown signer, ..."""


class DescriptorMismatchError(UnprocessableError):
    """422 ``descriptor_dim_mismatch`` / ``extractor_mismatch``: features from another extractor."""


class SessionBusyError(ApiError):
    """503 ``too_many_sessions``: the server runs as many sessions as it allows."""


class ServerError(ApiError):
    """5xx: the server failed (not the caller's fault)."""


class SessionError(AceSlamClientError):
    """A streaming session ended abnormally (closed without a ``finished`` message)."""


class FeatureError(AceSlamClientError):
    """The extractor model cannot be loaded, or a frame does not fit it."""


class WireError(AceSlamClientError, ValueError):
    """A localize request or session frame that cannot be encoded or decoded.

    ``code`` is one of :data:`aceslam_client.protocol.wire.WIRE_CODES` (the server answers it as
    a 400 or 422 problem with the same code). Also a ``ValueError``: bad input values.
    """

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


#: codes with their own class (checked before the status)
CODE_ERRORS: dict[str, type[ApiError]] = {
    "map_not_found": MapNotFoundError,
    "extractor_not_found": ExtractorNotFoundError,
    "descriptor_dim_mismatch": DescriptorMismatchError,
    "extractor_mismatch": DescriptorMismatchError,
    "too_many_sessions": SessionBusyError,
}

STATUS_ERRORS: dict[int, type[ApiError]] = {
    400: BadRequestError,
    401: UnauthorizedError,
    403: ForbiddenError,
    404: NotFoundError,
    409: ConflictError,
    413: PayloadTooLargeError,
    422: UnprocessableError,
}


def error_for(status: int, code: str, detail: str = "", problem: dict | None = None) -> ApiError:
    """The typed exception for a server answer (problem+json or a session error message)."""
    cls = CODE_ERRORS.get(code)
    if cls is None and code.startswith("artifact_"):
        cls = ArtifactRejectedError
    if cls is None:
        cls = STATUS_ERRORS.get(status) or (ServerError if status >= 500 else ApiError)
    return cls(status, code, detail, problem)
