"""Streaming SLAM sessions: WebSocket ``/v1/sessions`` (scope ``sessions``), ``docs/sessions.md``.

The client authenticates on the handshake (``Authorization: Bearer <key>``), sends a JSON
``start``, then binary frame messages (features + local points, :mod:`aceslam_client.protocol.framing`)
and finally ``finish``. The server runs :class:`aceslam.slam.live.LiveSlam` on them in strict real
time and sends each processed frame's pose back as soon as it is computed. ``finish`` builds
the map artifact from the session's head, signs it with the server's own key (made under
``DATA_DIR/server-key/`` on first use, its public key added to the trusted keys) and registers
it for the tenant through the ordinary upload path, which verifies it again.

Every failure is an ``{"type": "error", "code", "status", "detail"}`` message followed by a
close with code ``4000 + status``; a session that ends without ``finish`` registers nothing.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import threading
import uuid
from collections.abc import Iterator, MutableMapping
from contextlib import contextmanager
from typing import Any

import anyio.to_thread
import numpy as np
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from fastapi import APIRouter, FastAPI, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from aceslam.artifact import (
    PRIVATE_KEY_NAME,
    build_artifact,
    generate_keypair,
    load_private_key,
    public_key_pem,
    serialize,
)
from aceslam.config import SlamConfig
from aceslam.errors import AceSlamError
from aceslam.features.extractors import sha256_file, xfeat_weights_path
from aceslam.presets import preset_config
from aceslam.slam.frames import FrameResult
from aceslam.slam.live import LiveSlam, LiveSummary, frame_features, warm_up
from aceslam_client.protocol import WireError
from aceslam_client.protocol.framing import FRAME_HEADER_BYTES, decode_frame
from aceslam_client.protocol.messages import (
    ErrorMessage,
    FinishedMessage,
    FinishMessage,
    KeyframePose,
    PoseMessage,
    ReadyMessage,
    StartMessage,
    client_message,
)

from . import AceSlamServerError
from .auth import Principal, authenticate
from .errors import WIRE_STATUS, ProblemError
from .service import Services
from .settings import Settings

log = logging.getLogger(__name__)

CLOSE_BASE = 4000  # close code = 4000 + the HTTP-like status of the error
MAX_CONTROL_BYTES = 64 * 1024


def session_config(settings: Settings, start: StartMessage, device_type: str) -> SlamConfig:
    """The SLAM config of a session: the client's preset (else the server's, else the hardware
    default) with the client's seed and feature scale, and the server's final refit cap."""
    config = preset_config(start.preset or settings.session_preset or None, device_type).with_overrides(
        device=device_type, seed=start.seed, features={"scale": start.feature_scale}
    )
    if settings.session_final_steps is not None:
        steps = settings.session_final_steps  # exactly this many, however many keyframes
        # into the streamed head: a capped refit is a quick one, and a new head needs thousands of steps
        config = config.with_overrides(finalize={"steps": steps, "steps_per_keyframe": 0, "head_hidden": 0})
    return config


class SessionFailure(AceSlamServerError):
    """Ends a session with an error message and close code ``4000 + status``."""

    def __init__(self, status: int, code: str, detail: str = "") -> None:
        super().__init__(detail or code)
        self.status, self.code, self.detail = status, code, detail


@functools.cache
def _xfeat_weights_sha256() -> str:
    return sha256_file(xfeat_weights_path())


#: extractors the server knows: id → (descriptor dim, weights SHA-256); others need the client's hash
KNOWN_EXTRACTORS = {"xfeat-dense": (64, _xfeat_weights_sha256)}


class SessionManager:
    """Session slots and the server's signing key (shared by all sessions of an app)."""

    def __init__(self, services: Services, settings: Settings) -> None:
        self.services = services
        self.settings = settings
        self._lock = threading.Lock()
        self._active = 0
        self._key: Ed25519PrivateKey | None = None
        self._warm: set[int] = set()

    @contextmanager
    def slot(self) -> Iterator[None]:
        with self._lock:
            if self._active >= self.settings.max_sessions:
                raise SessionFailure(503, "too_many_sessions", f"the server runs at most {self.settings.max_sessions} sessions")
            self._active += 1
        try:
            yield
        finally:
            with self._lock:
                self._active -= 1

    def warm_up(self, config, descriptor_dim: int) -> None:
        """Pay the process's first-run SLAM cost once, before the first session's ``ready``."""
        with self._lock:
            if descriptor_dim in self._warm:
                return
            self._warm.add(descriptor_dim)
        log.info(
            "SLAM warm-up for %d-d descriptors took %.1f s", descriptor_dim, warm_up(config, descriptor_dim, self.services.device)
        )

    def signing_key(self):
        """The server's Ed25519 key (created on first use), whose public key the server trusts."""
        with self._lock:
            if self._key is None:
                folder = self.settings.data_dir / "server-key"
                if not (folder / PRIVATE_KEY_NAME).exists():
                    generate_keypair(folder)
                self._key = load_private_key(folder / PRIVATE_KEY_NAME)
                self._trust(self._key)
            return self._key

    def _trust(self, key) -> None:
        # through the storage: the trusted folder (SQLite) or the trusted_signers table every node reads
        kid = self.services.storage.add_trusted_key(public_key_pem(key))
        log.info("trusting the server's own session signing key %s", kid)


def _check_extractor(start: StartMessage) -> str:
    """The weights hash the map will record; refuses a start that contradicts what the server knows."""
    known = KNOWN_EXTRACTORS.get(start.extractor_id)
    if known is None:
        if start.weights_sha256 is None:
            raise SessionFailure(422, "extractor_unknown", f"unknown extractor {start.extractor_id!r}: send its weights_sha256")
        return start.weights_sha256
    dim, sha = known[0], known[1]()
    if start.descriptor_dim != dim:
        raise SessionFailure(
            422, "descriptor_dim_mismatch", f"{start.extractor_id} gives {dim}-d descriptors, not {start.descriptor_dim}"
        )
    if start.weights_sha256 is not None and start.weights_sha256 != sha:
        raise SessionFailure(422, "extractor_mismatch", f"{start.extractor_id} weights differ from the server's ({sha[:12]}...)")
    return sha


def _pose_message(r: FrameResult, skipped: int) -> str:
    return PoseMessage(
        index=r.index,
        timestamp=r.timestamp,
        world_from_cam=np.asarray(r.world_from_cam, np.float64).tolist(),
        inlier_ratio=min(max(float(r.inlier_ratio), 0.0), 1.0),
        inliers=int(r.inliers),
        success=bool(r.success),
        is_keyframe=bool(r.is_keyframe),
        skipped=skipped,
    ).model_dump_json()


class _Session:
    """One session's state, from ``start`` to ``finished``."""

    def __init__(self, ws: WebSocket, principal: Principal, manager: SessionManager) -> None:
        self.ws, self.principal, self.manager = ws, principal, manager
        self.settings = manager.settings
        self.device = manager.services.device
        self.id = str(uuid.uuid4())
        self.frames_received = 0
        self.outbox: asyncio.Queue = asyncio.Queue()
        self.loop = asyncio.get_running_loop()
        self.live: LiveSlam | None = None

    def _slam(self) -> LiveSlam:
        assert self.live is not None, "used before the session started"
        return self.live

    async def _receive(self) -> MutableMapping[str, Any]:
        try:
            msg = await asyncio.wait_for(self.ws.receive(), self.settings.session_idle_timeout_s)
        except TimeoutError:
            raise SessionFailure(408, "idle_timeout", f"no message for {self.settings.session_idle_timeout_s} s") from None
        if msg["type"] == "websocket.disconnect":
            raise WebSocketDisconnect(msg.get("code", 1000))
        return msg

    @staticmethod
    def _control(msg: MutableMapping[str, Any]):
        text = msg.get("text")
        if text is None:
            raise SessionFailure(400, "protocol_error", "expected a JSON control message")
        if len(text) > MAX_CONTROL_BYTES:
            raise SessionFailure(413, "payload_too_large", "control messages are at most 64 KB")
        try:
            return client_message.validate_json(text)
        except ValidationError as e:
            first = e.errors()[0] if e.errors() else {"loc": (), "msg": "invalid"}
            where = ".".join(str(x) for x in first.get("loc", ()))
            raise SessionFailure(422, "validation_error", f"{where}: {first.get('msg', '')}") from None

    async def run(self) -> None:
        start = self._control(await self._receive())
        if not isinstance(start, StartMessage):
            raise SessionFailure(400, "protocol_error", "the first message must be 'start'")
        weights_sha = _check_extractor(start)
        try:
            config = session_config(self.settings, start, self.device.type)
        except AceSlamError as e:
            raise SessionFailure(422, "bad_preset", str(e)) from None
        await anyio.to_thread.run_sync(self.manager.warm_up, config, start.descriptor_dim)
        self.live = LiveSlam(config, start.descriptor_dim, self.device, on_result=self._on_result, name=f"session-{self.id[:8]}")
        try:
            await self.ws.send_text(
                ReadyMessage(
                    session_id=self.id,
                    preset=config.preset,
                    max_fps=config.realtime_max_fps,
                    max_features=self.settings.max_features,
                    max_frame_bytes=self._max_frame_bytes,
                ).model_dump_json()
            )
            log.info("session %s started (tenant %s, preset %s)", self.id, self.principal.tenant, config.preset)
            summary = await self._stream(start)
            finished = await self._register(summary, start, weights_sha)
            await self.ws.send_text(finished.model_dump_json())
            await self.ws.close(1000)
        finally:
            self.live.cancel()

    @property
    def _max_frame_bytes(self) -> int:
        return self.settings.max_query_bytes + FRAME_HEADER_BYTES

    async def _stream(self, start: StartMessage) -> LiveSummary:
        """Frames until ``finish``; poses go out concurrently. Returns the finished run."""
        sender = asyncio.create_task(self._send_poses())
        try:
            while True:
                msg = await self._receive()
                if msg.get("bytes") is not None:
                    self._frame(msg["bytes"], start.descriptor_dim)
                elif isinstance(self._control(msg), FinishMessage):
                    break
                else:
                    raise SessionFailure(400, "protocol_error", "'start' was already sent")
            try:
                return await anyio.to_thread.run_sync(self._slam().finish)
            except AceSlamError as e:
                raise SessionFailure(422 if "no frame" in str(e) else 500, "slam_failed", str(e)) from None
        finally:
            self.outbox.put_nowait(None)  # after every pose the mapping thread emitted
            await sender

    def _frame(self, data: bytes, descriptor_dim: int) -> None:
        if len(data) > self._max_frame_bytes:
            raise SessionFailure(413, "payload_too_large", f"frame messages are at most {self._max_frame_bytes} bytes")
        try:
            frame = decode_frame(data, max_features=self.settings.max_features)
        except WireError as e:
            raise SessionFailure(WIRE_STATUS.get(e.code, 400), e.code, str(e)) from None
        if frame.descriptors_ND.shape[1] != descriptor_dim:
            raise SessionFailure(
                422,
                "descriptor_dim_mismatch",
                f"{frame.descriptors_ND.shape[1]}-d descriptors, the session is {descriptor_dim}-d",
            )
        self.frames_received += 1
        if self.frames_received > self.settings.session_max_frames:
            raise SessionFailure(422, "too_many_frames", f"a session takes at most {self.settings.session_max_frames} frames")
        feats = frame_features(frame.index, frame.timestamp, frame.descriptors_ND, frame.points_cam_N3, self.device)
        try:
            self._slam().submit(feats)
        except AceSlamError as e:
            raise SessionFailure(500, "slam_failed", str(e)) from None

    def _on_result(self, result: FrameResult) -> None:
        """Called on the mapping thread: hand the pose to the event loop."""
        try:
            self.loop.call_soon_threadsafe(self.outbox.put_nowait, result)
        except RuntimeError:  # the loop is gone: the session is over
            pass

    async def _send_poses(self) -> None:
        while (result := await self.outbox.get()) is not None:
            try:
                await self.ws.send_text(_pose_message(result, self._slam().skipped))
            except (WebSocketDisconnect, RuntimeError, OSError):
                return  # the receive side reports the disconnect

    async def _register(self, summary: LiveSummary, start: StartMessage, weights_sha: str) -> FinishedMessage:
        key = await anyio.to_thread.run_sync(self.manager.signing_key)

        def artifact_bytes() -> bytes:
            art = build_artifact(
                summary.system.head, start.extractor_id, weights_sha, start.descriptor_dim, summary.training_stats()
            )
            return serialize(art, key)

        try:
            data = await anyio.to_thread.run_sync(artifact_bytes)
            record = await self.manager.services.upload(self.principal, data)
        except AceSlamError as e:
            raise SessionFailure(500, e.code, "the map could not be built") from None
        except ProblemError as e:
            raise SessionFailure(e.status, e.code, e.detail) from None
        log.info("session %s registered map %s (%d keyframes)", self.id, record.map_id, len(summary.system.keyframes))
        poses = [
            KeyframePose(
                index=kf.features.index,
                timestamp=kf.features.timestamp,
                success=bool(r.success),
                world_from_cam=np.asarray(r.world_from_cam if r.success else kf.world_from_cam, np.float64).tolist(),
            )
            for kf, r in summary.final
        ]
        return FinishedMessage(
            map_id=record.map_id,
            size_bytes=record.size_bytes,
            frames_received=self.frames_received,
            frames_processed=len(summary.online),
            frames_skipped=summary.frames_skipped,
            keyframes=len(summary.system.keyframes),
            map_steps=summary.system.map_steps_done,
            keyframe_poses=poses,
        )


async def _fail(ws: WebSocket, status: int, code: str, detail: str) -> None:
    try:
        await ws.send_text(ErrorMessage(code=code, status=status, detail=detail).model_dump_json())
        await ws.close(CLOSE_BASE + status, reason=code[:120])
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass  # the client is already gone


def _principal(ws: WebSocket, manager: SessionManager) -> Principal:
    try:
        principal = authenticate(ws, manager.services.storage)  # reads the handshake's Authorization header
    except ProblemError as e:
        raise SessionFailure(e.status, e.code, e.detail) from None
    if "sessions" not in principal.scopes:
        raise SessionFailure(403, "forbidden", "this API key lacks the 'sessions' scope")
    return principal


router = APIRouter()


@router.websocket("/v1/sessions")
async def session_endpoint(ws: WebSocket) -> None:
    await ws.accept()
    manager: SessionManager = ws.app.state.sessions
    try:
        principal = await anyio.to_thread.run_sync(_principal, ws, manager)
        with manager.slot():
            await _Session(ws, principal, manager).run()
    except SessionFailure as e:
        log.info("session refused or failed: %s %s", e.code, e.detail)
        await _fail(ws, e.status, e.code, e.detail)
    except WebSocketDisconnect:
        log.info("session client disconnected before finish: nothing registered")
    except Exception:  # never a traceback to the client
        log.exception("session failed")
        await _fail(ws, 500, "internal_error", "the server could not complete the session")


def install(app: FastAPI) -> None:
    """Register the session endpoint and its manager on ``app`` (after ``app.state.services``)."""
    app.state.sessions = SessionManager(app.state.services, app.state.settings)
    app.include_router(router)
