"""Which tracked frames are usable and which become keyframes (paper §3.3, plus moving content).

A frame becomes a keyframe when more than σ seconds passed since the last one or when its inlier
ratio is below λ_min — if it is usable (it relocalized, or tracking has been lost long enough that
its guessed pose is all there is) and its view is not mostly moving content (see
:class:`aceslam.slam.moving.CrowdGate` and ``docs/design.md#keyframes``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aceslam.config import SlamConfig
from aceslam.slam.moving import CrowdGate


@dataclass(frozen=True)
class KeyframeDecision:
    """``usable``: the frame may train the map and be the tracking reference; ``keyframe``: it joins the keyframes."""

    usable: bool
    keyframe: bool


class KeyframePolicy:
    """Keeps the state the decision needs: time of the last keyframe, failures in a row, crowd gate."""

    def __init__(self, config: SlamConfig) -> None:
        self.config = config
        kcfg = config.keyframes
        self._gate = CrowdGate(kcfg.min_static_share, kcfg.wait_max_speed_mps, kcfg.crowd_clear_s)
        self._last_keyframe_t = -np.inf
        self._failures = 0  # consecutive frames that failed to relocalize

    def started(self, timestamp: float) -> None:
        """The first frame (the world frame) is a keyframe by definition."""
        self._last_keyframe_t = timestamp

    def decide(self, timestamp: float, success: bool, inlier_ratio: float, static_share: float) -> KeyframeDecision:
        """Decide on a tracked frame (call once per frame, in order)."""
        kcfg = self.config.keyframes
        self._failures = 0 if success else self._failures + 1
        # a frame that could not be localized must not train the map (its pose is a guess),
        # unless tracking has been lost for a while: then the guess is all there is
        usable = success or self._failures > self.config.tracking.max_consecutive_failures
        since = timestamp - self._last_keyframe_t
        # a view mostly on moving content waits (docs/design.md#keyframes)
        enough_static = static_share >= kcfg.min_static_share or 0 < kcfg.max_wait_s < since
        if kcfg.wait_max_speed_mps > 0 and usable:
            enough_static = self._gate.update(timestamp, static_share) or enough_static
        keyframe = usable and enough_static and (since > kcfg.interval_s or inlier_ratio < kcfg.min_inlier_ratio)
        if usable:
            self._failures = 0
        if keyframe:
            self._last_keyframe_t = timestamp
        return KeyframeDecision(usable, keyframe)

    def remember(self, timestamp: float, world_from_cam: np.ndarray) -> None:
        """Record a usable frame's pose (the crowd gate measures the camera speed from these)."""
        self._gate.remember(timestamp, world_from_cam)
