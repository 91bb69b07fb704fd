"""``open_sequence``: one entry point for every recorded RGB-D source, by what is on disk.

=============  ==========================================================  ======================
kind           recognised by                                               reader
=============  ==========================================================  ======================
TUM folder     ``rgb.txt`` and ``depth.txt``                               :class:`TumSequence`
7-Scenes       ``frame-000000.color.png``                                  :class:`SevenScenesSequence`
ScanNet        ``color/``, ``depth/`` and ``intrinsic/``                   :class:`ScanNetSequence`
Replica        ``results/`` and ``traj.txt`` (NICE-SLAM layout)            :class:`ReplicaSequence`
RealSense      a ``.bag`` file                                             :class:`RealSenseBagSequence`
Record3D       an ``.r3d`` file                                            :class:`Record3dSequence`
=============  ==========================================================  ======================

The live sources ``realsense`` and ``record3d`` (a device on USB) are captured, then processed:
``open_sequence`` records ``max_frames`` frames (default 300) from the device into memory
(:mod:`aceslam.io.sources.live`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from aceslam.errors import SequenceError
from aceslam.io.sequence import RGBDSequence

#: What ``open_sequence`` reads, for its error messages and the CLI's help.
SUPPORTED_KINDS = (
    "TUM folder (rgb.txt + depth.txt)",
    "7-Scenes sequence folder (frame-XXXXXX.color.png/.depth.png/.pose.txt)",
    "ScanNet export (color/ + depth/ + intrinsic/)",
    "Replica folder (results/ + traj.txt)",
    "RealSense recording (.bag)",
    "Record3D export (.r3d)",
)
LIVE_SOURCES = {
    "realsense": "live RealSense capture needs the pyrealsense2 package and a camera",
    "record3d": "live Record3D capture needs the record3d package and an iPhone/iPad on USB",
}


def _folder_reader(folder: Path) -> Callable[[Path, int | None], RGBDSequence] | None:
    from aceslam.io.sources.replica import ReplicaSequence, is_replica_folder
    from aceslam.io.sources.scannet import ScanNetSequence, is_scannet_folder
    from aceslam.io.sources.sevenscenes import SevenScenesSequence, is_seven_scenes_folder
    from aceslam.io.tum import TumSequence

    if (folder / "rgb.txt").is_file() and (folder / "depth.txt").is_file():
        return TumSequence
    if is_seven_scenes_folder(folder):
        return SevenScenesSequence
    if is_scannet_folder(folder):
        return ScanNetSequence
    if is_replica_folder(folder):
        return ReplicaSequence
    return None


def sequence_kind_hint() -> str:
    return "; ".join(SUPPORTED_KINDS)


def open_sequence(spec: str | Path, max_frames: int | None = None) -> RGBDSequence:
    """Open the recorded RGB-D sequence at ``spec`` (a folder or file), detecting its kind.

    ``max_frames`` keeps only the first frames. A live-source name (``realsense``, ``record3d``,
    when no file of that name exists) captures ``max_frames`` frames (default
    :data:`~aceslam.io.sources.live.DEFAULT_LIVE_FRAMES`) from the device first; InputError when its
    package or the device is missing. SequenceError for a path that is missing or of no supported
    kind (the message lists the kinds).
    """
    text = str(spec)
    if text.lower() in LIVE_SOURCES and not Path(text).exists():
        from aceslam.io.sources.live import open_live

        return open_live(text.lower(), max_frames)
    path = Path(spec)
    if not path.exists():
        raise SequenceError(f"input not found: {path}")
    if path.is_file():
        suffix = path.suffix.lower()
        if suffix == ".bag":
            from aceslam.io.sources.realsense_bag import RealSenseBagSequence

            return RealSenseBagSequence(path, max_frames)
        if suffix == ".r3d":
            from aceslam.io.sources.record3d import Record3dSequence

            return Record3dSequence(path, max_frames)
        raise SequenceError(f"{path}: not a .bag or .r3d file; supported inputs: {sequence_kind_hint()}")
    reader = _folder_reader(path)
    if reader is None:
        raise SequenceError(f"{path}: not a recognised RGB-D folder; supported inputs: {sequence_kind_hint()}")
    return reader(path, max_frames)
