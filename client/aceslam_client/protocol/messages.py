"""JSON messages of a streaming session (``docs/sessions.md``), both directions.

Shared by the server (which validates what it receives with them) and the client. pydantic and
numpy only; the binary frame messages are in :mod:`.framing`.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field, TypeAdapter

from .models import HEX64, ProtocolModel

SESSION_PROTOCOL = 1
ID_PATTERN = r"^[a-z0-9][a-z0-9._-]{0,63}$"


# ---- session: client → server ------------------------------------------------------------


class SessionIntrinsics(ProtocolModel):
    """Pinhole intrinsics of the streamed camera (pixels), kept as session metadata."""

    width: int = Field(ge=1, le=16384)
    height: int = Field(ge=1, le=16384)
    fx: float = Field(gt=0.0)
    fy: float = Field(gt=0.0)
    cx: float
    cy: float


class StartMessage(ProtocolModel):
    """First message of a session: which features will come, and how to run SLAM on them."""

    type: Literal["start"] = "start"
    protocol: int = SESSION_PROTOCOL
    extractor_id: str = Field(pattern=ID_PATTERN)
    weights_sha256: str | None = Field(default=None, pattern=HEX64)
    descriptor_dim: int = Field(ge=1, le=4096)
    feature_scale: float = Field(default=0.5, gt=0.0, le=1.0)
    preset: str | None = Field(default=None, description="SDK preset; None = the server's default")
    seed: int = Field(default=0, ge=0, le=2**31 - 1)
    intrinsics: SessionIntrinsics | None = None


class FinishMessage(ProtocolModel):
    """Ends the session: the server builds, signs and registers the map."""

    type: Literal["finish"] = "finish"


ClientMessage = Annotated[StartMessage | FinishMessage, Field(discriminator="type")]
client_message = TypeAdapter(ClientMessage)


# ---- session: server → client ------------------------------------------------------------


class ReadyMessage(ProtocolModel):
    """Answer to ``start``: frames may be sent. Frames closer than ``1 / max_fps`` seconds (by
    their timestamps) to the last taken one are skipped, so a client may drop them itself."""

    type: Literal["ready"] = "ready"
    session_id: str
    protocol: int = SESSION_PROTOCOL
    preset: str
    max_fps: float
    max_features: int
    max_frame_bytes: int


class PoseMessage(ProtocolModel):
    """One processed frame's pose as computed (camera-to-world, metres, OpenCV camera axes).

    ``skipped``: frames skipped by the server so far in this session (all reasons).
    """

    type: Literal["pose"] = "pose"
    index: int
    timestamp: float
    world_from_cam: list[list[float]] = Field(min_length=4, max_length=4)
    inlier_ratio: float = Field(ge=0.0, le=1.0)
    inliers: int = Field(ge=0)
    success: bool
    is_keyframe: bool
    skipped: int = Field(ge=0)

    def world_from_cam_44(self) -> np.ndarray:
        return np.asarray(self.world_from_cam, dtype=np.float64)


class KeyframePose(ProtocolModel):
    """A keyframe's pose relocalized against the final map (the evaluated trajectory)."""

    index: int
    timestamp: float
    world_from_cam: list[list[float]] = Field(min_length=4, max_length=4)
    success: bool


class FinishedMessage(ProtocolModel):
    """The map is registered for the tenant as ``map_id``; the server then closes (1000)."""

    type: Literal["finished"] = "finished"
    map_id: str
    size_bytes: int
    frames_received: int
    frames_processed: int
    frames_skipped: int
    keyframes: int
    map_steps: int
    keyframe_poses: list[KeyframePose]


class ErrorMessage(ProtocolModel):
    """A fatal session error; the server closes with code ``4000 + status`` right after."""

    type: Literal["error"] = "error"
    code: str
    status: int
    detail: str = ""


ServerMessage = Annotated[ReadyMessage | PoseMessage | FinishedMessage | ErrorMessage, Field(discriminator="type")]
server_message = TypeAdapter(ServerMessage)
