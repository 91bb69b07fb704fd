"""The :class:`SyntheticSequence`: camera path, layout and textures of one seed, frames rendered on demand."""

from __future__ import annotations

import logging
import threading
import time

import cv2
import numpy as np

from aceslam.errors import InputError
from aceslam.io.camera import Intrinsics, RGBDFrame
from aceslam.io.sequence import RGBDSequence
from aceslam.io.synthetic.camera_paths import camera_poses
from aceslam.io.synthetic.config import LEVELS, RNG_NOISE, SyntheticConfig
from aceslam.io.synthetic.raycast import cast_box, cast_room, image_rect
from aceslam.io.synthetic.scene import (
    Box,
    box_faces,
    face_coefs,
    lane_box,
    person_box,
    person_path,
    place_objects,
    walker_at,
    walker_box,
    walker_paths,
)
from aceslam.io.synthetic.textures import scene_atlas
from aceslam.io.trajectory import Trajectory

logger = logging.getLogger(__name__)


class SyntheticSequence(RGBDSequence):
    """A synthetic RGB-D sequence of a textured room (world frame: :mod:`aceslam.io.synthetic`).

    ``frame(i)`` renders on demand. Textures are generated on the first frame and kept (~27 MB at
    4 mm texels); nothing else big is cached. ``objects``: the static boxes; ``moving_box(i)``: the
    walking person at frame ``i`` or None; ``moving_boxes(i)``: every person there (the walkers
    too). The static layout ignores ``moving_object``, so the static and dynamic configs of one seed
    render the same images except where the person is (``walkers`` > 0 keeps objects out of their
    lanes as well: another layout).
    """

    def __init__(self, config: SyntheticConfig | None = None) -> None:
        self.config = cfg = config if config is not None else SyntheticConfig()
        crowd = f"-crowd{cfg.walkers}" if cfg.walkers else ""
        self.name = f"synthetic-{cfg.trajectory}{'-dyn' if cfg.moving_object else ''}{crowd}-s{cfg.seed}"
        self._K = Intrinsics(cfg.width, cfg.height, cfg.fx, cfg.fy, (cfg.width - 1) / 2, (cfg.height - 1) / 2)
        self._t = np.arange(cfg.num_frames) / cfg.fps
        self._poses = camera_poses(cfg, self._t)
        self._path = person_path(cfg, self._t, self._poses, self._K)
        self._walkers = walker_paths(cfg, self._t, self._poses)
        # the person's whole lane, whether or not the person is shown, and the walkers'
        lanes = ([self._path] if self._path is not None else []) + self._walkers
        keep_out = [lane_box(p) for p in lanes]
        self.objects: tuple[Box, ...] = tuple(place_objects(cfg, self._poses[:, :3, 3], keep_out))
        room = Box((0.0, cfg.room_size_m[1] / 2, 0.0), tuple(np.divide(cfg.room_size_m, 2)))
        self._faces = box_faces(room, inward=True) + [f for b in self.objects for f in box_faces(b, False)]
        self._coefs = face_coefs(self._faces, cfg.texel_m)
        self._ru = ((np.arange(cfg.width) - self._K.cx) / cfg.fx).astype(np.float32)
        self._rv = ((np.arange(cfg.height) - self._K.cy) / cfg.fy).astype(np.float32)
        self._atlas: tuple[np.ndarray, np.ndarray] | None = None
        self._lock = threading.Lock()

    @property
    def intrinsics(self) -> Intrinsics:
        return self._K

    @property
    def timestamps_F(self) -> np.ndarray:
        return self._t.copy()

    @property
    def ground_truth(self) -> Trajectory:
        return Trajectory(self._t.copy(), self._poses.copy())

    def moving_box(self, i: int) -> Box | None:
        """The moving object at frame ``i`` (a world box), or None when there is none."""
        if not self.config.moving_object or self._path is None:
            return None
        return person_box(self._path, float(self._t[i]))

    def moving_boxes(self, i: int) -> list[Box]:
        """Every person at frame ``i`` (world boxes): :meth:`moving_box`'s, then the walkers'."""
        return [b for b in self._movers(i) if b is not None]

    def _movers(self, i: int) -> list[Box | None]:
        """One slot per person the texture atlas holds (the person's lane, then each walker), None where absent."""
        slots = [self.moving_box(i)] if self._path is not None else []
        return slots + [walker_box(w, float(self._t[i])) for w in self._walkers]

    def frame(self, i: int) -> RGBDFrame:
        """Frame ``i``: ``rgb_HW3`` uint8 RGB, ``depth_HW`` float32 camera-z metres (0 invalid)."""
        if not 0 <= i < len(self._t):
            raise InputError(f"frame index {i} out of range [0, {len(self._t)})")
        cfg = self.config
        rgb, depth = self._render(self._poses[i], self._movers(i))
        if cfg.depth_noise_m > 0:
            noise = np.random.default_rng([cfg.seed, RNG_NOISE, i]).standard_normal(depth.shape, np.float32)
            depth = np.maximum(depth + noise * np.float32(cfg.depth_noise_m) * depth**2, 0)
        if cfg.depth_max_m > 0:
            depth[depth > cfg.depth_max_m] = 0.0
        if cfg.jpeg_quality > 0:
            _, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
            decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR)
            assert decoded is not None  # our own encoding
            rgb = np.ascontiguousarray(decoded[..., ::-1])
        return RGBDFrame(i, float(self._t[i]), rgb, depth)

    def _textures(self) -> tuple[np.ndarray, np.ndarray]:
        """The texture atlas and its table (see :func:`~aceslam.io.synthetic.textures.scene_atlas`), generated once."""
        with self._lock:
            if self._atlas is None:
                t0 = time.perf_counter()
                person = box_faces(person_box(self._path, 0), False) if self._path else []
                person += [f for w in self._walkers for f in box_faces(walker_at(w, 0.0), False)]
                self._atlas = scene_atlas(self.config, self._faces, len(self.objects), person)
                logger.debug(
                    "synthetic textures: %d faces, %.1f MB, %.2f s",
                    len(self._faces) + len(person),
                    self._atlas[0].nbytes / 1e6,
                    time.perf_counter() - t0,
                )
            return self._atlas

    def _render(self, T: np.ndarray, movers: list[Box | None]) -> tuple[np.ndarray, np.ndarray]:
        """Ray cast the view of ``world_from_cam`` ``T``: ``(rgb_HW3 uint8, depth_HW float32 m)``;
        ``movers``: the people's slots of :meth:`_movers` (each keeps its own texture)."""
        atlas, table = self._textures()
        K, R, o = self._K, T[:3, :3], T[:3, 3]
        Rf = R.astype(np.float32)
        d = [Rf[k, 0] * self._ru[None, :] + (Rf[k, 1] * self._rv[:, None] + Rf[k, 2]) for k in range(3)]
        t, fid = cast_room(o, d, self.config.room_size_m)
        boxes: list[Box | None] = [*self.objects, *movers]
        coefs = self._coefs
        if any(m is not None for m in movers):
            slot_rows = 6 * LEVELS  # an absent person's slot keeps its rows, so the others' face ids hold
            coefs = np.concatenate(
                [coefs]
                + [
                    np.zeros((slot_rows, 8), np.float32) if m is None else face_coefs(box_faces(m, False), self.config.texel_m)
                    for m in movers
                ]
            )
        for b, box in enumerate(boxes):
            if box is not None and (rect := image_rect(box, R, o, K)) is not None:
                cast_box(box, 6 + 6 * b, o, d, t, fid, rect)
        p = [np.float32(o[k]) + t * d[k] for k in range(3)]  # world hit points
        z1 = np.float32(1.2 * K.fx * self.config.texel_m)  # depth where a pixel covers 1.2 texels
        key = fid * LEVELS + (t > z1) + (t > 2 * z1)
        c = np.take(coefs, key, axis=0)  # (H, W, 8); np.take is ~4x faster than fancy indexing
        off, w, h = np.moveaxis(np.take(table, key, axis=0), -1, 0)
        col = np.clip((c[..., 0] * p[0] + c[..., 1] * p[1] + c[..., 2] * p[2] + c[..., 3]).astype(np.int32), 0, w - 1)
        row = np.clip((c[..., 4] * p[0] + c[..., 5] * p[1] + c[..., 6] * p[2] + c[..., 7]).astype(np.int32), 0, h - 1)
        return np.take(atlas, off + row * w + col, axis=0), t
