"""Camera-rate poses between the frames SLAM takes: optical flow from the last tracked frame.

In real time on a CPU the SLAM loop takes about one frame in three (dense features cost ~100 ms).
The frames in between still need a pose for an AR app. A :class:`FlowTracker` keeps the newest
frame SLAM tracked as its reference: its tracking keypoints (camera points with depth, from the
extractor, so no detection here) and its pose. Each later frame is matched to it by pyramidal
Lucas–Kanade flow (OpenCV, on the grey image at ``config.scale``, forward–backward checked), and
posed by one of two models:

* ``"rotation"`` (default): the rotation from the reference by 2-ray RANSAC + Kabsch on the
  viewing rays, and the camera centre moved by the velocity of the last two references. Needs no
  depth of the new frame and no depth–colour sync (measured: PnP on fr1/rpy's reference depth
  was off by 2.4 cm median where the rotation model's centre was off by 0.1 cm);
* ``"pnp"``: PnP-RANSAC on (reference world point, flowed pixel), refined on the inliers.

Flow follows whatever moves, people included; RANSAC keeps the dominant (static) motion, and a
pose is returned only with enough inliers, else "no pose" (a result, not an error).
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
    inliers, the keypoints followed, and the milliseconds it took."""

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
    """Camera points (N, 3), metres, of Shi–Tomasi corners whose 5×5 depth patch is flat (a
    reference for frames without extractor keypoints, e.g. in ``benchmarks/flow.py``)."""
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
    """Flow against one reference frame; :meth:`set_reference` whenever SLAM tracks a frame."""

    def __init__(self, config: FlowConfig, intrinsics: Intrinsics) -> None:
        self.config = config
        s = config.scale
        K = intrinsics.K_33.astype(np.float64)
        self.K_33 = np.diag([s, s, 1.0]) @ K  # the flow image's pixels
        self.size = (int(round(intrinsics.width * s)), int(round(intrinsics.height * s)))
        self.dist = np.asarray(intrinsics.dist, dtype=np.float64) if intrinsics.dist else None
        self._gray: np.ndarray | None = None
        self._pixels_N2: np.ndarray | None = None
        self._world_N3: np.ndarray | None = None
        self._world_from_ref: np.ndarray | None = None
        self._ref_time = -np.inf
        self._velocity_3 = np.zeros(3)

    @property
    def has_reference(self) -> bool:
        return self._gray is not None

    def _resize(self, gray_HW: np.ndarray) -> np.ndarray:
        return gray_HW if self.config.scale == 1.0 else cv2.resize(gray_HW, self.size, interpolation=cv2.INTER_AREA)

    def set_reference(self, gray_HW: np.ndarray, points_cam_K3: np.ndarray, world_from_cam: np.ndarray, timestamp: float) -> int:
        """Take a tracked frame as the reference: its full-size grey uint8 image, keypoints as camera
        points (K, 3) metres, its pose and time (s). Returns the keypoints kept (in view, depth > 0).
        Two references in a row give the camera centre's velocity (m/s) the rotation model uses."""
        cfg = self.config
        if self._world_from_ref is not None and 0 < timestamp - self._ref_time <= cfg.max_velocity_gap_s:
            self._velocity_3 = (world_from_cam[:3, 3] - self._world_from_ref[:3, 3]) / (timestamp - self._ref_time)
        else:
            self._velocity_3 = np.zeros(3)
        self._ref_time = timestamp
        self._world_from_ref = np.array(world_from_cam, dtype=np.float64)
        pts = np.asarray(points_cam_K3, dtype=np.float64)
        pts = pts[pts[:, 2] > 0]
        K = self.K_33
        px = np.stack([K[0, 0] * pts[:, 0] / pts[:, 2] + K[0, 2], K[1, 1] * pts[:, 1] / pts[:, 2] + K[1, 2]], axis=1)
        inside = (px[:, 0] >= 0) & (px[:, 1] >= 0) & (px[:, 0] < self.size[0] - 1) & (px[:, 1] < self.size[1] - 1)
        px, pts = px[inside][: cfg.max_points], pts[inside][: cfg.max_points]
        self._world_N3 = pts @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]
        self._pixels_N2 = px.astype(np.float32).reshape(-1, 1, 2)
        self._gray = self._resize(gray_HW)
        return int(len(px))

    def track(self, gray_HW: np.ndarray, timestamp: float) -> FlowPose:
        """The pose of a new frame (full-size grey uint8, seconds) by flow from the reference."""
        t0 = time.perf_counter()
        cfg = self.config
        if self._gray is None or self._pixels_N2 is None or len(self._pixels_N2) < cfg.min_inliers:
            return FlowPose(None, 0, 0, 0.0)
        gray = self._resize(gray_HW)
        win = (cfg.window_px, cfg.window_px)
        nxt, status, _ = cv2.calcOpticalFlowPyrLK(self._gray, gray, self._pixels_N2, None, winSize=win, maxLevel=cfg.levels)
        # forward-backward check: a keypoint must flow back to where it started
        back, status_b, _ = cv2.calcOpticalFlowPyrLK(gray, self._gray, nxt, None, winSize=win, maxLevel=cfg.levels)
        fb = np.linalg.norm((back - self._pixels_N2).reshape(-1, 2), axis=1)
        ok = (status.ravel() == 1) & (status_b.ravel() == 1) & (fb < cfg.max_forward_backward_px)
        tracked = int(ok.sum())
        if tracked < cfg.min_inliers:
            return FlowPose(None, 0, tracked, (time.perf_counter() - t0) * 1000)
        px = nxt.reshape(-1, 2)[ok].astype(np.float64)
        pose: np.ndarray | None
        if cfg.model == "rotation":
            pose, inliers = self._rotation_pose(ok, px, timestamp)
        else:
            pose, inliers = self._pnp_pose(ok, px)
        if inliers < cfg.min_inliers or inliers < cfg.min_inlier_ratio * tracked:
            pose = None
        return FlowPose(pose, inliers, tracked, (time.perf_counter() - t0) * 1000)

    def _bearings(self, px_N2: np.ndarray) -> np.ndarray:
        """Unit viewing rays (N, 3) in the camera frame of flow-image pixels (N, 2)."""
        K = self.K_33
        rays = np.stack([(px_N2[:, 0] - K[0, 2]) / K[0, 0], (px_N2[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(px_N2))], axis=1)
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    def _rotation_pose(self, ok: np.ndarray, px_new_N2: np.ndarray, timestamp: float) -> tuple[np.ndarray, int]:
        """Rotation from the reference by 2-ray RANSAC + Kabsch on the rays (the parallax of a few
        centimetres at 30 Hz is below the flow's noise); the centre moved by the references' velocity."""
        cfg = self.config
        assert self._pixels_N2 is not None and self._world_from_ref is not None
        ref = self._bearings(self._pixels_N2.reshape(-1, 2)[ok].astype(np.float64))
        new = self._bearings(px_new_N2)
        rng = np.random.default_rng(len(ref))
        pairs = rng.integers(0, len(ref), size=(cfg.ransac_iterations, 2))
        R_H = _rotations(np.einsum("hki,hkj->hij", new[pairs], ref[pairs]))  # (H, 3, 3): new ≈ R ref
        thr = cfg.reprojection_px / self.K_33[0, 0]
        resid = np.linalg.norm(new.T[None] - R_H @ ref.T, axis=1)  # (H, N) ≈ angle, rad
        inl = resid[int(np.argmax((resid < thr).sum(axis=1)))] < thr
        new_from_ref = _rotations((new[inl].T @ ref[inl])[None])[0]
        pose = self._world_from_ref.copy()
        pose[:3, :3] = self._world_from_ref[:3, :3] @ new_from_ref.T
        pose[:3, 3] += self._velocity_3 * (timestamp - self._ref_time)
        return pose, int(inl.sum())

    def _pnp_pose(self, ok: np.ndarray, px_N2: np.ndarray) -> tuple[np.ndarray | None, int]:
        """PnP-RANSAC on (reference world point, flowed pixel), refined on the inliers."""
        cfg = self.config
        assert self._world_N3 is not None and self._world_from_ref is not None
        world = self._world_N3[ok]
        cam_from_ref_world = np.linalg.inv(self._world_from_ref)
        found, rvec, tvec, inl = cv2.solvePnPRansac(
            world,
            px_N2,
            self.K_33,
            self.dist,
            rvec=cv2.Rodrigues(cam_from_ref_world[:3, :3])[0],
            tvec=cam_from_ref_world[:3, 3].reshape(3, 1).copy(),
            useExtrinsicGuess=True,
            iterationsCount=cfg.ransac_iterations,
            reprojectionError=cfg.reprojection_px,
            confidence=0.999,
        )
        inliers = 0 if inl is None else int(len(inl))
        if not found or inliers < 4:
            return None, inliers
        idx = inl.ravel()
        rvec, tvec = cv2.solvePnPRefineLM(world[idx], px_N2[idx], self.K_33, self.dist, rvec, tvec)
        cam_from_world = np.eye(4)
        cam_from_world[:3, :3] = cv2.Rodrigues(rvec)[0]
        cam_from_world[:3, 3] = tvec.ravel()
        if not np.isfinite(cam_from_world).all():
            return None, 0
        return np.linalg.inv(cam_from_world), inliers


def _rotations(cov_H33: np.ndarray) -> np.ndarray:
    """The rotations (H, 3, 3) closest to correlation matrices (H, 3, 3) (Kabsch)."""
    U, _, Vt = np.linalg.svd(cov_H33)
    S = np.tile(np.eye(3), (len(cov_H33), 1, 1))
    S[:, 2, 2] = np.sign(np.linalg.det(U @ Vt))
    return U @ S @ Vt
