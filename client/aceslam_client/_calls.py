"""The one implementation behind :class:`~aceslam_client.client.Client` and ``AsyncClient``.

Every endpoint is a function returning a :class:`Call` (method, path, body, expected statuses,
how to parse the answer, whether it may be retried). The sync and async clients only differ in
how they send a call (:mod:`aceslam_client.client`); building requests, parsing answers, mapping
errors, the retry policy and the extractor-model cache all live here.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from pydantic import BaseModel, ValidationError

from .errors import ApiError, IntegrityError, error_for
from .files import atomic_write_bytes
from .protocol.models import ExtractorInfo, ExtractorList, Health, LocalizeResponse, MapInfo, MapList, Ready
from .protocol.wire import CONTENT_TYPE

log = logging.getLogger(__name__)

#: seconds: whole request / connection set-up
TIMEOUT_S = 30.0
CONNECT_TIMEOUT_S = 5.0
#: retries after the first try (idempotent calls; others only when the connection never opened)
MAX_RETRIES = 2
#: first back-off (seconds), doubled per retry
BACKOFF_S = 0.25
RETRY_STATUSES = frozenset({502, 503, 504})
SHA256_HEADER = "X-Content-SHA256"
OCTET = "application/octet-stream"
_SAFE_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")


def default_timeout() -> httpx.Timeout:
    return httpx.Timeout(TIMEOUT_S, connect=CONNECT_TIMEOUT_S)


@dataclass(frozen=True)
class Call:
    """One HTTP request and how to read its answer."""

    method: str
    path: str
    parse: Callable[[httpx.Response], Any]
    content: bytes | None = None
    params: dict[str, Any] | None = None
    headers: dict[str, str] = field(default_factory=dict)
    expect: tuple[int, ...] = (200,)
    idempotent: bool = True  # safe to send twice (GET, DELETE, localize)


def _model(cls: type[BaseModel]) -> Callable[[httpx.Response], Any]:
    def parse(response: httpx.Response) -> Any:
        try:
            return cls.model_validate(response.json())
        except (ValueError, ValidationError) as e:
            raise ApiError(response.status_code, "bad_response", f"unexpected answer: {str(e)[:200]}") from None

    return parse


def _segment(value: str, what: str) -> str:
    """A path segment the server can accept (keeps '/' and '..' out of URLs)."""
    if not isinstance(value, str) or not _SAFE_ID.fullmatch(value):
        raise ValueError(f"{what} must be 1-64 characters of [A-Za-z0-9._-], got {value!r}")
    return value


# --- endpoints ------------------------------------------------------------------------------


def health() -> Call:
    return Call("GET", "/v1/health", _model(Health))


def ready() -> Call:
    return Call("GET", "/v1/ready", _model(Ready), expect=(200, 503))


def upload_map(data: bytes) -> Call:
    return Call(
        "POST", "/v1/maps", _model(MapInfo), content=data, headers={"Content-Type": OCTET}, expect=(201,), idempotent=False
    )


def list_maps(limit: int = 100, offset: int = 0) -> Call:
    return Call("GET", "/v1/maps", _model(MapList), params={"limit": limit, "offset": offset})


def get_map(map_id: str) -> Call:
    return Call("GET", f"/v1/maps/{_segment(map_id, 'map_id')}", _model(MapInfo))


def delete_map(map_id: str) -> Call:
    return Call("DELETE", f"/v1/maps/{_segment(map_id, 'map_id')}", lambda r: None, expect=(204,))


def localize(map_id: str, body: bytes) -> Call:
    # read-only on the server: retrying it is safe
    return Call(
        "POST",
        f"/v1/maps/{_segment(map_id, 'map_id')}/localize",
        _model(LocalizeResponse),
        content=body,
        headers={"Content-Type": CONTENT_TYPE},
    )


def list_extractors() -> Call:
    return Call("GET", "/v1/extractors", _model(ExtractorList))


def extractor_info(extractor_id: str) -> Call:
    return Call("GET", f"/v1/extractors/{_segment(extractor_id, 'extractor_id')}/info", _model(ExtractorInfo))


def extractor_model(extractor_id: str) -> Call:
    return Call("GET", f"/v1/extractors/{_segment(extractor_id, 'extractor_id')}", lambda r: r)


# --- answers --------------------------------------------------------------------------------


def error_from_response(response: httpx.Response) -> ApiError:
    """The typed exception for a non-expected answer (problem+json when the server sent one)."""
    problem: dict = {}
    try:
        body = response.json()
        if isinstance(body, dict):
            problem = body
    except ValueError:
        pass
    code = str(problem.get("code") or f"http_{response.status_code}")
    detail = str(problem.get("detail") or problem.get("title") or response.reason_phrase or "")
    return error_for(response.status_code, code, detail, problem)


def read_answer(call: Call, response: httpx.Response) -> Any:
    if response.status_code not in call.expect:
        raise error_from_response(response)
    return call.parse(response)


def retry_delay(call: Call, attempt: int, response: httpx.Response | None, exc: Exception | None) -> float | None:
    """Seconds to wait before trying ``call`` again after try number ``attempt`` (0-based), or None."""
    if attempt >= MAX_RETRIES:
        return None
    delay = BACKOFF_S * (2**attempt)
    if exc is not None:
        never_sent = isinstance(exc, (httpx.ConnectError, httpx.ConnectTimeout))
        return delay if (call.idempotent or never_sent) else None
    if response is not None and call.idempotent and response.status_code in RETRY_STATUSES and 503 not in call.expect:
        return delay
    return None


# --- extractor model cache ------------------------------------------------------------------


def default_cache_dir() -> Path:
    """``$ACESLAM_CLIENT_CACHE`` or ``~/.cache/aceslam-client``."""
    env = os.environ.get("ACESLAM_CLIENT_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "aceslam-client"


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def cached_model(cache_dir: Path, info: ExtractorInfo) -> Path | None:
    """The cached ``<id>.onnx`` when its bytes hash to ``info.onnx_sha256``."""
    path = Path(cache_dir) / f"{_segment(info.extractor_id, 'extractor_id')}.onnx"
    if path.is_file() and _sha256_file(path) == info.onnx_sha256:
        return path
    return None


def store_model(cache_dir: Path, info: ExtractorInfo, response: httpx.Response) -> Path:
    """Verify downloaded model bytes (SHA-256 vs header and info) and write model + sidecar atomically."""
    data = response.content
    digest = hashlib.sha256(data).hexdigest()
    announced = response.headers.get(SHA256_HEADER, "").lower()
    if digest != info.onnx_sha256 or (announced and announced != digest):
        raise IntegrityError(
            f"extractor {info.extractor_id}: downloaded bytes hash to {digest}, "
            f"expected {info.onnx_sha256} (header {announced or 'absent'})"
        )
    folder = Path(cache_dir)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{_segment(info.extractor_id, 'extractor_id')}.onnx"
    atomic_write_bytes(path, data)
    atomic_write_bytes(path.with_suffix(".json"), info.model_dump_json(indent=2).encode())
    log.info("extractor %s downloaded to %s (%d bytes, sha256 verified)", info.extractor_id, path, len(data))
    return path
