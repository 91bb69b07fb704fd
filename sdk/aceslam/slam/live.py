"""Streaming ACE-SLAM: frames pushed by a caller (a network session), in strict real time.

:class:`LiveSlam` wraps :class:`~aceslam.slam.system.AceSlam` with one tracking/mapping thread fed
through the runner's one-slot mailbox: :meth:`LiveSlam.submit` never blocks; a frame that arrives
while the thread is busy replaces the unconsumed one (skipped, as with a live camera). The thread
runs optimisation cycles whenever no frame waits and inserts new frames between a cycle's
sub-steps (PTAM-style interruption, the same ``poll`` hook as :mod:`aceslam.slam.runner`). Each
inserted frame's :class:`~aceslam.slam.system.FrameResult` goes to the ``on_result`` callback (called on
the mapping thread) as soon as it is computed.

Like the local real-time runner, at most ``config.realtime_max_fps`` frames per second of stream
time are taken (by their timestamps): the rest are skipped on arrival so tracking leaves time for
mapping. :meth:`LiveSlam.finish` stops the thread, relocalizes every keyframe against the final
map and returns a :class:`LiveSummary` (head, trajectories, counts) to build the artifact from.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import numpy as np
import torch

from aceslam.config import SlamConfig
from aceslam.errors import AceSlamError, InputError
from aceslam.features.extractors import FrameFeatures
from aceslam.io.trajectory import Trajectory, poses_from_list
from aceslam.reloc.ransac import RelocResult
from aceslam.slam.frames import FrameResult, Keyframe, keyframe_trajectory
from aceslam.slam.loop import Mailbox, ResultFn, SlamLoop
from aceslam.slam.system import AceSlam

log = logging.getLogger(__name__)

#: frames closer than the cap interval minus this (seconds) are skipped: 30 Hz stamps are inexact
RATE_TOLERANCE_S = 0.005


class LiveSlamError(AceSlamError):
    """The mapping thread failed, or the system was used after :meth:`LiveSlam.finish`."""

    code = "slam_failed"


@dataclass(frozen=True)
class LiveSummary:
    """What a finished live run produced.

    ``final``: every keyframe relocalized against the final map (the evaluated trajectory);
    ``online``: each inserted frame's pose as emitted. Skip counts: ``skipped_rate`` (over the
    frame-rate cap), ``skipped_busy`` (replaced while the thread was busy), ``skipped_empty``
    (too few features to use).
    """

    system: AceSlam
    online: list[FrameResult]
    final: list[tuple[Keyframe, RelocResult]]
    frames_submitted: int
    skipped_rate: int
    skipped_busy: int
    skipped_empty: int
    wall_s: float

    @property
    def frames_skipped(self) -> int:
        return self.skipped_rate + self.skipped_busy + self.skipped_empty

    @property
    def keyframe_trajectory(self) -> Trajectory:
        return keyframe_trajectory(self.final)

    @property
    def online_trajectory(self) -> Trajectory:
        return poses_from_list([r.timestamp for r in self.online], [r.world_from_cam for r in self.online])

    def training_stats(self) -> dict[str, float | int]:
        """The numbers recorded in the map artifact."""
        return {
            "frames_total": self.frames_submitted,
            "frames_processed": len(self.online),
            "frames_skipped": self.frames_skipped,
            "keyframes": len(self.system.keyframes),
            "map_steps": self.system.map_steps_done,
            "samples": self.system.samples_seen,
            "feature_scale": float(self.system.config.features.scale),
        } | ({} if self.system.depth_correction is None else self.system.depth_correction.to_stats())


def frame_features(
    index: int, timestamp: float, descriptors_ND: np.ndarray, points_cam_N3: np.ndarray, device: torch.device
) -> FrameFeatures:
    """:class:`FrameFeatures` from streamed arrays (descriptors ``(N, D)`` any float dtype, points
    ``(N, 3)`` camera frame, metres). Pixels and colours are not streamed: zero-filled."""
    n = int(descriptors_ND.shape[0])
    if points_cam_N3.shape != (n, 3):
        raise InputError(f"points must be {n} x 3, got {points_cam_N3.shape}")
    return FrameFeatures(
        index=int(index),
        timestamp=float(timestamp),
        descriptors_ND=torch.from_numpy(np.asarray(descriptors_ND, dtype=np.float32)).to(device),
        points_cam_N3=torch.from_numpy(np.asarray(points_cam_N3, dtype=np.float32)).to(device),
        pixels_N2=np.zeros((n, 2), np.float32),
        colors_N3=np.zeros((n, 3), np.uint8),
    )


def warm_up(config: SlamConfig, descriptor_dim: int, device: torch.device, num_features: int = 512) -> float:
    """Run the SLAM code paths once on random features (seconds taken).

    The first bootstrap, map step and RANSAC of a process are several times slower than the next
    ones (lazy kernel and autograd set-up); a server pays this once before its first session so
    the session's first frames are not skipped for it.
    """
    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    desc = rng.standard_normal((num_features, descriptor_dim)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    pts = rng.uniform([-1.0, -1.0, 1.0], [1.0, 1.0, 3.0], (num_features, 3)).astype(np.float32)
    cfg = config.with_overrides(mapping={"bootstrap_steps": 2, "steps_per_cycle": 2})
    with torch.random.fork_rng(devices=[]):
        system = AceSlam(cfg, descriptor_dim, device)
        system.insert(frame_features(0, 0.0, desc, pts, device))
        system.insert(frame_features(1, 1.0, desc, pts, device))
        system.cycle()
    return time.perf_counter() - t0


class LiveSlam:
    """ACE-SLAM on frames pushed one at a time, with its own tracking/mapping thread.

    ``config`` as for :func:`aceslam.slam.runner.run_slam` (its ``mode`` is ignored: always real time);
    ``on_result`` is called on the mapping thread with each inserted frame's result.
    """

    def __init__(
        self,
        config: SlamConfig,
        descriptor_dim: int,
        device: torch.device,
        on_result: ResultFn | None = None,
        name: str = "aceslam-live",
    ) -> None:
        self.config = config
        self.device = device
        with torch.random.fork_rng(devices=[]):  # seeded head init without touching the process's RNG
            torch.manual_seed(config.seed)
            self.system = AceSlam(config, descriptor_dim, device)
        self._loop = SlamLoop(self.system, on_result)
        self._mailbox: Mailbox[FrameFeatures] = Mailbox()
        self._error: BaseException | None = None
        self._last_taken_t = -np.inf
        self._min_interval = 1.0 / config.realtime_max_fps if config.realtime_max_fps > 0 else 0.0
        self._submitted = self._skipped_rate = self._skipped_empty = 0
        self._finished = False
        self._started = time.perf_counter()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    # --- input --------------------------------------------------------------------------------

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the mapping thread, if any."""
        return self._error

    @property
    def skipped(self) -> int:
        """Frames skipped so far (rate cap + busy + too few features)."""
        return self._skipped_rate + self._mailbox.replaced + self._skipped_empty

    def submit(self, feats: FrameFeatures) -> bool:
        """Offer a frame; never blocks. Returns False when it was skipped on arrival (rate cap or
        too few features); a frame accepted here may still be replaced by a newer one."""
        if self._finished:
            raise LiveSlamError("the session is finished")
        if self._error is not None:
            raise LiveSlamError(f"the mapping thread failed: {type(self._error).__name__}: {self._error}")
        self._submitted += 1
        if len(feats) < self.config.ransac.min_inliers:
            self._skipped_empty += 1
            return False
        if feats.timestamp - self._last_taken_t < self._min_interval - RATE_TOLERANCE_S:
            self._skipped_rate += 1
            return False
        self._last_taken_t = feats.timestamp
        self._mailbox.put(feats)
        return True

    # --- the mapping thread -------------------------------------------------------------------

    def _run(self) -> None:
        try:
            self._loop.run_threaded(self._mailbox)
        except BaseException as e:  # reported by submit() and finish()
            log.exception("live SLAM thread failed")
            self._error = e

    # --- the end ------------------------------------------------------------------------------

    def finish(self) -> LiveSummary:
        """Stop taking frames, let the thread end its cycle, finalize the map, relocalize every
        keyframe against it. Raises :class:`LiveSlamError` when no frame was inserted or the thread failed."""
        self._stop()
        if self._error is not None:
            raise LiveSlamError(f"the mapping thread failed: {type(self._error).__name__}: {self._error}")
        if not self.system.initialized:
            raise LiveSlamError("no frame was inserted: there is no map to build")
        done = self._loop.finish(before_finalize=False)  # refit the map to every keyframe
        return LiveSummary(
            system=self.system,
            online=list(self._loop.online),
            final=done.final,
            frames_submitted=self._submitted,
            skipped_rate=self._skipped_rate,
            skipped_busy=self._mailbox.replaced,
            skipped_empty=self._skipped_empty,
            wall_s=time.perf_counter() - self._started,
        )

    def cancel(self) -> None:
        """Stop the thread and drop everything (a session that ended without finishing)."""
        self._stop()

    def _stop(self) -> None:
        self._finished = True
        self._mailbox.close()
        self._thread.join()
