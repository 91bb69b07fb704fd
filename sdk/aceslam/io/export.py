"""Exports of a finished run's posed keyframes for other tools: nerfstudio and COLMAP (text).

A run folder (what ``aceslam run`` / ``aceslam demo`` write) holds ``trajectory.txt``: the
keyframes relocalized against the final map, TUM format, world_from_cam. The frames themselves are
read from the run's input: ``frames`` when given (any input :func:`open_sequence` reads), else
``RUN_DIR/<summary.json's sequence>`` (where ``aceslam demo`` keeps its rendered frames). Each
keyframe is matched to the input frame with its timestamp (within 1 ms).

Both exports decode the keyframes' colour images into ``OUT/images/frame_NNNNNN.png`` (``N`` the
frame index in the input). Intrinsics are written in the tools' pixel convention, where the
centre of the top-left pixel is (0.5, 0.5): ``cx + 0.5``, ``cy + 0.5`` of our OpenCV-convention
intrinsics. The world frame is the run's (the camera of its first frame); neither export moves it.

nerfstudio (``OUT/transforms.json``): ``fl_x fl_y cx cy w h``, ``camera_model`` "OPENCV" (with
``k1 k2 k3 p1 p2`` when the camera has distortion), and per keyframe ``file_path``,
``depth_file_path`` (``OUT/depth/``, uint16 millimetres, 0 = invalid: nerfstudio's default depth
unit scale 1e-3) and ``transform_matrix``: camera-to-world in nerfstudio's OpenGL camera axes
(x right, y up, z backwards), i.e. ``world_from_cam @ diag(1, -1, -1, 1)``. With the run's
``points.ply`` it is copied to ``OUT/points.ply`` and named as ``ply_file_path`` (splatfacto's
initial points).

COLMAP (``OUT/sparse/0/``): ``cameras.txt`` with one camera (PINHOLE; OPENCV or FULL_OPENCV with
distortion), ``images.txt`` with ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` as cam_from_world
(OpenCV axes, as COLMAP's) and an empty 2D-points line per image, and an empty ``points3D.txt``.
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from aceslam.errors import InputError
from aceslam.fileio import atomic_write_bytes
from aceslam.geometry import invert_pose, matrix_to_quat_xyzw
from aceslam.io.camera import Intrinsics
from aceslam.io.sequence import RGBDSequence
from aceslam.io.trajectory import read_tum_trajectory

logger = logging.getLogger(__name__)

#: Largest keyframe-to-frame timestamp difference for matching, seconds (trajectory.txt has µs).
MAX_MATCH_DT_S = 1e-3
#: OpenCV camera axes (y down, z forward) → OpenGL / nerfstudio (y up, z backwards), and back.
GL_FROM_CV_CAM_44 = np.diag([1.0, -1.0, -1.0, 1.0])
EXPORT_FORMATS = ("nerfstudio", "colmap")


@dataclass(frozen=True)
class RunKeyframes:
    """The posed keyframes of a run: ``frame_indices_K`` into ``sequence``, ``world_from_cam_K44``."""

    sequence: RGBDSequence
    frame_indices_K: np.ndarray
    world_from_cam_K44: np.ndarray

    def image_name(self, k: int) -> str:
        return f"frame_{int(self.frame_indices_K[k]):06d}.png"


def _frames_folder(run_dir: Path) -> Path:
    summary = run_dir / "summary.json"
    hint = "pass the run's input with --frames PATH"
    try:
        name = json.loads(summary.read_text()).get("sequence")
    except (OSError, ValueError, AttributeError):
        raise InputError(f"{summary} unreadable: cannot tell where the run's frames are; {hint}") from None
    if not isinstance(name, str) or not name or not (run_dir / name).is_dir():
        raise InputError(f"{run_dir} does not hold its input frames (sequence {name!r}); {hint}")
    return run_dir / name


def run_trajectory_path(run_dir: Path) -> Path:
    """``RUN_DIR/trajectory.txt`` of a finished run's folder (InputError when either is missing)."""
    if not run_dir.is_dir():
        raise InputError(f"run folder not found: {run_dir}")
    traj_path = run_dir / "trajectory.txt"
    if not traj_path.is_file():
        raise InputError(f"{traj_path} not found (not a finished run's folder?)")
    return traj_path


def load_run_keyframes(run_dir: str | Path, frames: str | Path | None = None) -> RunKeyframes:
    """Read ``RUN_DIR/trajectory.txt`` and match each keyframe to its frame of the run's input."""
    from aceslam.io.sources import open_sequence

    run_dir = Path(run_dir)
    traj_path = run_trajectory_path(run_dir)
    traj = read_tum_trajectory(traj_path)
    if len(traj) == 0:
        raise InputError(f"{traj_path} has no keyframe poses")
    sequence = open_sequence(frames if frames is not None else _frames_folder(run_dir))
    stamps = sequence.timestamps_F
    order = np.argsort(stamps)
    pos = np.clip(np.searchsorted(stamps[order], traj.timestamps_F), 1, max(len(stamps) - 1, 1))
    candidates = np.stack([order[pos - 1], order[np.minimum(pos, len(stamps) - 1)]], axis=1)
    dt = np.abs(stamps[candidates] - traj.timestamps_F[:, None])
    best = candidates[np.arange(len(traj)), np.argmin(dt, axis=1)]
    bad = np.flatnonzero(dt.min(axis=1) > MAX_MATCH_DT_S)
    if len(bad):
        raise InputError(
            f"keyframe at t={traj.timestamps_F[bad[0]]:.6f} s has no frame in {sequence.name!r} within "
            f"{MAX_MATCH_DT_S * 1000:g} ms ({len(bad)} of {len(traj)} unmatched): is it the run's input?"
        )
    return RunKeyframes(sequence, best, traj.world_from_cam_F44)


def _write_png(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise InputError(f"cannot encode {path}")
    atomic_write_bytes(path, buf.tobytes())


def _write_images(run: RunKeyframes, out_dir: Path, with_depth: bool) -> None:
    (out_dir / "images").mkdir(parents=True, exist_ok=True)
    if with_depth:
        (out_dir / "depth").mkdir(parents=True, exist_ok=True)
    for k, i in enumerate(run.frame_indices_K):
        f = run.sequence.frame(int(i))
        _write_png(out_dir / "images" / run.image_name(k), cv2.cvtColor(f.rgb_HW3, cv2.COLOR_RGB2BGR))
        if with_depth:
            mm = np.rint(np.nan_to_num(f.depth_HW.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0) * 1000.0)
            mm[(mm < 0) | (mm > 65535)] = 0
            _write_png(out_dir / "depth" / run.image_name(k), mm.astype(np.uint16))


def _distortion5(K: Intrinsics) -> tuple[float, float, float, float, float]:
    """``(k1, k2, p1, p2, k3)``, zeros where the camera has fewer coefficients."""
    d = tuple(K.dist) + (0.0,) * (5 - len(K.dist))
    return d[0], d[1], d[2], d[3], d[4]


def export_nerfstudio(run_dir: str | Path, out_dir: str | Path, frames: str | Path | None = None) -> Path:
    """Write ``OUT/transforms.json`` with ``images/``, ``depth/`` (and ``points.ply``); returns the json path."""
    run_dir, out = Path(run_dir), Path(out_dir)
    run = load_run_keyframes(run_dir, frames)
    K = run.sequence.intrinsics
    meta: dict = {
        "camera_model": "OPENCV",
        "fl_x": K.fx,
        "fl_y": K.fy,
        "cx": K.cx + 0.5,
        "cy": K.cy + 0.5,
        "w": K.width,
        "h": K.height,
    }
    if K.has_distortion:
        k1, k2, p1, p2, k3 = _distortion5(K)
        meta.update(k1=k1, k2=k2, k3=k3, p1=p1, p2=p2)
    _write_images(run, out, with_depth=True)
    meta["frames"] = [
        {
            "file_path": f"images/{run.image_name(k)}",
            "depth_file_path": f"depth/{run.image_name(k)}",
            "transform_matrix": (T @ GL_FROM_CV_CAM_44).tolist(),
        }
        for k, T in enumerate(run.world_from_cam_K44)
    ]
    if (run_dir / "points.ply").is_file():
        shutil.copyfile(run_dir / "points.ply", out / "points.ply")
        meta["ply_file_path"] = "points.ply"
    path = out / "transforms.json"
    atomic_write_bytes(path, (json.dumps(meta, indent=2) + "\n").encode())
    logger.info("nerfstudio export of %d keyframes to %s", len(run.frame_indices_K), path)
    return path


def _colmap_camera_line(K: Intrinsics) -> str:
    pinhole = [K.fx, K.fy, K.cx + 0.5, K.cy + 0.5]
    k1, k2, p1, p2, k3 = _distortion5(K)
    if not K.has_distortion:
        model, params = "PINHOLE", pinhole
    elif k3 == 0.0:
        model, params = "OPENCV", [*pinhole, k1, k2, p1, p2]
    else:  # OpenCV's 5-coefficient model is FULL_OPENCV with k4 = k5 = k6 = 0
        model, params = "FULL_OPENCV", [*pinhole, k1, k2, p1, p2, k3, 0.0, 0.0, 0.0]
    return f"1 {model} {K.width} {K.height} " + " ".join(f"{p:.10g}" for p in params)


def export_colmap(run_dir: str | Path, out_dir: str | Path, frames: str | Path | None = None) -> Path:
    """Write a COLMAP text model ``OUT/sparse/0/`` with ``OUT/images/``; returns the model folder."""
    out = Path(out_dir)
    run = load_run_keyframes(run_dir, frames)
    model = out / "sparse" / "0"
    model.mkdir(parents=True, exist_ok=True)
    _write_images(run, out, with_depth=False)
    cameras = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]"]
    cameras += ["# Number of cameras: 1", _colmap_camera_line(run.sequence.intrinsics)]
    images = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
        f"# Number of images: {len(run.frame_indices_K)}, mean observations per image: 0",
    ]
    for k, world_from_cam in enumerate(run.world_from_cam_K44):
        cam_from_world = invert_pose(world_from_cam)
        qx, qy, qz, qw = matrix_to_quat_xyzw(cam_from_world[:3, :3])
        t = cam_from_world[:3, 3]
        images.append(
            f"{k + 1} {qw:.10g} {qx:.10g} {qy:.10g} {qz:.10g} {t[0]:.10g} {t[1]:.10g} {t[2]:.10g} 1 {run.image_name(k)}"
        )
        images.append("")
    points = [
        "# 3D point list with one line of data per point:",
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
    ]
    points.append("# Number of points: 0, mean track length: 0")
    for name, lines in (("cameras.txt", cameras), ("images.txt", images), ("points3D.txt", points)):
        atomic_write_bytes(model / name, ("\n".join(lines) + "\n").encode())
    logger.info("COLMAP export of %d keyframes to %s", len(run.frame_indices_K), model)
    return model
