"""The one tracking/mapping loop: insertions, optimisation cycles, finalize.

Every way of running the system goes through :class:`SlamLoop`: the offline runner (each frame,
then a fixed number of cycles), the real-time runner and the server's live sessions (frames
handed over through a one-slot :class:`Mailbox` by another thread; cycles run whenever no frame
waits and let new frames in between their sub-steps, PTAM-style). The loop owns the poll hook
and records every inserted frame's result.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Generic, TypeVar

from aceslam.features.extractors import FrameFeatures
from aceslam.reloc.ransac import RelocResult
from aceslam.slam.backend import BackendResult
from aceslam.slam.frames import FrameResult, Keyframe
from aceslam.slam.mapper import StepsFn
from aceslam.slam.system import AceSlam

log = logging.getLogger(__name__)

ResultFn = Callable[[FrameResult], None]
T = TypeVar("T")
#: how long the idle loop waits for the first frame before checking again (seconds)
BOOTSTRAP_POLL_S = 0.01


class Mailbox(Generic[T]):
    """One-slot handover between threads (frames to the loop's thread, decoded frames to extraction).

    A newer item replaces an unconsumed one (counted in ``replaced``: a skipped frame).
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: T | None = None
        self.closed = False
        self.replaced = 0
        self.error: BaseException | None = None

    def put(self, item: T) -> None:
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

    def take(self, timeout: float | None = None) -> T | None:
        """The item, waiting up to ``timeout`` s for one (None or 0: do not wait)."""
        with self._cond:
            if self._item is None and timeout and not self.closed:
                self._cond.wait(timeout)
            item, self._item = self._item, None
            return item

    @property
    def drained(self) -> bool:
        with self._cond:
            return self.closed and self._item is None


@dataclass(frozen=True)
class Finished:
    """What :meth:`SlamLoop.finish` produced.

    ``final``: every keyframe relocalized against the final map (the evaluated trajectory);
    ``before_finalize``: the same right after the last frame, before finalizing (the paper's
    protocol; None when not asked for or finalizing is off); ``finalize_s``: seconds finalizing
    took; ``stream_steps`` / ``stream_samples``: map steps and samples while frames came in;
    ``backend``: what the keyframe pose graph did before finalizing (None: not run).
    """

    final: list[tuple[Keyframe, RelocResult]]
    before_finalize: list[tuple[Keyframe, RelocResult]] | None
    finalize_s: float
    stream_steps: int
    stream_samples: int
    backend: BackendResult | None = None


class SlamLoop:
    """Drives one :class:`AceSlam`. ``on_result`` gets each inserted frame's result (on the loop's thread)."""

    def __init__(self, system: AceSlam, on_result: ResultFn | None = None) -> None:
        self.system = system
        self.timer = system.timer
        self.online: list[FrameResult] = []
        self._on_result = on_result
        self._mailbox: Mailbox[FrameFeatures] | None = None

    def insert(self, feats: FrameFeatures) -> FrameResult:
        result = self.system.insert(feats)
        self.online.append(result)
        if self._on_result is not None:
            self._on_result(result)
        return result

    def cycle(self) -> None:
        """One optimisation cycle; in :meth:`run_threaded` a waiting frame is inserted between its sub-steps."""
        with self.timer.stage("cycle"):
            self.system.cycle(self._insert_pending)

    def run_offline(self, frames: Iterable[FrameFeatures], cycles_per_frame: int) -> None:
        """Each frame in order, then ``cycles_per_frame`` cycles: deterministic for a seed."""
        for feats in frames:
            self.insert(feats)
            for _ in range(cycles_per_frame):
                self.cycle()

    def run_threaded(self, mailbox: Mailbox[FrameFeatures]) -> None:
        """Insert frames from ``mailbox`` as they come and cycle while none waits, until it is
        closed and drained (call on the loop's own thread)."""
        self._mailbox = mailbox
        try:
            while not mailbox.drained:
                item = mailbox.take(timeout=None if self.system.initialized else BOOTSTRAP_POLL_S)
                if item is not None:
                    self.insert(item)
                elif self.system.initialized:
                    self.cycle()
        finally:
            self._mailbox = None

    def _insert_pending(self) -> None:
        item = self._mailbox.take() if self._mailbox is not None else None
        if item is not None:
            self.insert(item)

    def finish(self, before_finalize: bool = True, finalize_progress: StepsFn | None = None) -> Finished:
        """After the last frame: optionally relocalize the keyframes (``before_finalize``), refit
        the map to every keyframe (``finalize.steps``; ``finalize_progress(done, total)``), then
        relocalize every keyframe against the final map."""
        system = self.system
        system.end_stream()
        stream_steps, stream_samples = system.map_steps_done, system.samples_seen
        before, finalize_s, backend = None, 0.0, None
        if system.config.finalize.steps > 0:  # the pose graph only with a refit on its poses
            if before_finalize:
                with self.timer.stage("final_relocalize"):
                    before = system.final_keyframe_results()
            with self.timer.stage("pose_graph"):
                backend = system.correct_poses()
            t0 = time.perf_counter()
            with self.timer.stage("finalize"):
                system.finalize(finalize_progress)
            finalize_s = time.perf_counter() - t0
        with self.timer.stage("final_relocalize"):
            final = system.final_keyframe_results()
        return Finished(final, before, finalize_s, stream_steps, stream_samples, backend)
