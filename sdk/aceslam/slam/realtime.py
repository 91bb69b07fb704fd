"""Strict real time with a pose for every camera frame: camera, extraction and SLAM threads.

Three threads share the CPU:

* the **camera** thread takes every frame when it arrives (its timestamp on the wall clock),
  decodes it and poses it at once by flow from the newest SLAM-tracked frame
  (:class:`~aceslam.slam.flow.FlowTracker`, a few ms), then offers it to extraction;
* the **extraction** thread turns the newest offered frame into features (~100 ms on a CPU core;
  frames offered meanwhile are replaced, at most ``realtime_max_fps`` are taken);
* the **SLAM loop** (its own thread) tracks those against the map and maps in between; each
  frame it tracks becomes the flow tracker's next reference.

So every frame gets a pose within milliseconds of arriving (unless flow fails: "no pose" is
recorded), and the frames SLAM takes get a second, map-tracked pose later.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from aceslam.features.extractors import FrameFeatures
from aceslam.io.camera import RGBDFrame
from aceslam.io.sequence import RGBDSequence
from aceslam.slam.flow import FlowTracker, to_gray
from aceslam.slam.frames import FrameResult
from aceslam.slam.loop import Mailbox, SlamLoop

log = logging.getLogger(__name__)

#: decoded frames kept for the flow tracker's next reference (the SLAM loop answers within ~10)
REFERENCE_RING = 32


@dataclass(frozen=True)
class CameraPose:
    """The pose a frame got when it arrived (``index``: its place in the stream): ``world_from_cam`` (4×4, metres; None = no pose),
    ``latency_ms`` from its arrival on the wall clock to the pose, and where it came from
    (``"flow"``, or ``"none"`` before SLAM has a first pose or when flow fails)."""

    index: int
    timestamp: float
    world_from_cam: np.ndarray | None
    latency_ms: float
    source: str


CameraPoseFn = Callable[[CameraPose], None]


class CameraRate:
    """The camera thread's state: the flow tracker, recent frames, and every frame's pose.

    ``on_pose(CameraPose)`` is called for each frame on the camera thread, right after its pose
    (keep it cheap: the next frame waits)."""

    def __init__(self, tracker: FlowTracker | None, on_pose: CameraPoseFn | None = None) -> None:
        self.tracker = tracker
        self.on_pose = on_pose
        self.poses: list[CameraPose] = []
        # frames SLAM was given, by timestamp: grey image and tracking keypoints (K, 3) camera metres
        self._recent: OrderedDict[float, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._pending: FrameResult | None = None
        self._lock = threading.Lock()

    def on_slam_result(self, result: FrameResult) -> None:
        """From the SLAM loop's thread: a tracked frame becomes the next flow reference."""
        if result.success:
            with self._lock:
                self._pending = result

    def remember(self, timestamp: float, gray_HW: np.ndarray, features: FrameFeatures) -> None:
        """From the extraction thread: a frame SLAM will track, kept to become a flow reference."""
        if features.track_points_K3 is None:
            return
        points = features.track_points_K3.detach().to("cpu", torch.float64).numpy()
        with self._lock:
            self._recent[timestamp] = (gray_HW, points)
            while len(self._recent) > REFERENCE_RING:
                self._recent.popitem(last=False)

    def pose(self, timestamp: float, gray_HW: np.ndarray, arrival: float) -> CameraPose:
        """Pose a just-decoded frame (grey uint8; ``arrival``: its perf_counter arrival time)."""
        if self.tracker is None:
            return self._record(timestamp, None, arrival, "none")
        with self._lock:
            ref, self._pending = self._pending, None
            kept = None if ref is None else self._recent.get(ref.timestamp)
        if ref is not None and kept is not None:
            self.tracker.set_reference(kept[0], kept[1], ref.world_from_cam, ref.timestamp)
        if not self.tracker.has_reference:
            return self._record(timestamp, None, arrival, "none")
        r = self.tracker.track(gray_HW, timestamp)
        return self._record(timestamp, r.world_from_cam, arrival, "flow" if r.success else "none")

    def _record(self, timestamp: float, pose: np.ndarray | None, arrival: float, source: str) -> CameraPose:
        p = CameraPose(len(self.poses), timestamp, pose, (time.perf_counter() - arrival) * 1000, source)
        self.poses.append(p)
        if self.on_pose is not None:
            self.on_pose(p)
        return p


def _be_nicer(increment: int) -> None:
    """Lower this thread's CPU priority (Linux: per thread; elsewhere a no-op). Why: the camera
    thread must pose each frame within a frame interval, while extraction and mapping only lose
    throughput when they wait; raising one's own niceness needs no privileges."""
    if increment <= 0 or not hasattr(os, "setpriority"):
        return
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + increment))
    except OSError as e:  # e.g. a sandbox without setpriority: run at equal priority
        log.debug("cannot lower thread priority: %s", e)


def run_camera_rate(
    sequence: RGBDSequence,
    loop: SlamLoop,
    camera: CameraRate,
    extract: Callable[[RGBDFrame], FrameFeatures],
    progress: Callable[[int, int], None] | None,
) -> tuple[float, int, int]:
    """Stream ``sequence`` on the wall clock; returns (wall seconds, frames replaced before
    extraction or SLAM took them, frames the camera thread was too late to decode)."""
    config = loop.system.config
    stamps = np.asarray(sequence.timestamps_F, dtype=np.float64)
    rel = stamps - stamps[0]
    mailbox: Mailbox[FrameFeatures] = Mailbox()
    slot: Mailbox[tuple[RGBDFrame, np.ndarray]] = Mailbox()  # the newest decoded frame, for extraction
    min_interval = 1.0 / config.realtime_max_fps if config.realtime_max_fps > 0 else 0.0
    counts = {"camera_late": 0}
    start = time.perf_counter()

    def camera_thread() -> None:
        last_offered = -np.inf
        i = 0
        try:
            while i < len(rel) and not slot.closed:  # closed early: the SLAM thread failed
                now = time.perf_counter() - start
                if now < rel[i]:
                    time.sleep(min(rel[i] - now, 0.05))
                    continue
                newest = int(np.searchsorted(rel, now, side="right")) - 1
                counts["camera_late"] += newest - i  # frames whose time passed while we were busy
                i = newest
                if rel[i] - last_offered >= min_interval or i == len(rel) - 1:  # offered to SLAM
                    frame = sequence.frame(i)
                    gray = to_gray(frame.rgb_HW3)
                    camera.pose(frame.timestamp, gray, start + rel[i])
                    slot.put((frame, gray))
                    last_offered = rel[i]
                else:  # flow needs the grey image only
                    camera.pose(float(stamps[i]), sequence.gray(i), start + rel[i])
                if progress:
                    progress(i + 1, len(rel))
                i += 1
        except BaseException as e:  # surfaced in the main thread
            mailbox.close(e)
        finally:
            slot.close()

    def extraction_thread() -> None:
        torch.set_num_threads(max(1, config.features.num_threads))  # per calling thread (OpenMP)
        _be_nicer(config.flow.worker_nice)
        # idle: prepare the next mapping window, compute live-graph edges
        idle_work = config.realtime_async_window or loop.system.has_idle_edges
        try:
            while not slot.drained:
                item = slot.take(0.005 if idle_work else 0.05)
                if item is not None:
                    features = extract(item[0])
                    camera.remember(features.timestamp, item[1], features)
                    mailbox.put(features)
                elif idle_work:
                    loop.system.idle_work(config.realtime_async_window)
        except BaseException as e:
            mailbox.close(e)
            return
        if mailbox.error is None:
            mailbox.close()

    def slam_thread() -> None:
        torch.set_num_threads(1)
        _be_nicer(config.flow.worker_nice)
        try:
            loop.run_threaded(mailbox)
        except BaseException as e:
            mailbox.close(e)
        finally:
            slot.close()

    threads = [
        threading.Thread(target=camera_thread, name="aceslam-camera", daemon=True),
        threading.Thread(target=extraction_thread, name="aceslam-extraction", daemon=True),
        threading.Thread(target=slam_thread, name="aceslam-slam", daemon=True),
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - start
    if mailbox.error is not None:
        raise mailbox.error
    return wall, mailbox.replaced, counts["camera_late"]
