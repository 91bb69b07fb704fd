"""The ACE-SLAM system: tracking by relocalization, keyframes, windowed map optimisation.

One :class:`AceSlam` holds the map (an SCR head), the keyframes with their poses and inlier
ratios, and the optimiser. It is driven from outside (see :mod:`aceslam.slam.runner`):
``insert(features)`` for each frame taken from the stream, ``cycle()`` for one optimisation cycle
(window → relocalize → sample features → ``N_B`` map steps). In real-time mode the runner sets
``poll`` so a cycle lets newly extracted frames in between its sub-steps (PTAM-style
interruption by frame insertion).
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F

from aceslam.config import SlamConfig
from aceslam.slam.moving import CrowdGate, inherited_flags, moved_keypoints, static_features
from aceslam.features.extractors import FrameFeatures
from aceslam.geometry import extrapolate_pose
from aceslam.reloc.heads import SceneHead, build_head
from aceslam.features.matching import mutual_matches
from aceslam.reloc.ransac import RelocResult, ransac_pose
from aceslam.timing import StageTimer
from aceslam.slam.window import feature_counts, select_window

log = logging.getLogger(__name__)


@dataclass
class Keyframe:
    """A frame whose pose is refined and whose features train the map (mutable by design)."""

    features: FrameFeatures
    world_from_cam: np.ndarray
    inlier_ratio: float
    # the keyframe that was newest when this frame came in, and the tracking-keypoint matches to it
    # (indices here, indices there; computed once: descriptors never change)
    ref: "Keyframe | None" = None
    ref_matches: tuple[torch.Tensor, torch.Tensor] | None = None
    # an older keyframe that checks the matches to ``ref`` (moving content disagrees), and the matches to it
    check: "Keyframe | None" = None
    check_matches: tuple[torch.Tensor, torch.Tensor] | None = None
    # moving content (see :mod:`aceslam.slam.moving`): tracking keypoints on it, and the dense
    # features that are static (None: all), which alone are scored and train the map
    moving_K: torch.Tensor | None = None
    moved_K: torch.Tensor | None = None  # those seen moving here (the others inherited the flag)
    static_N: torch.Tensor | None = None

    @property
    def static_share(self) -> float:
        """Share of the dense features not on moving content (1.0 when nothing moves)."""
        n = len(self.features)
        return 1.0 if self.static_N is None or n == 0 else float(self.static_N.sum()) / n


@dataclass(frozen=True)
class FrameResult:
    """What the system emits for a frame as it is inserted (the online pose)."""

    index: int
    timestamp: float
    world_from_cam: np.ndarray
    inlier_ratio: float
    inliers: int
    success: bool
    is_keyframe: bool
    static_share: float = 1.0  # share of the dense features not on moving content


class AceSlam:
    def __init__(self, config: SlamConfig, descriptor_dim: int, device: torch.device) -> None:
        self.config = config
        self.device = device
        self.head: SceneHead = build_head(descriptor_dim, config.head).to(device)
        self.optimizer = _make_optimizer(self.head, config.mapping.learning_rate, device)
        self.keyframes: list[Keyframe] = []
        self.latest: Keyframe | None = None
        self.timer = StageTimer(trace=("cycle",))
        self.rng = np.random.default_rng(config.seed)
        self.generator = torch.Generator(device="cpu").manual_seed(config.seed)
        self.poll: Callable[[], None] | None = None
        self.map_steps_done = 0
        self.samples_seen = 0
        self._last_keyframe_t = -np.inf
        self._failures = 0  # consecutive frames that failed to relocalize
        self._previous: Keyframe | None = None  # the usable frame before ``latest`` (motion model)
        mcfg = config.mapping
        self._crowd = CrowdGate(mcfg.keyframe_min_static_share, mcfg.keyframe_wait_max_speed_mps, mcfg.crowd_clear_s)
        # a window selected and relocalized by another thread (prepare_window), own random streams
        self._prepared: tuple[list[Keyframe], list[bool], list[RelocResult]] | None = None
        self._prepared_lock = threading.Lock()
        self._prep_rng = np.random.default_rng([config.seed, 1])
        self._prep_generator = torch.Generator(device="cpu").manual_seed(config.seed + 1)

    @property
    def initialized(self) -> bool:
        return bool(self.keyframes)

    # --- tracking -----------------------------------------------------------------------------

    def relocalize(
        self,
        feats: FrameFeatures,
        prior_world_from_cam: np.ndarray | None = None,
        generator: torch.Generator | None = None,
        frame: Keyframe | None = None,
        matches: bool = True,
    ) -> RelocResult:
        """Pose of a frame against the current map, from scratch (``prior`` (4, 4) or (P, 4, 4),
        best guess first, joins the hypotheses).
        ``generator``: random stream (default: the system's; another thread passes its own).
        ``frame``: when given, only its static features are scored and, when matching is on (and
        ``matches``), its descriptor matches to its reference keyframe join the map's
        correspondences."""
        cfg = self.config.ransac
        generator = generator or self.generator
        desc, pts = _static(feats, frame)
        if len(desc) > cfg.max_points:  # score a random subset: the MLP pass is the cost
            keep = torch.randperm(len(desc), generator=generator)[: cfg.max_points].to(self.device)
            desc, pts = desc[keep], pts[keep]
        with torch.no_grad():
            world = self.head(desc)
        extra_cam, extra_world = self._reference_correspondences(frame) if matches else (None, None)
        return ransac_pose(pts, world, cfg, generator, prior_world_from_cam, extra_cam, extra_world)

    def inlier_ratio_at(
        self, feats: FrameFeatures, world_from_cam: np.ndarray, generator: torch.Generator | None = None, frame: Keyframe | None = None
    ) -> float:
        """λ of a frame at a fixed pose: the share of (up to ``anchor_ratio_points``) features whose
        map prediction lies within τ of their observed world point. For anchors, whose poses do
        not move: no RANSAC, fewer points (λ to ±3%)."""
        cfg = self.config.ransac
        n = min(cfg.max_points, self.config.mapping.anchor_ratio_points)
        desc, pts = _static(feats, frame)
        if len(desc) > n:
            keep = torch.randperm(len(desc), generator=generator or self.generator)[:n].to(self.device)
            desc, pts = desc[keep], pts[keep]
        if len(desc) == 0:
            return 0.0
        T = torch.as_tensor(world_from_cam, dtype=torch.float32, device=self.device)
        with torch.no_grad():
            err2 = (self.head(desc) - (pts @ T[:3, :3].T + T[:3, 3])).square().sum(-1)
        return float((err2 < cfg.inlier_threshold_m**2).float().mean())

    def _reference_correspondences(self, frame: Keyframe | None) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """``frame``'s matches to its reference keyframe as (camera points, world points at the
        reference's current pose), or (None, None). With a check keyframe, a match is dropped when
        the same keypoint, matched there too, lands on another world point (when enough remain)."""
        mcfg = self.config.mapping
        if frame is None or frame.ref is None or mcfg.match_min_similarity >= 1.0:
            return None, None
        a = frame.features
        if a.track_descriptors_KD is None or frame.ref.features.track_descriptors_KD is None:
            return None, None  # only sub-cell keypoints: matched 8x8 cells bias motion toward zero
        if frame.ref_matches is None:
            frame.ref_matches = self._matches(a, frame.ref.features)
        ia, world = self._matched_world(frame.ref, *frame.ref_matches)
        if frame.moving_K is not None:
            keep = ~frame.moving_K[ia]
            ia, world = ia[keep], world[keep]
        if frame.check is not None and mcfg.match_consistency_m > 0 and frame.check.features.track_descriptors_KD is not None:
            if frame.check_matches is None:
                frame.check_matches = self._matches(a, frame.check.features)
            ja, world_check = self._matched_world(frame.check, *frame.check_matches)
            # frame keypoint -> its world point through the check keyframe (NaN: not matched there)
            through_check = torch.full((len(a.track_descriptors_KD), 3), float("nan"), device=world.device)
            through_check[ja] = world_check
            # dropped only when contradicted: unmatched there (NaN distance) is no evidence
            keep = ~((world - through_check[ia]).square().sum(-1) >= mcfg.match_consistency_m**2)
            if int(keep.sum()) >= mcfg.match_consistency_min:
                ia, world = ia[keep], world[keep]
        return a.track_points_K3[ia], world

    def _matches(self, a: FrameFeatures, b: FrameFeatures) -> tuple[torch.Tensor, torch.Tensor]:
        return mutual_matches(a.track_descriptors_KD, b.track_descriptors_KD, self.config.mapping.match_min_similarity)

    def _matched_world(self, kf: Keyframe, ia: torch.Tensor, ib: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Matched indices in the frame and the matched keypoints of ``kf`` in world coordinates (its current pose)."""
        T = torch.as_tensor(kf.world_from_cam, dtype=torch.float32, device=self.device)
        return ia, kf.features.track_points_K3[ib] @ T[:3, :3].T + T[:3, 3]

    def insert(self, feats: FrameFeatures) -> FrameResult:
        """Take a new frame: relocalize it, decide whether it becomes a keyframe."""
        if not self.initialized:
            return self._bootstrap(feats)
        back = self.config.mapping.match_keyframes_back
        ref = self.keyframes[-min(len(self.keyframes), back)]
        check = self.keyframes[-2 * back] if len(self.keyframes) >= 2 * back else None
        candidate = Keyframe(feats, np.eye(4), 0.0, ref=ref, check=check)
        self._mark_moving(candidate, posed=False)
        with self.timer.stage("relocalize"):
            prior = self.latest.world_from_cam if self.latest is not None else None
            priors = self._tracking_priors(feats.timestamp)
            r = self.relocalize(feats, priors, frame=candidate)
        pose = r.world_from_cam if r.success else prior
        mcfg = self.config.mapping
        self._failures = 0 if r.success else self._failures + 1
        # a frame that could not be localized must not train the map (its pose is a guess),
        # unless tracking has been lost for a while: then the guess is all there is
        usable = r.success or self._failures > mcfg.max_consecutive_failures
        frame = candidate
        frame.world_from_cam, frame.inlier_ratio = pose.copy(), r.inlier_ratio
        if r.success:
            self._mark_moving(frame, posed=True)
        share = frame.static_share
        since = feats.timestamp - self._last_keyframe_t
        # a view mostly on moving content waits (see MappingConfig.keyframe_min_static_share)
        enough_static = share >= mcfg.keyframe_min_static_share or 0 < mcfg.keyframe_max_wait_s < since
        if mcfg.keyframe_wait_max_speed_mps > 0 and usable:
            enough_static = self._crowd.update(feats.timestamp, share) or enough_static
        is_kf = usable and enough_static and (
            since > mcfg.keyframe_interval_s or r.inlier_ratio < mcfg.keyframe_min_inlier_ratio
        )
        if usable:
            self._failures = 0
            self._previous, self.latest = self.latest, frame
            self._crowd.remember(feats.timestamp, pose)
        if is_kf:
            self.keyframes.append(frame)
            self._last_keyframe_t = feats.timestamp
        return FrameResult(feats.index, feats.timestamp, pose.copy(), r.inlier_ratio, r.inliers, r.success, is_kf, share)

    def _mark_moving(self, frame: Keyframe, posed: bool) -> None:
        """Flag ``frame``'s moving content (when on and it has tracking keypoints matched to its
        reference): before its pose is known, the keypoints matched to the reference's moving
        ones; once posed, also those whose world point moved since the reference."""
        mcfg = self.config.mapping
        a = frame.features
        if mcfg.moving_threshold_m <= 0 or frame.ref is None or mcfg.match_min_similarity >= 1.0:
            return
        if a.track_descriptors_KD is None or frame.ref.features.track_descriptors_KD is None:
            return
        with self.timer.stage("moving_content"):
            if frame.ref_matches is None:
                frame.ref_matches = self._matches(a, frame.ref.features)
            ia, ib = frame.ref_matches
            # one generation only: inherited flags passed on would never be cleared
            moving = inherited_flags(frame.ref.moved_K, len(a.track_points_K3), ia, ib)
            if posed:
                frame.moved_K = moved_keypoints(
                    a.track_points_K3, frame.world_from_cam, frame.ref.features.track_points_K3,
                    frame.ref.world_from_cam, ia, ib, mcfg.moving_threshold_m,
                )
                moving = moving | frame.moved_K
            matched = torch.zeros_like(moving)
            matched[ia] = True
            frame.moving_K = moving
            frame.static_N = static_features(a.points_cam_N3, a.track_points_K3, moving, matched, mcfg.moving_radius_m)
            if posed and mcfg.moving_map_check:
                self._unmask_mapped(frame)

    def _unmask_mapped(self, frame: Keyframe) -> None:
        """Mark static again the masked dense features of a posed ``frame`` whose map prediction
        lies within τ of their observed world point: what the map explains did not move (a
        mismatched keypoint on a blurred frame flags static content; a person who walked on is
        no longer where the map may have seen them)."""
        if frame.static_N is None:
            return
        masked = torch.nonzero(~frame.static_N).squeeze(1)
        if len(masked) == 0:
            return
        feats = frame.features
        T = torch.as_tensor(frame.world_from_cam, dtype=torch.float32, device=self.device)
        with torch.no_grad():
            predicted = self.head(feats.descriptors_ND[masked])
        observed = feats.points_cam_N3[masked] @ T[:3, :3].T + T[:3, 3]
        explained = (predicted - observed).square().sum(-1) < self.config.ransac.inlier_threshold_m**2
        frame.static_N[masked[explained]] = True

    def _tracking_priors(self, timestamp: float) -> np.ndarray | None:
        """Pose hypotheses for a new frame, best guess first, (P, 4, 4): the constant-velocity
        prediction from the last two usable frames (when on and they are close in time), then the
        last pose itself."""
        if self.latest is None:
            return None
        last = self.latest.world_from_cam
        prev, mcfg = self._previous, self.config.mapping
        if prev is None or mcfg.motion_model_max_gap_s <= 0:
            return last[None]
        gap = self.latest.features.timestamp - prev.features.timestamp
        if not 0.0 < gap <= mcfg.motion_model_max_gap_s:
            return last[None]
        # clamped: a stream whose timestamps step back must not extrapolate backwards
        ratio = float(np.clip((timestamp - self.latest.features.timestamp) / gap, 0.0, mcfg.motion_model_max_ratio))
        return np.stack([extrapolate_pose(prev.world_from_cam, last, ratio), last])

    def _bootstrap(self, feats: FrameFeatures) -> FrameResult:
        """The first frame defines the world frame; the map is fitted to it before tracking."""
        pose = np.eye(4)
        self.head.set_bounds(feats.points_cam_N3.mean(0))
        kf = Keyframe(feats, pose, 0.0)
        self.keyframes.append(kf)
        self.latest = kf
        self._last_keyframe_t = feats.timestamp
        with self.timer.stage("bootstrap"):
            self._map_steps([kf], self.config.mapping.bootstrap_steps, poll=False)
        return FrameResult(feats.index, feats.timestamp, pose, 1.0, len(feats), True, True)

    # --- mapping ------------------------------------------------------------------------------

    def cycle(self) -> None:
        """One optimisation cycle: sample the window, relocalize it, then ``N_B`` map steps.

        When another thread has prepared the window (:meth:`prepare_window`), its relocalizations
        are applied here instead of being computed.
        """
        if not self.initialized:
            return
        mcfg = self.config.mapping
        with self._prepared_lock:
            prepared, self._prepared = self._prepared, None
        if prepared is None:
            with self.timer.stage("window_select"):
                window, movable = self._select_window(self.rng)
            results: list[RelocResult | None] = [None] * len(window)
        else:
            window, movable, results = prepared
        for kf, may_move, r in zip(window, movable, results):
            if r is None and not may_move:
                with self.timer.stage("window_anchor_ratio"):
                    kf.inlier_ratio = self.inlier_ratio_at(kf.features, kf.world_from_cam, frame=kf)
            else:
                if r is None:
                    with self.timer.stage("window_relocalize"):
                        r = self.relocalize(kf.features, kf.world_from_cam, frame=kf)
                if r.success and may_move:
                    kf.world_from_cam = r.world_from_cam
                kf.inlier_ratio = r.inlier_ratio
            self._poll()
        if self.latest is not None and all(self.latest is not w for w in window):
            window.append(self.latest)  # newer than the prepared window: tracked on insertion
        self._map_steps(window, mcfg.steps_per_cycle, poll=True)

    def prepare_window(self) -> bool:
        """Select and relocalize the next cycle's window now (for a thread with idle time, such
        as real-time extraction between frames). False when one is already waiting."""
        if not self.initialized or self._prepared is not None:
            return False
        with self.timer.stage("window_prepare"):
            window, movable = self._select_window(self._prep_rng)
            results = [
                self.relocalize(kf.features, kf.world_from_cam, self._prep_generator, frame=kf if m else None)
                for kf, m in zip(window, movable)
            ]
        with self._prepared_lock:
            self._prepared = (window, movable, results)
        return True

    def _select_window(self, rng: np.random.Generator) -> tuple[list[Keyframe], list[bool]]:
        """The window (keyframes, then the latest frame) and, per frame, whether its pose may move."""
        mcfg = self.config.mapping
        ratios = np.array([k.inlier_ratio for k in list(self.keyframes)])
        idx = select_window(ratios, mcfg.window_local, mcfg.window_global, mcfg.alpha, rng)
        local = set(idx[-mcfg.window_local :]) if mcfg.window_local > 0 else set()
        window = [self.keyframes[i] for i in idx]
        # the first keyframe defines the world frame: it never moves (else the frame slips
        # with the young map: measured 15 cm in the first frame of a synthetic run)
        movable = [i > 0 and (mcfg.refine_global_poses or i in local) for i in idx]
        latest = self.latest
        if latest is not None and all(latest is not w for w in window):
            window.append(latest)
            movable.append(True)
        return window, movable

    def _map_steps(self, frames: list[Keyframe], steps: int, poll: bool) -> None:
        mcfg = self.config.mapping
        with self.timer.stage("feature_sampling"):
            desc, target = self._sample(frames, mcfg.batch_size * steps)
        for s in range(steps if len(desc) else 0):
            with self.timer.stage("map_step"):
                sl = slice(s * mcfg.batch_size, (s + 1) * mcfg.batch_size)
                self._step(desc[sl], target[sl])
            if poll:
                self._poll()

    def _sample(self, frames: list[Keyframe], total: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Draw ``total`` (descriptor, world target) pairs from ``frames`` with their poses fixed."""
        static = [_static(f.features, f) for f in frames]
        sizes = np.array([len(d) for d, _ in static])
        ratios = np.array([f.inlier_ratio for f in frames])
        counts = feature_counts(sizes, ratios, total, self.config.mapping.beta, self.rng)
        descs, targets = [], []
        for f, (desc_f, pts_f), c in zip(frames, static, counts):
            if c == 0:
                continue
            i = torch.randint(0, len(desc_f), (int(c),), generator=self.generator).to(self.device)
            T = torch.as_tensor(f.world_from_cam, dtype=torch.float32, device=self.device)
            descs.append(desc_f[i])
            targets.append(pts_f[i] @ T[:3, :3].T + T[:3, 3])
        if not descs:  # every feature of the window on moving content
            empty = torch.empty(0, device=self.device)
            return empty.reshape(0, frames[0].features.descriptors_ND.shape[1]), empty.reshape(0, 3)
        desc, target = torch.cat(descs), torch.cat(targets)
        perm = torch.randperm(len(desc), generator=self.generator).to(self.device)
        return desc[perm], target[perm]

    def _step(self, desc_BD: torch.Tensor, target_B3: torch.Tensor) -> None:
        mcfg = self.config.mapping
        pred = self.head(desc_BD)
        if mcfg.loss == "huber":
            loss = F.huber_loss(pred, target_B3, delta=mcfg.huber_delta_m, reduction="sum") / len(pred)
        else:
            loss = (pred - target_B3).square().sum(-1).mean()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.map_steps_done += 1
        self.samples_seen += len(pred)

    def finalize(self) -> int:
        """Refit the map to every keyframe at its current (fixed) pose after the last frame:
        ``final_steps`` map steps in cycles of ``steps_per_cycle`` over all keyframes, the learning
        rate decaying linearly to ``final_lr_ratio`` of its value. The windowed cycles favour new
        keyframes, so older ones are partly forgotten by the map that relocalizes them; this pass
        trains all of them evenly. Returns the steps taken (the optimiser's rate is restored)."""
        mcfg = self.config.mapping
        if not self.initialized or mcfg.final_steps <= 0:
            return 0
        chunks = max(1, int(np.ceil(mcfg.final_steps / mcfg.steps_per_cycle)))
        base = [g["lr"] for g in self.optimizer.param_groups]
        try:
            for c in range(chunks):
                scale = 1.0 - (1.0 - mcfg.final_lr_ratio) * c / max(chunks - 1, 1)
                for g, lr in zip(self.optimizer.param_groups, base):
                    g["lr"] = lr * scale
                self._map_steps(list(self.keyframes), mcfg.steps_per_cycle, poll=False)
        finally:
            for g, lr in zip(self.optimizer.param_groups, base):
                g["lr"] = lr
        return chunks * mcfg.steps_per_cycle

    def _poll(self) -> None:
        if self.poll is not None:
            self.poll()

    # --- evaluation ---------------------------------------------------------------------------

    def final_keyframe_results(self) -> list[tuple[Keyframe, RelocResult]]:
        """Every keyframe relocalized against the final map (the paper's evaluated trajectory)."""
        out = []
        for kf in self.keyframes:
            r = self.relocalize(kf.features, kf.world_from_cam, frame=kf, matches=False)
            out.append((kf, r))
        return out

    def inlier_points(self, kf: Keyframe, world_from_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World coordinates predicted by the map for a keyframe's inlier features, and colours."""
        with torch.no_grad():
            world = self.head(kf.features.descriptors_ND)
        T = torch.as_tensor(world_from_cam, dtype=torch.float32, device=self.device)
        obs = kf.features.points_cam_N3 @ T[:3, :3].T + T[:3, 3]
        mask = (world - obs).square().sum(-1) < self.config.ransac.inlier_threshold_m**2
        if kf.static_N is not None:
            mask &= kf.static_N
        mask = mask.cpu().numpy()
        return world.cpu().numpy()[mask], kf.features.colors_N3[mask]


def _static(feats: FrameFeatures, frame: Keyframe | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Descriptors and camera points of the features not on moving content."""
    if frame is None or frame.static_N is None:
        return feats.descriptors_ND, feats.points_cam_N3
    return feats.descriptors_ND[frame.static_N], feats.points_cam_N3[frame.static_N]


def _make_optimizer(head: torch.nn.Module, lr: float, device: torch.device) -> torch.optim.Optimizer:
    try:  # the fused step is one kernel per parameter group instead of a loop over tensors
        return torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=0.0, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=0.0)
