"""Camera model and RGB-D frame containers.

Conventions (DESIGN.md §5): OpenCV camera axes (x right, y down, z forward), metres, poses are
``world_from_cam`` 4×4 matrices. Depth images here are always float32 metres with 0 = invalid.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from aceslam.errors import InputError


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels, with optional OpenCV distortion ``(k1, k2, p1, p2, k3)``."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        vals = (self.fx, self.fy, self.cx, self.cy, *self.dist)
        if self.width <= 0 or self.height <= 0 or not np.all(np.isfinite(vals)):
            raise InputError(f"invalid intrinsics: {self}")
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(f"focal lengths must be positive: fx={self.fx} fy={self.fy}")
        if len(self.dist) not in (0, 4, 5):
            raise InputError(f"distortion needs 0, 4 or 5 coefficients, got {len(self.dist)}")

    @property
    def K_33(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64)

    @property
    def has_distortion(self) -> bool:
        return any(abs(d) > 0.0 for d in self.dist)

    def scaled(self, scale: float) -> Intrinsics:
        """Intrinsics of the same camera at ``scale`` × the resolution (pixel-centre convention)."""
        return Intrinsics(
            width=int(round(self.width * scale)),
            height=int(round(self.height * scale)),
            fx=self.fx * scale,
            fy=self.fy * scale,
            cx=(self.cx + 0.5) * scale - 0.5,
            cy=(self.cy + 0.5) * scale - 0.5,
            dist=self.dist,
        )


@dataclass(frozen=True)
class RGBDFrame:
    """One colour + depth pair.

    ``rgb_HW3``: uint8 RGB. ``depth_HW``: float32 metres, 0 where invalid. ``timestamp`` in seconds.
    """

    index: int
    timestamp: float
    rgb_HW3: np.ndarray
    depth_HW: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        rgb, depth = self.rgb_HW3, self.depth_HW
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise InputError(f"rgb must be HxWx3 uint8, got {rgb.shape} {rgb.dtype}")
        if depth.ndim != 2 or depth.shape != rgb.shape[:2]:
            raise InputError(f"depth {depth.shape} does not match rgb {rgb.shape[:2]}")
        if depth.dtype != np.float32:
            raise InputError(f"depth must be float32 metres, got {depth.dtype}")
