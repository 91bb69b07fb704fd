"""Camera-rate poses between the frames SLAM takes: keypoints followed by optical flow.

In real time on a CPU the SLAM loop takes about one frame in three (dense features cost ~100 ms),
and its pose of a frame comes ~0.1–0.3 s after the frame. An AR app needs every frame posed when
it arrives. A :class:`FlowTracker` keeps world points: the tracking keypoints (with depth, from
the extractor) of the frames SLAM tracked, placed with SLAM's poses. Each new frame follows them
from the previous frame by pyramidal Lucas–Kanade flow (OpenCV, grey image at ``config.scale``,
forward–backward checked: small motions, so cheap and reliable), then

* its **rotation** is measured: 2-ray RANSAC + Kabsch between the points' directions from the
  camera centre and the flowed pixels' viewing rays (world points from SLAM, so no drift builds up);
* its **centre** is measured by PnP on the same points (RANSAC, then refined on its inliers),
  with a constant-velocity fit to SLAM's centres of the last 0.35 s, moved on to the frame's
  time, as the fallback. Against ground-truth references PnP was off by 2.4 cm median on
  fr1/rpy (depth and colour not in sync under fast rotation), but SLAM's real-time references
  jitter by more, and the fit carries that jitter forward as velocity: real-time ATE fell on
  every scene tried (docs/experiments.md#flow-pnp-centre);
* a new reference's **jump** of the centre (SLAM's real-time poses jitter by cm) is carried as an
  offset that decays with time constant ``smoothing_s``, so the emitted poses stay continuous and
  converge on SLAM's (docs/design.md#flow).

Points that disagree (people, mismatches) are dropped; a SLAM pose arriving late brings its
keypoints in by flowing them once from its image to the newest one. A pose is returned only with
enough inliers, else "no pose" (a result, not an error).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from aceslam.config import FlowConfig
from aceslam.io.camera import Intrinsics


@dataclass(frozen=True)
class FlowPose:
    """A flow-tracked frame: ``world_from_cam`` (4×4 float64, metres; None when no pose), the
    inliers, the points followed, and the milliseconds it took."""

    world_from_cam: np.ndarray | None
    inliers: int
    tracked: int
    ms: float

    @property
    def success(self) -> bool:
        return self.world_from_cam is not None


def to_gray(rgb_HW3: np.ndarray) -> np.ndarray:
    """uint8 grey (H, W) of a uint8 RGB image."""
    return cv2.cvtColor(rgb_HW3, cv2.COLOR_RGB2GRAY)


def corners_with_depth(gray_HW: np.ndarray, depth_HW: np.ndarray, intrinsics: Intrinsics, max_corners: int = 300) -> np.ndarray:
    """Camera points (N, 3), metres, of Shi–Tomasi corners whose 5×5 depth patch is flat (points
    for frames without extractor keypoints, e.g. in tests)."""
    corners = cv2.goodFeaturesToTrack(gray_HW, max_corners, 0.01, 8)
    if corners is None:
        return np.zeros((0, 3))
    px = corners.reshape(-1, 2)
    h, w = depth_HW.shape
    d = np.arange(-2, 3)
    u = np.clip(px[:, 0].round().astype(int)[:, None] + d[None, :], 0, w - 1)  # (N, 5)
    v = np.clip(px[:, 1].round().astype(int)[:, None] + d[None, :], 0, h - 1)
    patch = depth_HW[v[:, :, None], u[:, None, :]].reshape(len(px), -1).astype(np.float64)  # (N, 25)
    z = np.median(patch, axis=1)
    flat = (patch.min(axis=1) > 0) & (patch.max(axis=1) - patch.min(axis=1) < 0.05 * z)
    K = intrinsics.K_33
    px, z = px[flat], z[flat]
    return np.stack([(px[:, 0] - K[0, 2]) / K[0, 0] * z, (px[:, 1] - K[1, 2]) / K[1, 1] * z, z], axis=1)


class FlowTracker:
    """World points followed frame to frame; :meth:`set_reference` for each SLAM-tracked frame."""

    def __init__(self, config: FlowConfig, intrinsics: Intrinsics) -> None:
        self.config = config
        s = config.scale
        self.K_33 = np.diag([s, s, 1.0]) @ intrinsics.K_33.astype(np.float64)  # the flow image's pixels
        self.size = (int(round(intrinsics.width * s)), int(round(intrinsics.height * s)))
        self._criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 10, 0.03)
        self._image: np.ndarray | None = None  # the newest frame's flow image
        self._pixels_N2 = np.zeros((0, 2), np.float32)  # where the points are in it
        self._world_N3 = np.zeros((0, 3))
        # SLAM's recent camera centres (time, (3,)), and the constant-velocity fit to them: the
        # centre at the newest time and the velocity
        self._centres: list[tuple[float, np.ndarray]] = []
        self._anchor_time = -np.inf
        self._anchor_centre_3 = np.zeros(3)
        self._velocity_3 = np.zeros(3)
        # the newest frame's pose from the points (before smoothing), its time, and the centre
        # offset the emitted poses carry: a new reference's jump, decaying (``smoothing_s``)
        self._last_raw: np.ndarray | None = None
        self._last_time = -np.inf
        self._offset_c_3 = np.zeros(3)

    @property
    def has_reference(self) -> bool:
        return bool(self._centres) and len(self._world_N3) > 0

    def _resize(self, gray_HW: np.ndarray) -> np.ndarray:
        return gray_HW if self.config.scale == 1.0 else cv2.resize(gray_HW, self.size, interpolation=cv2.INTER_AREA)

    def _flow(self, src: np.ndarray, dst: np.ndarray, px_N2: np.ndarray, levels: int) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) followed from ``src`` to ``dst`` and which passed the forward–backward check."""
        cfg = self.config
        win = (cfg.window_px, cfg.window_px)
        p0 = px_N2.reshape(-1, 1, 2).astype(np.float32)
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(src, dst, p0, None, winSize=win, maxLevel=levels, criteria=self._criteria)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(dst, src, p1, None, winSize=win, maxLevel=levels, criteria=self._criteria)
        fb = np.linalg.norm((back - p0).reshape(-1, 2), axis=1)
        ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < cfg.max_forward_backward_px)
        return p1.reshape(-1, 2), ok

    def set_reference(self, gray_HW: np.ndarray, points_cam_K3: np.ndarray, world_from_cam: np.ndarray, timestamp: float) -> int:
        """A frame SLAM tracked: its full-size grey uint8 image, keypoints as camera points (K, 3)
        metres, its pose and time (s; it may be older than frames already tracked here). Its
        keypoints join the followed points; returns how many did."""
        cfg = self.config
        self._fit_motion(np.asarray(world_from_cam, dtype=np.float64)[:3, 3], timestamp)
        pts = np.asarray(points_cam_K3, dtype=np.float64)
        pts = pts[pts[:, 2] > 0]
        K = self.K_33
        px = np.stack([K[0, 0] * pts[:, 0] / pts[:, 2] + K[0, 2], K[1, 1] * pts[:, 1] / pts[:, 2] + K[1, 2]], axis=1)
        inside = (px[:, 0] >= 0) & (px[:, 1] >= 0) & (px[:, 0] < self.size[0] - 1) & (px[:, 1] < self.size[1] - 1)
        px, world = px[inside], pts[inside] @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]
        image = self._resize(gray_HW)
        if self._image is None:
            self._image = image
        elif len(px):  # bring them to the newest frame (one larger motion, hence more levels)
            px, ok = self._flow(image, self._image, px, cfg.levels + 1)
            px, world = px[ok], world[ok]
        # the reference's points first: freshest depth and pose; older survivors fill up to max_points
        self._pixels_N2 = np.concatenate([px, self._pixels_N2])[: cfg.max_points].astype(np.float32)
        self._world_N3 = np.concatenate([world, self._world_N3])[: cfg.max_points]
        if cfg.smoothing_s > 0 and self._last_raw is not None:  # the newest frame again, on the new points
            after, _ = self._solve(self._world_N3, self._pixels_N2, self._last_time)
            if after is not None:
                self._shift_offset(self._last_raw, after)
                self._last_raw = after
        return int(min(len(px), cfg.max_points))

    def _fit_motion(self, centre_3: np.ndarray, timestamp: float) -> None:
        """Constant velocity fitted by least squares to SLAM's centres of the last
        ``velocity_window_s`` (``centre_3`` at ``timestamp`` joins them). Why a fit: each SLAM
        centre jitters by 1–2 cm, and the velocity of the newest two alone, extrapolated over the
        0.1–0.3 s until the next reference, turned that into cm of error (docs/experiments.md)."""
        cfg = self.config
        self._centres.append((timestamp, centre_3))
        newest = max(t for t, _ in self._centres)
        self._centres = sorted((c for c in self._centres if c[0] >= newest - cfg.velocity_window_s), key=lambda c: c[0])
        t_N = np.array([t for t, _ in self._centres]) - newest
        c_N3 = np.stack([c for _, c in self._centres])
        self._anchor_time = newest
        self._anchor_centre_3, self._velocity_3 = c_N3[-1], np.zeros(3)
        if len(t_N) < 2:  # one centre: no velocity, the centre held
            return
        coef_23, *_ = np.linalg.lstsq(np.stack([np.ones_like(t_N), t_N], axis=1), c_N3, rcond=None)
        if np.linalg.norm(coef_23[1]) > cfg.max_speed_mps:  # a tracking jump, not motion: centre held
            return
        self._velocity_3 = coef_23[1]
        if len(t_N) >= 3:  # two centres fit exactly: the newest stays as tracked
            self._anchor_centre_3 = coef_23[0]

    def _centre(self, timestamp: float) -> np.ndarray:
        return self._anchor_centre_3 + self._velocity_3 * (timestamp - self._anchor_time)

    def track(self, gray_HW: np.ndarray, timestamp: float) -> FlowPose:
        """The pose of a new frame (full-size grey uint8, seconds), from the previous one by flow."""
        t0 = time.perf_counter()
        cfg = self.config
        if not self.has_reference or self._image is None:
            return FlowPose(None, 0, 0, 0.0)
        image = self._resize(gray_HW)
        px, ok = self._flow(self._image, image, self._pixels_N2, cfg.levels)
        px, world = px[ok], self._world_N3[ok]
        self._image, self._pixels_N2, self._world_N3 = image, px.astype(np.float32), world
        tracked = len(world)
        raw, inl = self._solve(world, px, timestamp)
        if raw is None:
            self._last_raw = None
            return FlowPose(None, int(inl.sum()), tracked, (time.perf_counter() - t0) * 1000)
        self._pixels_N2, self._world_N3 = self._pixels_N2[inl], world[inl]  # drop what disagreed (people, mismatches)
        self._decay_offset(timestamp)
        self._last_raw, self._last_time = raw, timestamp
        return FlowPose(self._smoothed(raw), int(inl.sum()), tracked, (time.perf_counter() - t0) * 1000)

    def _solve(self, world_N3: np.ndarray, px_N2: np.ndarray, timestamp: float) -> tuple[np.ndarray | None, np.ndarray]:
        """``world_from_cam`` (4×4, or None: too few inliers) of the flow image where world points
        (N, 3) are seen at pixels (N, 2), and which points agreed (N,) bool."""
        cfg = self.config
        if len(world_N3) < cfg.min_inliers:
            return None, np.zeros(len(world_N3), bool)
        centre = self._centre(timestamp)
        dirs = world_N3 - centre
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        R, inl = self._rotation(dirs, self._rays(px_N2.astype(np.float64)))
        inliers = int(inl.sum())
        if inliers < cfg.min_inliers or inliers < cfg.min_inlier_ratio * len(world_N3):
            return None, inl
        if cfg.measure_centre:
            centre = self._measured_centre(world_N3[inl], px_N2[inl], centre)
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = R, centre
        return pose, inl

    def _shift_offset(self, before_44: np.ndarray, after_44: np.ndarray) -> None:
        """A new reference moved the newest frame's centre from ``before``'s to ``after``'s: the
        offset takes the jump so that the emitted centres stay continuous (a jump beyond
        ``max_centre_shift_m`` is a correction, taken at once). The rotation is taken as measured
        (only the centre's jumps were measured to matter: docs/experiments.md#flow-smoothing)."""
        jump_3 = before_44[:3, 3] - after_44[:3, 3]
        self._offset_c_3 = np.zeros(3) if np.linalg.norm(jump_3) > self.config.max_centre_shift_m else self._offset_c_3 + jump_3

    def _decay_offset(self, timestamp: float) -> None:
        """The offset shrinks towards none with time constant ``smoothing_s``."""
        tau = self.config.smoothing_s
        if tau <= 0 or self._last_raw is None:
            self._offset_c_3 = np.zeros(3)
            return
        self._offset_c_3 = float(np.exp(-max(0.0, timestamp - self._last_time) / tau)) * self._offset_c_3

    def _smoothed(self, raw_44: np.ndarray) -> np.ndarray:
        """The emitted pose: ``raw_44`` with the offset added to its centre."""
        pose = raw_44.copy()
        pose[:3, 3] += self._offset_c_3
        return pose

    def _measured_centre(self, world_N3: np.ndarray, px_N2: np.ndarray, predicted_3: np.ndarray) -> np.ndarray:
        """Camera centre (3,), metres, by PnP-RANSAC (EPnP) on world points (N, 3) seen at flow-image
        pixels (N, 2), refined on its inliers; ``predicted_3`` when the fit fails or lands further
        than ``max_centre_shift_m`` from it."""
        cfg = self.config
        if len(world_N3) < 6:
            return predicted_3
        world, px = world_N3.astype(np.float64), px_N2.astype(np.float64)
        try:
            ok, rvec, tvec, inl = cv2.solvePnPRansac(
                world, px, self.K_33, None, reprojectionError=cfg.pnp_reprojection_px, iterationsCount=50, flags=cv2.SOLVEPNP_EPNP
            )
            if not ok or inl is None or len(inl) < 6:
                return predicted_3
            keep = np.asarray(inl, dtype=np.intp).ravel()
            ok, rvec, tvec = cv2.solvePnP(world[keep], px[keep], self.K_33, None, rvec, tvec, True, cv2.SOLVEPNP_ITERATIVE)
        except cv2.error:  # degenerate points (e.g. all on a line): no measurement
            return predicted_3
        if not ok or not (np.isfinite(rvec).all() and np.isfinite(tvec).all()):
            return predicted_3
        centre = -(cv2.Rodrigues(rvec)[0].T @ tvec.ravel())
        return centre if np.linalg.norm(centre - predicted_3) <= cfg.max_centre_shift_m else predicted_3

    def _rays(self, px_N2: np.ndarray) -> np.ndarray:
        """Unit viewing rays (N, 3) in the camera frame of flow-image pixels (N, 2)."""
        K = self.K_33
        rays = np.stack([(px_N2[:, 0] - K[0, 2]) / K[0, 0], (px_N2[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(px_N2))], axis=1)
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    def _rotation(self, dirs_world_N3: np.ndarray, rays_cam_N3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``world_from_cam`` rotation with ``dirs ≈ R rays``: 2-ray RANSAC, then Kabsch on the inliers."""
        cfg = self.config
        rng = np.random.default_rng(len(rays_cam_N3))
        pairs = rng.integers(0, len(rays_cam_N3), size=(cfg.ransac_iterations, 2))
        R_H = _rotations(np.einsum("hki,hkj->hij", dirs_world_N3[pairs], rays_cam_N3[pairs]))
        thr = cfg.reprojection_px / self.K_33[0, 0]  # radians, about
        resid = np.linalg.norm(dirs_world_N3.T[None] - R_H @ rays_cam_N3.T, axis=1)  # (H, N)
        inl = resid[int(np.argmax((resid < thr).sum(axis=1)))] < thr
        return _rotations((dirs_world_N3[inl].T @ rays_cam_N3[inl])[None])[0], inl


def _rotations(cov_H33: np.ndarray) -> np.ndarray:
    """The rotations (H, 3, 3) closest to correlation matrices (H, 3, 3) (Kabsch)."""
    U, _, Vt = np.linalg.svd(cov_H33)
    S = np.tile(np.eye(3), (len(cov_H33), 1, 1))
    S[:, 2, 2] = np.sign(np.linalg.det(U @ Vt))
    return U @ S @ Vt
