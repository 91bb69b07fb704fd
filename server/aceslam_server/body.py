"""Reading request bodies with a hard size limit, chunk by chunk (a 1 GB upload is never buffered)."""

from __future__ import annotations

from fastapi import Request

from .errors import ProblemError


def _too_large(limit: int) -> ProblemError:
    return ProblemError(413, "payload_too_large", f"request body exceeds the {limit}-byte limit")


async def read_limited(request: Request, limit: int) -> bytes:
    """The whole body, or 413 ``payload_too_large`` as soon as more than ``limit`` bytes arrive.

    A declared ``Content-Length`` over the limit is refused before reading anything.
    """
    declared = request.headers.get("content-length")
    if declared is not None:
        if not declared.isdigit():
            raise ProblemError(400, "bad_content_length", "Content-Length must be a decimal byte count")
        if int(declared) > limit:
            raise _too_large(limit)
    buf = bytearray()
    async for chunk in request.stream():
        buf += chunk
        if len(buf) > limit:
            raise _too_large(limit)
    return bytes(buf)
