"""The one atomic file write of the whole tree (the client's model cache, and through
:mod:`aceslam.fileio` the SDK's outputs, maps, keys and the server's blob store).

numpy-free, standard library only.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

TEMP_SUFFIX = ".tmp"


def atomic_write_bytes(
    path: str | Path,
    data: bytes,
    *,
    mode: int | None = None,
    exclusive: bool = False,
    temp_prefix: str | None = None,
) -> None:
    """Write ``data`` to ``path`` so readers see the old file or the whole new one, never a part.

    A temp file in the same folder (created if missing) is written, fsynced and published with
    ``os.replace``; then the folder is fsynced.

    * ``mode``: ``None`` follows the umask like an ordinary file; an int sets exactly that mode
      (the temp file is 0600 until then, so a private file is never readable by others, even briefly).
    * ``exclusive``: never clobber; publish with ``os.link``, which fails with ``FileExistsError``
      when ``path`` exists (for key files). On a file system without hard links, an exclusive
      create of ``path`` is written in place instead (still no clobbering, not atomic).
    * ``temp_prefix``: the temp file's name is ``temp_prefix + random hex + ".tmp"`` (default
      ``".<name>."``), so a caller's crash recovery can find its leftovers.

    Raises ``OSError`` on failure; the temp file is always removed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    prefix = f".{path.name}." if temp_prefix is None else temp_prefix
    tmp = path.parent / f"{prefix}{secrets.token_hex(8)}{TEMP_SUFFIX}"
    fd = _create(tmp, mode)  # before the try: if this fails there is no temp file of ours to remove
    try:
        _write_all(fd, data, mode)
        if not exclusive:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)
            except FileExistsError:
                raise
            except OSError:  # no hard links here
                _write_all(_create(path, mode), data, mode)
    finally:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
    _fsync_dir(path.parent)


def _create(path: Path, mode: int | None) -> int:
    """A new file (fails if ``path`` exists): umask applied to 0o666, or 0o600 until ``mode`` is set."""
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666 if mode is None else 0o600)


def _write_all(fd: int, data: bytes, mode: int | None) -> None:
    """Set ``mode`` (when given), write, fsync and close ``fd``."""
    with os.fdopen(fd, "wb") as f:
        if mode is not None:
            os.fchmod(f.fileno(), mode)
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable; best effort (some file systems refuse a folder fsync)."""
    try:
        dfd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dfd)
    except OSError:
        pass
    finally:
        os.close(dfd)
