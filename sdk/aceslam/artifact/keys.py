"""Ed25519 signing keys for map artifacts (``cryptography``).

* private key: ``signing_key.pem`` — PKCS#8 PEM, unencrypted, file mode 0600;
* public key: ``signing_key.pub`` — SubjectPublicKeyInfo PEM (give this to whoever loads your maps);
* key id: the first 16 hex digits of SHA-256 of the raw 32-byte public key (see :func:`key_id`).

Every failure raises :class:`~aceslam.errors.KeyFileError` (code ``bad_key``) with a one-line
message. Key files are never overwritten unless asked, and are written atomically with
:func:`aceslam.fileio.atomic_write_bytes` (exact mode; a no-clobber hard link unless overwriting).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable
from pathlib import Path

from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from aceslam.errors import KeyFileError
from aceslam.fileio import atomic_write_bytes, read_bounded

PRIVATE_KEY_NAME = "signing_key.pem"
PUBLIC_KEY_NAME = "signing_key.pub"
MAX_KEY_FILE_BYTES = 64 * 1024


def key_id(public_key: Ed25519PublicKey | Ed25519PrivateKey) -> str:
    """First 16 hex digits of SHA-256 of the raw 32-byte public key (a private key: of its public half)."""
    if isinstance(public_key, Ed25519PrivateKey):
        public_key = public_key.public_key()
    if not isinstance(public_key, Ed25519PublicKey):
        raise KeyFileError(f"expected an Ed25519 public key, got {type(public_key).__name__}")
    raw = public_key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return hashlib.sha256(raw).hexdigest()[:16]


def private_key_pem(private_key: Ed25519PrivateKey) -> bytes:
    return private_key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())


def public_key_pem(public_key: Ed25519PublicKey | Ed25519PrivateKey) -> bytes:
    if isinstance(public_key, Ed25519PrivateKey):
        public_key = public_key.public_key()
    return public_key.public_bytes(serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo)


def generate_keypair(out_dir: str | Path, *, overwrite: bool = False) -> tuple[Path, Path]:
    """Create a new Ed25519 key pair in ``out_dir`` → ``(signing_key.pem, signing_key.pub)`` paths.

    The folder is created (mode 0700) when missing. Refuses to overwrite existing key files
    unless ``overwrite=True``.
    """
    out = Path(out_dir).expanduser()
    priv_path, pub_path = out / PRIVATE_KEY_NAME, out / PUBLIC_KEY_NAME
    try:
        out.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as e:
        raise KeyFileError(f"cannot create key folder {out}: {e.strerror or e}") from None
    if not out.is_dir():
        raise KeyFileError(f"key folder {out} is not a folder")
    if not overwrite:
        for p in (priv_path, pub_path):
            if p.exists():
                raise KeyFileError(f"key file {p} already exists; refusing to overwrite it")
    key = Ed25519PrivateKey.generate()
    try:
        atomic_write_bytes(priv_path, private_key_pem(key), mode=0o600, exclusive=not overwrite)
        atomic_write_bytes(pub_path, public_key_pem(key), mode=0o644, exclusive=not overwrite)
    except FileExistsError as e:
        raise KeyFileError(f"key file {e.filename or priv_path} already exists; refusing to overwrite it") from None
    except OSError as e:
        raise KeyFileError(f"cannot write key files in {out}: {e.strerror or e}") from None
    return priv_path, pub_path


def _read_key_file(path: str | Path, what: str) -> tuple[Path, bytes]:
    return Path(path).expanduser(), read_bounded(path, MAX_KEY_FILE_BYTES, what, KeyFileError)


def load_private_key(path: str | Path) -> Ed25519PrivateKey:
    """Load an unencrypted PKCS#8 PEM Ed25519 private key."""
    p, data = _read_key_file(path, "private key")
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except TypeError:
        raise KeyFileError(f"private key {p} is encrypted; aceslam needs an unencrypted PKCS#8 PEM key") from None
    except Exception:  # ValueError, UnsupportedAlgorithm, ...
        raise KeyFileError(f"private key {p} is not a valid PEM private key") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise KeyFileError(f"private key {p} is a {type(key).__name__.lstrip('_')}, not an Ed25519 key")
    return key


def load_public_key(path: str | Path) -> Ed25519PublicKey:
    """Load a SubjectPublicKeyInfo PEM Ed25519 public key (``*.pub``)."""
    p, data = _read_key_file(path, "public key")
    try:
        key = serialization.load_pem_public_key(data)
    except Exception:
        raise KeyFileError(f"public key {p} is not a valid PEM public key") from None
    if not isinstance(key, Ed25519PublicKey):
        raise KeyFileError(f"public key {p} is a {type(key).__name__.lstrip('_')}, not an Ed25519 key")
    return key


def load_trusted_keys(paths: str | Path | Iterable[str | Path]) -> dict[str, Ed25519PublicKey]:
    """Public keys by key id from files and folders (a folder contributes every ``*.pub`` in it).

    A missing path or a bad key file raises :class:`KeyFileError`; an empty folder contributes
    nothing.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    trusted: dict[str, Ed25519PublicKey] = {}
    for entry in paths:
        p = Path(entry).expanduser()
        if p.is_dir():
            files = sorted(q for q in p.glob("*.pub") if q.is_file())
        elif p.exists():
            files = [p]
        else:
            raise KeyFileError(f"trusted key path {p} not found")
        for f in files:
            pub = load_public_key(f)
            trusted[key_id(pub)] = pub
    return trusted


def default_key_dir() -> Path:
    """``$ACESLAM_HOME`` when set, else ``~/.config/aceslam``."""
    home = os.environ.get("ACESLAM_HOME")
    return Path(home).expanduser() if home else Path.home() / ".config" / "aceslam"


def default_user_key() -> tuple[Ed25519PrivateKey, Path, bool]:
    """The per-user signing key → ``(private_key, path, created)``; created on first use.

    Lives at ``default_key_dir()/signing_key.pem`` (public half next to it as ``signing_key.pub``).
    Two processes racing on first use end up with the same key.
    """
    folder = default_key_dir()
    priv_path = folder / PRIVATE_KEY_NAME
    created = False
    if not priv_path.exists():
        try:
            folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        except OSError as e:
            raise KeyFileError(f"cannot create key folder {folder}: {e.strerror or e}") from None
        key = Ed25519PrivateKey.generate()
        try:
            atomic_write_bytes(priv_path, private_key_pem(key), mode=0o600, exclusive=True)
            created = True
        except FileExistsError:
            pass  # another process won the race: use its key
        except OSError as e:
            raise KeyFileError(f"cannot write signing key {priv_path}: {e.strerror or e}") from None
    key = load_private_key(priv_path)
    pub_path = folder / PUBLIC_KEY_NAME
    if not pub_path.exists():
        try:
            atomic_write_bytes(pub_path, public_key_pem(key), mode=0o644, exclusive=True)
        except FileExistsError:
            pass
        except OSError as e:
            raise KeyFileError(f"cannot write public key {pub_path}: {e.strerror or e}") from None
    return key, priv_path, created
