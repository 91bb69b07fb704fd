"""A finished run's outputs, read back from its folder and logged to Rerun.

A run folder (what ``aceslam run`` / ``aceslam demo`` write, :func:`aceslam.eval.report.write_outputs`)
holds ``trajectory.txt`` (keyframes relocalized against the final map), ``online_trajectory.txt``
(every processed frame's pose as emitted), ``points.ply`` (the map's inlier points) and
``summary.json``. The input frames (keyframe images, ground truth, intrinsics) are optional: the
run's input when given, else ``RUN_DIR/<summary.json's sequence>`` where ``aceslam demo`` keeps
its rendered frames, else none (poses, points and numbers only).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from aceslam.errors import InputError
from aceslam.io.export import run_trajectory_path
from aceslam.io.sequence import RGBDSequence
from aceslam.io.trajectory import Trajectory, read_tum_trajectory
from aceslam.viz.logger import RerunLogger

log = logging.getLogger(__name__)

_PLY_PROPERTIES = ["float x", "float y", "float z", "uchar red", "uchar green", "uchar blue"]
_PLY_VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])


@dataclass(frozen=True)
class RunOutputs:
    """What a run folder holds: ``keyframes`` (trajectory.txt), ``online`` (online_trajectory.txt,
    None when absent), the map's points ``(N, 3)`` float32 metres with ``(N, 3)`` uint8 RGB
    (points.ply; empty when absent) and ``summary`` (summary.json; empty when absent)."""

    run_dir: Path
    keyframes: Trajectory
    online: Trajectory | None
    points_N3: np.ndarray
    colors_N3: np.ndarray
    summary: dict[str, Any] = field(default_factory=dict)


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Points ``(N, 3)`` float32 and colours ``(N, 3)`` uint8 from a PLY as
    :func:`aceslam.eval.outputs.write_ply` writes it (binary little-endian, x y z float, red green blue uchar)."""
    data = Path(path).read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise InputError(f"{path}: not a PLY file")
    lines = data[:end].decode("ascii", errors="replace").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise InputError(f"{path}: only binary little-endian PLY is read")
    vertex = [ln for ln in lines if ln.startswith("element vertex ")]
    props = [ln.removeprefix("property ") for ln in lines if ln.startswith("property ")]
    if len(vertex) != 1 or props != _PLY_PROPERTIES:
        raise InputError(f"{path}: expected one vertex element with {', '.join(_PLY_PROPERTIES)}")
    n = int(vertex[0].split()[-1])
    body = data[end + len(b"end_header\n") :]
    if len(body) < n * _PLY_VERTEX.itemsize:
        raise InputError(f"{path}: truncated ({len(body)} bytes for {n} vertices)")
    v = np.frombuffer(body, dtype=_PLY_VERTEX, count=n)
    points = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float32)
    colors = np.stack([v["red"], v["green"], v["blue"]], axis=1).astype(np.uint8)
    return points, colors


def read_run_outputs(run_dir: str | Path) -> RunOutputs:
    """Read a run folder; ``trajectory.txt`` is required, the rest optional."""
    run_dir = Path(run_dir)
    traj_path = run_trajectory_path(run_dir)
    online_path, ply_path, summary_path = (run_dir / n for n in ("online_trajectory.txt", "points.ply", "summary.json"))
    online = read_tum_trajectory(online_path) if online_path.is_file() else None
    if ply_path.is_file():
        points, colors = read_ply(ply_path)
    else:
        points, colors = np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
    summary: dict[str, Any] = {}
    if summary_path.is_file():
        try:
            summary = json.loads(summary_path.read_text())
        except ValueError as e:
            raise InputError(f"{summary_path}: not JSON ({e})") from None
    return RunOutputs(run_dir, read_tum_trajectory(traj_path), online, points, colors, summary)


def find_run_frames(outputs: RunOutputs, frames: str | Path | None = None) -> RGBDSequence | None:
    """The run's input: ``frames`` (any ``aceslam run --input`` source; errors raise) when given,
    else ``RUN_DIR/<sequence>`` when it is there (None otherwise)."""
    from aceslam.io.sources import open_sequence

    if frames is not None:
        return open_sequence(frames)
    name = outputs.summary.get("sequence")
    folder = outputs.run_dir / name if isinstance(name, str) and name else None
    if folder is None or not folder.is_dir():
        log.info("no input frames in %s (sequence %r): no images or ground truth", outputs.run_dir, name)
        return None
    return open_sequence(folder)


def nearest_indices(query_Q: np.ndarray, reference_R: np.ndarray) -> np.ndarray:
    """For each timestamp in ``query_Q``, the index of the nearest one in ``reference_R`` (any order), (Q,) int."""
    ref = np.asarray(reference_R, dtype=np.float64)
    if len(ref) == 0:
        raise InputError("no timestamps to match against")
    order = np.argsort(ref)
    pos = np.clip(np.searchsorted(ref[order], query_Q), 1, max(len(ref) - 1, 1))
    below, above = order[pos - 1], order[np.minimum(pos, len(ref) - 1)]
    return np.where(np.abs(ref[below] - query_Q) <= np.abs(ref[above] - query_Q), below, above)


def log_finished_run(logger: RerunLogger, outputs: RunOutputs, sequence: RGBDSequence | None, with_online: bool) -> None:
    """Log the end of a run: the final keyframes (poses, trajectory, images from ``sequence``),
    the map's points and the summary; first the ground truth and every online pose when
    ``with_online`` (a replay: ``aceslam view``; a live run logged those as they came).

    Frame indices are the input's (nearest timestamp in ``sequence``), else the line of
    ``online_trajectory.txt``, else the keyframe's line of ``trajectory.txt``.
    """
    kf, online = outputs.keyframes, outputs.online
    if sequence is not None:
        stamps = sequence.timestamps_F
    else:
        stamps = online.timestamps_F if online is not None else kf.timestamps_F
    if with_online:
        first = online.timestamps_F[0] if online is not None and len(online) else (kf.timestamps_F[0] if len(kf) else None)
        gt = sequence.ground_truth if sequence is not None else None
        if gt is not None and first is not None:
            logger.log_ground_truth(gt, float(first))
        if online is not None and len(online):
            for i, t, T in zip(nearest_indices(online.timestamps_F, stamps), online.timestamps_F, online.world_from_cam_F44):
                logger.log_pose(int(i), float(t), T)
    kf_indices = nearest_indices(kf.timestamps_F, stamps) if len(kf) else np.zeros(0, int)
    logger.log_keyframes(kf_indices, kf.world_from_cam_F44)
    if sequence is not None:
        n = logger.log_keyframe_images((int(i), sequence.frame(int(i)).rgb_HW3) for i in kf_indices)
        log.info("logged %d keyframe images", n)
    if len(outputs.points_N3):
        logger.log_map_points(outputs.points_N3, outputs.colors_N3)
    if outputs.summary:
        logger.log_summary(outputs.summary)
