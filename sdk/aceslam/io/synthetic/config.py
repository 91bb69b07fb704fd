"""The synthetic scene's settings: :class:`SyntheticConfig`, the named :func:`preset` configs, constants."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from aceslam.errors import ConfigError

TRAJECTORIES = ("orbit", "sweep", "random")
PERSON_HALF_3 = (0.25, 0.85, 0.2)  # the moving object: half shoulder width, height, depth (m)
CLEARANCE_M = 0.5  # minimum distance from the camera to any object, at all times
LEVELS = 3  # mip levels
RNG_POSES, RNG_PERSON, RNG_OBJECTS, RNG_TEXTURES, RNG_NOISE, RNG_WALKERS = range(6)  # independent streams


@dataclass(frozen=True)
class SyntheticConfig:
    """Scene, camera path and sensor of a synthetic sequence (world frame: :mod:`aceslam.io.synthetic`).

    ``trajectory``: ``orbit`` (handheld walk around the room looking at its centre), ``sweep``
    (rotations in place, like TUM fr1/rpy) or ``random`` (smooth random walk); ``motion_scale``
    scales its speed. ``depth_noise_m``: Gaussian depth sigma at 1 m, growing as z². ``depth_max_m``
    > 0 invalidates farther depth. ``jpeg_quality`` > 0 round-trips colour through JPEG.
    ``texel_m``: texture resolution on the surfaces (~27 MB of textures at 4 mm for the default room).
    """

    seed: int = 0
    num_frames: int = 300
    fps: float = 30.0
    width: int = 640
    height: int = 480
    fx: float = 525.0
    fy: float = 525.0
    room_size_m: tuple[float, float, float] = (5.0, 3.0, 4.0)
    num_objects: int = 6
    moving_object: bool = False
    walkers: int = 0  # more people, each crossing the view 0.8–1.8 m in front of the camera
    trajectory: str = "orbit"
    motion_scale: float = 1.0
    depth_noise_m: float = 0.0
    depth_max_m: float = 0.0
    jpeg_quality: int = 0
    texel_m: float = 0.004

    def __post_init__(self) -> None:
        room = tuple(self.room_size_m)
        checks = [
            (isinstance(self.seed, (int, np.integer)) and self.seed >= 0, "seed must be an int >= 0"),
            (self.num_frames >= 1 and self.fps > 0, "need num_frames >= 1 and fps > 0"),
            (min(self.width, self.height) >= 8 and min(self.fx, self.fy) > 0, "need width, height >= 8, fx, fy > 0"),
            (len(room) == 3 and min(room) >= 2.5 and max(room) <= 20, "room_size_m needs 3 sizes in [2.5, 20] m"),
            (self.trajectory in TRAJECTORIES, f"trajectory must be one of {TRAJECTORIES}"),
            (0 <= self.num_objects <= 50 and 0 < self.motion_scale <= 10, "need num_objects in [0, 50], motion_scale in (0, 10]"),
            (0 <= self.walkers <= 20, "walkers must be in [0, 20]"),
            (min(self.depth_noise_m, self.depth_max_m) >= 0, "depth_noise_m and depth_max_m must be >= 0"),
            (
                0 <= self.jpeg_quality <= 100 and 0.001 <= self.texel_m <= 0.05,
                "need jpeg_quality in [0, 100], texel_m in [0.001, 0.05] m",
            ),
        ]
        bad = [msg for ok, msg in checks if not ok]
        if bad:
            raise ConfigError("invalid SyntheticConfig: " + "; ".join(bad))


def preset(name: str, **overrides) -> SyntheticConfig:
    """Named configs (``overrides`` replace fields): ``demo`` (static orbit, 300 frames),
    ``dynamic`` (the demo room plus a walking person), ``crowd`` (the demo room at 0.35× the
    camera's speed, the person and 6 walkers crossing close in front: views filled by people for
    seconds at a time), ``sweep`` (rotations in place), ``tiny``
    (30 frames at 160×120, intrinsics scaled, 1 cm texels: for tests)."""
    presets = {
        "demo": SyntheticConfig(),
        "dynamic": SyntheticConfig(moving_object=True),
        "crowd": SyntheticConfig(moving_object=True, walkers=6, motion_scale=0.35),
        "sweep": SyntheticConfig(trajectory="sweep"),
        "tiny": SyntheticConfig(num_frames=30, width=160, height=120, fx=131.25, fy=131.25, texel_m=0.01),
    }
    if name not in presets:
        raise ConfigError(f"unknown synthetic preset {name!r}; choose from {sorted(presets)}")
    return replace(presets[name], **overrides)
