"""Synthetic RGB-D sequences: a textured room with boxes, ray cast in numpy on the CPU.

The embedded default scene for the demo and the tests. World frame: metres, y **up**, the room
spans ``x ∈ [-X/2, X/2]``, ``y ∈ [0, Y]`` (floor at 0), ``z ∈ [-Z/2, Z/2]``. Poses are
``world_from_cam`` with OpenCV camera axes. Every face carries its own procedural texture, fixed in
world space (``texel_m`` per texel, 3 mip levels, Lambertian shading baked in). Frames are rendered
on demand and are a pure function of ``(config, index)``; depth is the camera-frame z of the hit.

Modules: ``config`` (:class:`SyntheticConfig`, :func:`preset`, constants), ``camera_paths``
(orbit, sweep, random walk), ``scene`` (boxes, object placement, the walking person's lane),
``textures`` (procedural textures, the atlas), ``raycast`` (room and box intersection) and
``sequence`` (:class:`SyntheticSequence`, which renders a frame from all of them). Bad settings
raise :class:`~aceslam.errors.ConfigError`, a bad frame index :class:`~aceslam.errors.InputError`.
"""

from __future__ import annotations

from aceslam.io.synthetic.config import CLEARANCE_M, PERSON_HALF_3, TRAJECTORIES, SyntheticConfig, preset
from aceslam.io.synthetic.scene import Box
from aceslam.io.synthetic.sequence import SyntheticSequence

__all__ = ["CLEARANCE_M", "PERSON_HALF_3", "TRAJECTORIES", "Box", "SyntheticConfig", "SyntheticSequence", "preset"]
