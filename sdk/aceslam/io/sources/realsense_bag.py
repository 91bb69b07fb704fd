"""Intel RealSense recordings (``.bag``, ROS 1 bag as written by librealsense / the RealSense Viewer),
read with ``rosbags`` (pure Python, ``pip install aceslam[capture]``): no device or librealsense.

Topics (``S`` the sensor index, found from the topic names: usually 0 for depth, 1 for colour)::

    /device_0/sensor_S/Color_0/image/data          sensor_msgs/Image rgb8 (bgr8, rgba8, bgra8 too)
    /device_0/sensor_S/Color_0/info/camera_info    sensor_msgs/CameraInfo: K of the colour camera
    /device_0/sensor_S/Depth_0/image/data          sensor_msgs/Image mono16 / 16UC1, raw depth units
    /device_0/sensor_S/Depth_0/info/camera_info    the depth camera's K
    /device_0/sensor_S/option/Depth Units/value    std_msgs/Float32, metres per unit (default 0.001)
    /device_0/sensor_S/<Stream>_0/tf/<ref>         geometry_msgs/Transform: stream_from_reference
                                                   (librealsense's extrinsics from the reference
                                                   stream of the device to this stream)

A raw recording's depth is in the depth camera's grid: it is registered to colour with
:func:`~aceslam.io.sources.align.align_depth_to_color`, using the depth camera's intrinsics and
``color_from_depth = color_tf @ inverse(depth_tf)`` (a missing tf counts as the reference, i.e.
identity). Without the depth camera's camera_info the two cameras are assumed identical (same
intrinsics, no offset) and a warning says so. Frames come at the colour resolution with the colour
intrinsics; colour distortion coefficients, if non-zero, are ignored with a warning (RealSense
colour streams are normally distortion-free, "Inverse Brown Conrady" with zero coefficients).

Timestamps are the images' ``header.stamp`` (the device's frame timestamps, seconds); each colour
frame is paired with the depth frame nearest in time within 20 ms, unpaired ones are skipped.
"""

from __future__ import annotations

import logging
import re
import threading
from pathlib import Path
from typing import Any

import numpy as np

from aceslam.errors import InputError, SequenceError
from aceslam.geometry import invert_pose, make_pose, quat_xyzw_to_matrix
from aceslam.io.camera import Intrinsics, RGBDFrame
from aceslam.io.sequence import LoadedSequence
from aceslam.io.sources.align import align_depth_to_color
from aceslam.io.sources.files import check_index, check_max_frames
from aceslam.io.trajectory import associate
from aceslam.io.tum import MAX_RGB_DEPTH_DT_S

logger = logging.getLogger(__name__)

#: Metres per raw depth unit when the bag records no "Depth Units" option (librealsense's default).
DEFAULT_DEPTH_UNITS_M = 0.001
_STREAM_RE = re.compile(r"^/device_0/sensor_(\d+)/(Color|Depth)_0/image/data$")
_COLOR_CHANNELS = {"rgb8": (3, False), "bgr8": (3, True), "rgba8": (4, False), "bgra8": (4, True)}
_DEPTH_ENCODINGS = {"mono16", "16uc1"}


def _image_array(msg: Any, channels: int, dtype: type, what: str) -> np.ndarray:
    """A sensor_msgs/Image's pixels as ``(height, width, channels)`` of ``dtype`` (row stride honoured)."""
    item = np.dtype(dtype).itemsize
    row = msg.width * channels * item
    data = np.asarray(msg.data, dtype=np.uint8)
    if msg.step < row or data.size < msg.step * msg.height:
        raise SequenceError(f"{what}: {data.size} bytes for {msg.width}x{msg.height} {msg.encoding} (step {msg.step})")
    rows = data[: msg.step * msg.height].reshape(msg.height, msg.step)[:, :row]
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    return np.ascontiguousarray(rows).view(dt).reshape(msg.height, msg.width, channels)


def _camera_intrinsics(msg: Any, what: str) -> Intrinsics:
    K = np.asarray(msg.K, dtype=np.float64).reshape(3, 3)
    if np.any(np.asarray(msg.D, dtype=np.float64) != 0):
        logger.warning("%s: distortion %s (%s) ignored", what, list(msg.D), msg.distortion_model)
    try:
        return Intrinsics(int(msg.width), int(msg.height), K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    except InputError as e:
        raise SequenceError(f"{what}: {e}") from None


def _transform_44(msg: Any) -> np.ndarray:
    q = msg.rotation
    t = msg.translation
    return make_pose(quat_xyzw_to_matrix(np.array([q.x, q.y, q.z, q.w])), np.array([t.x, t.y, t.z]))


class RealSenseBagSequence(LoadedSequence):
    """A RealSense ``.bag`` recording, decoded lazily (the bag stays open while in use; ``close()``).

    ``frame(i)`` returns colour at the colour resolution and depth registered to it (float32 metres).
    No ground truth. ``max_frames`` keeps only the first frames.
    """

    def __init__(self, path: str | Path, max_frames: int | None = None) -> None:
        check_max_frames(max_frames)
        self.path = Path(path)
        if not self.path.is_file():
            raise SequenceError(f"RealSense bag not found: {self.path}")
        self.name = self.path.stem
        from rosbags.highlevel import AnyReader, AnyReaderError

        try:
            self._reader = AnyReader([self.path])
            self._reader.open()
        except (AnyReaderError, OSError, ValueError) as e:
            raise SequenceError(f"{self.path} is not a readable ROS bag: {e}") from None
        self._lock = threading.Lock()
        try:
            self._setup(max_frames)
        except BaseException:
            self.close()
            raise

    def _setup(self, max_frames: int | None) -> None:
        by_topic = {c.topic: c for c in self._reader.connections}
        streams = {m.group(2): (int(m.group(1)), c) for t, c in by_topic.items() if (m := _STREAM_RE.match(t))}
        for kind in ("Color", "Depth"):
            if kind not in streams:
                raise SequenceError(f"{self.path}: no {kind.lower()} stream (no /device_0/sensor_N/{kind}_0/image/data topic)")
        (color_sensor, self._color_conn), (depth_sensor, self._depth_conn) = streams["Color"], streams["Depth"]
        color_prefix, depth_prefix = f"/device_0/sensor_{color_sensor}/Color_0", f"/device_0/sensor_{depth_sensor}/Depth_0"
        color_info = self._first(by_topic.get(f"{color_prefix}/info/camera_info"))
        if color_info is None:
            raise SequenceError(f"{self.path}: no colour camera intrinsics ({color_prefix}/info/camera_info)")
        self._intrinsics = _camera_intrinsics(color_info, f"{self.path}: colour camera_info")
        depth_info = self._first(by_topic.get(f"{depth_prefix}/info/camera_info"))
        if depth_info is None:
            logger.warning("%s: no depth camera_info: depth assumed registered to colour (same intrinsics)", self.path)
            self._depth_intrinsics = self._intrinsics
        else:
            self._depth_intrinsics = _camera_intrinsics(depth_info, f"{self.path}: depth camera_info")
        self._color_from_depth = self._extrinsics(by_topic, color_prefix, depth_prefix, depth_info is not None)
        units = self._first(by_topic.get(f"/device_0/sensor_{depth_sensor}/option/Depth Units/value"))
        self.depth_units_m = float(units.data) if units is not None else DEFAULT_DEPTH_UNITS_M
        if units is None:
            logger.info("%s: no Depth Units option: %g m per unit", self.path, DEFAULT_DEPTH_UNITS_M)
        t_color, self._color_times = self._index(self._color_conn)
        t_depth, self._depth_times = self._index(self._depth_conn)
        if len(t_color) == 0 or len(t_depth) == 0:
            raise SequenceError(f"{self.path}: the {'colour' if len(t_color) == 0 else 'depth'} stream has no frames")
        pairs = associate(t_color, t_depth, MAX_RGB_DEPTH_DT_S)
        if not pairs:
            raise SequenceError(f"{self.path}: no colour frame has a depth frame within {MAX_RGB_DEPTH_DT_S * 1000:.0f} ms")
        if len(pairs) < len(t_color):
            logger.info(
                "%s: %d of %d colour frames have no depth and are skipped", self.path, len(t_color) - len(pairs), len(t_color)
            )
        pairs.sort(key=lambda p: (t_color[p[0]], p[0]))
        self._pairs = pairs[:max_frames] if max_frames is not None else pairs
        self._stamps = np.asarray([t_color[i] for i, _ in self._pairs], dtype=np.float64)
        logger.info(
            "RealSense bag %s: %d frames, %dx%d", self.name, len(self._pairs), self._intrinsics.width, self._intrinsics.height
        )

    def _first(self, conn: Any) -> Any:
        """The first message of a connection, deserialised, or None without the connection."""
        if conn is None:
            return None
        for c, _, raw in self._reader.messages(connections=[conn]):
            return self._reader.deserialize(raw, c.msgtype)
        return None

    def _extrinsics(self, by_topic: dict[str, Any], color_prefix: str, depth_prefix: str, have_depth_info: bool) -> np.ndarray:
        """``color_from_depth`` 4x4 from the streams' ``tf`` topics (stream_from_reference each)."""
        tfs = {}
        for name, prefix in (("color", color_prefix), ("depth", depth_prefix)):
            conn = next((c for t, c in sorted(by_topic.items()) if t.startswith(f"{prefix}/tf/")), None)
            msg = self._first(conn)
            tfs[name] = _transform_44(msg) if msg is not None else None
        if tfs["color"] is None and tfs["depth"] is None:
            if have_depth_info:
                logger.warning("%s: no depth/colour extrinsics (tf): the cameras are assumed co-located", self.path)
            return np.eye(4)
        color_from_ref = tfs["color"] if tfs["color"] is not None else np.eye(4)
        depth_from_ref = tfs["depth"] if tfs["depth"] is not None else np.eye(4)
        return color_from_ref @ invert_pose(depth_from_ref)

    def _index(self, conn: Any) -> tuple[np.ndarray, list[int]]:
        """Header stamps (seconds) and bag times (ns) of every image of a connection."""
        stamps, times = [], []
        for c, t_ns, raw in self._reader.messages(connections=[conn]):
            msg: Any = self._reader.deserialize(raw, c.msgtype)
            header = msg.header
            stamps.append(header.stamp.sec + header.stamp.nanosec * 1e-9)
            times.append(t_ns)
        return np.asarray(stamps, dtype=np.float64), times

    def _message(self, conn: Any, t_ns: int) -> Any:
        with self._lock:
            for c, _, raw in self._reader.messages(connections=[conn], start=t_ns, stop=t_ns + 1):
                return self._reader.deserialize(raw, c.msgtype)
        raise SequenceError(f"{self.path}: message of {conn.topic} at {t_ns} ns vanished")

    # -- RGBDSequence ---------------------------------------------------------------------------
    @property
    def color_from_depth_44(self) -> np.ndarray:
        """The depth camera's pose in the colour camera (metres), as used for registration."""
        return self._color_from_depth

    def frame(self, i: int) -> RGBDFrame:
        """Decode frame ``i``: RGB uint8 ``(H, W, 3)``, depth float32 metres ``(H, W)`` registered to it."""
        i = check_index(i, len(self))
        ci, di = self._pairs[i]
        color = self._message(self._color_conn, self._color_times[ci])
        encoding = color.encoding.lower()
        if encoding not in _COLOR_CHANNELS:
            raise SequenceError(f"{self.path}: colour encoding {color.encoding!r} not supported ({', '.join(_COLOR_CHANNELS)})")
        channels, bgr = _COLOR_CHANNELS[encoding]
        rgb = _image_array(color, channels, np.uint8, f"{self.path}: colour frame {i}")[:, :, :3]
        rgb = np.ascontiguousarray(rgb[:, :, ::-1] if bgr else rgb)
        K = self._intrinsics
        if rgb.shape[:2] != (K.height, K.width):
            raise SequenceError(
                f"{self.path}: colour frame is {rgb.shape[1]}x{rgb.shape[0]} but camera_info says {K.width}x{K.height}"
            )
        depth_msg = self._message(self._depth_conn, self._depth_times[di])
        if depth_msg.encoding.lower() not in _DEPTH_ENCODINGS:
            raise SequenceError(f"{self.path}: depth encoding {depth_msg.encoding!r} not supported (mono16, 16UC1)")
        raw = _image_array(depth_msg, 1, np.uint16, f"{self.path}: depth frame {i}")[:, :, 0]
        Kd = self._depth_intrinsics
        if raw.shape != (Kd.height, Kd.width):
            raise SequenceError(
                f"{self.path}: depth frame is {raw.shape[1]}x{raw.shape[0]} but its camera is {Kd.width}x{Kd.height}"
            )
        depth_m = raw.astype(np.float64) * self.depth_units_m
        if Kd == K and np.array_equal(self._color_from_depth, np.eye(4)):
            depth = depth_m.astype(np.float32)  # already in the colour grid
        else:
            depth = align_depth_to_color(depth_m, Kd, K, self._color_from_depth)
        return RGBDFrame(index=i, timestamp=float(self._stamps[i]), rgb_HW3=rgb, depth_HW=depth)

    def close(self) -> None:
        """Close the bag file (frames cannot be decoded afterwards)."""
        self._reader.close()
