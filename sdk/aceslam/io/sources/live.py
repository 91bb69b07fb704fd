"""Live RGB-D devices (``aceslam run --input realsense`` / ``--input record3d``): captured, then processed.

:class:`~aceslam.io.sequence.RGBDSequence` is finite and random access, a camera is neither. So a
live source is **captured first, then processed**: :class:`CapturedSequence` records the first
``max_frames`` frames (default :data:`DEFAULT_LIVE_FRAMES`, 10 s at 30 fps) from a device into
memory, closes the device, and serves the frames as an ordinary sequence (no ground truth).
Memory: about 7 bytes a pixel, ~650 MB for 300 frames at 640×480. True streaming (SLAM while the
camera runs) belongs to the real-time work of issue 20.

A device is anything behind the small :class:`DeviceFrames` protocol: ``intrinsics()`` of the
colour image, ``frames()`` yielding ``(t_s, rgb_HW3 uint8 RGB, depth_HW float32 metres)`` with depth
in the colour image's grid (0 = invalid), and ``close()``. Two adapters, each importing its device
package only when opened (a missing package is an InputError naming its ``pip install``):

* :class:`RealSenseDevice` (``pyrealsense2``): colour rgb8 + depth z16 at 640×480 @ 30 fps,
  depth aligned to colour with ``rs.align(rs.stream.color)``, metres from the depth sensor's
  depth scale, intrinsics from the colour stream profile, timestamps from the device (ms → s).
  Colour distortion coefficients are ignored (RealSense colour streams are normally distortion-free).
* :class:`Record3dDevice` (``record3d``, an iPhone/iPad running Record3D in USB streaming mode):
  ``Record3DStream`` connected to device 0, one frame per ``on_new_frame`` callback, intrinsics from
  ``get_intrinsic_mat`` (of the RGB frame), depth (metres, LiDAR/TrueDepth resolution) resized to
  the colour image (nearest), low-confidence depth dropped as in the ``.r3d`` reader. The stream
  carries no frame timestamps, so frames are stamped with the host's monotonic clock on arrival.
"""

from __future__ import annotations

import importlib
import logging
import threading
import time
from collections.abc import Callable, Iterator
from types import ModuleType
from typing import Any, Protocol

import cv2
import numpy as np

from aceslam.errors import InputError
from aceslam.io.camera import Intrinsics, RGBDFrame
from aceslam.io.sequence import LoadedSequence
from aceslam.io.sources.files import check_index

logger = logging.getLogger(__name__)

#: Frames captured from a live device when no ``max_frames`` is given (10 s at 30 fps).
DEFAULT_LIVE_FRAMES = 300
#: Seconds to wait for a device's next frame before giving up.
FRAME_TIMEOUT_S = 5.0
#: Record3D depth pixels whose ARKit confidence is below this (0 low, 1 medium, 2 high) are invalid.
MIN_CONFIDENCE = 1

LiveFrame = tuple[float, np.ndarray, np.ndarray]


class DeviceFrames(Protocol):
    """A live RGB-D device: colour intrinsics, an endless stream of frames, and ``close``."""

    name: str

    def intrinsics(self) -> Intrinsics: ...

    def frames(self) -> Iterator[LiveFrame]: ...

    def close(self) -> None: ...


def import_device_package(module: str, what: str) -> ModuleType:
    """Import ``module`` (a device SDK) or raise an InputError that names its ``pip install``."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise InputError(f"live {what} capture needs the {module} package: pip install {module} ({e})") from None


class CapturedSequence(LoadedSequence):
    """The first ``max_frames`` frames of a live device, captured into memory, as an RGBDSequence.

    Capture happens in the constructor; the device is closed afterwards (also on error). Frames
    whose timestamp does not increase are dropped (a device repeating a frame). ``progress(n)`` is
    called after each captured frame.
    """

    def __init__(
        self,
        device: DeviceFrames,
        max_frames: int | None = DEFAULT_LIVE_FRAMES,
        progress: Callable[[int], None] | None = None,
    ) -> None:
        n = DEFAULT_LIVE_FRAMES if max_frames is None else max_frames
        if n <= 0:
            raise InputError(f"max_frames must be positive, got {max_frames}")
        self.name = f"live-{device.name}"
        self._rgb: list[np.ndarray] = []
        self._depth: list[np.ndarray] = []
        stamps: list[float] = []
        try:
            K = device.intrinsics()
            for t, rgb, depth in device.frames():
                if rgb.shape[:2] != (K.height, K.width):
                    raise InputError(
                        f"{device.name}: frame is {rgb.shape[1]}x{rgb.shape[0]}, intrinsics say {K.width}x{K.height}"
                    )
                if stamps and not t > stamps[-1]:
                    continue
                frame = RGBDFrame(len(stamps), float(t), np.ascontiguousarray(rgb, np.uint8), np.asarray(depth, np.float32))
                self._rgb.append(frame.rgb_HW3)
                self._depth.append(frame.depth_HW)
                stamps.append(float(t))
                if progress is not None:
                    progress(len(stamps))
                if len(stamps) >= n:
                    break
        finally:
            device.close()
        if not stamps:
            raise InputError(f"{device.name}: no frames captured")
        self._intrinsics = K
        self._stamps = np.asarray(stamps, dtype=np.float64)

    def frame(self, i: int) -> RGBDFrame:
        i = check_index(i, len(self))
        return RGBDFrame(i, float(self._stamps[i]), self._rgb[i], self._depth[i])


class RealSenseDevice:
    """An Intel RealSense camera through ``pyrealsense2`` (colour + aligned depth)."""

    name = "realsense"

    def __init__(self, width: int = 640, height: int = 480, fps: int = 30) -> None:
        self._rs = rs = import_device_package("pyrealsense2", "RealSense")
        if len(rs.context().query_devices()) == 0:
            raise InputError("no RealSense device found (is the camera plugged in, on USB 3?)")
        self._pipe = rs.pipeline()
        config = rs.config()
        config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        try:
            profile = self._pipe.start(config)
        except RuntimeError as e:
            raise InputError(f"RealSense: cannot start colour + depth at {width}x{height} @ {fps} fps: {e}") from None
        self._started = True
        try:
            self._depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
            vi = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
            if any(abs(c) > 0.0 for c in vi.coeffs):
                logger.warning("RealSense colour distortion %s (%s) ignored", list(vi.coeffs), vi.model)
            self._K = Intrinsics(int(vi.width), int(vi.height), float(vi.fx), float(vi.fy), float(vi.ppx), float(vi.ppy))
        except BaseException:
            self.close()
            raise

    def intrinsics(self) -> Intrinsics:
        return self._K

    def frames(self) -> Iterator[LiveFrame]:
        align = self._rs.align(self._rs.stream.color)
        while True:
            try:
                frameset = self._pipe.wait_for_frames(int(FRAME_TIMEOUT_S * 1000))
            except RuntimeError as e:
                raise InputError(f"RealSense: no frames within {FRAME_TIMEOUT_S:g} s: {e}") from None
            aligned = align.process(frameset)
            color, depth = aligned.get_color_frame(), aligned.get_depth_frame()
            if not color or not depth:
                continue
            rgb = np.array(np.asanyarray(color.get_data()), dtype=np.uint8)  # a copy: the frame is recycled
            depth_m = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(self._depth_scale)
            yield float(color.get_timestamp()) / 1000.0, rgb, depth_m

    def close(self) -> None:
        if self._started:
            self._started = False
            self._pipe.stop()


class Record3dDevice:
    """An iPhone/iPad streaming over USB from the Record3D app, through the ``record3d`` package."""

    name = "record3d"

    def __init__(self, device_index: int = 0) -> None:
        r3d = import_device_package("record3d", "Record3D")
        devices = r3d.Record3DStream.get_connected_devices()
        if len(devices) <= device_index:
            raise InputError("no Record3D device found (connect an iPhone/iPad by USB, Record3D in USB streaming mode)")
        self._event = threading.Event()
        self._stopped = False
        self._session: Any = r3d.Record3DStream()
        self._session.on_new_frame = self._event.set
        self._session.on_stream_stopped = self._on_stream_stopped
        if not self._session.connect(devices[device_index]):
            raise InputError(f"Record3D: cannot connect to device {device_index} ({devices[device_index].udid})")
        self._connected = True
        self._first: LiveFrame | None = None

    def _on_stream_stopped(self) -> None:
        self._stopped = True
        self._event.set()

    def _next(self) -> LiveFrame | None:
        if not self._event.wait(FRAME_TIMEOUT_S):
            raise InputError(f"Record3D: no frames within {FRAME_TIMEOUT_S:g} s")
        self._event.clear()
        if self._stopped:
            return None
        t = time.monotonic()
        rgb = np.array(self._session.get_rgb_frame(), dtype=np.uint8)
        depth = np.array(self._session.get_depth_frame(), dtype=np.float32)
        depth[~np.isfinite(depth) | (depth < 0)] = 0.0
        conf = np.asarray(self._session.get_confidence_frame())
        if conf.shape == depth.shape:
            depth[conf < MIN_CONFIDENCE] = 0.0
        h, w = rgb.shape[:2]
        if depth.shape != (h, w):
            depth = np.asarray(cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST), dtype=np.float32)
        return t, rgb, depth

    def intrinsics(self) -> Intrinsics:
        """Intrinsics of the colour image (the first frame is awaited for its size)."""
        if self._first is None:
            self._first = self._next()
            if self._first is None:
                raise InputError("Record3D: the stream stopped before the first frame")
        c = self._session.get_intrinsic_mat()
        h, w = self._first[1].shape[:2]
        return Intrinsics(w, h, float(c.fx), float(c.fy), float(c.tx), float(c.ty))

    def frames(self) -> Iterator[LiveFrame]:
        if self._first is not None:
            first, self._first = self._first, None
            yield first
        while (frame := self._next()) is not None:
            yield frame

    def close(self) -> None:
        if self._connected:
            self._connected = False
            self._session.disconnect()


#: Live source name → device adapter.
LIVE_DEVICES: dict[str, Callable[[], DeviceFrames]] = {"realsense": RealSenseDevice, "record3d": Record3dDevice}


def open_live(name: str, max_frames: int | None = None) -> CapturedSequence:
    """Open the live device ``name`` (``realsense`` / ``record3d``) and capture ``max_frames`` frames."""
    try:
        make = LIVE_DEVICES[name.lower()]
    except KeyError:
        raise InputError(f"unknown live source {name!r}; known: {', '.join(LIVE_DEVICES)}") from None
    if max_frames is not None and max_frames <= 0:
        raise InputError(f"max_frames must be positive, got {max_frames}")
    n = DEFAULT_LIVE_FRAMES if max_frames is None else max_frames
    logger.info("capturing %d frames from %s, then processing them", n, name)
    return CapturedSequence(make(), n)
