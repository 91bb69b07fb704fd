"""Held-out frames: a sequence view that keeps every K-th frame out of SLAM entirely.

The held-out frames are never tracked, never keyframes and never trained on, so relocalizing them
against the finished map measures what a user sees when a new camera asks for its pose
(``docs/design.md#holdout``). Their timestamps are written one per line (``holdout.txt``) and read
back by ``aceslam relocalize --frames``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from aceslam.errors import InputError
from aceslam.fileio import atomic_write_bytes
from aceslam.io.camera import Intrinsics, RGBDFrame
from aceslam.io.sequence import RGBDSequence
from aceslam.io.trajectory import Trajectory

#: the file in a run's output folder listing the held-out frames' timestamps
HOLDOUT_FILE = "holdout.txt"
#: timestamps closer than this (seconds) are the same frame (TUM stamps have 6 decimals)
STAMP_MATCH_S = 1e-4


def held_out_indices(num_frames: int, every: int) -> np.ndarray:
    """Indices of the held-out frames: ``every-1, 2*every-1, ...`` (the first frame is always mapped)."""
    if every < 2:
        raise InputError(f"--holdout-every must be at least 2 (every K-th frame held out), got {every}")
    return np.arange(every - 1, num_frames, every)


class HoldoutSplit(RGBDSequence):
    """``base`` without every ``every``-th frame; frame ``i`` of the view is a mapped frame of ``base``.

    Timestamps are the base's, so a real-time run sees the held-out frames as gaps in the stream.
    ``ground_truth`` passes through unchanged (it covers the held-out frames too).
    """

    def __init__(self, base: RGBDSequence, every: int) -> None:
        self.base = base
        self.every = every
        held = held_out_indices(len(base), every)
        mask = np.ones(len(base), bool)
        mask[held] = False
        self.kept_indices = np.flatnonzero(mask)
        self.held_out_indices = held
        self.name = base.name

    @property
    def intrinsics(self) -> Intrinsics:
        return self.base.intrinsics

    @property
    def timestamps_F(self) -> np.ndarray:
        return self.base.timestamps_F[self.kept_indices]

    @property
    def held_out_timestamps(self) -> np.ndarray:
        """Timestamps (seconds) of the frames kept out of SLAM."""
        return self.base.timestamps_F[self.held_out_indices]

    @property
    def ground_truth(self) -> Trajectory | None:
        return self.base.ground_truth

    def frame(self, i: int) -> RGBDFrame:
        return self.base.frame(int(self.kept_indices[i]))

    def gray(self, i: int) -> np.ndarray:
        return self.base.gray(int(self.kept_indices[i]))


def write_timestamps(path: Path, stamps: np.ndarray) -> None:
    """One timestamp per line (6 decimals, like TUM), written atomically."""
    atomic_write_bytes(path, "".join(f"{t:.6f}\n" for t in stamps).encode())


def read_timestamps(path: Path) -> np.ndarray:
    """Timestamps from a file of one per line (``#`` comments and blank lines skipped); a TUM
    trajectory works too (its first column is used)."""
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as e:
        raise InputError(f"cannot read frame list {path}: {e.strerror or e}") from None
    stamps = []
    for n, line in enumerate(lines, 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            stamps.append(float(line.split()[0]))
        except ValueError:
            raise InputError(f"{path}:{n}: not a timestamp: {line[:40]!r}") from None
    if not stamps:
        raise InputError(f"{path} lists no frames")
    return np.asarray(stamps, dtype=np.float64)


def indices_of(stamps: np.ndarray, frame_stamps_F: np.ndarray, source: str) -> np.ndarray:
    """Frame index of each timestamp in ``stamps`` (error naming ``source`` when one is missing)."""
    order = np.argsort(frame_stamps_F)
    sorted_stamps = frame_stamps_F[order]
    pos = np.clip(np.searchsorted(sorted_stamps, stamps), 1, max(len(sorted_stamps) - 1, 1))
    left, right = sorted_stamps[pos - 1], sorted_stamps[np.minimum(pos, len(sorted_stamps) - 1)]
    nearest = np.where(np.abs(stamps - left) <= np.abs(stamps - right), pos - 1, pos)
    nearest = np.minimum(nearest, len(sorted_stamps) - 1)
    missing = np.abs(sorted_stamps[nearest] - stamps) > STAMP_MATCH_S
    if missing.any():
        first = stamps[np.flatnonzero(missing)[0]]
        raise InputError(f"{int(missing.sum())} timestamps of {source} are not frames of the sequence (first: {first:.6f})")
    return order[nearest]
