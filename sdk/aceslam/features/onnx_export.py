"""ONNX export of the feature extractor (and a map's head) for on-device use without torch.

``export_extractor`` writes ``DIR/<extractor_id>.onnx`` — input ``gray`` float32 ``(1, 1, H, W)``
in [0, 1] (H, W multiples of 8, dynamic), output ``descriptors`` float32 ``(1, D, H/8, W/8)`` —
and a sidecar ``DIR/<extractor_id>.json`` (:class:`ExtractorModelInfo`) with everything a device
needs to reproduce the SDK's features: extractor id, SHA-256 of the original weights (what maps
record), SHA-256 of the ONNX file, descriptor dim, the resize ``scale`` and the pixel convention.

``export_head`` writes ``DIR/head.onnx`` (``descriptors`` ``(N, D)`` → ``scene_coords`` ``(N, 3)``,
world frame, metres) and ``DIR/head.json``.

The legacy TorchScript exporter is used on purpose: the torch.export-based one needs
``onnxscript``, which is not a dependency, and the traced graphs are plain convolutions.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from aceslam.config import FeatureConfig
from aceslam.errors import ExtractorError, InputError
from aceslam.features.extractors import AceEncoder, Extractor, XFeatDense, build_extractor
from aceslam.features.onnx_runtime import OPSET, onnx_bytes
from aceslam.fileio import atomic_write_bytes

log = logging.getLogger(__name__)

#: How the client turns an image into the model input and a descriptor cell into a pixel.
PREPROCESS = (
    "gray = cv2.cvtColor(rgb, COLOR_RGB2GRAY); if scale != 1: gray = cv2.resize(gray, "
    "(round(W*scale), round(H*scale)), INTER_AREA); crop to multiples of 8; float32 / 255"
)
PIXEL_CONVENTION = (
    "cell (i, j) of the (H/8, W/8) output is at resized pixel (8j+3.5, 8i+3.5); original pixel = (p + 0.5) / scale - 0.5"
)


@dataclass(frozen=True)
class ExtractorModelInfo:
    """What the sidecar JSON of an exported extractor holds."""

    extractor_id: str
    weights_sha256: str
    onnx_sha256: str
    descriptor_dim: int
    scale: float
    input_name: str = "gray"
    output_name: str = "descriptors"
    opset: int = OPSET
    preprocess: str = PREPROCESS
    pixel_convention: str = PIXEL_CONVENTION


class _DescriptorMapModule(torch.nn.Module):
    """Wraps an extractor's ``descriptor_map`` so the exporter sees one forward()."""

    def __init__(self, extractor: XFeatDense | AceEncoder) -> None:
        super().__init__()
        self.extractor = extractor
        self.net = extractor.net  # registers the weights as a submodule

    def forward(self, gray: torch.Tensor) -> torch.Tensor:
        return self.extractor.descriptor_map(gray)


def export_extractor_bytes(extractor: Extractor) -> bytes:
    """The ONNX model of a dense extractor's ``descriptor_map`` (see module docstring)."""
    if not isinstance(extractor, (XFeatDense, AceEncoder)):
        raise ExtractorError(f"ONNX export supports dense extractors (xfeat-dense, ace-encoder), not {extractor.extractor_id!r}")
    module = _DescriptorMapModule(extractor).eval().cpu()
    example = torch.rand(1, 1, 240, 320)
    dynamic = {"gray": {2: "height", 3: "width"}, "descriptors": {2: "height_8", 3: "width_8"}}
    return onnx_bytes(module, example, ("gray", "descriptors"), dynamic)


def export_extractor(out_dir: str | Path, config: FeatureConfig | None = None) -> tuple[Path, ExtractorModelInfo]:
    """Write ``<extractor_id>.onnx`` and its JSON sidecar into ``out_dir``; returns the model path."""
    config = config or FeatureConfig()
    extractor = build_extractor(config, torch.device("cpu"))
    data = export_extractor_bytes(extractor)
    info = ExtractorModelInfo(
        extractor_id=extractor.extractor_id,
        weights_sha256=extractor.weights_sha256,
        onnx_sha256=hashlib.sha256(data).hexdigest(),
        descriptor_dim=extractor.descriptor_dim,
        scale=float(config.scale),
    )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model_path = out / f"{info.extractor_id}.onnx"
    atomic_write_bytes(model_path, data)
    atomic_write_bytes(out / f"{info.extractor_id}.json", (json.dumps(asdict(info), indent=2) + "\n").encode())
    log.info("wrote %s (%d bytes)", model_path, len(data))
    return model_path, info


def export_head_bytes(head: torch.nn.Module, descriptor_dim: int) -> bytes:
    """The ONNX model of a map head: ``descriptors`` ``(N, D)`` → ``scene_coords`` ``(N, 3)``."""
    module = head.eval().float().cpu()
    example = torch.nn.functional.normalize(torch.randn(16, descriptor_dim), dim=1)
    dynamic = {"descriptors": {0: "n"}, "scene_coords": {0: "n"}}
    return onnx_bytes(module, example, ("descriptors", "scene_coords"), dynamic)


def export_head(out_dir: str | Path, artifact) -> Path:
    """Write ``head.onnx`` and ``head.json`` (map id, head type, extractor) for a loaded map."""
    if artifact.descriptor_dim <= 0:
        raise InputError("map has no descriptor dimension")
    data = export_head_bytes(artifact.to_head("cpu"), artifact.descriptor_dim)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "head.onnx"
    atomic_write_bytes(path, data)
    meta = {
        "map_id": artifact.map_id,
        "head": artifact.header_dict().get("head"),
        "extractor_id": artifact.extractor.id,
        "weights_sha256": artifact.extractor.weights_sha256,
        "descriptor_dim": artifact.descriptor_dim,
        "onnx_sha256": hashlib.sha256(data).hexdigest(),
        "input_name": "descriptors",
        "output_name": "scene_coords",
        "opset": OPSET,
    }
    atomic_write_bytes(out / "head.json", (json.dumps(meta, indent=2) + "\n").encode())
    return path
