"""JSON bodies of the HTTP API (``docs/protocol.md``): localize responses, map and extractor
metadata, problem details, health. The server answers with them, the client validates with them.

pydantic and numpy only.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..geometry import matrix_to_quat_xyzw

HEX64 = r"^[0-9a-f]{64}$"


class ProtocolModel(BaseModel):
    """Base of every JSON body and message: frozen, unknown fields refused."""

    model_config = ConfigDict(frozen=True, extra="forbid")


class Timings(ProtocolModel):
    """Server-side milliseconds: wire decode, head prediction, RANSAC / PnP, and the whole request."""

    decode: float
    predict: float
    ransac: float
    total: float


class LocalizeResponse(ProtocolModel):
    """Result of one localize request. ``success=False`` (no pose found) is a 200, not an error.

    ``world_from_cam`` 4×4 row-major (camera-to-world, metres, OpenCV camera axes);
    ``quaternion_xyzw`` and ``translation`` are the same pose (rotation scalar-last, metres).
    On failure the pose is the identity.
    """

    success: bool
    world_from_cam: list[list[float]] = Field(min_length=4, max_length=4)
    quaternion_xyzw: list[float] = Field(min_length=4, max_length=4)
    translation: list[float] = Field(min_length=3, max_length=3)
    inlier_ratio: float = Field(ge=0.0, le=1.0)
    inliers: int = Field(ge=0)
    num_features: int = Field(ge=0)
    map_id: str
    timings_ms: Timings

    def world_from_cam_44(self) -> np.ndarray:
        return np.asarray(self.world_from_cam, dtype=np.float64)


class ExtractorModel(ProtocolModel):
    id: str
    weights_sha256: str
    descriptor_dim: int


class MapInfo(ProtocolModel):
    """A registered map's metadata (no weights)."""

    map_id: str
    size_bytes: int
    sha256: str
    created_utc: str
    uploaded_utc: str
    producer: str
    signer_key_id: str | None
    extractor: ExtractorModel
    head_kind: str
    training_stats: dict[str, float | int]


class MapList(ProtocolModel):
    maps: list[MapInfo]
    total: int


class ExtractorInfo(ProtocolModel):
    """An extractor model the server serves (``GET /v1/extractors[/{id}/info]``).

    ``weights_sha256`` is what maps record (compare with ``MapInfo.extractor.weights_sha256``);
    ``onnx_sha256`` is the SHA-256 of the bytes ``GET /v1/extractors/{id}`` returns. ``scale``
    is the default resize factor before the network (a map's ``training_stats.feature_scale``
    overrides it).
    """

    extractor_id: str
    weights_sha256: str = Field(pattern=HEX64)
    onnx_sha256: str = Field(pattern=HEX64)
    descriptor_dim: int = Field(ge=1)
    scale: float = Field(gt=0.0, le=1.0)
    size_bytes: int = Field(ge=0)
    input_name: str = "gray"
    output_name: str = "descriptors"
    opset: int = 17
    preprocess: str = ""
    pixel_convention: str = ""


class ExtractorList(ProtocolModel):
    extractors: list[ExtractorInfo]


class Problem(ProtocolModel):
    """RFC 9457 problem details (``application/problem+json``) with a stable machine ``code``."""

    model_config = ConfigDict(frozen=True, extra="allow")

    type: str = "about:blank"
    title: str
    status: int
    detail: str = ""
    code: str


class Health(ProtocolModel):
    status: Literal["ok"] = "ok"
    version: str


class Ready(ProtocolModel):
    ready: bool
    checks: dict[str, bool]


def pose_fields(world_from_cam_44: np.ndarray) -> dict[str, list]:
    """``world_from_cam`` (4×4 list), ``quaternion_xyzw`` and ``translation`` of a pose, as JSON lists."""
    T = np.asarray(world_from_cam_44, dtype=np.float64)
    return {
        "world_from_cam": T.tolist(),
        "quaternion_xyzw": matrix_to_quat_xyzw(T[:3, :3]).tolist(),
        "translation": T[:3, 3].tolist(),
    }
