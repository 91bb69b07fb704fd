"""Logging a SLAM run to a Rerun recording: poses as they come, keyframes, the map, time series.

Entity paths (world = the camera of the run's first frame, OpenCV axes: ``ViewCoordinates.RDF``,
metres):

| path | what | when |
|---|---|---|
| ``world`` | ``ViewCoordinates.RDF`` | static |
| ``world/ground_truth`` | ``LineStrips3D``: the ground truth, anchored at the first frame | static |
| ``world/online/camera`` | ``Transform3D``: the pose emitted for each frame (``world_from_cam``) | per frame |
| ``world/online/camera/image`` | ``Pinhole`` of the input camera | static |
| ``world/online/trajectory`` | ``LineStrips3D``: every pose emitted so far | per frame |
| ``world/keyframes/kf_NNNNNN`` | ``Transform3D`` of keyframe ``NNNNNN`` (frame index): at insertion, then its final pose | per keyframe, end |
| ``world/keyframes/kf_NNNNNN/image`` | ``Pinhole`` (intrinsics of the downscaled image) and ``EncodedImage`` (JPEG) | static, end |
| ``world/keyframes/trajectory`` | ``LineStrips3D``: keyframes relocalized against the final map | end |
| ``world/map/points`` | ``Points3D``: the map's inlier points, coloured | end |
| ``metrics/inlier_ratio`` | ``Scalars``: λ, the share of RANSAC inliers | per frame |
| ``metrics/inliers`` | ``Scalars``: RANSAC inlier count | per frame |
| ``metrics/static_share`` | ``Scalars``: share of features not on moving content | per frame |
| ``metrics/pose_latency_ms`` | ``Scalars``: camera frame arrival → its pose (real time only) | per camera frame |
| ``moving_mask`` | ``SegmentationImage`` on the feature grid: 1 static, 2 moving, 0 no feature | per frame the mask ran |
| ``summary`` | ``TextDocument`` (markdown): the run's headline numbers | end |

Timelines: ``frame`` (the frame's index in the input) and ``time`` (seconds since the first frame);
the camera thread's latency series is on ``time`` only (it runs ahead of the SLAM frames).
What is logged "at the end" is logged at the last frame's time.

:meth:`RerunLogger.on_result` is meant as ``run_slam``'s ``on_result`` callback: it runs on the
tracking/mapping thread, so it only logs poses and numbers (a few small messages; Rerun encodes
and writes on its own threads). Keyframe images are decoded after the run
(:meth:`RerunLogger.log_keyframe_images`), never in the callback.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping
from typing import Any

import cv2
import numpy as np

from aceslam.geometry import invert_pose
from aceslam.io.camera import Intrinsics
from aceslam.io.trajectory import Trajectory
from aceslam.slam.frames import FrameResult
from aceslam.slam.realtime import CameraPose
from aceslam.viz.recording import import_rerun

log = logging.getLogger(__name__)

WORLD = "world"
GROUND_TRUTH = "world/ground_truth"
CAMERA = "world/online/camera"
ONLINE_TRAJECTORY = "world/online/trajectory"
KEYFRAMES = "world/keyframes"
KEYFRAME_TRAJECTORY = "world/keyframes/trajectory"
MAP_POINTS = "world/map/points"
METRICS = "metrics"
MOVING_MASK = "moving_mask"
SUMMARY = "summary"

#: keyframe images are downscaled to this width (pixels) before JPEG encoding
KEYFRAME_IMAGE_WIDTH_PX = 320
JPEG_QUALITY = 85
#: how far the frusta's image planes are drawn from the camera centre (metres)
FRUSTUM_DEPTH_M = 0.1
#: largest ground-truth to first-frame timestamp difference for anchoring (seconds)
GT_ANCHOR_MAX_DT_S = 0.02
POINT_RADIUS_M = 0.004
#: mask cell (input pixels) when the feature grid cannot be read off the pixels (no two neighbours)
MASK_CELL_PX = 16
LINE_RADIUS_M = 0.003
# RGB
_ONLINE_RGB = (40, 110, 230)
_KEYFRAME_RGB = (230, 120, 30)
_GROUND_TRUTH_RGB = (140, 140, 140)


def keyframe_path(frame_index: int) -> str:
    return f"{KEYFRAMES}/kf_{frame_index:06d}"


class RerunLogger:
    """Logs one run to a ``rerun.RecordingStream`` (see the module docstring for what goes where).

    ``intrinsics``: the input camera (None: frusta without a pinhole, e.g. ``aceslam view`` of a
    run whose frames are gone). ``t0``: the timestamp of the first frame, seconds (the origin of
    the ``time`` timeline; default: the first timestamp logged).
    """

    def __init__(self, recording: Any, intrinsics: Intrinsics | None = None, t0: float | None = None) -> None:
        self.rr = import_rerun()
        self.rec = recording
        self.intrinsics = intrinsics
        self.t0 = t0
        self._last: tuple[int, float] | None = None  # (frame index, timestamp) of the newest pose
        self._positions: list[np.ndarray] = []
        self._pinholes: set[int] = set()  # keyframes whose (static) pinhole is logged
        rr = self.rr
        self.rec.log(WORLD, rr.ViewCoordinates.RDF, static=True)
        if intrinsics is not None:
            self.rec.log(f"{CAMERA}/image", self._pinhole(intrinsics), static=True)
        for name in ("inlier_ratio", "inliers", "static_share", "pose_latency_ms"):
            self.rec.log(f"{METRICS}/{name}", rr.SeriesLines(names=name), static=True)
        self.rec.log(
            MOVING_MASK,
            rr.AnnotationContext([(0, "no feature", (0, 0, 0)), (1, "static", (90, 90, 90)), (2, "moving", (230, 40, 40))]),
            static=True,
        )

    # -- time ---------------------------------------------------------------------------------
    def _set_time(self, frame_index: int, timestamp: float) -> None:
        if self.t0 is None:
            self.t0 = timestamp
        self.rec.set_time("frame", sequence=int(frame_index))
        self.rec.set_time("time", duration=float(timestamp - self.t0))

    def _at_end(self) -> None:
        """Log what follows at the newest frame's time (the end of the run)."""
        if self._last is not None:
            self._set_time(*self._last)

    # -- pieces -------------------------------------------------------------------------------
    def _pinhole(self, K: Intrinsics) -> Any:
        """Rerun's pixel convention puts pixel corners on integers (the image centre is resolution / 2):
        OpenCV's ``cx, cy`` (pixel centres on integers) + 0.5."""
        return self.rr.Pinhole(
            focal_length=[K.fx, K.fy],
            principal_point=[K.cx + 0.5, K.cy + 0.5],
            width=K.width,
            height=K.height,
            camera_xyz=self.rr.ViewCoordinates.RDF,
            image_plane_distance=FRUSTUM_DEPTH_M,
        )

    def _transform(self, world_from_cam_44: np.ndarray) -> Any:
        T = np.asarray(world_from_cam_44, dtype=np.float64)
        return self.rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3])

    def _strip(self, positions_N3: np.ndarray, rgb: tuple[int, int, int]) -> Any:
        return self.rr.LineStrips3D([np.asarray(positions_N3, dtype=np.float32)], colors=[rgb], radii=[LINE_RADIUS_M])

    # -- per frame ----------------------------------------------------------------------------
    def log_pose(self, frame_index: int, timestamp: float, world_from_cam_44: np.ndarray) -> None:
        """The online pose of one frame: the camera transform and the trajectory so far."""
        self._set_time(frame_index, timestamp)
        self._last = (int(frame_index), float(timestamp))
        self.rec.log(CAMERA, self._transform(world_from_cam_44))
        self._positions.append(np.asarray(world_from_cam_44, dtype=np.float64)[:3, 3])
        self.rec.log(ONLINE_TRAJECTORY, self._strip(np.stack(self._positions), _ONLINE_RGB))

    def on_result(self, result: FrameResult) -> None:
        """``run_slam``'s callback: the pose, λ / inliers / static share, and a frustum for a keyframe."""
        self.log_pose(result.index, result.timestamp, result.world_from_cam)
        rr = self.rr
        self.rec.log(f"{METRICS}/inlier_ratio", rr.Scalars(float(result.inlier_ratio)))
        self.rec.log(f"{METRICS}/inliers", rr.Scalars(float(result.inliers)))
        self.rec.log(f"{METRICS}/static_share", rr.Scalars(float(result.static_share)))
        if result.is_keyframe:
            self.rec.log(keyframe_path(result.index), self._transform(result.world_from_cam))
            self._keyframe_pinhole(result.index)
        if result.feature_pixels_N2 is not None and result.static_N is not None:
            self.rec.log(MOVING_MASK, rr.SegmentationImage(self._mask(result.feature_pixels_N2, result.static_N)))

    def on_camera_pose(self, pose: CameraPose) -> None:
        """``run_slam``'s real-time ``on_camera_pose``, on the camera thread: the pose latency of
        each posed frame (Rerun's time is per thread, so this does not disturb ``on_result``)."""
        if pose.world_from_cam is None:
            return
        if self.t0 is None:
            self.t0 = pose.timestamp
        self.rec.set_time("time", duration=float(pose.timestamp - self.t0))
        self.rec.log(f"{METRICS}/pose_latency_ms", self.rr.Scalars(float(pose.latency_ms)))

    def _mask(self, pixels_N2: np.ndarray, static_N: np.ndarray) -> np.ndarray:
        """(rows, cols) uint8 class ids on the dense feature grid (its cell read off the pixels)."""
        # the grid's cell: the smallest step between feature columns or rows (two neighbours suffice)
        steps = np.concatenate([np.diff(np.unique(np.round(pixels_N2[:, k], 1))) for k in (0, 1)])
        cell = float(steps[steps > 0.5].min()) if (steps > 0.5).any() else float(MASK_CELL_PX)
        if self.intrinsics is not None:
            width, height = self.intrinsics.width, self.intrinsics.height
        else:
            width, height = (int(pixels_N2[:, k].max()) + 1 if len(pixels_N2) else 1 for k in (0, 1))
        mask = np.zeros((int(np.ceil(height / cell)), int(np.ceil(width / cell))), np.uint8)
        rows = np.clip((pixels_N2[:, 1] / cell).astype(int), 0, mask.shape[0] - 1)
        cols = np.clip((pixels_N2[:, 0] / cell).astype(int), 0, mask.shape[1] - 1)
        mask[rows, cols] = np.where(static_N, 1, 2)
        return mask

    def _keyframe_pinhole(self, frame_index: int) -> None:
        if self.intrinsics is not None and frame_index not in self._pinholes:
            self._pinholes.add(frame_index)
            K = self.intrinsics.scaled(min(1.0, KEYFRAME_IMAGE_WIDTH_PX / self.intrinsics.width))
            self.rec.log(f"{keyframe_path(frame_index)}/image", self._pinhole(K), static=True)

    # -- once ---------------------------------------------------------------------------------
    def log_ground_truth(self, ground_truth: Trajectory, t_first: float) -> bool:
        """The ground truth in the run's world frame: anchored at its pose at the first frame's
        timestamp ``t_first`` (``world = cam_first``; no fitting). False when it has no pose there."""
        gt_world_from_first = ground_truth.pose_near(t_first, GT_ANCHOR_MAX_DT_S)
        if gt_world_from_first is None:
            log.warning("ground truth has no pose within %g s of the first frame: not shown", GT_ANCHOR_MAX_DT_S)
            return False
        first_from_cam_F44 = invert_pose(gt_world_from_first)[None] @ ground_truth.world_from_cam_F44
        self.rec.log(GROUND_TRUTH, self._strip(first_from_cam_F44[:, :3, 3], _GROUND_TRUTH_RGB), static=True)
        return True

    def log_keyframes(self, frame_indices_K: np.ndarray, world_from_cam_K44: np.ndarray) -> None:
        """The final keyframe poses (each frustum moved there) and their trajectory, at the end."""
        self._at_end()
        for i, T in zip(frame_indices_K, world_from_cam_K44):
            self.rec.log(keyframe_path(int(i)), self._transform(T))
            self._keyframe_pinhole(int(i))
        if len(world_from_cam_K44):
            self.rec.log(KEYFRAME_TRAJECTORY, self._strip(np.asarray(world_from_cam_K44)[:, :3, 3], _KEYFRAME_RGB))

    def log_keyframe_images(self, images: Iterable[tuple[int, np.ndarray]]) -> int:
        """``(frame index, RGB (H, W, 3) uint8)`` pairs: downscaled to the keyframe width, JPEG, in each
        keyframe's frustum (static: an image does not change). Returns how many were logged."""
        n = 0
        for i, rgb_HW3 in images:
            h, w = rgb_HW3.shape[:2]
            scale = min(1.0, KEYFRAME_IMAGE_WIDTH_PX / w)
            small = cv2.resize(rgb_HW3, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)
            ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(small, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            if not ok:
                log.warning("keyframe %d: JPEG encoding failed, image not shown", i)
                continue
            self.rec.log(
                f"{keyframe_path(int(i))}/image",
                self.rr.EncodedImage(contents=jpg.tobytes(), media_type="image/jpeg"),
                static=True,
            )
            n += 1
        return n

    def log_map_points(self, points_N3: np.ndarray, colors_N3: np.ndarray) -> None:
        """The map's inlier points (world, metres) with their uint8 RGB colours, at the end."""
        self._at_end()
        self.rec.log(MAP_POINTS, self.rr.Points3D(points_N3, colors=colors_N3, radii=POINT_RADIUS_M))

    def log_summary(self, summary: Mapping[str, Any]) -> None:
        """The headline numbers of ``summary.json`` as a markdown table, at the end."""
        rows = [(k, summary.get(k)) for k in SUMMARY_KEYS if k in summary]
        text = "| | |\n|---|---|\n" + "\n".join(f"| {k} | {_fmt(v)} |" for k, v in rows)
        self._at_end()
        self.rec.log(SUMMARY, self.rr.TextDocument(text, media_type=self.rr.MediaType.MARKDOWN))

    def close(self) -> None:
        """Flush everything to the sinks (the ``.rrd`` is complete after this)."""
        self.rec.flush()
        self.rec.disconnect()


SUMMARY_KEYS = (
    "sequence",
    "ate_rmse_m",
    "online_ate_rmse_m",
    "frames_processed",
    "frames_total",
    "keyframes",
    "rt_factor",
    "map_bytes",
    "mean_final_inlier_ratio",
    "device",
)


def _fmt(v: Any) -> str:
    return "n/a" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))
