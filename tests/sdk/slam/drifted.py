"""A drift that grows along a keyframe sequence, as tracking's does (pose-graph tests)."""

import numpy as np


def drift(i: int) -> np.ndarray:
    """A drift that grows with the keyframe index: 1 cm and 0.6° more per keyframe."""
    a = np.radians(0.6 * i)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T[:3, 3] = [0.01 * i, -0.005 * i, 0.0]
    return T
