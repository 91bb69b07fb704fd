"""ACE-SLAM SDK: real-time RGB-D SLAM whose map is a scene coordinate regression network."""

from __future__ import annotations

__version__ = "0.1.0"
