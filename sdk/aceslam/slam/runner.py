"""Running ACE-SLAM over a sequence, in strict real time or offline.

``realtime``: frames arrive at their timestamps by the wall clock. A camera thread decodes each
one and poses it at once by flow from the newest SLAM-tracked frame; an extraction thread turns
the newest frame it is offered into features; a tracking/mapping thread inserts them
and runs optimisation cycles in between (see :mod:`aceslam.slam.realtime`).

``offline``: every frame, in order, with a fixed number of cycles after each: deterministic for a
given seed (the synchronous mode used by tests).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field

import torch

from aceslam.config import SlamConfig
from aceslam.device import cpu_threads, resolve_device
from aceslam.errors import SequenceError
from aceslam.features.extractors import Extractor, FrameFeatures, build_extractor
from aceslam.io.camera import RGBDFrame
from aceslam.io.sequence import RGBDSequence
from aceslam.io.trajectory import Trajectory, poses_from_list
from aceslam.reloc.ransac import RelocResult
from aceslam.slam.flow import FlowTracker
from aceslam.slam.frames import FrameResult, Keyframe, keyframe_trajectory
from aceslam.slam.loop import ResultFn, SlamLoop
from aceslam.slam.mapper import StepsFn
from aceslam.slam.realtime import CameraPose, CameraPoseFn, CameraRate, run_camera_rate
from aceslam.slam.system import AceSlam, PoseSource
from aceslam.timing import StageTimer

__all__ = ["SlamRun", "keyframe_trajectory", "run_slam"]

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
    # real time: the pose each camera frame got when it arrived (empty offline), and the frames
    # whose arrival passed while the camera thread was still busy with an earlier one
    camera_poses: list[CameraPose] = field(default_factory=list)
    camera_late: int = 0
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
    def camera_trajectory(self) -> Trajectory:
        """Real time: each frame's pose as it arrived (flow), the frames that got one."""
        posed = [(p.timestamp, p.world_from_cam) for p in self.camera_poses if p.world_from_cam is not None]
        return poses_from_list([t for t, _ in posed], [pose for _, pose in posed])

    @property
    def posed_trajectory(self) -> Trajectory:
        """Every frame that got a pose: the one it got on arrival, else (no arrival pose) SLAM's,
        which came 0.1–0.3 s later. Why the arrival pose first: it is the one an app drew the frame
        with, and the trajectory was no worse for it (docs/experiments.md#arrival-poses)."""
        best = {r.timestamp: r.world_from_cam for r in self.online}  # failed ones: the last pose, as tracked
        best |= {p.timestamp: p.world_from_cam for p in self.camera_poses if p.world_from_cam is not None}
        stamps = sorted(best)
        return poses_from_list(stamps, [best[t] for t in stamps])

    @property
    def keyframe_trajectory(self) -> Trajectory:
        return keyframe_trajectory(self.final)

    @property
    def keyframe_trajectory_before_finalize(self) -> Trajectory | None:
        return None if self.final_before_finalize is None else keyframe_trajectory(self.final_before_finalize)


@contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def run_slam(
    sequence: RGBDSequence,
    config: SlamConfig,
    progress: ProgressFn | None = None,
    finalize_progress: StepsFn | None = None,
    poses: PoseSource | None = None,
    on_result: ResultFn | None = None,
    on_camera_pose: CameraPoseFn | None = None,
) -> SlamRun:
    """Run ACE-SLAM on ``sequence`` with ``config`` (mode, device, seed inside).

    ``progress(frames passed, total)`` while frames come in; ``finalize_progress(steps done, total)``
    while the map is finalized; ``poses``: where the trained-on poses come from (default: tracking);
    ``on_result(FrameResult)`` for each inserted frame, on the tracking/mapping thread (keep it cheap);
    ``on_camera_pose(CameraPose)`` in real time for every camera frame, on the camera thread.
    """
    if len(sequence) == 0:
        raise SequenceError(f"sequence {sequence.name!r} has no frames")
    device = resolve_device(config.device)
    torch.manual_seed(config.seed)
    timer = StageTimer(trace=("cycle",))
    extractor = build_extractor(config.features, device, timer)
    system = AceSlam(config, extractor.descriptor_dim, device, timer=timer, poses=poses)
    realtime = config.mode == "realtime"
    tracker = FlowTracker(config.flow, sequence.intrinsics) if realtime and config.flow.enabled else None
    camera = CameraRate(tracker, on_camera_pose)
    loop = SlamLoop(system, _both(camera.on_slam_result, on_result) if realtime else on_result)
    # real time: one core for extraction, one for tracking/mapping; offline: the CPUs free now
    threads = 1 if config.mode == "realtime" else cpu_threads(config.cpu_threads)
    log.info("%s run on %s with %d torch thread(s)", config.mode, device, threads)
    with _torch_threads(config.features.num_threads if realtime else threads):  # as extraction will run
        extractor.prepare(sequence.intrinsics)
    with _torch_threads(threads):
        late = 0
        if realtime:
            wall, replaced, late = run_camera_rate(
                sequence, loop, camera, lambda frame: _features(frame, sequence, extractor, timer), progress
            )
        else:
            wall, replaced = _run_offline(sequence, extractor, loop, progress)
    # after the stream nothing else of ours runs: finalizing takes every free CPU (map step with 2
    # threads instead of 1 on this CPU, B = 256: grid 8 1.94 → 1.47 ms, grid 16 4.14 → 2.96 ms)
    with _torch_threads(cpu_threads(config.cpu_threads)):
        done = loop.finish(before_finalize=True, finalize_progress=finalize_progress)
    return SlamRun(
        config=config,
        device=str(device),
        system=system,
        extractor=extractor,
        online=loop.online,
        final=done.final,
        frames_total=len(sequence),
        wall_s=wall,
        sequence_s=sequence.duration_s,
        timer=timer,
        skipped_in_mailbox=replaced,
        # while frames came in; finalize's steps on top
        extra={
            "map_steps": done.stream_steps,
            "samples": done.stream_samples,
            "final_steps": system.map_steps_done - done.stream_steps,
            "pose_graph": None if done.backend is None else asdict(done.backend),
            "live_graph": None if system.live_graph is None else system.live_graph.summary(),
        },
        final_before_finalize=done.before_finalize,
        finalize_s=done.finalize_s,
        camera_poses=camera.poses,
        camera_late=late,
    )


def _both(first: ResultFn, second: ResultFn | None) -> ResultFn:
    def both(result: FrameResult) -> None:
        first(result)
        if second is not None:
            second(result)

    return both


def _features(frame: RGBDFrame, sequence: RGBDSequence, extractor: Extractor, timer: StageTimer) -> FrameFeatures:
    with timer.stage("features"):
        return extractor.extract(frame, sequence.intrinsics)


def _extract(sequence: RGBDSequence, extractor: Extractor, i: int, timer: StageTimer) -> FrameFeatures:
    with timer.stage("decode"):
        frame = sequence.frame(i)
    return _features(frame, sequence, extractor, timer)


def _run_offline(sequence: RGBDSequence, extractor: Extractor, loop: SlamLoop, progress: ProgressFn | None) -> tuple[float, int]:
    def frames() -> Iterator[FrameFeatures]:
        for i in range(len(sequence)):
            if i and progress:
                progress(i, len(sequence))
            yield _extract(sequence, extractor, i, loop.timer)
        if progress:
            progress(len(sequence), len(sequence))

    t0 = time.perf_counter()
    loop.run_offline(frames(), loop.system.config.mapping.offline_cycles_per_frame)
    return time.perf_counter() - t0, 0
