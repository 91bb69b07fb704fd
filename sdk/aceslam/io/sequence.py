"""The RGB-D sequence interface every source implements (recorded files, the synthetic generator)."""

from __future__ import annotations

from abc import ABC, abstractmethod

import cv2
import numpy as np

from aceslam.io.camera import Intrinsics, RGBDFrame
from aceslam.io.trajectory import Trajectory


class RGBDSequence(ABC):
    """A finite, random-access RGB-D stream with known intrinsics.

    ``timestamps_F`` are seconds (increasing). ``frame(i)`` decodes frame ``i`` on demand, so a
    real-time consumer pays the decode cost only for the frames it takes. ``ground_truth`` is the
    camera trajectory (``world_from_cam``) when known, else None.
    """

    name: str = "sequence"

    @property
    @abstractmethod
    def intrinsics(self) -> Intrinsics: ...

    @property
    @abstractmethod
    def timestamps_F(self) -> np.ndarray: ...

    @abstractmethod
    def frame(self, i: int) -> RGBDFrame: ...

    def gray(self, i: int) -> np.ndarray:
        """Frame ``i``'s colour as uint8 grey ``(H, W)`` (readers override it to skip the depth)."""
        return cv2.cvtColor(self.frame(i).rgb_HW3, cv2.COLOR_RGB2GRAY)

    @property
    def ground_truth(self) -> Trajectory | None:
        return None

    def __len__(self) -> int:
        return len(self.timestamps_F)

    @property
    def duration_s(self) -> float:
        """Duration of the stream, one nominal frame interval included (the paper's convention)."""
        t = self.timestamps_F
        if len(t) < 2:
            return 0.0
        return float(t[-1] - t[0] + (t[-1] - t[0]) / (len(t) - 1))


class LoadedSequence(RGBDSequence):
    """A sequence whose intrinsics, timestamps and ground truth are read once, up front (every
    file-backed reader): subclasses set ``_intrinsics``, ``_stamps`` and ``_gt`` and implement ``frame``."""

    _intrinsics: Intrinsics
    _stamps: np.ndarray
    _gt: Trajectory | None = None

    @property
    def intrinsics(self) -> Intrinsics:
        return self._intrinsics

    @property
    def timestamps_F(self) -> np.ndarray:
        return self._stamps

    @property
    def ground_truth(self) -> Trajectory | None:
        return self._gt
