"""XFeat on onnxruntime (the CPU default) gives the features torch gives; the NMS shortcut is exact."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from aceslam.config import FeatureConfig
from aceslam.errors import ConfigError
from aceslam.features.extractors import _max_filter_5x5, build_extractor
from aceslam.io.synthetic import SyntheticSequence, preset


@pytest.fixture(scope="module")
def frames():
    seq = SyntheticSequence(preset("demo", seed=2))
    return seq, [seq.frame(i) for i in (0, 150)]


@pytest.mark.parametrize("kind", ["xfeat", "xfeat-sparse"])
def test_onnx_runtime_features_equal_torch_features(frames, kind):
    seq, fs = frames
    cpu = torch.device("cpu")
    on_torch = build_extractor(FeatureConfig(kind=kind, runtime="torch"), cpu)
    on_onnx = build_extractor(FeatureConfig(kind=kind, runtime="onnx"), cpu)
    assert on_onnx._onnx and not on_torch._onnx  # the runtimes really differ
    for frame in fs:
        a, b = on_torch.extract(frame, seq.intrinsics), on_onnx.extract(frame, seq.intrinsics)
        assert len(a) > 500
        # keypoints whose scores tie to ~1e-7 may swap ranks (or the k-th place): compare as sets
        assert _shared(a.pixels_N2, b.pixels_N2) >= 0.99
        if kind == "xfeat":  # dense: the same cells in the same order
            assert float((a.descriptors_ND - b.descriptors_ND).abs().max()) < 1e-4
            assert a.track_points_K3 is not None and b.track_points_K3 is not None and len(a.track_points_K3) > 500
            assert _shared(a.track_points_K3.numpy(), b.track_points_K3.numpy()) >= 0.99


def _shared(rows_a: np.ndarray, rows_b: np.ndarray) -> float:
    """Share of ``rows_a`` (rounded to 1e-4) that ``rows_b`` holds too."""
    a = {tuple(r) for r in np.round(rows_a, 4).tolist()}
    b = {tuple(r) for r in np.round(rows_b, 4).tolist()}
    return len(a & b) / max(len(a), 1)


def test_max_filter_equals_max_pool_with_its_borders():
    torch.manual_seed(0)
    heat = torch.rand(1, 1, 37, 53)
    heat[0, 0, 0, 0] = 2.0  # a corner maximum: padding must not win there
    heat[0, 0, 20, 52] = 3.0
    torch.testing.assert_close(_max_filter_5x5(heat), F.max_pool2d(heat, 5, stride=1, padding=2), rtol=0, atol=0)


def test_unknown_runtime_is_a_config_error():
    with pytest.raises(ConfigError, match="feature runtime"):
        FeatureConfig(runtime="tensorrt")  # type: ignore[arg-type]
