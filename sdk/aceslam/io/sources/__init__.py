"""Readers of recorded RGB-D sources behind :class:`~aceslam.io.sequence.RGBDSequence`
(7-Scenes, ScanNet, Replica, RealSense ``.bag``, Record3D ``.r3d``) and :func:`open_sequence`,
which picks the reader from what is on disk (the TUM reader is :mod:`aceslam.io.tum`)."""

from aceslam.io.sources.detect import SUPPORTED_KINDS, open_sequence

__all__ = ["SUPPORTED_KINDS", "open_sequence"]
