"""File helpers shared by every writer and reader: the one atomic write, size-bounded reads.

:func:`atomic_write_bytes` (defined once, in the light client's :mod:`aceslam_client.files`) is
used by the run outputs, ONNX exports, map artifacts, key files and the server's blob store and
trusted-key folder; :func:`read_bounded` by the artifact and key readers.
"""

from __future__ import annotations

from pathlib import Path

from aceslam_client.files import TEMP_SUFFIX, atomic_write_bytes

__all__ = ["TEMP_SUFFIX", "atomic_write_bytes", "read_bounded"]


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
