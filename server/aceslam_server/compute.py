"""Pose computation: the LRU cache of loaded maps and the per-query localizer.

A query runs as: fp16 descriptors → (seeded random subset of at most ``ransac_max_points``) → the
map's head predicts world points (N, 3) → RGB-D: the SDK's batched 3-point Kabsch RANSAC
(:func:`aceslam.reloc.ransac.ransac_pose`); RGB-only: OpenCV ``solvePnPRansac`` on (world point,
keypoint) pairs. Every query gets a fresh generator seeded with ``ransac_seed``, so an answer does
not depend on which other queries ran before or beside it, and it equals
``SceneMap(artifact, device, seed=ransac_seed).relocalize_points(...)`` on the same fp16-rounded
input. The work is synchronous and runs in worker threads (see ``service.py``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np
import torch

from aceslam.artifact import MapArtifact
from aceslam.config import RansacConfig
from aceslam.io.depth_correction import DepthCorrection
from aceslam.reloc.heads import SceneHead
from aceslam.reloc.ransac import ransac_pose
from aceslam_client.protocol.wire import KIND_RGBD, CameraModel, Query

from .metrics import Metrics
from .settings import Settings

log = logging.getLogger(__name__)

MapKey = tuple[int, str]  # (tenant_id, map_id)


@dataclass(frozen=True, eq=False)
class LoadedMap:
    """A verified artifact and its head (float32, eval mode, on the compute device)."""

    key: MapKey
    artifact: MapArtifact
    head: SceneHead
    device: torch.device

    @property
    def descriptor_dim(self) -> int:
        return self.artifact.descriptor_dim

    @cached_property
    def depth_correction(self) -> DepthCorrection | None:
        """The depth sensor's fixed pattern the map was corrected for (RGB-D queries get it too)."""
        return DepthCorrection.from_stats(self.artifact.training_stats)

    def predict(self, descriptors_ND: torch.Tensor) -> torch.Tensor:
        """World points (N, 3) float32 metres for descriptors (N, D) float32 on ``device``."""
        with torch.inference_mode():
            return self.head(descriptors_ND)


class MapCache:
    """Least-recently-used cache of :class:`LoadedMap`; thread-safe, one load per key at a time."""

    def __init__(self, capacity: int, loader: Callable[[MapKey], LoadedMap], metrics: Metrics) -> None:
        self.capacity = capacity
        self._loader = loader
        self._metrics = metrics
        self._maps: OrderedDict[MapKey, LoadedMap] = OrderedDict()
        self._lock = threading.Lock()
        self._loading: dict[MapKey, threading.Lock] = {}

    def __len__(self) -> int:
        return len(self._maps)

    def _hit(self, key: MapKey) -> LoadedMap | None:
        with self._lock:
            lm = self._maps.get(key)
            if lm is not None:
                self._maps.move_to_end(key)
            return lm

    def get(self, key: MapKey) -> LoadedMap:
        """The loaded map for ``key``; loads it (``loader`` may raise) on a miss."""
        lm = self._hit(key)
        if lm is not None:
            self._metrics.cache_hits.inc()
            return lm
        with self._lock:
            key_lock = self._loading.setdefault(key, threading.Lock())
        with key_lock:  # concurrent misses on one key load it once
            lm = self._hit(key)
            if lm is not None:
                self._metrics.cache_hits.inc()
                return lm
            self._metrics.cache_misses.inc()
            lm = self._loader(key)
            with self._lock:
                self._maps[key] = lm
                while len(self._maps) > self.capacity:
                    self._maps.popitem(last=False)
                self._loading.pop(key, None)
                self._metrics.maps_loaded.set(len(self._maps))
        return lm

    def evict(self, key: MapKey) -> None:
        with self._lock:
            self._maps.pop(key, None)
            self._metrics.maps_loaded.set(len(self._maps))


@dataclass(frozen=True)
class Outcome:
    """A localize result: ``world_from_cam`` 4×4 float64 (identity on failure), counts, stage ms."""

    success: bool
    world_from_cam: np.ndarray
    inlier_ratio: float
    inliers: int
    num_features: int
    predict_ms: float
    ransac_ms: float


@dataclass(frozen=True)
class PreparedQuery:
    """A query's tensors after subsampling: descriptors (M, D) float32 on the device, geometry (M, 2|3)."""

    query: Query
    descriptors_MD: torch.Tensor
    geometry_M: np.ndarray
    generator: torch.Generator


class Localizer:
    """Turns decoded queries into poses with a loaded map (stateless apart from its config)."""

    def __init__(self, settings: Settings, device: torch.device) -> None:
        self.settings = settings
        self.device = device
        self.ransac = RansacConfig(
            hypotheses=settings.ransac_hypotheses,
            inlier_threshold_m=settings.ransac_threshold_m,
            refine_iterations=settings.ransac_refine_iterations,
            ray_iterations=settings.ransac_ray_iterations,
            max_points=settings.ransac_max_points,
            min_inliers=settings.min_inliers,
            min_inlier_ratio=settings.min_inlier_ratio,
        )

    def prepare(self, query: Query) -> PreparedQuery:
        """Seeded subset of at most ``max_points`` features (same draw as ``SceneMap``), as tensors."""
        generator = torch.Generator().manual_seed(self.settings.ransac_seed)
        desc = torch.from_numpy(query.descriptors_ND.astype(np.float32))
        geom = query.geometry
        n = query.num_features
        if n > self.ransac.max_points:
            keep = torch.randperm(n, generator=generator)[: self.ransac.max_points]
            desc, geom = desc[keep], geom[keep.numpy()]
        return PreparedQuery(query, desc.to(self.device), np.array(geom, dtype=np.float32), generator)  # writable copy

    def solve(
        self, prepared: PreparedQuery, world_M3: torch.Tensor, predict_ms: float, depth_correction: DepthCorrection | None = None
    ) -> Outcome:
        """Pose from predicted world points (M, 3): Kabsch RANSAC (RGB-D, its points corrected as
        the map's were) or PnP-RANSAC (RGB)."""
        t0 = time.perf_counter()
        q = prepared.query
        if q.kind == KIND_RGBD:
            pts = torch.from_numpy(prepared.geometry_M).to(self.device, torch.float32)
            if depth_correction is not None:
                pts = depth_correction.apply(pts)
            r = ransac_pose(pts, world_M3, self.ransac, prepared.generator)
            success, pose, ratio, inliers = r.success, r.world_from_cam, r.inlier_ratio, r.inliers
        else:
            world = world_M3.detach().to("cpu", torch.float64).numpy()
            success, pose, ratio, inliers = self._pnp(world, prepared.geometry_M.astype(np.float64), q.camera)
        ransac_ms = (time.perf_counter() - t0) * 1000
        pose = pose if success else np.eye(4)  # the protocol's failed answer carries the identity, not the rejected pose
        return Outcome(bool(success), pose, float(ratio), int(inliers), q.num_features, predict_ms, ransac_ms)

    def localize(self, lm: LoadedMap, query: Query) -> Outcome:
        """One query, unbatched: prepare → predict → solve."""
        prepared = self.prepare(query)
        t0 = time.perf_counter()
        world = lm.predict(prepared.descriptors_MD)
        return self.solve(prepared, world, (time.perf_counter() - t0) * 1000, lm.depth_correction)

    def _pnp(
        self, world_M3: np.ndarray, keypoints_M2: np.ndarray, camera: CameraModel | None
    ) -> tuple[bool, np.ndarray, float, int]:
        """OpenCV PnP-RANSAC → (success, world_from_cam, inlier ratio, inliers)."""
        m = len(world_M3)
        if camera is None or m < max(6, self.ransac.min_inliers):
            return False, np.eye(4), 0.0, 0
        dist = np.asarray(camera.dist, dtype=np.float64) if camera.dist else None
        try:
            ok, rvec, tvec, inl = cv2.solvePnPRansac(
                world_M3,
                keypoints_M2,
                camera.K_33,
                dist,
                iterationsCount=self.settings.pnp_iterations,
                reprojectionError=self.settings.pnp_reprojection_px,
                confidence=0.999,
            )
        except cv2.error as e:  # degenerate input (e.g. all points identical): no pose, not a 500
            log.debug("solvePnPRansac failed: %s", e)
            return False, np.eye(4), 0.0, 0
        inliers = 0 if inl is None else int(len(inl))
        if not ok or not (np.isfinite(rvec).all() and np.isfinite(tvec).all()):
            return False, np.eye(4), 0.0, 0
        cam_from_world = np.eye(4)
        cam_from_world[:3, :3] = cv2.Rodrigues(rvec)[0]
        cam_from_world[:3, 3] = tvec.ravel()
        world_from_cam = np.linalg.inv(cam_from_world)
        ratio = inliers / m
        success = inliers >= self.ransac.min_inliers and ratio >= self.settings.pnp_min_inlier_ratio
        return success, world_from_cam, ratio, inliers
