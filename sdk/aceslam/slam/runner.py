"""Running ACE-SLAM over a sequence, in strict real time or offline.

``realtime``: frames become available at their timestamps by the wall clock. An extraction
thread takes the newest available frame whenever it is free (frames that arrived meanwhile are
skipped), decodes it, extracts features and hands them over through a one-slot mailbox (an
unconsumed frame is replaced: skipped, as with a live camera). The tracking/mapping thread runs
optimisation cycles, interrupted between their sub-steps to insert the newest frame.

``offline``: every frame, in order, with a fixed number of cycles after each: deterministic for a
given seed (the synchronous mode used by tests).
"""

from __future__ import annotations

import logging
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np
import torch

from aceslam.config import SlamConfig
from aceslam.device import resolve_device
from aceslam.errors import SequenceError
from aceslam.features.extractors import Extractor, FrameFeatures, build_extractor
from aceslam.reloc.ransac import RelocResult
from aceslam.io.sequence import RGBDSequence
from aceslam.slam.system import AceSlam, FrameResult, Keyframe
from aceslam.timing import StageTimer
from aceslam.io.trajectory import Trajectory, poses_from_list

log = logging.getLogger(__name__)

ProgressFn = Callable[[int, int], None]  # (frames of the sequence passed, total)


@dataclass
class SlamRun:
    """Everything a run produced. ``final`` = keyframes relocalized against the final map."""

    config: SlamConfig
    device: str
    system: AceSlam
    extractor: Extractor
    online: list[FrameResult]
    final: list[tuple[Keyframe, RelocResult]]
    frames_total: int
    wall_s: float
    sequence_s: float
    timer: StageTimer
    skipped_in_mailbox: int = 0
    extra: dict = field(default_factory=dict)
    # keyframes relocalized right after the last frame, before the map was finalized (the paper's
    # protocol; None when finalization is off), and the seconds finalization took (not in wall_s)
    final_before_finalize: list[tuple[Keyframe, RelocResult]] | None = None
    finalize_s: float = 0.0

    @property
    def frames_processed(self) -> int:
        return len(self.online)

    @property
    def rt_factor(self) -> float:
        return self.sequence_s / self.wall_s if self.wall_s > 0 else 0.0

    @property
    def fps_equivalent(self) -> float:
        return self.frames_total / self.wall_s if self.wall_s > 0 else 0.0

    @property
    def online_trajectory(self) -> Trajectory:
        return poses_from_list([r.timestamp for r in self.online], [r.world_from_cam for r in self.online])

    @property
    def keyframe_trajectory(self) -> Trajectory:
        return keyframe_trajectory(self.final)

    @property
    def keyframe_trajectory_before_finalize(self) -> Trajectory | None:
        return None if self.final_before_finalize is None else keyframe_trajectory(self.final_before_finalize)


def keyframe_trajectory(final: list[tuple[Keyframe, RelocResult]]) -> Trajectory:
    """Keyframes relocalized against the final map (their last pose where that failed)."""
    return poses_from_list(
        [kf.features.timestamp for kf, _ in final],
        [r.world_from_cam if r.success else kf.world_from_cam for kf, r in final],
    )


class Mailbox:
    """One-slot handover of frames to the tracking/mapping thread.

    A newer item replaces an unconsumed one (counted in ``replaced``: a skipped frame). Used by
    the real-time runner and by :mod:`aceslam.slam.live`.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: FrameFeatures | None = None
        self.closed = False
        self.replaced = 0
        self.error: BaseException | None = None

    def put(self, item: FrameFeatures) -> None:
        with self._cond:
            if self._item is not None:
                self.replaced += 1
            self._item = item
            self._cond.notify()

    def close(self, error: BaseException | None = None) -> None:
        with self._cond:
            self.closed = True
            self.error = error
            self._cond.notify()

    def take(self, timeout: float | None = None) -> FrameFeatures | None:
        with self._cond:
            if self._item is None and timeout and not self.closed:
                self._cond.wait(timeout)
            item, self._item = self._item, None
            return item

    @property
    def drained(self) -> bool:
        with self._cond:
            return self.closed and self._item is None


@contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def run_slam(sequence: RGBDSequence, config: SlamConfig, progress: ProgressFn | None = None) -> SlamRun:
    """Run ACE-SLAM on ``sequence`` with ``config`` (mode, device, seed inside)."""
    if len(sequence) == 0:
        raise SequenceError(f"sequence {sequence.name!r} has no frames")
    device = resolve_device(config.device)
    torch.manual_seed(config.seed)
    extractor = build_extractor(config.features, device)
    system = AceSlam(config, extractor.descriptor_dim, device)
    timer = system.timer
    extractor.timer = timer
    # two cores: one for extraction, one for tracking/mapping; on CUDA the CPU work is light
    all_threads = max(1, torch.get_num_threads())
    threads = 1 if config.mode == "realtime" else all_threads
    with _torch_threads(threads):
        if config.mode == "realtime":
            online, wall, replaced = _run_realtime(sequence, extractor, system, timer, progress)
        else:
            online, wall, replaced = _run_offline(sequence, extractor, system, timer, progress)
    # after the stream nothing else runs: finalizing takes every thread (map step with 2 threads
    # instead of 1 on this CPU, B = 256: grid 8 1.94 → 1.47 ms, grid 16 4.14 → 2.96 ms)
    with _torch_threads(all_threads):
        before, finalize_s = None, 0.0
        stream_steps, stream_samples = system.map_steps_done, system.samples_seen
        if config.mapping.final_steps > 0:
            with timer.stage("final_relocalize"):
                before = system.final_keyframe_results()
            t0 = time.perf_counter()
            with timer.stage("finalize"):
                system.finalize()
            finalize_s = time.perf_counter() - t0
        with timer.stage("final_relocalize"):
            final = system.final_keyframe_results()
    return SlamRun(
        config=config,
        device=str(device),
        system=system,
        extractor=extractor,
        online=online,
        final=final,
        frames_total=len(sequence),
        wall_s=wall,
        sequence_s=sequence.duration_s,
        timer=timer,
        skipped_in_mailbox=replaced,
        # while frames came in; finalize's steps on top
        extra={"map_steps": stream_steps, "samples": stream_samples, "final_steps": system.map_steps_done - stream_steps},
        final_before_finalize=before,
        finalize_s=finalize_s,
    )


def _extract(sequence: RGBDSequence, extractor: Extractor, i: int, timer: StageTimer) -> FrameFeatures:
    with timer.stage("decode"):
        frame = sequence.frame(i)
    with timer.stage("features"):
        return extractor.extract(frame, sequence.intrinsics)


def _run_offline(sequence, extractor, system, timer, progress):
    online: list[FrameResult] = []
    cycles = system.config.mapping.offline_cycles_per_frame
    t0 = time.perf_counter()
    for i in range(len(sequence)):
        online.append(system.insert(_extract(sequence, extractor, i, timer)))
        for _ in range(cycles):
            with timer.stage("cycle"):
                system.cycle()
        if progress:
            progress(i + 1, len(sequence))
    return online, time.perf_counter() - t0, 0


def _run_realtime(sequence, extractor, system, timer, progress):
    stamps = np.asarray(sequence.timestamps_F, dtype=np.float64)
    rel = stamps - stamps[0]
    mailbox = Mailbox()
    online: list[FrameResult] = []
    start = time.perf_counter()

    max_fps = system.config.realtime_max_fps
    min_interval = 1.0 / max_fps if max_fps > 0 else 0.0
    use_idle_time = system.config.realtime_async_window

    def camera_and_extraction() -> None:
        last, last_taken_at = -1, -np.inf
        # this thread's own intra-op threads (OpenMP keeps the count per calling thread)
        torch.set_num_threads(max(1, system.config.features.num_threads))
        try:
            while last < len(rel) - 1:
                now = time.perf_counter() - start
                if now - last_taken_at < min_interval and rel[-1] > now:
                    if not (use_idle_time and system.prepare_window()):
                        time.sleep(min_interval - (now - last_taken_at))
                    continue
                newest = int(np.searchsorted(rel, now, side="right")) - 1
                if newest <= last:
                    if not (use_idle_time and system.prepare_window()):
                        time.sleep(max(0.0, min(rel[last + 1] - now, 0.05)))
                    continue
                last_taken_at = now
                mailbox.put(_extract(sequence, extractor, newest, timer))
                last = newest
                if progress:
                    progress(newest + 1, len(rel))
        except BaseException as e:  # surfaced in the main thread
            mailbox.close(e)
            return
        mailbox.close()

    def insert_pending() -> None:
        item = mailbox.take()
        if item is not None:
            online.append(system.insert(item))

    worker = threading.Thread(target=camera_and_extraction, name="aceslam-extraction", daemon=True)
    worker.start()
    system.poll = insert_pending
    try:
        while not mailbox.drained:
            item = mailbox.take(timeout=None if system.initialized else 0.01)
            if item is not None:
                online.append(system.insert(item))
            elif system.initialized:
                with timer.stage("cycle"):
                    system.cycle()
    finally:
        system.poll = None
        worker.join()
    wall = time.perf_counter() - start
    if mailbox.error is not None:
        raise mailbox.error
    return online, wall, mailbox.replaced
