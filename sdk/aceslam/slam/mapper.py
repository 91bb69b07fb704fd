"""Map optimisation (paper §3.3): the window, its relocalization, feature sampling, map steps.

One cycle: select a window (newest W_L keyframes, W_G sampled older ones, the latest frame),
relocalize it against the map (λ refreshed; poses moved where allowed), sample ``B · N_B``
features with poses fixed and take ``N_B`` minibatch steps. The cost per cycle is constant.
:meth:`Mapper.finalize` refits the map to every keyframe after the last frame.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F

from aceslam.config import SlamConfig
from aceslam.reloc.heads import SceneHead
from aceslam.reloc.ransac import RelocResult
from aceslam.slam.frames import Keyframe, static_part, to_world
from aceslam.slam.tracker import Tracker
from aceslam.slam.window import feature_counts, select_window
from aceslam.timing import StageTimer

PollFn = Callable[[], None]  # called between a cycle's sub-steps (lets new frames in)
StepsFn = Callable[[int, int], None]  # (map steps done, total) during finalize


def _no_poll() -> None:
    pass


class Mapper:
    """Trains ``head`` (shared with the tracker) on windows of keyframes.

    ``rng`` / ``generator`` are the system's random streams (shared with the tracker, in one order:
    a run is deterministic for a seed). ``moves_poses``: False keeps every pose where it was put
    (window relocalization then only refreshes λ: the oracle benchmark's ground-truth poses).
    """

    def __init__(
        self,
        config: SlamConfig,
        head: SceneHead,
        tracker: Tracker,
        timer: StageTimer,
        rng: np.random.Generator,
        generator: torch.Generator,
        moves_poses: bool = True,
    ) -> None:
        self.config, self.head, self.tracker, self.timer = config, head, tracker, timer
        self.rng, self.generator = rng, generator
        self.moves_poses = moves_poses
        self.optimizer = _make_optimizer(head, config.mapping.learning_rate)
        self.steps_done = 0
        self.samples_seen = 0
        # a window selected and relocalized by another thread (prepare_window), own random streams
        self._prepared: tuple[list[Keyframe], list[bool], list[RelocResult]] | None = None
        self._prepared_lock = threading.Lock()
        self._prep_rng = np.random.default_rng([config.seed, 1])
        self._prep_generator = torch.Generator(device="cpu").manual_seed(config.seed + 1)

    def replace_head(self, head: SceneHead) -> None:
        """Train ``head`` from now on, with a fresh optimiser (the old one's moments belong to the old head)."""
        self.head = head
        self.optimizer = _make_optimizer(head, self.config.mapping.learning_rate)

    def cycle(self, keyframes: list[Keyframe], latest: Keyframe | None, poll: PollFn = _no_poll) -> None:
        """One optimisation cycle. When another thread has prepared the window
        (:meth:`prepare_window`), its relocalizations are applied here instead of being computed."""
        with self._prepared_lock:
            prepared, self._prepared = self._prepared, None
        if prepared is None:
            with self.timer.stage("window_select"):
                window, movable = self._select_window(keyframes, latest, self.rng)
            results: list[RelocResult | None] = [None] * len(window)
        else:
            window, movable, prepared_results = prepared
            results = list(prepared_results)
        for kf, may_move, r in zip(window, movable, results):
            if r is None and not may_move:
                with self.timer.stage("window_anchor_ratio"):
                    kf.inlier_ratio = self.tracker.inlier_ratio_at(kf.features, kf.world_from_cam, frame=kf)
            else:
                if r is None:
                    with self.timer.stage("window_relocalize"):
                        r = self.tracker.relocalize(kf.features, kf.world_from_cam, frame=kf)
                if r.success and may_move and self.moves_poses:
                    kf.world_from_cam = r.world_from_cam
                kf.inlier_ratio = r.inlier_ratio
            poll()
        if latest is not None and all(latest is not w for w in window):
            window.append(latest)  # newer than the prepared window: tracked on insertion
        self.map_steps(window, self.config.mapping.steps_per_cycle, poll)

    def prepare_window(self, keyframes: list[Keyframe], latest: Keyframe | None) -> bool:
        """Select and relocalize the next cycle's window now (for a thread with idle time, such
        as real-time extraction between frames). False when one is already waiting."""
        if not keyframes or self._prepared is not None:
            return False
        with self.timer.stage("window_prepare"):
            window, movable = self._select_window(keyframes, latest, self._prep_rng)
            results = [
                self.tracker.relocalize(kf.features, kf.world_from_cam, self._prep_generator, frame=kf if m else None)
                for kf, m in zip(window, movable)
            ]
        with self._prepared_lock:
            self._prepared = (window, movable, results)
        return True

    def _select_window(
        self, keyframes: list[Keyframe], latest: Keyframe | None, rng: np.random.Generator
    ) -> tuple[list[Keyframe], list[bool]]:
        """The window (keyframes, then the latest frame) and, per frame, whether its pose may move."""
        mcfg = self.config.mapping
        ratios = np.array([k.inlier_ratio for k in list(keyframes)])
        idx = select_window(ratios, mcfg.window_local, mcfg.window_global, mcfg.alpha, rng)
        local = set(idx[-mcfg.window_local :]) if mcfg.window_local > 0 else set()
        window = [keyframes[i] for i in idx]
        # the first keyframe defines the world frame: it never moves (else the frame slips
        # with the young map: measured 15 cm in the first frame of a synthetic run)
        movable = [i > 0 and (mcfg.refine_global_poses or i in local) for i in idx]
        if latest is not None and all(latest is not w for w in window):
            window.append(latest)
            movable.append(True)
        return window, movable

    def map_steps(self, frames: list[Keyframe], steps: int, poll: PollFn = _no_poll, batch_size: int = 0) -> None:
        """``steps`` minibatch steps of ``batch_size`` (0: the mapping's) features sampled from
        ``frames`` at their fixed poses."""
        batch = batch_size or self.config.mapping.batch_size
        with self.timer.stage("feature_sampling"):
            desc, target = self._sample(frames, batch * steps)
        for s in range(steps if len(desc) else 0):
            with self.timer.stage("map_step"):
                sl = slice(s * batch, (s + 1) * batch)
                self._step(desc[sl], target[sl])
            poll()

    def finalize(self, keyframes: list[Keyframe], progress: StepsFn | None = None) -> int:
        """Refit the map to every keyframe at its current (fixed) pose after the last frame:
        ``finalize.total_steps(len(keyframes))`` map steps in cycles of ``steps_per_cycle`` over
        all keyframes, the learning rate decaying linearly to ``finalize.lr_ratio`` of its value.
        The windowed cycles favour new keyframes, so older ones are partly forgotten by the map
        that relocalizes them; this pass trains all of them evenly. Returns the steps taken (the
        optimiser's rate is restored)."""
        fcfg, per_cycle = self.config.finalize, self.config.mapping.steps_per_cycle
        total = fcfg.total_steps(len(keyframes))
        if total <= 0:
            return 0
        chunks = max(1, int(np.ceil(total / per_cycle)))
        base = [g["lr"] for g in self.optimizer.param_groups]
        try:
            for c in range(chunks):
                scale = 1.0 - (1.0 - fcfg.lr_ratio) * c / max(chunks - 1, 1)
                for g, lr in zip(self.optimizer.param_groups, base):
                    g["lr"] = lr * scale
                self.map_steps(list(keyframes), per_cycle, batch_size=fcfg.batch_size)
                if progress is not None:
                    progress((c + 1) * per_cycle, chunks * per_cycle)
        finally:
            for g, lr in zip(self.optimizer.param_groups, base):
                g["lr"] = lr
        return chunks * per_cycle

    def _sample(self, frames: list[Keyframe], total: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Draw ``total`` (descriptor ``(D,)``, world target ``(3,)``) pairs from ``frames`` with their poses fixed."""
        static = [static_part(f.features, f) for f in frames]
        sizes = np.array([len(d) for d, _ in static])
        ratios = np.array([f.inlier_ratio for f in frames])
        counts = feature_counts(sizes, ratios, total, self.config.mapping.beta, self.rng)
        descs, targets = [], []
        for f, (desc_f, pts_f), c in zip(frames, static, counts):
            if c == 0:
                continue
            i = torch.randint(0, len(desc_f), (int(c),), generator=self.generator).to(desc_f.device)
            descs.append(desc_f[i])
            targets.append(to_world(pts_f[i], f.world_from_cam))
        if not descs:  # every feature of the window on moving content
            dim = frames[0].features.descriptors_ND.shape[1]
            device = frames[0].features.descriptors_ND.device
            return torch.empty(0, dim, device=device), torch.empty(0, 3, device=device)
        desc, target = torch.cat(descs), torch.cat(targets)
        perm = torch.randperm(len(desc), generator=self.generator).to(desc.device)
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
        self.steps_done += 1
        self.samples_seen += len(pred)


def _make_optimizer(head: torch.nn.Module, lr: float) -> torch.optim.Optimizer:
    try:  # the fused step is one kernel per parameter group instead of a loop over tensors
        return torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=0.0, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=0.0)
