"""What every storage backend shares: the records, the typed errors and the interface.

The interface (:class:`MapStore`) is the seam between the server and its durable state: the
SQLite + folder backend (``sqlite.py``), the PostgreSQL backend (``postgres.py``), and, later, an
object-storage backend for the blobs would implement the same methods.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Protocol, runtime_checkable

from .. import AceSlamServerError


def utc_now() -> str:
    """The current UTC time as ``YYYY-MM-DDTHH:MM:SSZ`` (the registry's timestamp format)."""
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


@dataclass(frozen=True)
class MapRecord:
    """A registered map: its row, with ``info`` the JSON-able metadata of the artifact header."""

    tenant_id: int
    map_id: str
    size_bytes: int
    sha256: str
    uploaded_utc: str
    info: dict


@dataclass(frozen=True)
class KeyRecord:
    tenant_id: int
    tenant: str
    scopes: frozenset[str]


class MapExistsError(AceSlamServerError):
    """The tenant already has a map with this id."""


class StorageError(AceSlamServerError):
    """The durable state cannot be opened or used as configured (one line, for the operator)."""


class StorageUnavailableError(StorageError):
    """The database cannot be reached (down, refusing connections, pool exhausted): a 503."""


class SchemaVersionError(StorageError):
    """The database's schema is newer than this code (or unknown): refuse rather than guess."""


@runtime_checkable
class MapStore(Protocol):
    """Tenants, hashed API keys, the map registry with its blobs, and the trusted signer keys.

    Every method is blocking and thread-safe (the service calls them from worker threads).
    """

    def check(self) -> bool:
        """Whether the registry answers and blobs can be written (readiness)."""
        ...

    def close(self) -> None:
        """Release connections (a no-op where there are none)."""
        ...

    def ensure_tenant(self, name: str) -> int: ...

    def add_key(self, tenant: str, key_hash: str, key_prefix: str, scopes: frozenset[str]) -> None: ...

    def lookup_key(self, key_hash: str) -> KeyRecord | None: ...

    def revoke_key(self, key_prefix: str) -> int: ...

    def get_map(self, tenant_id: int, map_id: str) -> MapRecord | None: ...

    def list_maps(self, tenant_id: int, limit: int, offset: int) -> tuple[list[MapRecord], int]: ...

    def add_map(self, tenant_id: int, map_id: str, data: bytes, sha256: str, info: dict) -> MapRecord:
        """Store the blob and register it, all or nothing. Raises :class:`MapExistsError`."""
        ...

    def read_blob(self, record: MapRecord) -> bytes: ...

    def delete_map(self, tenant_id: int, map_id: str) -> bool: ...

    def recover(self) -> dict[str, int]:
        """Clean what a crash can leave (run at startup); counts of what was removed."""
        ...

    def trusted_keys(self) -> dict:
        """Trusted signer keys now: key id → Ed25519 public key (as ``load_trusted_keys`` returns)."""
        ...

    def add_trusted_key(self, pem: bytes) -> str:
        """Trust a signer's PEM public key (stored byte for byte); returns its key id.

        A PEM that is not an Ed25519 public key raises ``aceslam.errors.KeyFileError``.
        """
        ...

    def trusted_location(self) -> str:
        """Where the trusted keys live, for messages (a folder, or the database)."""
        ...


MAX_PEM_BYTES = 64 * 1024


def public_key_from_pem(pem: bytes, where: str) -> tuple[str, object]:
    """``(key_id, Ed25519PublicKey)`` of PEM bytes; ``where`` names them in the error.

    Raises ``aceslam.errors.KeyFileError`` for anything but an Ed25519 SubjectPublicKeyInfo PEM.
    """
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

    from aceslam.artifact import key_id
    from aceslam.errors import KeyFileError

    if len(pem) > MAX_PEM_BYTES:
        raise KeyFileError(f"{where} is over {MAX_PEM_BYTES} bytes")
    try:
        key = serialization.load_pem_public_key(pem)
    except Exception:  # ValueError, UnsupportedAlgorithm, ...
        raise KeyFileError(f"{where} is not a valid PEM public key") from None
    if not isinstance(key, Ed25519PublicKey):
        raise KeyFileError(f"{where} is a {type(key).__name__.lstrip('_')}, not an Ed25519 key")
    return key_id(key), key
