"""A streaming SLAM session: frames go to the server over a WebSocket, poses come back as computed.

::

    with client.session(extractor, preset="cpu-fast") as s:
        for i, (rgb, depth, t) in enumerate(camera):
            s.send(rgb, depth, camera_model, index=i, timestamp=t)
            for pose in s.poll():            # poses computed so far (non-blocking)
                ...
        map_id = s.finish()                  # server signs + registers the map

Features are extracted here (:class:`~aceslam_client.features.FeatureExtractor`); only
descriptors and local points are sent (``docs/sessions.md``). Frames the server would skip by its
frame-rate cap (``ReadyMessage.max_fps``) are dropped before extraction, which saves the device's
CPU. A background thread receives the server's messages.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
from websockets.exceptions import ConnectionClosed, InvalidStatus, WebSocketException
from websockets.sync.client import ClientConnection, connect

from .errors import AceSlamClientError, SessionError, TransportError, error_for
from .features import FeatureExtractor, Features
from .protocol.framing import encode_frame
from .protocol.messages import (
    ErrorMessage,
    FinishedMessage,
    FinishMessage,
    PoseMessage,
    ReadyMessage,
    SessionIntrinsics,
    StartMessage,
    server_message,
)
from .protocol.wire import MAX_FEATURES, CameraModel

log = logging.getLogger(__name__)

OPEN_TIMEOUT_S = 10.0
#: building, signing and registering the map after ``finish`` (final relocalization of all keyframes)
FINISH_TIMEOUT_S = 120.0
#: same tolerance as the server's rate cap (30 Hz timestamps are inexact)
RATE_TOLERANCE_S = 0.005
MAX_MESSAGE_BYTES = 1 << 20  # server → client messages are small JSON
_END = object()


def _ws_url(base_url: str) -> str:
    if base_url.startswith("https://"):
        return "wss://" + base_url[len("https://") :] + "/v1/sessions"
    if base_url.startswith("http://"):
        return "ws://" + base_url[len("http://") :] + "/v1/sessions"
    return base_url.rstrip("/") + "/v1/sessions"


def _announced_features(extractor: FeatureExtractor) -> dict[str, Any]:
    """The ``start`` fields that say which features will come (the server refuses a mismatch
    with its own extractor)."""
    return {
        "extractor_id": extractor.extractor_id,
        "weights_sha256": extractor.weights_sha256,
        "descriptor_dim": extractor.descriptor_dim,
        "feature_scale": extractor.scale,
    }


class Session:
    """One SLAM session on the server (use :meth:`Client.session <aceslam_client.client.Client.session>`).

    Options: ``preset`` (SDK preset name; None = the server's default), ``seed``, ``intrinsics``
    (:class:`~aceslam_client.protocol.messages.SessionIntrinsics`, metadata), ``max_features`` per frame
    (seeded subset), ``drop_over_rate`` (drop frames over the server's rate cap before extracting).
    """

    def __init__(
        self,
        base_url: str,
        api_key: str | None,
        extractor: FeatureExtractor,
        *,
        preset: str | None = None,
        seed: int = 0,
        intrinsics: SessionIntrinsics | None = None,
        max_features: int = MAX_FEATURES,
        drop_over_rate: bool = True,
    ) -> None:
        self.url = _ws_url(base_url)
        self._api_key = api_key
        self.extractor = extractor
        self._start = StartMessage(**_announced_features(extractor), preset=preset, seed=seed, intrinsics=intrinsics)
        self.max_features = max_features
        self.drop_over_rate = drop_over_rate
        self.ready: ReadyMessage | None = None
        self.result: FinishedMessage | None = None
        self.poses_received: list[PoseMessage] = []
        self.frames_sent = 0
        self.frames_dropped = 0  # dropped here, over the server's rate cap
        self._ws: ClientConnection | None = None
        self._queue: queue.Queue = queue.Queue()
        self._ready_event = threading.Event()
        self._done_event = threading.Event()
        self._error: AceSlamClientError | None = None
        self._reader: threading.Thread | None = None
        self._last_sent_t = -np.inf

    # --- lifecycle ----------------------------------------------------------------------------

    def __enter__(self) -> Session:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> ReadyMessage:
        """Connect, send ``start``, wait for ``ready``; raises the typed error the server sent."""
        headers = {"Authorization": f"Bearer {self._api_key}"} if self._api_key else {}
        try:
            ws = connect(self.url, additional_headers=headers, open_timeout=OPEN_TIMEOUT_S, max_size=MAX_MESSAGE_BYTES)
            # entered like a context manager (closed by close()): websockets >= 17.1 warns otherwise
            self._ws = opened = ws.__enter__()
        except InvalidStatus as e:
            raise error_for(e.response.status_code, f"http_{e.response.status_code}", "WebSocket handshake refused") from None
        except (OSError, WebSocketException, TimeoutError) as e:
            raise TransportError(f"cannot open a session at {self.url}: {type(e).__name__}: {e}") from e
        self._reader = threading.Thread(target=self._read_loop, args=(opened,), name="aceslam-session-reader", daemon=True)
        self._reader.start()
        with contextlib.suppress(ConnectionClosed):  # refused at once (bad key...): its error message is read below
            opened.send(self._start.model_dump_json())
        if not self._ready_event.wait(OPEN_TIMEOUT_S) or self.ready is None:
            self.close()
            raise self._error or SessionError("the server did not answer the session start")
        return self.ready

    def close(self) -> None:
        """Close the connection (a session closed before :meth:`finish` registers no map)."""
        if self._ws is not None:
            self._ws.close()
        if self._reader is not None:
            self._reader.join(timeout=5.0)

    # --- sending ------------------------------------------------------------------------------

    def _check(self) -> ClientConnection:
        """The open connection; raises the session's error, or when it is not open / has ended."""
        if self._error is not None:
            raise self._error
        if self._ws is None or self.ready is None:
            raise SessionError("the session is not open")
        if self._done_event.is_set():
            raise SessionError("the session has ended")
        return self._ws

    def _over_rate(self, timestamp: float) -> bool:
        max_fps = self.ready.max_fps if self.ready else 0.0
        return self.drop_over_rate and max_fps > 0 and timestamp - self._last_sent_t < 1.0 / max_fps - RATE_TOLERANCE_S

    def send(self, rgb_HW3: np.ndarray, depth_HW: np.ndarray, camera: CameraModel, *, index: int, timestamp: float) -> bool:
        """Extract and send one RGB-D frame (``timestamp`` seconds, the camera's clock). Returns
        False when the frame was dropped here because the server would skip it (rate cap)."""
        self._check()
        if self._over_rate(timestamp):
            self.frames_dropped += 1
            return False
        return self.send_features(self.extractor.extract(rgb_HW3, depth_HW, camera, index, timestamp))

    def send_features(self, features: Features) -> bool:
        """Send precomputed features of one frame (descriptors + camera-frame points)."""
        ws = self._check()
        if self._over_rate(features.timestamp):
            self.frames_dropped += 1
            return False
        f = features.subset(self.max_features, seed=features.index)
        data = encode_frame(f.index, f.timestamp, f.descriptors_ND, f.points_cam_N3, max_features=self.max_features)
        try:
            ws.send(data)
        except ConnectionClosed:
            self._done_event.wait(1.0)  # let the reader record the server's error message
            raise self._error or SessionError("the server closed the session") from None
        self._last_sent_t = features.timestamp
        self.frames_sent += 1
        return True

    # --- receiving ----------------------------------------------------------------------------

    def poll(self) -> list[PoseMessage]:
        """Poses received since the last call (non-blocking)."""
        out: list[PoseMessage] = []
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return out
            if item is _END:
                self._queue.put(_END)  # keep the end marker for poses()
                return out
            out.append(item)

    def poses(self) -> Iterator[PoseMessage]:
        """Every pose as it arrives, until the session ends (blocking iterator)."""
        while True:
            item = self._queue.get()
            if item is _END:
                self._queue.put(_END)
                return
            yield item

    def finish(self, timeout: float = FINISH_TIMEOUT_S) -> str:
        """Ask the server to build, sign and register the map; returns its map id
        (details in :attr:`result`). Raises the typed error the server sent."""
        self._check().send(FinishMessage().model_dump_json())
        if not self._done_event.wait(timeout):
            raise SessionError(f"no answer to finish within {timeout} s")
        if self._error is not None:
            raise self._error
        if self.result is None:
            raise SessionError("the session ended without a map")
        self.close()
        return self.result.map_id

    def _read_loop(self, ws: ClientConnection) -> None:
        try:
            for raw in ws:
                self._handle(server_message.validate_json(raw))
        except ConnectionClosed:
            pass
        except (ValueError, WebSocketException) as e:  # a malformed message: end the session
            self._error = self._error or SessionError(f"unreadable server message: {type(e).__name__}")
        finally:
            code = ws.close_code
            if self.result is None and self._error is None:
                self._error = SessionError(f"the session closed (code {code}: {ws.close_reason or 'no reason'})")
            self._queue.put(_END)
            self._ready_event.set()
            self._done_event.set()

    def _handle(self, msg) -> None:
        if isinstance(msg, PoseMessage):
            self.poses_received.append(msg)
            self._queue.put(msg)
        elif isinstance(msg, ReadyMessage):
            self.ready = msg
            self._ready_event.set()
        elif isinstance(msg, FinishedMessage):
            self.result = msg
            self._done_event.set()
        elif isinstance(msg, ErrorMessage):
            log.warning("session error from the server: %s %s", msg.code, msg.detail)
            self._error = error_for(msg.status, msg.code, msg.detail)
