"""A depth sensor's fixed error pattern over the image, as an inverse-depth offset.

Structured-light sensors (Kinect, Xtion) measure disparity; their error at range is mostly a fixed
pattern over the image rather than scatter (docs/experiments.md#depth-and-rotation: on Bonn the
same point's depth seen from two frames disagreed by −3 to +6 cm at 3 m depending on the image
column). An error of constant disparity is one of constant inverse depth, so the corrected
inverse depth is ``1/z + δ(x, y)`` with ``δ`` a quadratic in the normalized image coordinates
``x = X/Z``, ``y = Y/Z``, without a constant term (a constant offset is only weakly observable
from the views themselves; docs/design.md#backend.depth_calibration).
:mod:`aceslam.slam.depth_calibration` fits it; maps carry it so queries from the same sensor
are corrected the same way.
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
_MIN_INVERSE_DEPTH = 1e-3  # a corrected point never goes past 1 km (a wild fit cannot flip it)


def basis_N5(x_N, y_N):
    """The pattern's basis ``(N, 5)`` at normalized image coordinates (numpy or torch alike)."""
    lib = torch if isinstance(x_N, torch.Tensor) else np
    return lib.stack([x_N, y_N, x_N * x_N, x_N * y_N, y_N * y_N], 1)


@dataclass(frozen=True)
class DepthCorrection:
    """``coeffs``: the inverse-depth offset's coefficients (1/m) for :data:`TERMS`."""

    coeffs: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.coeffs) != len(TERMS) or not all(math.isfinite(c) for c in self.coeffs):
            raise InputError(f"a depth correction needs {len(TERMS)} finite coefficients, got {self.coeffs}")

    def offset_N(self, x_N, y_N):
        """The inverse-depth offset (1/m) at normalized image coordinates ``(N,)`` (numpy or torch)."""
        c = self.coeffs
        if isinstance(x_N, torch.Tensor):
            return basis_N5(x_N, y_N) @ torch.tensor(c, dtype=x_N.dtype, device=x_N.device)
        return basis_N5(x_N, y_N) @ np.asarray(c, dtype=np.float64)

    def apply(self, points_N3):
        """Camera points ``(N, 3)`` (metres, numpy or torch, any float dtype) moved along their rays
        to the corrected depth; same type, dtype and device."""
        if len(points_N3) == 0:
            return points_N3
        x, y, z = points_N3[:, 0] / points_N3[:, 2], points_N3[:, 1] / points_N3[:, 2], points_N3[:, 2]
        inv = 1.0 / z + self.offset_N(x, y)
        inv = inv.clamp(min=_MIN_INVERSE_DEPTH) if isinstance(inv, torch.Tensor) else np.maximum(inv, _MIN_INVERSE_DEPTH)
        return points_N3 * ((1.0 / inv) / z)[:, None]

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
