"""ACE-SLAM relocalization server: signed maps over HTTP, pose queries, multi-tenant API keys.

The wire protocol (binary requests, JSON models) is the light client's
:mod:`aceslam_client.protocol`, imported from there. Every exception this package defines is an
:class:`AceSlamServerError`::

    AceSlamServerError
    ├── ProblemError      (errors.py)    an HTTP refusal: status + stable code → problem+json
    ├── SessionFailure    (sessions.py)  ends a WebSocket session: error message, close 4000 + status
    ├── MapExistsError    (storage/)     the tenant already has this map id (answered 409 map_exists)
    ├── StorageError      (storage/)     the storage cannot be opened as configured (the CLI prints one line)
    │   ├── StorageUnavailableError      the database cannot be reached (answered 503 storage_unavailable)
    │   └── SchemaVersionError           the database's schema is newer than this code
    └── SettingsError     (settings.py)  a bad ACESLAM_* value (+ ValueError; the CLI prints one line)

``errors.py`` is the one place where failures become HTTP statuses: these, the SDK's
``AceSlamError`` tree, the protocol's ``WireError`` (by code), request validation; anything else
is a logged 500 ``internal_error``.
"""

__version__ = "0.1.0"

__all__ = ["AceSlamServerError", "__version__", "create_app"]


class AceSlamServerError(Exception):
    """Base of every exception the server package defines (here: importing it costs nothing)."""


def __getattr__(name: str):
    # lazy, so `aceslam-server keys create` does not pay for importing FastAPI and torch
    if name == "create_app":
        from .app import create_app

        return create_app
    raise AttributeError(name)
