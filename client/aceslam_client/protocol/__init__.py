"""The ACE-SLAM wire protocol: the one definition the server, the SDK and the light client import.

numpy + pydantic only (no torch, no ``aceslam``, no server code, no HTTP library)::

    wire.py       binary localize request (RGB-D / RGB-only), CameraModel, decode_query   docs/protocol.md
    framing.py    binary frame message of a streaming session (header + RGB-D request)  docs/sessions.md
    models.py     JSON bodies of the HTTP API: LocalizeResponse, MapInfo, ExtractorInfo, Problem, ...
    messages.py   JSON messages of a session: StartMessage, ReadyMessage, PoseMessage, ...

Encoding and decoding raise :class:`~aceslam_client.errors.WireError` (``code`` in
:data:`~aceslam_client.protocol.wire.WIRE_CODES`); the server turns it into a 400/422 problem.
"""

from __future__ import annotations

from ..errors import WireError
from .framing import StreamedFrame, decode_frame, encode_frame
from .messages import ErrorMessage, FinishedMessage, FinishMessage, PoseMessage, ReadyMessage, SessionIntrinsics, StartMessage
from .models import ExtractorInfo, ExtractorList, Health, LocalizeResponse, MapInfo, MapList, Problem, Ready, Timings
from .wire import CameraModel, Query, decode_query, encode_rgb_query, encode_rgbd_query

__all__ = [
    "CameraModel",
    "ErrorMessage",
    "ExtractorInfo",
    "ExtractorList",
    "FinishMessage",
    "FinishedMessage",
    "Health",
    "LocalizeResponse",
    "MapInfo",
    "MapList",
    "PoseMessage",
    "Problem",
    "Query",
    "Ready",
    "ReadyMessage",
    "SessionIntrinsics",
    "StartMessage",
    "StreamedFrame",
    "Timings",
    "WireError",
    "decode_frame",
    "decode_query",
    "encode_frame",
    "encode_rgb_query",
    "encode_rgbd_query",
]
