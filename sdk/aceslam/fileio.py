"""File helpers shared by every writer and reader: atomic writes, size-bounded reads."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so readers see the old file or the whole new one, never a part.

    Temp file in the same folder, fsync, ``os.replace``, then fsync of the folder. Mode follows the
    umask like an ordinary file. Raises ``OSError`` on failure; the temp file is removed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp makes 0600
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
    try:
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def read_bounded(
    path: str | Path, limit: int, what: str, error: type[Exception], too_large: type[Exception] | None = None
) -> bytes:
    """Read at most ``limit`` bytes of a file; every failure is ``error`` (``too_large`` for an
    oversized file, when given) with a one-line message."""
    p = Path(path).expanduser()
    try:
        if p.is_dir():
            raise error(f"{what} {p} is a folder, not a file")
        with open(p, "rb") as f:
            data = f.read(limit + 1)
    except error:
        raise
    except FileNotFoundError:
        raise error(f"{what} {p} not found") from None
    except OSError as e:
        raise error(f"cannot read {what} {p}: {e.strerror or e}") from None
    if len(data) > limit:
        raise (too_large or error)(f"{what} {p} is too large (over the {limit}-byte limit)")
    return data
