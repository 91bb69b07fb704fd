"""``aceslam export-onnx``: onnxruntime gives torch's descriptors and scene coordinates within 1e-3."""

import hashlib
import json

import numpy as np
import onnxruntime as ort
import pytest
import torch

from aceslam.artifact import build_artifact, generate_keypair, load_private_key, save_map
from aceslam.cli.app import main
from aceslam.config import FeatureConfig, HeadConfig
from aceslam.features.extractors import build_extractor
from aceslam.io.synthetic import SyntheticSequence, preset
from aceslam.reloc.heads import build_head


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("onnx")
    keys = out / "keys"
    generate_keypair(keys)
    torch.manual_seed(3)
    ex = build_extractor(FeatureConfig(), torch.device("cpu"))
    head = build_head(64, HeadConfig())
    with torch.no_grad():  # a non-trivial head: random logits instead of the zero init
        head.logits.weight.normal_(0, 0.5)
    art = build_artifact(head, ex.extractor_id, ex.weights_sha256, 64, {"feature_scale": 0.5})
    save_map(out / "m.acemap", art, load_private_key(keys / "signing_key.pem"))
    rc = main(
        ["export-onnx", "--out", str(out / "models"), "--map", str(out / "m.acemap"), "--trusted", str(keys / "signing_key.pub")]
    )
    assert rc == 0
    return out / "models", ex, art


def _session(path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


@pytest.mark.parametrize("hw", [(240, 320), (480, 640)])
def test_extractor_onnx_matches_torch_on_a_real_image(exported, hw):
    models, ex, _ = exported
    frame = SyntheticSequence(preset("tiny", seed=1)).frame(0)
    gray = frame.rgb_HW3.mean(axis=2).astype(np.float32) / 255.0
    import cv2

    gray = cv2.resize(gray, (hw[1], hw[0]), interpolation=cv2.INTER_AREA)[None, None]
    with torch.inference_mode():
        ref = ex.descriptor_map(torch.from_numpy(gray)).numpy()
    got = _session(models / "xfeat-dense.onnx").run(None, {"gray": gray})[0]
    assert got.shape == ref.shape == (1, 64, hw[0] // 8, hw[1] // 8)
    assert np.abs(got - ref).max() <= 1e-3


def test_sidecar_records_hashes_the_device_can_check(exported):
    models, ex, _ = exported
    info = json.loads((models / "xfeat-dense.json").read_text())
    assert info["weights_sha256"] == ex.weights_sha256
    assert info["onnx_sha256"] == hashlib.sha256((models / "xfeat-dense.onnx").read_bytes()).hexdigest()
    assert info["descriptor_dim"] == 64 and info["scale"] == 0.5


def test_head_onnx_matches_torch(exported):
    models, _, art = exported
    desc = torch.nn.functional.normalize(torch.randn(700, 64, generator=torch.Generator().manual_seed(0)), dim=1)
    with torch.no_grad():
        ref = art.to_head("cpu").float()(desc).numpy()
    got = _session(models / "head.onnx").run(None, {"descriptors": desc.numpy()})[0]
    assert got.shape == (700, 3)
    assert np.abs(got - ref).max() <= 1e-3
    assert json.loads((models / "head.json").read_text())["map_id"] == art.map_id


def test_export_refuses_untrusted_map(exported, tmp_path, capsys):
    models, _, _ = exported
    other = tmp_path / "other"
    generate_keypair(other)
    rc = main(
        [
            "export-onnx",
            "--out",
            str(tmp_path / "x"),
            "--map",
            str(models.parent / "m.acemap"),
            "--trusted",
            str(other / "signing_key.pub"),
        ]
    )
    assert rc == 2
    assert capsys.readouterr().err.startswith("error:")
    assert not (tmp_path / "x").exists()


def test_sparse_extractor_export_is_a_clear_error():
    from aceslam.errors import ExtractorError
    from aceslam.features.onnx_export import export_extractor_bytes

    with pytest.raises(ExtractorError, match="dense extractors"):
        export_extractor_bytes(build_extractor(FeatureConfig(kind="xfeat-sparse"), torch.device("cpu")))
