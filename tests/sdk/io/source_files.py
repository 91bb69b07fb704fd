"""Writers of tiny recordings in the real on-disk formats of the sources (7-Scenes, ScanNet,
Replica, Record3D ``.r3d``, RealSense ``.bag``), for the reader tests. Each returns what it wrote
(frames, depth in metres, poses) so the tests compare the readers' output with it."""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from aceslam.geometry import make_pose, matrix_to_quat_xyzw, rotation_exp


@dataclass
class Written:
    """What a writer put on disk: colour ``(N, H, W, 3)`` uint8 RGB, raw depth, world_from_cam poses."""

    rgb_NHW3: np.ndarray
    depth_raw: np.ndarray
    world_from_cam_N44: np.ndarray


def smooth_rgb(n: int, h: int, w: int, seed: int = 0) -> np.ndarray:
    """Smooth colour images (JPEG-friendly gradients plus a per-frame offset)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    out = np.empty((n, h, w, 3), dtype=np.uint8)
    for i in range(n):
        base = rng.integers(0, 100, 3)
        out[i, ..., 0] = (base[0] + 150 * xx / w) % 256
        out[i, ..., 1] = (base[1] + 150 * yy / h) % 256
        out[i, ..., 2] = base[2] + 20 * i
    return out


def poses(n: int, seed: int = 1) -> np.ndarray:
    """``(n, 4, 4)`` world_from_cam: rotations of up to ~0.3 rad, metres-scale translations."""
    rng = np.random.default_rng(seed)
    return np.stack([make_pose(rotation_exp(rng.normal(0, 0.2, 3)), rng.normal(0, 1, 3)) for _ in range(n)])


def _write(path: Path, image: np.ndarray) -> None:
    assert cv2.imwrite(str(path), image), path


def _bgr(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)


def _matrix_text(T: np.ndarray) -> str:
    return "\n".join(" ".join(f"{v:.17g}" for v in row) for row in T) + "\n"


def write_seven_scenes(folder: Path, n: int = 3) -> Written:
    """``seq-01``-style folder: 640x480 colour PNG, uint16 mm depth with 65535 holes, pose text."""
    folder.mkdir(parents=True, exist_ok=True)
    rgb = smooth_rgb(n, 480, 640)
    rng = np.random.default_rng(2)
    depth = rng.integers(300, 5000, (n, 480, 640)).astype(np.uint16)
    depth[:, :10, :10] = 65535
    depth[:, 20, :] = 0
    T = poses(n)
    for i in range(n):
        stem = folder / f"frame-{i:06d}"
        _write(stem.with_name(stem.name + ".color.png"), _bgr(rgb[i]))
        _write(stem.with_name(stem.name + ".depth.png"), depth[i])
        stem.with_name(stem.name + ".pose.txt").write_text(_matrix_text(T[i]))
    return Written(rgb, depth, T)


SCANNET_K_DEPTH = np.array([[57.7, 0, 31.9, 0], [0, 57.8, 23.6, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def write_scannet(folder: Path, n: int = 4, color_hw: tuple[int, int] = (97, 130), lost: int | None = 2) -> Written:
    """SensReader export: larger colour JPEGs, 64x48 mm depth, poses (frame ``lost`` all -inf)."""
    for sub in ("color", "depth", "pose", "intrinsic"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    rgb = smooth_rgb(n, *color_hw)
    depth = np.random.default_rng(3).integers(0, 6000, (n, 48, 64)).astype(np.uint16)
    T = poses(n)
    for i in range(n):
        _write(folder / "color" / f"{i}.jpg", _bgr(rgb[i]))
        _write(folder / "depth" / f"{i}.png", depth[i])
        pose = np.full((4, 4), -np.inf) if i == lost else T[i]
        (folder / "pose" / f"{i}.txt").write_text(_matrix_text(pose))
    (folder / "intrinsic" / "intrinsic_depth.txt").write_text(_matrix_text(SCANNET_K_DEPTH))
    (folder / "intrinsic" / "intrinsic_color.txt").write_text(_matrix_text(np.diag([117.0, 117.0, 1.0, 1.0])))
    return Written(rgb, depth, T)


def write_replica(folder: Path, n: int = 3, cam: dict | None = None, hw: tuple[int, int] = (34, 60)) -> Written:
    """NICE-SLAM Replica folder: ``results/frameXXXXXX.jpg``, ``depthXXXXXX.png`` (6553.5/m), ``traj.txt``."""
    (folder / "results").mkdir(parents=True, exist_ok=True)
    rgb = smooth_rgb(n, *hw)
    depth = np.random.default_rng(4).integers(0, 65535, (n, *hw)).astype(np.uint16)
    T = poses(n)
    for i in range(n):
        _write(folder / "results" / f"frame{i:06d}.jpg", _bgr(rgb[i]))
        _write(folder / "results" / f"depth{i:06d}.png", depth[i])
    (folder / "traj.txt").write_text("".join(" ".join(f"{v:.17g}" for v in t.ravel()) + "\n" for t in T))
    if cam is not None:
        (folder.parent / "cam_params.json").write_text(json.dumps({"camera": cam}))
    return Written(rgb, depth, T)


R3D_K = np.array([[50.0, 0, 31.5], [0, 51.0, 23.5], [0, 0, 1]])


def write_r3d(path: Path, n: int = 3, compress: bool = True, timestamps: list[float] | None = None) -> Written:
    """Record3D export: 64x48 colour JPEGs, 16x12 float32 depth (LZFSE), confidence, ARKit poses.

    The returned poses are the ARKit ones (y up, z backwards); depth_raw is float32 metres with
    low-confidence pixels marked by NaN in the returned array."""
    import lzfse

    rgb = smooth_rgb(n, 48, 64)
    rng = np.random.default_rng(5)
    depth = rng.uniform(0.2, 4.0, (n, 12, 16)).astype(np.float32)
    conf = np.full((n, 12, 16), 2, dtype=np.uint8)
    conf[:, 0, :4] = 0
    T = poses(n)
    pose_rows = [[*matrix_to_quat_xyzw(t[:3, :3]), *t[:3, 3]] for t in T]
    meta: dict = {"w": 64, "h": 48, "dw": 16, "dh": 12, "fps": 60, "K": R3D_K.T.ravel().tolist(), "poses": pose_rows}
    if timestamps is not None:
        meta["frameTimestamps"] = timestamps
    pack = lzfse.compress if compress else bytes
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("metadata", json.dumps(meta))
        for i in range(n):
            ok, jpg = cv2.imencode(".jpg", _bgr(rgb[i]), [cv2.IMWRITE_JPEG_QUALITY, 100])
            z.writestr(f"rgbd/{i}.jpg", jpg.tobytes())
            z.writestr(f"rgbd/{i}.depth", pack(depth[i].tobytes()))
            z.writestr(f"rgbd/{i}.conf", pack(conf[i].tobytes()))
    marked = depth.copy()
    marked[conf == 0] = np.nan
    return Written(rgb, marked, T)


@dataclass
class BagSpec:
    """What goes into a RealSense-layout bag."""

    n: int = 3
    color_hw: tuple[int, int] = (24, 32)
    depth_hw: tuple[int, int] = (24, 32)
    K_color: tuple[float, float, float, float] = (30.0, 30.0, 15.5, 11.5)
    K_depth: tuple[float, float, float, float] | None = (30.0, 30.0, 15.5, 11.5)
    color_from_depth: np.ndarray | None = None  # written as Color_0/tf/0, Depth_0/tf/0 identity
    depth_units: float | None = 0.0001
    with_depth: bool = True
    encoding: str = "rgb8"


def write_realsense_bag(path: Path, spec: BagSpec, depth_raw: np.ndarray | None = None) -> Written:
    """A ROS 1 bag with librealsense's topic layout, written with rosbags' own writer."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    rgb = smooth_rgb(spec.n, *spec.color_hw)
    if depth_raw is None:
        depth_raw = np.random.default_rng(6).integers(0, 40000, (spec.n, *spec.depth_hw)).astype(np.uint16)

    def header(i: int, offset_s: float = 0.0):
        t = 1700000000.0 + i / 30.0 + offset_s
        return T["std_msgs/msg/Header"](
            seq=i, stamp=T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int(round((t % 1) * 1e9))), frame_id="0"
        )

    def camera_info(hw, K):
        fx, fy, cx, cy = K
        return T["sensor_msgs/msg/CameraInfo"](
            header=header(0),
            height=hw[0],
            width=hw[1],
            distortion_model="Brown Conrady",
            D=np.zeros(5),
            K=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1.0]),
            R=np.eye(3).ravel(),
            P=np.zeros(12),
            binning_x=0,
            binning_y=0,
            roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )

    def transform(M):
        q = matrix_to_quat_xyzw(M[:3, :3])
        return T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=M[0, 3], y=M[1, 3], z=M[2, 3]),
            rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )

    def image(hw, encoding, data: np.ndarray, i: int, offset_s: float = 0.0):
        step = data.shape[1] * (data.shape[2] if data.ndim == 3 else 1) * data.itemsize
        return T["sensor_msgs/msg/Image"](
            header=header(i, offset_s),
            height=hw[0],
            width=hw[1],
            encoding=encoding,
            is_bigendian=0,
            step=step,
            data=np.frombuffer(data.astype(data.dtype.newbyteorder("<")).tobytes(), dtype=np.uint8),
        )

    color_img = rgb if spec.encoding == "rgb8" else rgb[..., ::-1]
    with Writer(path) as w:

        def conn(topic, msgtype):
            return w.add_connection(topic, msgtype, typestore=ts)

        def put(c, t_ns, msg):
            w.write(c, t_ns, ts.serialize_ros1(msg, c.msgtype))

        put(
            conn("/device_0/sensor_1/Color_0/info/camera_info", "sensor_msgs/msg/CameraInfo"),
            1,
            camera_info(spec.color_hw, spec.K_color),
        )
        if spec.with_depth and spec.K_depth is not None:
            put(
                conn("/device_0/sensor_0/Depth_0/info/camera_info", "sensor_msgs/msg/CameraInfo"),
                1,
                camera_info(spec.depth_hw, spec.K_depth),
            )
        if spec.depth_units is not None:
            put(
                conn("/device_0/sensor_0/option/Depth Units/value", "std_msgs/msg/Float32"),
                1,
                T["std_msgs/msg/Float32"](data=spec.depth_units),
            )
        if spec.color_from_depth is not None:
            put(conn("/device_0/sensor_0/Depth_0/tf/0", "geometry_msgs/msg/Transform"), 1, transform(np.eye(4)))
            put(conn("/device_0/sensor_1/Color_0/tf/0", "geometry_msgs/msg/Transform"), 1, transform(spec.color_from_depth))
        c_color = conn("/device_0/sensor_1/Color_0/image/data", "sensor_msgs/msg/Image")
        c_depth = conn("/device_0/sensor_0/Depth_0/image/data", "sensor_msgs/msg/Image") if spec.with_depth else None
        for i in range(spec.n):
            t_ns = 10_000_000 + i * 33_333_333
            put(c_color, t_ns, image(spec.color_hw, spec.encoding, color_img[i], i))
            if c_depth is not None:
                put(c_depth, t_ns + 1000, image(spec.depth_hw, "mono16", depth_raw[i], i, offset_s=0.004))
    return Written(rgb, depth_raw, np.zeros((0, 4, 4)))
