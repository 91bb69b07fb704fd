"""The embedded backend: the SQLite registry (tenants, API keys, maps) and the map blob folder.

Layout under ``DATA_DIR``::

    registry.sqlite3 (+ -wal, -shm)     SQLite in WAL mode, schema version in PRAGMA user_version
    maps/<tenant_id>/<map_id>.acemap    verified artifacts, exactly as uploaded
    trusted/<key_id>.pub                trusted signer keys (or ACESLAM_TRUSTED_KEYS), re-read per use

Crash safety: a blob is written to a temp file in its final folder, fsynced, renamed, and the
folder fsynced; only then is its row inserted (the commit comes last). A crash at any point leaves
either no row (the blob, if any, is an orphan) or a row with a complete blob. :meth:`Storage.recover`
(run at startup) deletes temp files and orphan blobs. Deleting a map removes the row first, then
the blob. One server process owns a data dir (uploads are serialised by an in-process lock).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sqlite3
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path

from aceslam.fileio import atomic_write_bytes

from .base import KeyRecord, MapExistsError, MapRecord, SchemaVersionError, public_key_from_pem, utc_now

log = logging.getLogger(__name__)

BLOB_SUFFIX = ".acemap"
TMP_PREFIX = ".upload-"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS tenants (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL UNIQUE,
    created_utc TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS api_keys (
    key_hash TEXT PRIMARY KEY,          -- sha256 hex of the whole key (keys are 256-bit random)
    key_prefix TEXT NOT NULL,           -- first characters, to tell keys apart in listings
    tenant_id INTEGER NOT NULL REFERENCES tenants(id),
    scopes TEXT NOT NULL,               -- comma-separated
    created_utc TEXT NOT NULL,
    revoked INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS maps (
    tenant_id INTEGER NOT NULL REFERENCES tenants(id),
    map_id TEXT NOT NULL,
    size_bytes INTEGER NOT NULL,
    sha256 TEXT NOT NULL,
    uploaded_utc TEXT NOT NULL,
    info_json TEXT NOT NULL,            -- header fields shown by the API (no weights)
    PRIMARY KEY (tenant_id, map_id)
);
"""


#: the schema this code writes (PRAGMA user_version; 0 = a registry made before versioning, same tables)
SCHEMA_VERSION = 1


class Storage:
    """Registry + blob folder of one data dir; thread-safe (one SQLite connection per call).

    ``trusted_dir`` (default ``DATA_DIR/trusted``) is the folder of trusted signer ``.pub`` files.
    Raises :class:`SchemaVersionError` when the registry was written by a newer version.
    """

    def __init__(self, data_dir: Path, trusted_dir: Path | None = None) -> None:
        self.data_dir = Path(data_dir)
        self.maps_dir = self.data_dir / "maps"
        self.db_path = self.data_dir / "registry.sqlite3"
        self.trusted_dir = Path(trusted_dir) if trusted_dir is not None else self.data_dir / "trusted"
        self._upload_lock = threading.Lock()
        self.data_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
        self.maps_dir.mkdir(exist_ok=True, mode=0o700)
        self.trusted_dir.mkdir(parents=True, exist_ok=True)
        with self._connect() as db:
            db.execute("PRAGMA journal_mode=WAL")
            version = int(db.execute("PRAGMA user_version").fetchone()[0])
            if version > SCHEMA_VERSION:
                raise SchemaVersionError(
                    f"registry {self.db_path} has schema version {version}; this server knows up to {SCHEMA_VERSION} (upgrade it)"
                )
            db.executescript(_SCHEMA)
            db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")

    def close(self) -> None:
        """Nothing to release: every call opens and closes its own connection."""

    @contextlib.contextmanager
    def _connect(self) -> Iterator[sqlite3.Connection]:
        """A connection in autocommit-off mode; commits on success, rolls back on error."""
        db = sqlite3.connect(self.db_path, timeout=10.0)
        try:
            db.execute("PRAGMA foreign_keys=ON")
            db.execute("PRAGMA synchronous=FULL")  # a committed row survives power loss
            with db:
                yield db
        finally:
            db.close()

    # --- health -------------------------------------------------------------------------------

    def check(self) -> bool:
        """Whether the registry answers and the blob folder is writable."""
        try:
            with self._connect() as db:
                db.execute("SELECT 1").fetchone()
            return os.access(self.maps_dir, os.W_OK) and self.trusted_dir.is_dir()
        except sqlite3.Error:
            return False

    # --- trusted signer keys ------------------------------------------------------------------

    def trusted_keys(self) -> dict:
        """Every ``*.pub`` in the trusted folder, re-read each call (``trust add`` needs no restart)."""
        from aceslam.artifact import load_trusted_keys  # here: importing it imports torch

        return load_trusted_keys(self.trusted_dir)

    def add_trusted_key(self, pem: bytes) -> str:
        """Write ``trusted/<key_id>.pub`` (atomically, the bytes as given); returns the key id."""
        kid, _ = public_key_from_pem(pem, "the public key")
        atomic_write_bytes(self.trusted_dir / f"{kid}.pub", pem)
        return kid

    def trusted_location(self) -> str:
        return str(self.trusted_dir)

    # --- tenants and keys ---------------------------------------------------------------------

    def ensure_tenant(self, name: str) -> int:
        with self._connect() as db:
            db.execute("INSERT OR IGNORE INTO tenants (name, created_utc) VALUES (?, ?)", (name, utc_now()))
            return int(db.execute("SELECT id FROM tenants WHERE name = ?", (name,)).fetchone()[0])

    def add_key(self, tenant: str, key_hash: str, key_prefix: str, scopes: frozenset[str]) -> None:
        tenant_id = self.ensure_tenant(tenant)
        with self._connect() as db:
            db.execute(
                "INSERT INTO api_keys (key_hash, key_prefix, tenant_id, scopes, created_utc) VALUES (?, ?, ?, ?, ?)",
                (key_hash, key_prefix, tenant_id, ",".join(sorted(scopes)), utc_now()),
            )

    def lookup_key(self, key_hash: str) -> KeyRecord | None:
        with self._connect() as db:
            row = db.execute(
                "SELECT k.tenant_id, t.name, k.scopes FROM api_keys k JOIN tenants t ON t.id = k.tenant_id "
                "WHERE k.key_hash = ? AND k.revoked = 0",
                (key_hash,),
            ).fetchone()
        if row is None:
            return None
        return KeyRecord(int(row[0]), str(row[1]), frozenset(s for s in row[2].split(",") if s))

    def revoke_key(self, key_prefix: str) -> int:
        with self._connect() as db:
            return db.execute("UPDATE api_keys SET revoked = 1 WHERE key_prefix = ?", (key_prefix,)).rowcount

    # --- maps ---------------------------------------------------------------------------------

    def blob_path(self, tenant_id: int, map_id: str) -> Path:
        # map_id is a canonical UUID (checked by the artifact parser): safe as a file name
        return self.maps_dir / str(int(tenant_id)) / f"{uuid.UUID(map_id)}{BLOB_SUFFIX}"

    def _row(self, row: tuple) -> MapRecord:
        return MapRecord(int(row[0]), str(row[1]), int(row[2]), str(row[3]), str(row[4]), json.loads(row[5]))

    def get_map(self, tenant_id: int, map_id: str) -> MapRecord | None:
        with self._connect() as db:
            row = db.execute(
                "SELECT tenant_id, map_id, size_bytes, sha256, uploaded_utc, info_json FROM maps "
                "WHERE tenant_id = ? AND map_id = ?",
                (tenant_id, map_id),
            ).fetchone()
        return None if row is None else self._row(row)

    def list_maps(self, tenant_id: int, limit: int, offset: int) -> tuple[list[MapRecord], int]:
        with self._connect() as db:
            rows = db.execute(
                "SELECT tenant_id, map_id, size_bytes, sha256, uploaded_utc, info_json FROM maps "
                "WHERE tenant_id = ? ORDER BY uploaded_utc, map_id LIMIT ? OFFSET ?",
                (tenant_id, limit, offset),
            ).fetchall()
            total = db.execute("SELECT COUNT(*) FROM maps WHERE tenant_id = ?", (tenant_id,)).fetchone()[0]
        return [self._row(r) for r in rows], int(total)

    def add_map(self, tenant_id: int, map_id: str, data: bytes, sha256: str, info: dict) -> MapRecord:
        """Store a verified artifact durably, then register it. Raises :class:`MapExistsError`."""
        path = self.blob_path(tenant_id, map_id)
        with self._upload_lock:
            if self.get_map(tenant_id, map_id) is not None:
                raise MapExistsError(map_id)
            self._write_blob(path, data)
            record = MapRecord(tenant_id, map_id, len(data), sha256, utc_now(), info)
            try:
                with self._connect() as db:
                    db.execute(
                        "INSERT INTO maps (tenant_id, map_id, size_bytes, sha256, uploaded_utc, info_json) VALUES (?, ?, ?, ?, ?, ?)",
                        (tenant_id, map_id, record.size_bytes, sha256, record.uploaded_utc, json.dumps(info, sort_keys=True)),
                    )
            except sqlite3.IntegrityError:
                raise MapExistsError(map_id) from None  # another process registered it: keep its blob
            except BaseException:
                path.unlink(missing_ok=True)
                raise
        return record

    def read_blob(self, record: MapRecord) -> bytes:
        return self.blob_path(record.tenant_id, record.map_id).read_bytes()

    def delete_map(self, tenant_id: int, map_id: str) -> bool:
        with self._upload_lock:
            with self._connect() as db:
                gone = db.execute("DELETE FROM maps WHERE tenant_id = ? AND map_id = ?", (tenant_id, map_id)).rowcount
            if gone:
                self.blob_path(tenant_id, map_id).unlink(missing_ok=True)
        return bool(gone)

    def _write_blob(self, path: Path, data: bytes) -> None:
        """Temp file in the final folder → fsync → rename → fsync of the folder (``aceslam.fileio``)."""
        path.parent.mkdir(exist_ok=True, mode=0o700)
        atomic_write_bytes(path, data, mode=0o600, temp_prefix=TMP_PREFIX)

    # --- recovery -----------------------------------------------------------------------------

    def recover(self) -> dict[str, int]:
        """Delete upload temp files and blobs without a registry row (left by a crash)."""
        with self._connect() as db:
            known = {self.blob_path(t, m) for t, m in db.execute("SELECT tenant_id, map_id FROM maps")}
        removed = {"temp_files": 0, "orphan_blobs": 0}
        for p in self.maps_dir.rglob("*"):
            if not p.is_file():
                continue
            if p.name.startswith(TMP_PREFIX):
                p.unlink(missing_ok=True)
                removed["temp_files"] += 1
            elif p.suffix == BLOB_SUFFIX and p not in known:
                p.unlink(missing_ok=True)
                removed["orphan_blobs"] += 1
        if any(removed.values()):
            log.warning("startup recovery removed %(temp_files)d temp file(s), %(orphan_blobs)d orphan blob(s)", removed)
        return removed
