"""XFeat's network through onnxruntime on the CPU (``FeatureConfig.runtime = "onnx"``).

The same weights, traced to ONNX once per input size and output set (cached per process), run by
onnxruntime with as many threads as the calling thread's torch setting. On one core of this
project's VM at 320×240: backbone + keypoint heads 17 → 10 ms, outputs within 2e-6 of torch's
(docs/design.md#features.runtime). CUDA keeps torch.
"""

from __future__ import annotations

import io
import threading
import warnings
from typing import Any

import numpy as np
import onnxruntime as ort
import torch
import torch.nn.functional as F

OPSET = 17

_exported: dict[tuple[str, tuple[int, ...], bool], bytes] = {}  # (weights sha, input shape, heads) → model
_export_lock = threading.Lock()


class XFeatOutputs(torch.nn.Module):
    """XFeat's forward() as the extractors use it: the dense 64-d map at 1/8 before normalisation,
    with ``heads`` also the keypoint logits ``(1, 65, H/8, W/8)`` and reliability ``(1, 1, H/8, W/8)``.

    The keypoint head's 8×8 space-to-depth is ``pixel_unshuffle`` (the same channel order as
    XFeat's ``_unfold2d`` for one channel), which ONNX exports; ``unfold`` does not.
    """

    def __init__(self, net: torch.nn.Module, heads: bool) -> None:
        super().__init__()
        self.net = net
        self.heads = heads

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        n: Any = self.net
        x = n.norm(x)
        x1 = n.block1(x)
        x2 = n.block2(x1 + n.skip1(x))
        x3 = n.block3(x2)
        x4 = n.block4(x3)
        x5 = n.block5(x4)
        size = x3.shape[-2:]
        x4 = F.interpolate(x4, size, mode="bilinear")
        x5 = F.interpolate(x5, size, mode="bilinear")
        raw = n.block_fusion(x3 + x4 + x5)
        if not self.heads:
            return (raw,)
        return raw, n.keypoint_head(F.pixel_unshuffle(x, 8)), n.heatmap_head(raw)


def onnx_bytes(module: torch.nn.Module, example: torch.Tensor, names: tuple[str, ...], dynamic: dict | None = None) -> bytes:
    """``module`` traced on ``example`` to ONNX bytes (legacy TorchScript exporter: the torch.export
    one needs ``onnxscript``, not a dependency); ``names``: the input's, then the outputs' (as many
    as given), ``dynamic``: dynamic axes by name."""
    sink: Any = io.BytesIO()
    with warnings.catch_warnings(), torch.inference_mode(False), torch.no_grad():
        warnings.simplefilter("ignore")  # the exporter's deprecation and tracer chatter
        torch.onnx.export(
            module,
            (example,),
            sink,
            input_names=[names[0]],
            output_names=list(names[1:]) or None,
            dynamic_axes=dynamic,
            opset_version=OPSET,
            dynamo=False,
        )
    return sink.getvalue()


def _session(model: bytes, threads: int) -> ort.InferenceSession:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    # idle pool threads sleep instead of spinning: spinning ones take the core the mapper needs
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.log_severity_level = 3
    return ort.InferenceSession(model, sess_options=opts, providers=["CPUExecutionProvider"])


class OnnxXFeat:
    """Callable like :class:`XFeatOutputs` on CPU tensors: ``(1, 1, H, W)`` → its outputs (torch, CPU)."""

    def __init__(self, net: torch.nn.Module, weights_sha256: str, heads: bool) -> None:
        self.module = XFeatOutputs(net, heads).eval()
        self.weights_sha256 = weights_sha256
        self.heads = heads
        self._sessions: dict[tuple[tuple[int, ...], int], ort.InferenceSession] = {}

    def __call__(self, x_11HW: torch.Tensor) -> tuple[torch.Tensor, ...]:
        shape = tuple(x_11HW.shape)
        key = (shape, max(1, torch.get_num_threads()))
        sess = self._sessions.get(key)
        if sess is None:
            sess = self._sessions[key] = _session(self._model(shape), key[1])
        outs = sess.run(None, {"gray": np.ascontiguousarray(x_11HW.numpy(), dtype=np.float32)})
        return tuple(torch.from_numpy(o) for o in outs)

    def _model(self, shape: tuple[int, ...]) -> bytes:
        cache_key = (self.weights_sha256, shape, self.heads)
        with _export_lock:
            if cache_key not in _exported:
                _exported[cache_key] = onnx_bytes(self.module, torch.rand(shape), ("gray",))
            return _exported[cache_key]
