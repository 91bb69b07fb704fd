"""The .acemap map artifact: round trip, tamper evidence, load-order checks, fuzzing."""

from __future__ import annotations

import base64
import copy
import dataclasses
import hashlib
import json
import random
import struct
from pathlib import Path

import numpy as np
import pytest
import torch
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from safetensors.torch import save as st_save

from aceslam import __version__
from aceslam import errors as E
from aceslam.artifact import (
    MAGIC,
    MAX_FILE_BYTES,
    MAX_HEADER_BYTES,
    KeyframeRecord,
    MapArtifact,
    build_artifact,
    check_extractor,
    inspect_file,
    key_id,
    load_map_file,
    parse,
    save_map,
    serialize,
    sign_file,
    verify_file,
)
from aceslam.config import HeadConfig
from aceslam.reloc.heads import SceneHead, build_head

D = 8
SMALL = {
    "trimlp": HeadConfig(kind="trimlp", hidden=16, layers=2, grid=4, basis_half_extent_m=3.0),
    "hommlp": HeadConfig(kind="hommlp", hidden=16, layers=2, grid=4, basis_half_extent_m=3.0),
}
EX_ID, EX_SHA = "xfeat-dense", hashlib.sha256(b"weights").hexdigest()
STATS = {"frames": 120, "keyframes": 17, "map_steps": 4000, "samples": 4096000, "final_loss_m": 0.0123}

KEY = Ed25519PrivateKey.from_private_bytes(bytes(range(32)))
OTHER_KEY = Ed25519PrivateKey.from_private_bytes(bytes(range(1, 33)))
TRUSTED = {key_id(KEY): KEY.public_key()}

FUZZ = settings(max_examples=150, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])


def trained_head(kind: str = "trimlp", descriptor_dim: int = D, config: HeadConfig | None = None, seed: int = 0) -> SceneHead:
    """A head with random (non-zero) weights and an off-origin, not-fp16-exact centre."""
    head = build_head(descriptor_dim, config or SMALL[kind])
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in head.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.7)
    head.set_bounds(torch.tensor([12.3456, -7.891, 0.4321]))
    return head


def make_artifact(kind: str = "trimlp", **kw) -> MapArtifact:
    return build_artifact(trained_head(kind), EX_ID, EX_SHA, D, STATS, **kw)


_AUTO = object()


def assemble(header: dict, blob: bytes, key: Ed25519PrivateKey | None = None, digest: object = _AUTO) -> bytes:
    """The layout of docs/artifact.md, written independently of aceslam.artifact."""
    header = dict(header, tensors_sha256=hashlib.sha256(blob).hexdigest() if digest is _AUTO else digest)
    hb = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
    prefix = MAGIC + struct.pack("<I", len(hb)) + hb + struct.pack("<Q", len(blob)) + blob
    trailer = b""
    if key is not None:
        sig = key.sign(hashlib.sha256(prefix).digest())
        trailer = json.dumps(
            {"alg": "ed25519", "key_id": key_id(key.public_key()), "signature": base64.b64encode(sig).decode()},
            sort_keys=True,
            separators=(",", ":"),
        ).encode()
    return prefix + struct.pack("<I", len(trailer)) + trailer


def expect(code: str, data: bytes, trusted=TRUSTED, allow_unsigned: bool = False) -> E.ArtifactError:
    with pytest.raises(E.ArtifactError) as info:
        parse(data, trusted, allow_unsigned=allow_unsigned)
    assert info.value.code == code, f"{info.value.code}: {info.value}"
    assert "\n" not in str(info.value)
    return info.value


# ---------------------------------------------------------------------------------------------
# round trip
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["trimlp", "hommlp"])
def test_round_trip_predictions_match_fp16_rounded_original(kind: str, tmp_path: Path) -> None:
    head = trained_head(kind)
    art = build_artifact(head, EX_ID, EX_SHA, D, STATS)
    path = save_map(tmp_path / "m.acemap", art, KEY)
    loaded = load_map_file(path, TRUSTED)
    assert loaded.signer_key_id == key_id(KEY) and loaded.signature_verified
    back = loaded.to_head("cpu")
    assert type(back) is type(head) and all(p.dtype == torch.float32 for p in back.state_dict().values())

    # reference: the original with its weights rounded to fp16 (bounds and basis kept exact)
    ref = copy.deepcopy(head)
    with torch.no_grad():
        for p in ref.parameters():
            p.copy_(p.half().float())
    x = torch.randn(257, D, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        got, want, orig = back(x), ref(x), head(x)
    torch.testing.assert_close(got, want, rtol=0, atol=1e-5)
    err = (got - orig).abs().max()
    assert 0 < err < 1e-2 * (orig - head.centre_3).abs().max()  # fp16 rounding: small, but really there
    torch.testing.assert_close(back.centre_3, head.centre_3, rtol=0, atol=0)  # not rounded to fp16

    assert loaded.map_id == art.map_id and loaded.created_utc == art.created_utc
    assert loaded.producer == f"aceslam {__version__}"
    assert loaded.head == SMALL[kind] and loaded.extractor == art.extractor and loaded.bounds == art.bounds
    assert loaded.training_stats == STATS and loaded.keyframe_poses is None
    assert loaded.header_dict() == art.header_dict()


def test_layout_is_byte_for_byte_the_documented_one() -> None:
    art = make_artifact()
    blob = st_save(dict(art.state_dict))
    assert serialize(art, KEY) == assemble(art.header_dict(), blob, KEY)
    assert serialize(art, None) == assemble(art.header_dict(), blob, None)
    data = serialize(art, None)
    assert data[:8] == b"ACEMAP\x00\x01" and data[-4:] == b"\x00\x00\x00\x00"
    header = json.loads(data[12 : 12 + struct.unpack_from("<I", data, 8)[0]])
    assert set(header) == {
        "format_version",
        "map_id",
        "created_utc",
        "producer",
        "extractor",
        "head",
        "bounds",
        "training_stats",
        "tensors_sha256",
    }
    assert header["head"] == dataclasses.asdict(SMALL["trimlp"]) and header["format_version"] == 1


def test_keyframe_poses_only_when_asked() -> None:
    poses = [(0.5 * i, np.eye(4) + 0.01 * i) for i in range(5)]
    art = make_artifact(keyframe_poses=poses)
    loaded = parse(serialize(art, KEY), TRUSTED)
    assert len(loaded.keyframe_poses) == 5 and isinstance(loaded.keyframe_poses[2], KeyframeRecord)
    np.testing.assert_array_equal(loaded.keyframe_poses[3].matrix(), poses[3][1])
    assert loaded.keyframe_poses[4].t == 2.0
    assert b"keyframe_poses" not in serialize(make_artifact(), KEY)


def test_default_trimlp_artifact_size() -> None:
    head = build_head(64, HeadConfig())
    data = serialize(build_artifact(head, EX_ID, EX_SHA, 64, STATS), KEY)
    # ≈ 140k fp16 parameters: ~282 kB, well under the 64 MiB limit
    assert 270_000 < len(data) < 300_000, len(data)


def test_parse_leaves_global_rng_alone() -> None:
    data = serialize(make_artifact(), KEY)
    state = torch.get_rng_state()
    parse(data, TRUSTED).to_head()
    assert torch.equal(state, torch.get_rng_state())


# ---------------------------------------------------------------------------------------------
# tamper evidence
# ---------------------------------------------------------------------------------------------


def test_every_single_byte_flip_of_a_small_map_is_detected() -> None:
    data = serialize(make_artifact(), KEY)
    rng = random.Random(0)
    codes = set()
    for pos in range(len(data)):
        for xor in (0x01, rng.randrange(1, 256)):
            bad = bytearray(data)
            bad[pos] ^= xor
            with pytest.raises(E.ArtifactError) as info:
                parse(bytes(bad), TRUSTED)
            codes.add(info.value.code)
    assert {"artifact_bad_magic", "artifact_bad_signature", "artifact_truncated"} <= codes


def test_byte_flips_spread_over_a_default_map_are_detected() -> None:
    data = serialize(build_artifact(trained_head(config=HeadConfig(), descriptor_dim=64), EX_ID, EX_SHA, 64, STATS), KEY)
    hlen = struct.unpack_from("<I", data, 8)[0]
    blob_end = 20 + hlen + struct.unpack_from("<Q", data, 12 + hlen)[0]
    rng = random.Random(1)
    positions = set(np.linspace(0, len(data) - 1, 200).astype(int).tolist())
    positions |= set(rng.sample(range(12, 12 + hlen), 30))  # header
    positions |= set(rng.sample(range(20 + hlen, blob_end), 30))  # tensor blob
    positions |= set(range(blob_end, len(data)))  # the whole trailer
    for pos in sorted(positions):
        bad = bytearray(data)
        bad[pos] ^= rng.randrange(1, 256)
        with pytest.raises(E.ArtifactError):
            parse(bytes(bad), TRUSTED)


def test_truncation_at_every_length_is_detected() -> None:
    data = serialize(make_artifact(), KEY)
    for n in range(len(data)):
        expect("artifact_truncated", data[:n])
    unsigned = serialize(make_artifact(), None)
    for n in range(len(unsigned)):
        expect("artifact_truncated", unsigned[:n], allow_unsigned=True)


def test_wrong_magic_and_trailing_bytes() -> None:
    data = serialize(make_artifact(), KEY)
    expect("artifact_bad_magic", b"\x89PNG\r\n\x1a\n" + data[8:])
    expect("artifact_bad_magic", b"ACEMAP\x00\x02" + data[8:])
    expect("artifact_bad_magic", b"PK")
    expect("artifact_malformed", data + b"\x00")


def test_size_limits() -> None:
    data = serialize(make_artifact(), KEY)
    expect("artifact_too_large", data[:8] + struct.pack("<I", MAX_HEADER_BYTES + 1) + data[12:])
    expect("artifact_too_large", data[:8] + struct.pack("<I", 0xFFFFFFFF) + data[12:])
    hlen = struct.unpack_from("<I", data, 8)[0]
    expect("artifact_too_large", data[: 12 + hlen] + struct.pack("<Q", 2**63) + data[20 + hlen :])
    unsigned = serialize(make_artifact(), None)
    expect("artifact_too_large", unsigned[:-4] + struct.pack("<I", 1 << 20) + b"x" * 10)  # trailer length
    expect("artifact_too_large", MAGIC + b"\x00" * MAX_FILE_BYTES)


def test_more_than_64_tensors_is_refused() -> None:
    art = make_artifact()
    tensors = dict(art.state_dict, **{f"extra.{i}": torch.zeros(1, dtype=torch.float16) for i in range(64)})
    expect("artifact_too_large", assemble(art.header_dict(), st_save(tensors), KEY))
    with pytest.raises(E.ArtifactTooLargeError):
        serialize(dataclasses.replace(art, state_dict=tensors), KEY)


# ---------------------------------------------------------------------------------------------
# signature → digest → version → tensors
# ---------------------------------------------------------------------------------------------


def test_unsigned_refused_unless_allowed() -> None:
    data = serialize(make_artifact(), None)
    expect("artifact_unsigned", data)
    expect("artifact_unsigned", data, trusted=None)
    art = parse(data, None, allow_unsigned=True)
    assert art.signer_key_id is None and not art.signature_verified


def test_unknown_signer_refused_unless_allowed() -> None:
    data = serialize(make_artifact(), OTHER_KEY)
    err = expect("artifact_unknown_signer", data)
    assert key_id(OTHER_KEY) in str(err)
    expect("artifact_unknown_signer", data, trusted=None)
    art = parse(data, TRUSTED, allow_unsigned=True)
    assert art.signer_key_id == key_id(OTHER_KEY) and not art.signature_verified
    assert parse(data, {key_id(OTHER_KEY): OTHER_KEY.public_key()}).signature_verified


def test_bad_signature_refused_even_when_unsigned_allowed() -> None:
    art = make_artifact()
    good = serialize(art, KEY)
    # a valid signature by another key, relabelled with the trusted key's id
    other = serialize(art, OTHER_KEY)
    forged = good[: len(good) - len(_trailer(good))] + _trailer(other).replace(key_id(OTHER_KEY).encode(), key_id(KEY).encode())
    expect("artifact_bad_signature", forged)
    expect("artifact_bad_signature", forged, allow_unsigned=True)
    # a content change re-signed by nobody
    bad_stats = assemble(dict(art.header_dict(), training_stats={"frames": 1}), st_save(dict(art.state_dict)))
    expect("artifact_bad_signature", bad_stats[:-4] + _trailer(good))


def _trailer(data: bytes) -> bytes:
    """The trailer length field + trailer of a file."""
    hlen = struct.unpack_from("<I", data, 8)[0]
    blen = struct.unpack_from("<Q", data, 12 + hlen)[0]
    return data[20 + hlen + blen :]


def test_malformed_trailers() -> None:
    art = make_artifact()
    prefix = serialize(art, None)[:-4]
    good = _trailer(serialize(art, KEY))[4:]
    obj = json.loads(good)
    variants = [
        b"not json",
        b"[]",
        json.dumps(obj).encode(),  # not canonical (spaces)
        json.dumps(dict(obj, alg="rsa"), sort_keys=True, separators=(",", ":")).encode(),
        json.dumps(dict(obj, key_id="XYZ"), sort_keys=True, separators=(",", ":")).encode(),
        json.dumps(dict(obj, signature="!!"), sort_keys=True, separators=(",", ":")).encode(),
        json.dumps(dict(obj, signature=base64.b64encode(b"x" * 63).decode()), sort_keys=True, separators=(",", ":")).encode(),
        json.dumps(dict(obj, extra=1), sort_keys=True, separators=(",", ":")).encode(),
        b"\xff\xfe",
    ]
    for trailer in variants:
        expect("artifact_bad_signature", prefix + struct.pack("<I", len(trailer)) + trailer)


def test_digest_mismatch() -> None:
    art = make_artifact()
    blob = st_save(dict(art.state_dict))
    tampered = bytearray(blob)
    tampered[-1] ^= 0x40
    expect("artifact_digest_mismatch", assemble(art.header_dict(), bytes(tampered), KEY, digest=hashlib.sha256(blob).hexdigest()))
    unsigned = bytearray(serialize(art, None))
    unsigned[-10] ^= 0x01  # inside the blob
    expect("artifact_digest_mismatch", bytes(unsigned), allow_unsigned=True)


def test_unknown_version_properly_signed() -> None:
    art = dataclasses.replace(make_artifact(), format_version=99)
    err = expect("artifact_unsupported_version", serialize(art, KEY))
    assert "99" in str(err)


def test_nan_weights_properly_signed() -> None:
    art = make_artifact()
    sd = dict(art.state_dict)
    w = sd["hidden.0.weight"].clone()
    w[0, 0] = float("nan")
    sd["hidden.0.weight"] = w
    expect("artifact_nonfinite", serialize(dataclasses.replace(art, state_dict=sd), KEY))
    sd["hidden.0.weight"] = torch.full_like(w, float("inf"))
    expect("artifact_nonfinite", serialize(dataclasses.replace(art, state_dict=sd), KEY))


def test_build_refuses_nonfinite_and_fp16_overflow() -> None:
    head = trained_head()
    with torch.no_grad():
        head.hidden[0].weight[0, 0] = float("nan")
    with pytest.raises(E.ArtifactNonFiniteError, match="NaN"):
        build_artifact(head, EX_ID, EX_SHA, D, STATS)
    with torch.no_grad():
        head.hidden[0].weight[0, 0] = 1e6
    with pytest.raises(E.ArtifactNonFiniteError, match="overflow"):
        build_artifact(head, EX_ID, EX_SHA, D, STATS)


def test_tensor_names_shapes_and_dtype_checked_against_head_config() -> None:
    art = make_artifact()
    header, sd = art.header_dict(), dict(art.state_dict)
    # the header claims a wider head than the weights
    wider = dict(header, head=dict(header["head"], hidden=32))
    expect("artifact_bad_tensors", assemble(wider, st_save(sd), KEY))
    # a HomMLP header over TriMLP weights
    expect("artifact_bad_tensors", assemble(dict(header, head=dict(header["head"], kind="hommlp")), st_save(sd), KEY))
    # a missing tensor
    expect("artifact_bad_tensors", assemble(header, st_save({k: v for k, v in sd.items() if k != "logits.bias"}), KEY))
    # fp32 weights
    expect("artifact_bad_tensors", assemble(header, st_save(dict(sd, **{"logits.bias": sd["logits.bias"].float()})), KEY))
    # the descriptor dim in the header disagrees with the first layer
    ex = dict(header["extractor"], descriptor_dim=D + 1)
    expect("artifact_bad_tensors", assemble(dict(header, extractor=ex), st_save(sd), KEY))
    # the stored centre disagrees with the header's bounds
    moved = dict(header, bounds=dict(header["bounds"], centre_3=[0.0, 0.0, 0.0]))
    expect("artifact_bad_tensors", assemble(moved, st_save(sd), KEY))
    # not safetensors at all
    expect("artifact_bad_tensors", assemble(header, b"\x00" * 7, KEY))
    expect("artifact_bad_tensors", assemble(header, b"\xff" * 64, KEY))


@pytest.mark.parametrize(
    "change",
    [
        {"extra_field": 1},
        {"map_id": "not-a-uuid"},
        {"created_utc": "yesterday"},
        {"producer": ""},
        {"training_stats": {"frames": "many"}},
        {"training_stats": {"frames": True}},
        {"training_stats": {"depth_correction_x": 0.01}},  # a depth correction is recorded whole or not at all
        {"bounds": {"centre_3": [0, 0], "half_extent_m": 5.0}},
        {"head": {"kind": "cnn", "hidden": 16, "layers": 2, "grid": 4, "basis_half_extent_m": 3.0}},
        {"head": {"kind": "trimlp", "hidden": 10**9, "layers": 2, "grid": 4, "basis_half_extent_m": 3.0}},
        {"extractor": {"id": "x", "weights_sha256": "00", "descriptor_dim": 8}},
        {"keyframe_poses": [{"t": 0.0, "world_from_cam": [1.0] * 15}]},
        {"format_version": "1"},
        {"tensors_sha256": None},
    ],
)
def test_bad_header_fields_properly_signed(change: dict) -> None:
    art = make_artifact()
    header = dict(art.header_dict(), **change)
    digest = change.get("tensors_sha256", _AUTO)
    data = assemble(header, st_save(dict(art.state_dict)), KEY, digest=digest)
    expect("artifact_bad_header", data)


def test_non_canonical_header_properly_signed() -> None:
    art = make_artifact()
    blob = st_save(dict(art.state_dict))
    header = dict(art.header_dict(), tensors_sha256=hashlib.sha256(blob).hexdigest())
    for hb in (
        json.dumps(header, sort_keys=True).encode(),
        json.dumps(header, separators=(",", ":")).encode(),
        b"[1]",
        b'{"a":NaN}',
        b"[" * 100_000,
    ):
        prefix = MAGIC + struct.pack("<I", len(hb)) + hb + struct.pack("<Q", len(blob)) + blob
        sig = KEY.sign(hashlib.sha256(prefix).digest())
        t = json.dumps(
            {"alg": "ed25519", "key_id": key_id(KEY), "signature": base64.b64encode(sig).decode()},
            sort_keys=True,
            separators=(",", ":"),
        ).encode()
        expect("artifact_bad_header", prefix + struct.pack("<I", len(t)) + t)


def test_check_extractor() -> None:
    art = make_artifact()
    check_extractor(art, EX_ID, EX_SHA, D)
    for args in ((("ace-encoder", EX_SHA, D)), (EX_ID, "0" * 64, D), (EX_ID, EX_SHA, 512)):
        with pytest.raises(E.ExtractorMismatchError) as info:
            check_extractor(art, *args)
        assert info.value.code == "extractor_mismatch" and EX_ID in str(info.value)
    with pytest.raises(E.ExtractorMismatchError):
        build_artifact(trained_head(), EX_ID, EX_SHA, D + 1, STATS)


def test_error_codes_are_distinct_artifact_errors() -> None:
    classes = [c for c in vars(E).values() if isinstance(c, type) and issubclass(c, E.ArtifactError) and c is not E.ArtifactError]
    codes = [c.code for c in classes]
    assert len(codes) == len(set(codes)) >= 14
    assert all(code.startswith("artifact_") for code in codes)


# ---------------------------------------------------------------------------------------------
# files
# ---------------------------------------------------------------------------------------------


def test_save_is_atomic_and_load_errors(tmp_path: Path) -> None:
    art = make_artifact()
    path = tmp_path / "sub" / "m.acemap"
    save_map(path, art, KEY)
    save_map(path, art, KEY)  # overwrite
    assert sorted(p.name for p in path.parent.iterdir()) == ["m.acemap"]  # no temp files left
    assert path.read_bytes() == serialize(art, KEY)
    with pytest.raises(E.ArtifactUnreadableError):
        load_map_file(tmp_path / "missing.acemap", TRUSTED)
    with pytest.raises(E.ArtifactUnreadableError):
        load_map_file(tmp_path, TRUSTED)
    (tmp_path / "empty.acemap").write_bytes(b"")
    with pytest.raises(E.ArtifactTruncatedError):
        load_map_file(tmp_path / "empty.acemap", TRUSTED)


def test_sign_verify_inspect_files(tmp_path: Path) -> None:
    art = make_artifact()
    path = save_map(tmp_path / "m.acemap", art, None)
    with pytest.raises(E.ArtifactUnsignedError):
        verify_file(path, TRUSTED)
    info = inspect_file(path)
    assert info["signature"] is None and info["header"]["map_id"] == art.map_id
    assert info["tensors"]["logits.weight"] == {"dtype": "F16", "shape": [3 * 4 * 4, 16]}
    json.dumps(info)  # JSON-able, no weights
    before = path.read_bytes()

    signed = sign_file(path, KEY)
    assert signed.signer_key_id == key_id(KEY)
    after = path.read_bytes()
    assert after[: len(before) - 4] == before[:-4]  # content kept byte for byte
    assert verify_file(path, TRUSTED).signature_verified
    info = inspect_file(path)
    assert info["signature"] == {"alg": "ed25519", "key_id": key_id(KEY), "verified": False}
    assert inspect_file(path, TRUSTED)["signature"]["verified"] is True

    sign_file(path, OTHER_KEY)  # re-sign replaces the signature
    with pytest.raises(E.ArtifactUnknownSignerError):
        verify_file(path, TRUSTED)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.acemap"]

    corrupt = bytearray(path.read_bytes())
    corrupt[20 + struct.unpack_from("<I", corrupt, 8)[0] + 50] ^= 1  # in the blob
    path.write_bytes(bytes(corrupt))
    with pytest.raises(E.ArtifactDigestMismatchError):
        sign_file(path, KEY)
    with pytest.raises(E.ArtifactDigestMismatchError):
        inspect_file(path)


# ---------------------------------------------------------------------------------------------
# fuzzing: parse() raises nothing but ArtifactError
# ---------------------------------------------------------------------------------------------

_SIGNED = serialize(make_artifact(), KEY)
_UNSIGNED = serialize(make_artifact(), None)
_ART = make_artifact()
_BLOB = st_save(dict(_ART.state_dict))


def _parse_quietly(data: bytes, allow_unsigned: bool) -> None:
    try:
        parse(data, TRUSTED, allow_unsigned=allow_unsigned)
    except E.ArtifactError as e:
        assert isinstance(e.code, str) and e.code.startswith("artifact_")
        assert str(e) and "\n" not in str(e)
        assert "could not be parsed" not in str(e), f"an unexpected {type(e.__cause__).__name__} reached the safety net"


@FUZZ
@given(st.binary(max_size=4096), st.booleans())
def test_fuzz_random_bytes(data: bytes, allow_unsigned: bool) -> None:
    _parse_quietly(data, allow_unsigned)
    _parse_quietly(MAGIC + data, allow_unsigned)


_mutations = st.lists(
    st.tuples(st.integers(min_value=0), st.integers(min_value=0, max_value=255), st.sampled_from(["set", "insert", "delete"])),
    min_size=1,
    max_size=6,
)


def _mutate(data: bytes, edits: list[tuple[int, int, str]]) -> bytes:
    buf = bytearray(data)
    for pos, value, op in edits:
        i = pos % (len(buf) + 1)
        if op == "insert":
            buf[i:i] = bytes([value])
        elif i < len(buf):
            if op == "set":
                buf[i] = value
            else:
                del buf[i]
    return bytes(buf)


@FUZZ
@given(_mutations, st.booleans())
def test_fuzz_mutated_files(edits: list, signed: bool) -> None:
    data = _mutate(_SIGNED if signed else _UNSIGNED, edits)
    _parse_quietly(data, allow_unsigned=True)
    if data != _SIGNED:
        with pytest.raises(E.ArtifactError):
            parse(data, TRUSTED)


@FUZZ
@given(_mutations)
def test_fuzz_mutated_blob_with_matching_digest(edits: list) -> None:
    """Mutations that get past the digest check and reach the safetensors and tensor checks."""
    _parse_quietly(assemble(_ART.header_dict(), _mutate(_BLOB, edits), KEY), allow_unsigned=False)


@FUZZ
@given(
    st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
        lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
        max_leaves=20,
    ),
    st.sampled_from(sorted(_ART.header_dict())),
)
def test_fuzz_header_values_with_valid_signature(value, field_name: str) -> None:
    """Arbitrary JSON in any header field, properly signed: refused with an ArtifactError or accepted."""
    header = dict(_ART.header_dict(), **{field_name: value})
    _parse_quietly(assemble(header, _BLOB, KEY), allow_unsigned=False)  # NaN/inf are written as NaN/Infinity


def test_parse_rejects_non_bytes() -> None:
    with pytest.raises(TypeError):
        parse("ACEMAP", TRUSTED)  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        parse(_SIGNED, {"k": "not a key"})  # type: ignore[dict-item]
    assert parse(bytearray(_SIGNED), TRUSTED).signature_verified
    assert parse(memoryview(_SIGNED), TRUSTED).signature_verified
