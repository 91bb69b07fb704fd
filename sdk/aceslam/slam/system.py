"""The ACE-SLAM system: one map, its keyframes, and the stages that act on them.

:class:`AceSlam` composes the stages — :class:`~aceslam.slam.tracker.Tracker` (poses by
relocalization), :class:`~aceslam.slam.moving.MovingContent` (masks),
:class:`~aceslam.slam.keyframes.KeyframePolicy` and :class:`~aceslam.slam.mapper.Mapper` (window,
sampling, steps, finalize) — around the state they share: the map (an SCR head), the keyframes,
the latest frame. It is driven by :class:`~aceslam.slam.loop.SlamLoop`: ``insert(features)`` for
each frame taken from the stream, ``cycle(poll)`` for one optimisation cycle.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Protocol

import numpy as np
import torch

from aceslam.config import QUERY_RAY_ITERATIONS, HeadConfig, SlamConfig
from aceslam.errors import ConfigError
from aceslam.features.extractors import FrameFeatures
from aceslam.io.depth_correction import DepthCorrection
from aceslam.reloc.heads import SceneHead, build_head
from aceslam.reloc.ransac import RelocResult
from aceslam.slam.backend import BackendResult, PoseGraphBackend
from aceslam.slam.drift import LiveGraph
from aceslam.slam.drift_worker import LiveGraphProcess
from aceslam.slam.frames import FrameResult, Keyframe
from aceslam.slam.keyframes import KeyframePolicy
from aceslam.slam.mapper import Mapper, PollFn, StepsFn, _no_poll
from aceslam.slam.moving import MovingContent
from aceslam.slam.tracker import Tracker
from aceslam.timing import StageTimer

log = logging.getLogger(__name__)


class PoseSource(Protocol):
    """Where the poses the map trains on come from. ``moves_poses``: may window relocalization move them."""

    moves_poses: bool

    def pose(self, feats: FrameFeatures, tracked_world_from_cam: np.ndarray) -> np.ndarray:
        """The (4, 4) pose a usable frame keeps, given the one tracking found."""
        ...


class TrackedPoses:
    """The default: a frame keeps the pose tracking gave it, and the mapper may refine it."""

    moves_poses = True

    def pose(self, feats: FrameFeatures, tracked_world_from_cam: np.ndarray) -> np.ndarray:
        return tracked_world_from_cam


class AceSlam:
    """State and stages of one SLAM run. ``timer`` records per-stage times (the loop's);
    ``poses`` (default :class:`TrackedPoses`) decides the poses the map trains on."""

    def __init__(
        self,
        config: SlamConfig,
        descriptor_dim: int,
        device: torch.device,
        timer: StageTimer | None = None,
        poses: PoseSource | None = None,
    ) -> None:
        self.config = config
        self.device = device
        self.timer = timer if timer is not None else StageTimer(trace=("cycle",))
        self.poses: PoseSource = poses if poses is not None else TrackedPoses()
        self.head: SceneHead = build_head(descriptor_dim, config.head).to(device)
        rng = np.random.default_rng(config.seed)
        generator = torch.Generator(device="cpu").manual_seed(config.seed)
        self.tracker = Tracker(config, self.head, generator)
        # the keyframes against the final map: a query's refinement, on the map's closest points
        # (same random stream; docs/design.md#finalize.refine_threshold_m)
        final_ransac = {"ray_iterations": QUERY_RAY_ITERATIONS, "map_refine_threshold_m": config.finalize.refine_threshold_m}
        final_config = config.with_overrides(ransac=final_ransac)
        self.final_tracker = Tracker(final_config, self.head, generator)
        self.moving = MovingContent(config, self.head, self.tracker, self.timer)
        self.policy = KeyframePolicy(config)
        self.mapper = Mapper(config, self.head, self.tracker, self.timer, rng, generator, self.poses.moves_poses)
        self.backend = PoseGraphBackend(config.backend, config.ransac, config.tracking.match_min_similarity, config.seed)
        # never on fixed poses (the oracle's ground truth): there is no drift to remove
        live = config.backend.live and config.backend.enabled and self.poses.moves_poses
        self.live_graph: LiveGraph | None = None
        if live and config.backend.live_process:
            self.live_graph = LiveGraphProcess(
                self.backend, config.backend, config.ransac, config.tracking.match_min_similarity, config.seed
            )
        elif live:
            self.live_graph = LiveGraph(self.backend, config.backend)
        self.keyframes: list[Keyframe] = []
        self.latest: Keyframe | None = None
        self.previous: Keyframe | None = None  # the usable frame before ``latest`` (motion model)
        # the depth's fixed pattern the pose graph found; the keyframes' points carry it (maps record it)
        self.depth_correction: DepthCorrection | None = None

    def replace_head(self, head: SceneHead) -> None:
        """Make ``head`` the map from now on, for every part that predicts with it or trains it (a
        fresh optimiser): e.g. a bigger head refitted from scratch on the finished keyframes.
        ConfigError when it reads descriptors of another size than the extractor's."""
        if head.descriptor_dim != self.head.descriptor_dim:
            raise ConfigError(
                f"the new head reads {head.descriptor_dim}-d descriptors, the extractor gives {self.head.descriptor_dim}"
            )
        self.head = self.tracker.head = self.final_tracker.head = self.moving.head = head
        self.mapper.replace_head(head)

    @property
    def initialized(self) -> bool:
        return bool(self.keyframes)

    @property
    def map_steps_done(self) -> int:
        return self.mapper.steps_done

    @property
    def samples_seen(self) -> int:
        return self.mapper.samples_seen

    def insert(self, feats: FrameFeatures) -> FrameResult:
        """Take a new frame: relocalize it, mask its moving content, decide whether it becomes a keyframe."""
        if not self.initialized:
            return self._bootstrap(feats)
        back = self.config.tracking.match_keyframes_back
        ref = self.keyframes[-min(len(self.keyframes), back)]
        check = self.keyframes[-2 * back] if len(self.keyframes) >= 2 * back else None
        frame = Keyframe(feats, np.eye(4), 0.0, ref=ref, check=check)
        prior = self.latest.world_from_cam if self.latest is not None else None
        self.moving.mark(frame, posed=False, guess_world_from_cam=prior)
        with self.timer.stage("relocalize"):
            priors = self.tracker.priors(self.latest, self.previous, feats.timestamp)
            r = self.tracker.relocalize(feats, priors, frame=frame)
        pose = r.world_from_cam if r.success else prior
        assert pose is not None  # initialized: there is a latest frame
        frame.world_from_cam, frame.inlier_ratio = pose.copy(), r.inlier_ratio
        if r.success:
            self.moving.mark(frame, posed=True, guess_world_from_cam=prior)
        share = frame.static_share
        decision = self.policy.decide(feats.timestamp, r.success, r.inlier_ratio, share)
        if decision.usable:
            self.previous, self.latest = self.latest, frame
            self.policy.remember(feats.timestamp, pose)
            frame.world_from_cam = self.poses.pose(feats, frame.world_from_cam)
        if decision.keyframe:
            self.keyframes.append(frame)
        static_N = None if frame.static_N is None else frame.static_N.detach().cpu().numpy().copy()
        if self.live_graph is None or not r.success:
            emitted = pose.copy()
        else:
            with self.timer.stage("live_emit"):
                emitted = self.live_graph.emit(self.keyframes, frame)
        return FrameResult(
            feats.index,
            feats.timestamp,
            emitted,
            r.inlier_ratio,
            r.inliers,
            r.success,
            decision.keyframe,
            share,
            feats.pixels_N2 if static_N is not None else None,
            static_N,
        )

    def _bootstrap(self, feats: FrameFeatures) -> FrameResult:
        """The first frame defines the world frame; the map is fitted to it before tracking."""
        pose = np.eye(4)
        self.head.set_bounds(feats.points_cam_N3.mean(0))
        kf = Keyframe(feats, self.poses.pose(feats, pose), 0.0)
        self.keyframes.append(kf)
        self.latest = kf
        self.policy.started(feats.timestamp)
        with self.timer.stage("bootstrap"):
            self.mapper.map_steps([kf], self.config.mapping.bootstrap_steps)
        return FrameResult(feats.index, feats.timestamp, pose, 1.0, len(feats), True, True)

    def cycle(self, poll: PollFn = _no_poll) -> None:
        """One optimisation cycle (see :meth:`Mapper.cycle`), then the live graph's share when it
        is on (:mod:`aceslam.slam.drift`); ``poll`` runs between their sub-steps."""
        if not self.initialized:
            return
        self.mapper.cycle(self.keyframes, self.latest, poll)
        if self.live_graph is not None:
            with self.timer.stage("live_graph_edges"):
                self.live_graph.compute_edges(self.keyframes, self.config.backend.live_edges_per_cycle, poll)
            with self.timer.stage("live_graph_solve"):
                self.live_graph.solve_if_due(self.keyframes)

    def prepare_window(self) -> bool:
        """Select and relocalize the next window now, from another thread (see :meth:`Mapper.prepare_window`)."""
        return self.mapper.prepare_window(self.keyframes, self.latest)

    def idle_work(self, prepare_window: bool) -> bool:
        """Work for another thread's idle time (real-time extraction between frames): the next
        window when ``prepare_window`` and none waits, else one live-graph edge. False: nothing to do."""
        if prepare_window and self.prepare_window():
            return True
        if not self.has_idle_edges:
            return False
        assert self.live_graph is not None
        with self.timer.stage("live_graph_edges_idle"):
            return self.live_graph.compute_edges(self.keyframes, 1) > 0

    @property
    def has_idle_edges(self) -> bool:
        """Whether another thread's idle time should compute live-graph edges (in this process)."""
        return self.live_graph is not None and self.live_graph.computes_here

    def end_stream(self) -> None:
        """The last frame came in: the live graph takes no more keyframes (its process, if any, stops)."""
        if self.live_graph is not None:
            self.live_graph.close()

    def correct_poses(self) -> BackendResult | None:
        """Remove drift from the keyframe poses with the pose graph (see :mod:`aceslam.slam.backend`);
        None when it is off, the poses are fixed (ground truth), or there is no loop edge."""
        if not (self.config.backend.enabled and self.poses.moves_poses):
            return None
        result = self.backend.optimize(self.keyframes)
        if result is not None and result.depth is not None:
            self.depth_correction = result.depth.correction
        return result

    def finalize(self, progress: StepsFn | None = None) -> int:
        """Refit the map to every keyframe (see :meth:`Mapper.finalize`); returns the steps taken.
        With ``finalize.head_hidden`` the refit trains a new, wider head from scratch instead of
        the streamed one (docs/design.md#finalize.head_hidden)."""
        fcfg = self.config.finalize
        if fcfg.head_hidden and fcfg.total_steps(len(self.keyframes)) > 0:
            self.replace_head(self.new_head(dataclasses.replace(self.config.head, hidden=fcfg.head_hidden)))
        return self.mapper.finalize(self.keyframes, progress)

    def new_head(self, config: HeadConfig) -> SceneHead:
        """An untrained head of ``config``, centred where the current one is, for :meth:`replace_head`;
        seeded from the SLAM ``seed`` without touching the process's random stream."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.config.seed + 3)
            head = build_head(self.head.descriptor_dim, config).to(self.device)
        head.set_bounds(self.head.centre_3)
        return head

    def relocalize(self, feats: FrameFeatures, prior_world_from_cam: np.ndarray | None = None) -> RelocResult:
        """Pose of any frame against the current map (no matches, all features)."""
        return self.tracker.relocalize(feats, prior_world_from_cam)

    def final_keyframe_results(self) -> list[tuple[Keyframe, RelocResult]]:
        """Every keyframe relocalized against the final map (the paper's evaluated trajectory)."""
        relocalize = self.final_tracker.relocalize
        return [(kf, relocalize(kf.features, kf.world_from_cam, frame=kf, matches=False)) for kf in self.keyframes]

    def inlier_points(self, kf: Keyframe, world_from_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points ``(M, 3)`` the map predicts for a keyframe's static inlier features, and their colours ``(M, 3)`` uint8."""
        with torch.no_grad():
            world = self.head(kf.features.descriptors_ND)
        T = torch.as_tensor(world_from_cam, dtype=torch.float32, device=self.device)
        obs = kf.features.points_cam_N3 @ T[:3, :3].T + T[:3, 3]
        mask = (world - obs).square().sum(-1) < self.config.ransac.inlier_threshold_m**2
        if kf.static_N is not None:
            mask &= kf.static_N
        keep = mask.cpu().numpy()
        return world.cpu().numpy()[keep], kf.features.colors_N3[keep]
