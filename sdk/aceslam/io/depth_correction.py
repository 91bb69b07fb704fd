"""A depth sensor's fixed error pattern over the image, as a depth scale.

Structured-light sensors (Kinect, Xtion) err at range mostly by a fixed pattern over the image
rather than scatter (docs/experiments.md#depth-and-rotation: on Bonn the same point's depth seen
from two frames disagreed by −3 to +6 cm at 3 m depending on the image column). The corrected
depth is ``z · exp(m(x, y))`` with ``m`` a quadratic in the normalized image coordinates
``x = X/Z``, ``y = Y/Z``, without a constant term (a constant is a uniform scale of the room,
not observable from the views themselves); ``exp`` so that corrections compose by adding their
coefficients. A scale, not an inverse-depth offset (a fixed disparity error): on whole Bonn the
offset's fit made the graph worse where the static points are far, the scale's did not
(docs/design.md#backend.depth_calibration). :mod:`aceslam.slam.depth_calibration` fits it; maps
carry it so queries from the same sensor are corrected the same way.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np
import torch

from aceslam.errors import InputError

TERMS = ("x", "y", "xx", "xy", "yy")  # the basis, in the order of ``coeffs``
STATS_PREFIX = "depth_correction_"  # how maps record the coefficients in ``training_stats``
_MAX_LOG_SCALE = 0.5  # a correction never scales a depth by more than e^±0.5 (a wild fit stays bounded)


def basis_N5(x_N, y_N):
    """The pattern's basis ``(N, 5)`` at normalized image coordinates (numpy or torch alike)."""
    lib = torch if isinstance(x_N, torch.Tensor) else np
    return lib.stack([x_N, y_N, x_N * x_N, x_N * y_N, y_N * y_N], 1)


@dataclass(frozen=True)
class DepthCorrection:
    """``coeffs``: the log depth scale's coefficients for :data:`TERMS` (dimensionless)."""

    coeffs: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.coeffs) != len(TERMS) or not all(math.isfinite(c) for c in self.coeffs):
            raise InputError(f"a depth correction needs {len(TERMS)} finite coefficients, got {self.coeffs}")

    def log_scale_N(self, x_N, y_N):
        """The log depth scale at normalized image coordinates ``(N,)`` (numpy or torch)."""
        c = self.coeffs
        if isinstance(x_N, torch.Tensor):
            return basis_N5(x_N, y_N) @ torch.tensor(c, dtype=x_N.dtype, device=x_N.device)
        return basis_N5(x_N, y_N) @ np.asarray(c, dtype=np.float64)

    def apply(self, points_N3):
        """Camera points ``(N, 3)`` (metres, numpy or torch, any float dtype) moved along their rays
        to the corrected depth; same type, dtype and device."""
        if len(points_N3) == 0:
            return points_N3
        m = self.log_scale_N(points_N3[:, 0] / points_N3[:, 2], points_N3[:, 1] / points_N3[:, 2])
        if isinstance(m, torch.Tensor):
            return points_N3 * m.clamp(-_MAX_LOG_SCALE, _MAX_LOG_SCALE).exp()[:, None]
        return points_N3 * np.exp(np.clip(m, -_MAX_LOG_SCALE, _MAX_LOG_SCALE))[:, None]

    def applied_to(self, feats):
        """A :class:`~aceslam.features.extractors.FrameFeatures` with its camera points corrected."""
        track = feats.track_points_K3
        return replace(
            feats, points_cam_N3=self.apply(feats.points_cam_N3), track_points_K3=None if track is None else self.apply(track)
        )

    def to_stats(self) -> dict[str, float]:
        """The coefficients as ``training_stats`` entries of a map."""
        return {STATS_PREFIX + t: float(c) for t, c in zip(TERMS, self.coeffs)}

    @classmethod
    def from_stats(cls, stats: Mapping[str, int | float]) -> DepthCorrection | None:
        """The correction a map recorded (None: none; a partial record is an error)."""
        keys = [STATS_PREFIX + t for t in TERMS]
        present = [k in stats for k in keys]
        if not any(present):
            return None
        if not all(present):
            raise InputError(f"the map records only part of its depth correction: {[k for k in keys if k in stats]}")
        return cls(tuple(float(stats[k]) for k in keys))
