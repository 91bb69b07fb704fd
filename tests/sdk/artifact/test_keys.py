"""Ed25519 key files: generation, modes, loading, trusted key folders, the per-user default key."""

from __future__ import annotations

import hashlib
import stat
from pathlib import Path

import pytest
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from aceslam.artifact import (
    default_user_key,
    generate_keypair,
    key_id,
    load_private_key,
    load_public_key,
    load_trusted_keys,
)
from aceslam.errors import InputError, KeyFileError


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_generate_keypair_files_and_modes(tmp_path: Path) -> None:
    priv_path, pub_path = generate_keypair(tmp_path / "keys")
    assert (priv_path.name, pub_path.name) == ("signing_key.pem", "signing_key.pub")
    assert mode(priv_path) == 0o600
    assert mode(pub_path) == 0o644
    assert mode(priv_path.parent) == 0o700
    assert priv_path.read_bytes().startswith(b"-----BEGIN PRIVATE KEY-----")  # PKCS#8, unencrypted
    assert pub_path.read_bytes().startswith(b"-----BEGIN PUBLIC KEY-----")  # SubjectPublicKeyInfo
    priv, pub = load_private_key(priv_path), load_public_key(pub_path)
    assert key_id(priv) == key_id(pub) == key_id(priv.public_key())
    assert sorted(p.name for p in priv_path.parent.iterdir()) == ["signing_key.pem", "signing_key.pub"]  # no temp files
    sig = priv.sign(b"digest")
    pub.verify(sig, b"digest")


def test_key_id_is_sha256_of_raw_public_key() -> None:
    key = Ed25519PrivateKey.from_private_bytes(b"\x07" * 32)
    raw = key.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    assert key_id(key.public_key()) == hashlib.sha256(raw).hexdigest()[:16]
    assert len(key_id(key)) == 16


def test_generate_refuses_to_overwrite(tmp_path: Path) -> None:
    priv_path, pub_path = generate_keypair(tmp_path)
    before = priv_path.read_bytes()
    with pytest.raises(KeyFileError, match="already exists"):
        generate_keypair(tmp_path)
    assert priv_path.read_bytes() == before
    generate_keypair(tmp_path, overwrite=True)
    assert priv_path.read_bytes() != before and mode(priv_path) == 0o600
    assert key_id(load_private_key(priv_path)) == key_id(load_public_key(pub_path))


def test_bad_key_files(tmp_path: Path) -> None:
    priv_path, pub_path = generate_keypair(tmp_path)
    garbage = tmp_path / "garbage.pem"
    garbage.write_bytes(b"-----BEGIN PRIVATE KEY-----\nnot base64\n-----END PRIVATE KEY-----\n")
    ec_key = ec.generate_private_key(ec.SECP256R1())
    ec_priv = tmp_path / "ec.pem"
    ec_priv.write_bytes(
        ec_key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    )
    ec_pub = tmp_path / "ec.pub"
    ec_pub.write_bytes(
        ec_key.public_key().public_bytes(serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo)
    )
    encrypted = tmp_path / "enc.pem"
    encrypted.write_bytes(
        Ed25519PrivateKey.generate().private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.BestAvailableEncryption(b"pw")
        )
    )
    big = tmp_path / "big.pem"
    big.write_bytes(b"x" * 100_000)

    cases = [
        (load_private_key, garbage, "not a valid PEM"),
        (load_private_key, pub_path, "not a valid PEM"),
        (load_private_key, ec_priv, "not an Ed25519"),
        (load_private_key, encrypted, "encrypted"),
        (load_private_key, tmp_path / "missing.pem", "not found"),
        (load_private_key, tmp_path, "folder"),
        (load_private_key, big, "too large"),
        (load_public_key, garbage, "not a valid PEM"),
        (load_public_key, priv_path, "not a valid PEM"),
        (load_public_key, ec_pub, "not an Ed25519"),
        (load_public_key, tmp_path / "missing.pub", "not found"),
    ]
    for fn, path, message in cases:
        with pytest.raises(KeyFileError, match=message) as info:
            fn(path)
        assert info.value.code == "bad_key" and isinstance(info.value, InputError)
        assert "\n" not in str(info.value)


def test_load_trusted_keys_from_files_and_folders(tmp_path: Path) -> None:
    _, pub_a = generate_keypair(tmp_path / "a")
    _, pub_b = generate_keypair(tmp_path / "b")
    folder = tmp_path / "trusted"
    folder.mkdir()
    (folder / "alice.pub").write_bytes(pub_a.read_bytes())
    (folder / "bob.pub").write_bytes(pub_b.read_bytes())
    (folder / "README.txt").write_text("not a key, ignored")
    ids = {key_id(load_public_key(pub_a)), key_id(load_public_key(pub_b))}
    assert set(load_trusted_keys(folder)) == ids
    assert set(load_trusted_keys([pub_a, str(pub_b)])) == ids
    assert set(load_trusted_keys(pub_a)) == {key_id(load_public_key(pub_a))}
    empty = tmp_path / "empty"
    empty.mkdir()
    assert load_trusted_keys(empty) == {}
    with pytest.raises(KeyFileError, match="not found"):
        load_trusted_keys([pub_a, tmp_path / "nope"])
    (folder / "broken.pub").write_text("junk")
    with pytest.raises(KeyFileError, match="broken.pub"):
        load_trusted_keys(folder)


def test_default_user_key_created_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    home = tmp_path / "aceslam_home"
    monkeypatch.setenv("ACESLAM_HOME", str(home))
    key, path, created = default_user_key()
    assert created and path == home / "signing_key.pem" and mode(path) == 0o600
    assert key_id(load_public_key(home / "signing_key.pub")) == key_id(key)
    again, path2, created2 = default_user_key()
    assert not created2 and path2 == path and key_id(again) == key_id(key)
    (home / "signing_key.pub").unlink()  # the public half is rewritten when missing
    default_user_key()
    assert key_id(load_public_key(home / "signing_key.pub")) == key_id(key)


def test_default_user_key_falls_back_to_config_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ACESLAM_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    _, path, created = default_user_key()
    assert created and path == tmp_path / ".config" / "aceslam" / "signing_key.pem"


def test_bad_default_key_is_a_key_file_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ACESLAM_HOME", str(tmp_path))
    (tmp_path / "signing_key.pem").write_text("corrupt")
    with pytest.raises(KeyFileError, match="signing_key.pem"):
        default_user_key()


def test_keys_sign_maps_end_to_end(tmp_path: Path) -> None:
    import torch

    from aceslam.artifact import build_artifact, load_map_file, save_map
    from aceslam.config import HeadConfig
    from aceslam.reloc.heads import build_head

    priv_path, pub_path = generate_keypair(tmp_path / "keys")
    head = build_head(8, HeadConfig(hidden=8, layers=1, grid=2))
    head.set_bounds(torch.tensor([1.0, 2.0, 3.0]))
    art = build_artifact(head, "xfeat-dense", "0" * 64, 8, {"frames": 1})
    path = save_map(tmp_path / "m.acemap", art, load_private_key(priv_path))
    loaded = load_map_file(path, load_trusted_keys(tmp_path / "keys"))
    assert loaded.signature_verified and loaded.signer_key_id == key_id(load_public_key(pub_path))
