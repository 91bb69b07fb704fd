"""Durable state behind one interface (:class:`MapStore`), chosen by :func:`open_storage`.

- ``ACESLAM_DATABASE_URL`` unset (the default): :class:`Storage`, the embedded SQLite registry +
  blob folder + trusted-key folder under ``ACESLAM_DATA_DIR`` (``sqlite.py``); one server process
  owns a data dir.
- ``ACESLAM_DATABASE_URL=postgresql://...``: :class:`~.postgres.PostgresStorage`, everything
  (tenants, keys, maps and their blobs, trusted signers) in one PostgreSQL database that every
  node shares (``postgres.py``; needs psycopg, the ``scale`` extra).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .base import (
    KeyRecord,
    MapExistsError,
    MapRecord,
    MapStore,
    SchemaVersionError,
    StorageError,
    StorageUnavailableError,
    utc_now,
)
from .sqlite import BLOB_SUFFIX, TMP_PREFIX, Storage

if TYPE_CHECKING:
    from ..settings import Settings

__all__ = [
    "BLOB_SUFFIX",
    "TMP_PREFIX",
    "KeyRecord",
    "MapExistsError",
    "MapRecord",
    "MapStore",
    "SchemaVersionError",
    "Storage",
    "StorageError",
    "StorageUnavailableError",
    "open_storage",
    "utc_now",
]


def open_storage(settings: Settings) -> MapStore:
    """The storage the settings select (one place, so every command and node agrees).

    Raises :class:`StorageError` (one line) when PostgreSQL is selected but psycopg is missing,
    the database cannot be reached, its schema is newer than this code, or a trusted-key folder
    is configured too (with a database the trusted keys live in it, for every node).
    """
    url = settings.database_url
    if not url:
        return Storage(settings.data_dir, settings.trusted_dir)
    if settings.trusted_keys is not None:
        raise StorageError(
            "ACESLAM_TRUSTED_KEYS names a folder, but with ACESLAM_DATABASE_URL the trusted signers live in the "
            "database: unset it and run `aceslam-server trust add KEY.pub` once"
        )
    try:
        from .postgres import PostgresStorage
    except ImportError:
        raise StorageError(
            "ACESLAM_DATABASE_URL needs psycopg: install the scale extra (scripts/install.sh dev,server,client,scale)"
        ) from None
    return PostgresStorage(url, pool_size=settings.database_pool_size, connect_timeout_s=settings.database_timeout_s)
