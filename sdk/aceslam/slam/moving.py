"""Moving content: which tracking keypoints and dense features of a frame lie on things that move.

A tracking keypoint matched to an earlier keyframe is *moved* when, with both frames at their
estimated poses, its two world points lie farther apart than a threshold (a walking person covers
~30 cm in the 0.3 s between a frame and its reference keyframe; a static point moves only by the
depth noise, a few cm at 4 m). A keypoint matched to one that was already moving inherits the flag,
so a person stays flagged while it stands still for a moment. Dense features (the ones that train
the map) are dynamic when moving keypoints outnumber the static matched ones within a 3D radius
around them: the radius is in metres in the camera frame, so the mask stops at the depth edge of
the person instead of bleeding into the wall behind.

:class:`MovingContent` applies these to the frames the system tracks; :class:`CrowdGate` is the
keyframe policy's memory of crowded stretches. All tensors are on the SLAM device; poses are
``world_from_cam`` (4, 4) float64 numpy arrays.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch

from aceslam.config import SlamConfig
from aceslam.geometry import rotation_angle_deg
from aceslam.reloc.heads import SceneHead
from aceslam.slam.frames import Keyframe, to_world
from aceslam.slam.tracker import Tracker
from aceslam.timing import StageTimer


def moved_keypoints(
    points_a_K3: torch.Tensor,
    world_from_a: np.ndarray,
    points_b_M3: torch.Tensor,
    world_from_b: np.ndarray,
    ia: torch.Tensor,
    ib: torch.Tensor,
    threshold_m: float,
) -> torch.Tensor:
    """(K,) bool: keypoints of frame ``a`` matched (``ia`` ↔ ``ib``) to frame ``b`` whose world
    points at the two poses are more than ``threshold_m`` apart. Unmatched keypoints: False."""
    out = torch.zeros(len(points_a_K3), dtype=torch.bool, device=points_a_K3.device)
    if len(ia) == 0:
        return out
    wa = to_world(points_a_K3[ia], world_from_a)
    wb = to_world(points_b_M3[ib], world_from_b)
    out[ia] = (wa - wb).square().sum(-1) > threshold_m**2
    return out


def inherited_flags(flags_b_M: torch.Tensor | None, num_a: int, ia: torch.Tensor, ib: torch.Tensor) -> torch.Tensor:
    """(K,) bool: keypoints of frame ``a`` matched to a flagged keypoint of frame ``b``."""
    out = torch.zeros(num_a, dtype=torch.bool, device=ia.device)
    if flags_b_M is not None and len(ia):
        out[ia] = flags_b_M[ib]
    return out


def static_features(
    points_cam_N3: torch.Tensor,
    keypoints_cam_K3: torch.Tensor,
    moving_K: torch.Tensor,
    matched_K: torch.Tensor,
    radius_m: float,
) -> torch.Tensor | None:
    """(N,) bool, True where a dense feature is static: fewer moving keypoints than static matched
    ones lie within ``radius_m`` of it (camera frame, metres). None when nothing moves (all static)."""
    if not bool(moving_K.any()):
        return None
    # distances to the (few) moving keypoints first; to the static ones only where that matters
    n_moving = (torch.cdist(points_cam_N3, keypoints_cam_K3[moving_K]) < radius_m).sum(1)
    static_N = n_moving == 0
    near = ~static_N
    static_K = matched_K & ~moving_K
    if bool(static_K.any()) and bool(near.any()):
        n_static = (torch.cdist(points_cam_N3[near], keypoints_cam_K3[static_K]) < radius_m).sum(1)
        static_N[near] = n_moving[near] < n_static
    return static_N


class MovingContent:
    """Flags a tracked frame's moving content (``Keyframe.moving_K``, ``moved_K``, ``static_N``).

    Needs tracking keypoints matched to the frame's reference keyframe (``tracker.matches``);
    does nothing when ``config.moving.threshold_m`` is 0 or matching is off.
    """

    def __init__(self, config: SlamConfig, head: SceneHead, tracker: Tracker, timer: StageTimer) -> None:
        self.config, self.head, self.tracker, self.timer = config, head, tracker, timer

    def mark(self, frame: Keyframe, posed: bool, guess_world_from_cam: np.ndarray | None = None) -> None:
        """Before the frame's pose is known (``posed`` False): the keypoints matched to the
        reference's moving ones; once posed, also those whose world point moved since the reference.
        Nothing is marked when the frame is turned from its reference by more than
        ``moving.max_rotation_deg`` at ``guess_world_from_cam`` (its expected pose, the last one)
        and, once posed, at its estimated pose too: one wrong estimate alone must not lift the mask."""
        mcfg = self.config.moving
        a = frame.features
        if mcfg.threshold_m <= 0 or frame.ref is None or self.config.tracking.match_min_similarity >= 1.0:
            return
        ref = frame.ref.features
        if a.track_descriptors_KD is None or ref.track_descriptors_KD is None:
            return
        ref_pose = frame.ref.world_from_cam
        turned = guess_world_from_cam is not None and not self._views_comparable(guess_world_from_cam, ref_pose)
        if turned and (not posed or not self._views_comparable(frame.world_from_cam, ref_pose)):
            frame.moved_K = frame.moving_K = frame.static_N = None
            return
        assert a.track_points_K3 is not None and ref.track_points_K3 is not None
        with self.timer.stage("moving_content"):
            if frame.ref_matches is None:
                frame.ref_matches = self.tracker.matches(a, ref)
            ia, ib = frame.ref_matches
            # one generation only: inherited flags passed on would never be cleared
            moving = inherited_flags(frame.ref.moved_K, len(a.track_points_K3), ia, ib)
            if posed:
                frame.moved_K = moved_keypoints(
                    a.track_points_K3,
                    frame.world_from_cam,
                    ref.track_points_K3,
                    frame.ref.world_from_cam,
                    ia,
                    ib,
                    mcfg.threshold_m,
                )
                moving = moving | frame.moved_K
            matched = torch.zeros_like(moving)
            matched[ia] = True
            frame.moving_K = moving
            frame.static_N = static_features(a.points_cam_N3, a.track_points_K3, moving, matched, mcfg.radius_m)
            if posed and mcfg.map_check:
                self._unmask_mapped(frame)

    def _views_comparable(self, world_from_a: np.ndarray, world_from_b: np.ndarray) -> bool:
        """Whether two views are turned by at most ``moving.max_rotation_deg`` from each other.
        Why: XFeat's descriptors are not rotation invariant; across a larger turn (a fast pan
        while keyframes wait) most mutual matches are wrong, and wrong matches look like motion:
        on fr1/rpy in real time 84–93% of the matches over a turn above 30° were, at ground-truth
        poses, 'moved' (docs/design.md#moving.max_rotation_deg)."""
        limit = self.config.moving.max_rotation_deg
        return limit <= 0 or rotation_angle_deg(world_from_a[:3, :3].T @ world_from_b[:3, :3]) <= limit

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
        with torch.no_grad():
            predicted = self.head(feats.descriptors_ND[masked])
        observed = to_world(feats.points_cam_N3[masked], frame.world_from_cam)
        explained = (predicted - observed).square().sum(-1) < self.config.ransac.inlier_threshold_m**2
        frame.static_N[masked[explained]] = True


class CrowdGate:
    """Whether a view filled with moving content may still become a keyframe because the camera
    was moving fast when the view filled (see ``KeyframeConfig.wait_max_speed_mps``).

    Feed every usable frame to :meth:`update` (its share first, to decide on it) and then to
    :meth:`remember`. The speed is measured once per stretch of crowded views, at its start, from
    the positions before (once people fill the view, tracking may follow them and report their
    speed), and held until the view has been clear for ``clear_s``. A stretch that starts with
    too little history (a map too young to protect) counts as fast until the speed can be measured.
    """

    HISTORY_S = 2.0
    WINDOW_S = 1 / 3  # positions are medians over this window (tracking jitters frame to frame)

    def __init__(self, min_share: float, max_speed_mps: float, clear_s: float) -> None:
        self.min_share, self.max_speed_mps, self.clear_s = min_share, max_speed_mps, clear_s
        self._history: deque[tuple[float, np.ndarray]] = deque()  # (timestamp, position) of usable frames
        self._speed: float | None = None  # camera speed when the current stretch began
        self._unknown = False  # the current stretch began before the speed could be measured
        self._clear_since = np.inf  # when the view last became clear during a stretch

    def update(self, timestamp: float, share: float) -> bool:
        """True when the frame at ``timestamp`` with static ``share`` need not wait."""
        if share < self.min_share:
            if self._speed is None:
                self._speed = self.camera_speed(timestamp)
                self._unknown = self._speed is None
            self._clear_since = np.inf
        elif self._speed is not None or self._unknown:
            self._clear_since = min(self._clear_since, timestamp)
            if timestamp - self._clear_since >= self.clear_s:
                self._speed, self._unknown = None, False
        if self._speed is None:
            return self._unknown
        return self._speed > self.max_speed_mps

    def remember(self, timestamp: float, world_from_cam: np.ndarray) -> None:
        """Record a usable frame's position (keeps the last ``HISTORY_S``)."""
        self._history.append((timestamp, world_from_cam[:3, 3].copy()))
        while self._history[0][0] < timestamp - self.HISTORY_S:
            self._history.popleft()

    def camera_speed(self, timestamp: float) -> float | None:
        """Camera speed (m/s) over the last second (or the history there is, at least 0.3 s): the
        median position of the last ``WINDOW_S`` against that of the window that far earlier.
        None with too little history."""
        if not self._history:
            return None
        t = np.array([h[0] for h in self._history])
        span = min(1.0, timestamp - self.WINDOW_S - t[0])
        if span < 0.3:
            return None
        p = np.stack([h[1] for h in self._history])
        now = p[t >= timestamp - self.WINDOW_S]
        then = p[(t >= timestamp - span - self.WINDOW_S) & (t < timestamp - span)]
        if len(now) == 0 or len(then) == 0:
            return None
        return float(np.linalg.norm(np.median(now, 0) - np.median(then, 0))) / span
