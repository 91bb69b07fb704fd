"""The one atomic writer: modes, no-clobber publishing, temp names, nothing left behind on failure."""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

import pytest

from aceslam.fileio import atomic_write_bytes


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_replaces_whole_file_and_follows_umask(tmp_path: Path) -> None:
    path = tmp_path / "new" / "out.bin"
    old = os.umask(0o027)
    try:
        atomic_write_bytes(path, b"first")
        atomic_write_bytes(path, b"second")
    finally:
        os.umask(old)
    assert path.read_bytes() == b"second" and mode(path) == 0o640
    assert [p.name for p in path.parent.iterdir()] == ["out.bin"]


def test_explicit_mode_is_exact_whatever_the_umask(tmp_path: Path) -> None:
    old = os.umask(0o077)
    try:
        atomic_write_bytes(tmp_path / "pub", b"k", mode=0o644)
    finally:
        os.umask(old)
    assert mode(tmp_path / "pub") == 0o644


def test_exclusive_never_clobbers(tmp_path: Path) -> None:
    path = tmp_path / "key"
    atomic_write_bytes(path, b"mine", mode=0o600, exclusive=True)
    with pytest.raises(FileExistsError):
        atomic_write_bytes(path, b"theirs", mode=0o600, exclusive=True)
    assert path.read_bytes() == b"mine" and mode(path) == 0o600
    assert [p.name for p in tmp_path.iterdir()] == ["key"]


def test_exclusive_without_hard_links(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def no_link(src, dst):
        raise OSError(errno.EPERM, "hard links not supported")

    monkeypatch.setattr(os, "link", no_link)
    path = tmp_path / "key"
    atomic_write_bytes(path, b"mine", mode=0o600, exclusive=True)
    assert path.read_bytes() == b"mine" and mode(path) == 0o600
    with pytest.raises(FileExistsError):
        atomic_write_bytes(path, b"theirs", exclusive=True)
    assert path.read_bytes() == b"mine"
    assert [p.name for p in tmp_path.iterdir()] == ["key"]


def test_temp_prefix_and_cleanup_on_failure(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    seen = []
    real_replace = os.replace

    def failing_replace(src, dst):
        seen.append(Path(src).name)
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OSError, match="No space"):
        atomic_write_bytes(tmp_path / "blob", b"data", temp_prefix=".upload-")
    monkeypatch.setattr(os, "replace", real_replace)
    assert len(seen) == 1 and seen[0].startswith(".upload-") and seen[0].endswith(".tmp")
    assert list(tmp_path.iterdir()) == []
