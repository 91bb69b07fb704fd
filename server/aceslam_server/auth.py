"""Bearer API keys: creation (shown once, stored hashed), lookup, scope checks.

A key is ``ak_`` + 43 URL-safe characters (256 random bits). At rest only its SHA-256 is kept: for
a uniformly random 256-bit secret a plain hash is as strong as a slow KDF (there is nothing to
brute-force) and it allows an indexed lookup. Missing or unknown key → 401 ``unauthorized``; a key
without the route's scope → 403 ``forbidden``.
"""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass

from fastapi import Request
from fastapi.requests import HTTPConnection

from .errors import ProblemError
from .storage import MapStore

SCOPES = frozenset({"maps:write", "maps:read", "localize", "sessions"})
KEY_PREFIX = "ak_"
_MAX_KEY_CHARS = 256


@dataclass(frozen=True)
class Principal:
    """Who is calling: the tenant of the API key and the key's scopes."""

    tenant_id: int
    tenant: str
    scopes: frozenset[str]


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def parse_scopes(text: str) -> frozenset[str]:
    """``"maps:read,localize"`` → scopes; raises ``ValueError`` naming an unknown scope."""
    scopes = frozenset(s.strip() for s in text.split(",") if s.strip())
    unknown = scopes - SCOPES
    if unknown or not scopes:
        raise ValueError(f"unknown or empty scopes {sorted(unknown)}; choose from {sorted(SCOPES)}")
    return scopes


def create_key(storage: MapStore, tenant: str, scopes: frozenset[str]) -> str:
    """Make a new API key for ``tenant`` (created when new) and return it; only its hash is stored."""
    if not tenant or len(tenant) > 128 or not tenant.isprintable():
        raise ValueError("tenant name must be 1-128 printable characters")
    key = KEY_PREFIX + secrets.token_urlsafe(32)
    storage.add_key(tenant, hash_key(key), key[:10], scopes)
    return key


def _bearer(request: HTTPConnection) -> str:
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    token = token.strip()
    if scheme.lower() != "bearer" or not token or len(token) > _MAX_KEY_CHARS:
        raise ProblemError(401, "unauthorized", "send 'Authorization: Bearer <api key>'", {"WWW-Authenticate": "Bearer"})
    return token


def authenticate(request: HTTPConnection, storage: MapStore) -> Principal:
    record = storage.lookup_key(hash_key(_bearer(request)))
    if record is None:
        raise ProblemError(401, "unauthorized", "unknown or revoked API key", {"WWW-Authenticate": "Bearer"})
    return Principal(record.tenant_id, record.tenant, record.scopes)


def require(scope: str):
    """A FastAPI dependency: the caller's :class:`Principal`, which must hold ``scope``."""
    if scope not in SCOPES:
        raise ValueError(f"unknown scope {scope!r}")

    def dependency(request: Request) -> Principal:
        principal = authenticate(request, request.app.state.services.storage)
        if scope not in principal.scopes:
            raise ProblemError(403, "forbidden", f"this API key lacks the {scope!r} scope")
        return principal

    return dependency
