"""On-device features: ONNX (onnxruntime) equals the SDK's torch features; the client never
imports torch or the server."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from aceslam_client import FeatureExtractor
from aceslam_client.features import FeatureError


@pytest.mark.parametrize("scale", [0.5, 1.0])
def test_onnx_features_equal_torch(onnx_model, small_frames, small_sequence, small_camera, scale):
    import torch

    from aceslam.config import FeatureConfig
    from aceslam.features.extractors import build_extractor

    sdk = build_extractor(FeatureConfig(scale=scale), torch.device("cpu"))
    client = FeatureExtractor(onnx_model, scale=scale)
    for frame in (small_frames[0], small_frames[40]):
        ref = sdk.extract(frame, small_sequence.intrinsics)
        got = client.extract(frame.rgb_HW3, frame.depth_HW, small_camera, frame.index, frame.timestamp)
        assert len(got) == len(ref) > 100
        assert np.abs(got.descriptors_ND - ref.descriptors_ND.numpy()).max() <= 1e-3
        np.testing.assert_array_equal(got.pixels_N2, ref.pixels_N2)
        np.testing.assert_array_equal(got.points_cam_N3, ref.points_cam_N3.numpy())
        np.testing.assert_array_equal(got.colors_N3, ref.colors_N3)
        assert (got.index, got.timestamp) == (frame.index, frame.timestamp)


def test_sidecar_gives_identity_and_scale(onnx_model):
    ex = FeatureExtractor(onnx_model)
    meta = json.loads(onnx_model.with_suffix(".json").read_text())
    assert ex.extractor_id == "xfeat-dense" == meta["extractor_id"]
    assert ex.weights_sha256 == meta["weights_sha256"] and ex.scale == meta["scale"] and ex.descriptor_dim == 64


def test_bad_inputs(onnx_model, tmp_path, small_camera):
    ex = FeatureExtractor(onnx_model)
    with pytest.raises(FeatureError, match="uint8"):
        ex.extract(np.zeros((240, 320, 3), np.float32), np.zeros((240, 320), np.float32), small_camera)
    with pytest.raises(FeatureError, match="does not match"):
        ex.extract(np.zeros((240, 320, 3), np.uint8), np.zeros((100, 320), np.float32), small_camera)
    with pytest.raises(FeatureError, match="smaller than one"):
        ex.extract(np.zeros((10, 10, 3), np.uint8), np.zeros((10, 10), np.float32), small_camera)
    with pytest.raises(FeatureError, match="not found"):
        FeatureExtractor(tmp_path / "missing.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(FeatureError, match="cannot load"):
        FeatureExtractor(tmp_path / "junk.onnx")


BLOCKED = textwrap.dedent(
    """
    import sys
    class Block:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("torch", "aceslam_server", "aceslam"):
                raise ImportError(f"{name} is blocked in this test")
            return None
    sys.meta_path.insert(0, Block())
    """
)

USE_CLIENT = textwrap.dedent(
    """
    import numpy as np
    import aceslam_client
    from aceslam_client import Client, AsyncClient, Session, FeatureExtractor, CameraModel, poses, errors
    from aceslam_client.protocol import encode_rgbd_query, decode_query, encode_frame, decode_frame
    model = sys.argv[1]
    ex = FeatureExtractor(model)
    rgb = (np.random.default_rng(0).uniform(0, 255, (240, 320, 3))).astype(np.uint8)
    depth = np.full((240, 320), 2.0, np.float32)
    f = ex.extract(rgb, depth, CameraModel(262.5, 262.5, 159.5, 119.5))
    assert f.descriptors_ND.shape == (300, 64) and f.points_cam_N3.shape == (300, 3)  # 160x120 at scale 0.5
    q = decode_query(f.to_rgbd_query())
    assert q.num_features == 300
    fr = decode_frame(encode_frame(7, 1.5, f.descriptors_ND, f.points_cam_N3))
    assert (fr.index, fr.timestamp) == (7, 1.5)
    T = poses.opencv_to_unity(np.eye(4))
    assert errors.error_for(404, "map_not_found").__class__.__name__ == "MapNotFoundError"
    Client("http://127.0.0.1:9").close()
    assert not any(m.split(".")[0] in ("torch", "aceslam", "aceslam_server") for m in sys.modules)
    print("ok")
    """
)


def test_client_works_without_torch_or_server(onnx_model):
    r = subprocess.run([sys.executable, "-c", BLOCKED + USE_CLIENT, str(onnx_model)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip() == "ok"


def test_plain_import_without_torch():
    r = subprocess.run(
        [sys.executable, "-c", BLOCKED + "import aceslam_client; print('ok')"], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]
