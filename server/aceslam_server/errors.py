"""Every error the API returns: ``application/problem+json`` ``{type, title, status, detail, code}``.

The one place where failures become HTTP statuses: :class:`ProblemError` (raised by the server
itself), the SDK's :class:`~aceslam.errors.AceSlamError` tree (by class, most specific first),
the wire decoder's :class:`~aceslam_client.errors.WireError` (by code), an unreachable database
(:class:`~.storage.StorageUnavailableError` → 503 ``storage_unavailable``), FastAPI's request
validation errors, Starlette's HTTP errors (unknown route, wrong method) and, last, a catch-all
that logs the traceback server-side and answers a bare 500 ``internal_error``.
"""

from __future__ import annotations

import logging
from http import HTTPStatus

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from aceslam import errors as sdk
from aceslam_client.protocol import WireError

from . import AceSlamServerError
from .storage.base import StorageUnavailableError

log = logging.getLogger(__name__)

PROBLEM_JSON = "application/problem+json"
TYPE_BASE = "https://aceslam.dev/problems/"


class ProblemError(AceSlamServerError):
    """An error the server raises on purpose, with its HTTP status and stable code."""

    def __init__(self, status: int, code: str, detail: str = "", headers: dict[str, str] | None = None) -> None:
        super().__init__(detail or code)
        self.status = status
        self.code = code
        self.detail = detail
        self.headers = headers


# SDK error classes → HTTP status, most specific first (first isinstance match wins)
SDK_STATUS: tuple[tuple[type[sdk.AceSlamError], int], ...] = (
    (sdk.ArtifactUnreadableError, 500),  # a stored blob vanished: our fault, not the caller's
    (sdk.ArtifactWriteError, 507),
    (sdk.ArtifactError, 422),  # bad bytes, bad/unknown/missing signature, tampered
    (sdk.ExtractorMismatchError, 422),
    (sdk.KeyFileError, 500),  # a bad .pub in the trusted folder is the operator's, not the caller's
    (sdk.InputError, 422),
    (sdk.AceSlamError, 500),
)

# wire decoder codes → HTTP status: framing errors are 400, well-framed but unacceptable 422
WIRE_STATUS: dict[str, int] = {
    "bad_magic": 400,
    "bad_version": 400,
    "bad_kind": 400,
    "truncated": 400,
    "length_mismatch": 400,
    "bad_shape": 400,
    "too_many_features": 422,
    "bad_descriptor_dim": 422,
    "bad_intrinsics": 422,
    "non_finite": 422,
}

_HTTP_CODES = {401: "unauthorized", 403: "forbidden", 404: "not_found", 405: "method_not_allowed", 413: "payload_too_large"}


def sdk_status(exc: sdk.AceSlamError) -> int:
    for cls, status in SDK_STATUS:
        if isinstance(exc, cls):
            return status
    return 500


def problem(status: int, code: str, detail: str = "", headers: dict[str, str] | None = None, **extra) -> JSONResponse:
    """A problem+json response."""
    title = HTTPStatus(status).phrase if status in HTTPStatus._value2member_map_ else "Error"
    body = {"type": TYPE_BASE + code, "title": title, "status": status, "detail": detail, "code": code, **extra}
    return JSONResponse(body, status_code=status, media_type=PROBLEM_JSON, headers=headers)


def _validation_detail(exc: RequestValidationError) -> tuple[str, list[dict]]:
    errs = [
        {"loc": [str(x) for x in e.get("loc", ())], "msg": str(e.get("msg", "")), "type": str(e.get("type", ""))}
        for e in exc.errors()
    ]
    first = errs[0] if errs else {"loc": [], "msg": "invalid request"}
    return f"{'.'.join(first['loc'])}: {first['msg']}", errs


def install_handlers(app: FastAPI) -> None:
    """Register the handlers that turn every exception into problem+json."""

    @app.exception_handler(ProblemError)
    async def _api(_: Request, exc: ProblemError) -> JSONResponse:
        return problem(exc.status, exc.code, exc.detail, exc.headers)

    @app.exception_handler(WireError)
    async def _wire(_: Request, exc: WireError) -> JSONResponse:
        return problem(WIRE_STATUS.get(exc.code, 400), exc.code, str(exc))

    @app.exception_handler(sdk.AceSlamError)
    async def _sdk(_: Request, exc: sdk.AceSlamError) -> JSONResponse:
        status = sdk_status(exc)
        if status >= 500:
            log.error("server-side failure %s: %s", exc.code, exc)
            return problem(status, exc.code, "the server could not complete the request")
        return problem(status, exc.code, str(exc))

    @app.exception_handler(StorageUnavailableError)
    async def _storage(_: Request, exc: StorageUnavailableError) -> JSONResponse:
        log.error("storage unavailable: %s", exc)  # the message names host:port/db, never credentials
        return problem(503, "storage_unavailable", "the map database cannot be reached; retry later", {"Retry-After": "5"})

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        detail, errs = _validation_detail(exc)
        return problem(422, "validation_error", detail, errors=errs)

    @app.exception_handler(StarletteHTTPException)
    async def _http(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        code = _HTTP_CODES.get(exc.status_code, f"http_{exc.status_code}")
        return problem(exc.status_code, code, str(exc.detail or ""), dict(exc.headers or {}) or None)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return problem(500, "internal_error", "the server could not complete the request")
