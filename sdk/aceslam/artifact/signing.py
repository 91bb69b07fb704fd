"""The signature trailer: Ed25519 over the SHA-256 of every byte before the trailer length.

The trailer is ``{"alg":"ed25519","key_id":...,"signature":base64}`` (canonical JSON), or nothing
(length 0) when unsigned. Key files and key ids are in :mod:`aceslam.artifact.keys`.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
from collections.abc import Mapping

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from aceslam.artifact.format import HEX16, SIGNATURE_ALG, TRAILER_KEYS, U32, Layout, canonical_json, read_canonical_object
from aceslam.artifact.keys import key_id
from aceslam.errors import ArtifactBadSignatureError, ArtifactUnknownSignerError, ArtifactUnsignedError


def _trailer(prefix: bytes, signing_key: Ed25519PrivateKey) -> bytes:
    if not isinstance(signing_key, Ed25519PrivateKey):
        raise TypeError(f"signing_key must be an Ed25519PrivateKey, got {type(signing_key).__name__}")
    signature = signing_key.sign(hashlib.sha256(prefix).digest())
    return canonical_json(
        {"alg": SIGNATURE_ALG, "key_id": key_id(signing_key), "signature": base64.b64encode(signature).decode("ascii")}
    )


def with_trailer(prefix: bytes, signing_key: Ed25519PrivateKey | None) -> bytes:
    """``prefix`` (magic .. blob) + trailer length + trailer signed by ``signing_key`` (``None``: unsigned)."""
    trailer = b"" if signing_key is None else _trailer(prefix, signing_key)
    return prefix + U32.pack(len(trailer)) + trailer


def _read_trailer(trailer: bytes) -> tuple[str, bytes]:
    obj = read_canonical_object(trailer, "signature trailer", ArtifactBadSignatureError)
    if set(obj) != TRAILER_KEYS or not all(isinstance(v, str) for v in obj.values()):
        raise ArtifactBadSignatureError('map signature trailer must be {"alg", "key_id", "signature"} strings')
    if obj["alg"] != SIGNATURE_ALG:
        raise ArtifactBadSignatureError(f"map signature algorithm {obj['alg'][:32]!r} is not supported (only ed25519)")
    kid = obj["key_id"]
    if not HEX16.fullmatch(kid):
        raise ArtifactBadSignatureError("map signature key id is not 16 lowercase hex digits")
    try:
        signature = base64.b64decode(obj["signature"].encode("ascii"), validate=True)
    except (binascii.Error, ValueError, UnicodeEncodeError):
        raise ArtifactBadSignatureError("map signature is not valid base64") from None
    if len(signature) != 64 or base64.b64encode(signature).decode("ascii") != obj["signature"]:
        raise ArtifactBadSignatureError("map signature is not a canonical base64 64-byte Ed25519 signature")
    return kid, signature


def check_trusted(trusted_keys: Mapping[str, Ed25519PublicKey] | None) -> Mapping[str, Ed25519PublicKey]:
    """``trusted_keys`` checked to be ``{key_id: Ed25519PublicKey}`` (``None``: none); a TypeError otherwise."""
    if trusted_keys is None:
        return {}
    if not isinstance(trusted_keys, Mapping):
        raise TypeError("trusted_keys must be a mapping {key_id: Ed25519PublicKey} (see aceslam.artifact.keys.load_trusted_keys)")
    for k, v in trusted_keys.items():
        if not isinstance(v, Ed25519PublicKey):
            raise TypeError(f"trusted key {k!r} is a {type(v).__name__}, not an Ed25519PublicKey")
    return trusted_keys


def check_signature(
    data: bytes, layout: Layout, trusted: Mapping[str, Ed25519PublicKey], allow_unsigned: bool
) -> tuple[str | None, bool]:
    """``(signer key id or None, verified)``; refuses what ``allow_unsigned`` does not allow.

    Unsigned, or signed by a key not in ``trusted``: refused unless ``allow_unsigned``. A trusted
    signer's signature that does not verify is always refused.
    """
    if not layout.trailer:
        if not allow_unsigned:
            raise ArtifactUnsignedError("map is unsigned; refusing it (allow unsigned maps explicitly to load it)")
        return None, False
    kid, signature = _read_trailer(layout.trailer)
    public_key = trusted.get(kid)
    if public_key is None:
        if not allow_unsigned:
            raise ArtifactUnknownSignerError(
                f"map is signed by key {kid}, which is not trusted (add its .pub, or allow unsigned maps explicitly)"
            )
        return kid, False
    try:
        public_key.verify(signature, hashlib.sha256(data[: layout.prefix_end]).digest())
    except InvalidSignature:
        raise ArtifactBadSignatureError(
            f"map signature by key {kid} does not verify: the file was modified or corrupted after signing"
        ) from None
    return kid, True
