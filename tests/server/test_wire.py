"""The localize wire format: round trips, every stable error code, and a fuzzed decoder."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from aceslam.geometry import quat_xyzw_to_matrix  # the SDK as reference
from aceslam_client.protocol import WireError, decode_query, encode_rgb_query, encode_rgbd_query, wire
from aceslam_client.protocol.models import pose_fields


def _arrays(n=5, d=8, seed=0):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((n, d)).astype(np.float16), rng.standard_normal((n, 3)).astype(np.float32)


def _code(data, **kw) -> str:
    with pytest.raises(WireError) as e:
        decode_query(data, **kw)
    assert e.value.code in wire.WIRE_CODES
    return e.value.code


def test_rgbd_round_trip_is_exact_and_layout_matches_the_spec():
    desc, pts = _arrays(5, 8)
    data = encode_rgbd_query(desc, pts)
    assert len(data) == 16 + 5 * 3 * 4 + 5 * 8 * 2
    assert data[:4] == b"ACEQ" and struct.unpack_from("<HHII", data, 4) == (1, 1, 5, 8)
    assert data[16:76] == pts.tobytes() and data[76:] == desc.tobytes()
    q = decode_query(data)
    assert q.kind == wire.KIND_RGBD and q.num_features == 5 and q.descriptor_dim == 8
    assert np.array_equal(q.descriptors_ND, desc) and np.array_equal(q.points_cam_N3, pts)
    assert q.keypoints_N2 is None and q.camera is None


@pytest.mark.parametrize("dist", [(), (0.1, -0.01, 0.001, 0.002), (0.1, -0.01, 0.001, 0.002, 0.0005)])
def test_rgb_round_trip_with_intrinsics_and_distortion(dist):
    desc, _ = _arrays(7, 16)
    kps = np.random.default_rng(1).uniform(0, 640, (7, 2)).astype(np.float32)
    data = encode_rgb_query(desc, kps, 500.0, 501.0, 319.5, 239.5, dist)
    assert len(data) == 16 + 20 + 4 * len(dist) + 7 * 2 * 4 + 7 * 16 * 2
    q = decode_query(data)
    assert q.kind == wire.KIND_RGB and np.array_equal(q.keypoints_N2, kps) and np.array_equal(q.descriptors_ND, desc)
    assert (q.camera.fx, q.camera.fy, q.camera.cx, q.camera.cy) == (500.0, 501.0, 319.5, 239.5)
    assert np.allclose(q.camera.dist, dist, atol=1e-7) and len(q.camera.dist) == len(dist)


def test_zero_features_is_a_valid_request():
    q = decode_query(encode_rgbd_query(np.zeros((0, 4), np.float16), np.zeros((0, 3), np.float32)))
    assert q.num_features == 0 and q.descriptor_dim == 4


def test_decoder_error_codes():
    desc, pts = _arrays(4, 8)
    good = encode_rgbd_query(desc, pts)
    assert _code(b"") == "truncated"
    assert _code(b"AB") == "bad_magic"
    assert _code(b"ACE") == "truncated"
    assert _code(b"XXXX" + good[4:]) == "bad_magic"
    assert _code(good[:4] + struct.pack("<H", 2) + good[6:]) == "bad_version"
    assert _code(good[:6] + struct.pack("<H", 9) + good[8:]) == "bad_kind"
    assert _code(good[:-1]) == "truncated"
    assert _code(good + b"\0\0") == "length_mismatch"
    assert _code(good[:8] + struct.pack("<II", 16385, 8) + good[16:]) == "too_many_features"
    assert _code(good, max_features=3) == "too_many_features"
    assert _code(good[:12] + struct.pack("<I", 0) + good[16:]) == "bad_descriptor_dim"
    nan_pts = bytearray(good)
    nan_pts[16:20] = struct.pack("<f", float("nan"))
    assert _code(bytes(nan_pts)) == "non_finite"
    inf_desc = bytearray(good)
    inf_desc[-2:] = np.array([np.inf], "<f2").tobytes()
    assert _code(bytes(inf_desc)) == "non_finite"


def test_rgb_camera_block_errors():
    desc, _ = _arrays(3, 4)
    kps = np.ones((3, 2), np.float32)
    good = encode_rgb_query(desc, kps, 500, 500, 320, 240)
    assert _code(good[: 16 + 10]) == "truncated"
    bad_count = good[:32] + struct.pack("<I", 3) + good[36:]
    assert _code(bad_count) == "bad_intrinsics"
    neg_f = good[:16] + struct.pack("<f", -1.0) + good[20:]
    assert _code(neg_f) == "bad_intrinsics"
    nan_f = good[:16] + struct.pack("<f", float("nan")) + good[20:]
    assert _code(nan_f) == "non_finite"


def test_encoder_rejects_bad_input():
    desc, pts = _arrays(4, 8)
    for bad, code in [
        (lambda: encode_rgbd_query(desc[0], pts), "bad_shape"),
        (lambda: encode_rgbd_query(desc, pts[:3]), "bad_shape"),
        (lambda: encode_rgbd_query(np.full((4, 8), 1e6), pts), "non_finite"),  # overflows fp16
        (lambda: encode_rgbd_query(desc, np.full((4, 3), np.nan)), "non_finite"),
        (lambda: encode_rgbd_query(desc, pts, max_features=2), "too_many_features"),
        (lambda: encode_rgb_query(desc, pts[:, :2], 0.0, 1.0, 0, 0), "bad_intrinsics"),
        (lambda: encode_rgb_query(desc, pts[:, :2], 1.0, 1.0, 0, 0, (0.1,)), "bad_intrinsics"),
    ]:
        with pytest.raises(WireError) as e:
            bad()
        assert e.value.code == code


def test_quaternion_matches_the_rotation():
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        T = np.eye(4)
        T[:3, :3] = quat_xyzw_to_matrix(q)
        got = np.asarray(pose_fields(T)["quaternion_xyzw"])  # what a localize response carries
        assert got[3] >= 0 and np.allclose(got, q if q[3] >= 0 else -q, atol=1e-9)


def test_wire_module_imports_neither_torch_nor_the_sdk():
    import subprocess
    import sys

    code = "import sys, aceslam_client.protocol; print(sorted(m for m in ('torch', 'aceslam', 'aceslam_server', 'fastapi', 'cv2', 'httpx', 'onnxruntime') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"


_VALID = encode_rgbd_query(*_arrays(3, 4))
_VALID_RGB = encode_rgb_query(_arrays(3, 4)[0], np.ones((3, 2), np.float32), 500, 500, 320, 240, (0.1, 0, 0, 0))


@settings(max_examples=400, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.one_of(
        st.binary(max_size=256),
        st.binary(max_size=64).map(lambda b: b"ACEQ" + b),
        st.tuples(st.sampled_from([_VALID, _VALID_RGB]), st.integers(0, 200), st.integers(0, 255), st.integers(0, 200)).map(
            lambda t: t[0][: t[1] % len(t[0])] + bytes([t[2]]) + t[0][t[1] % len(t[0]) + 1 :][: t[3] + len(t[0])]
        ),
    )
)
def test_fuzzed_decoder_raises_only_wire_errors(data):
    try:
        q = decode_query(data)
    except WireError as e:
        assert e.code in wire.WIRE_CODES
    else:
        assert np.isfinite(q.descriptors_ND).all()
        geom = q.points_cam_N3 if q.kind == wire.KIND_RGBD else q.keypoints_N2
        assert geom.shape == (q.num_features, 3 if q.kind == wire.KIND_RGBD else 2) and np.isfinite(geom).all()
