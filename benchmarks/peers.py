"""Peer baselines for the benchmarks, measured on the same machine in the same run (DESIGN.md §8).

:func:`run_open3d_odometry` is Open3D's frame-to-frame RGB-D odometry (hybrid photometric +
geometric term), every frame processed, poses chained into a ``world_from_cam`` trajectory.
Open3D is optional: ``pip install 'aceslam[bench]'`` (its Linux wheels also need the system
library libusb-1.0, e.g. ``apt-get install libusb-1.0-0``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from aceslam.io.sequence import RGBDSequence
from aceslam.io.trajectory import Trajectory

#: Depth beyond this many metres is dropped when the Open3D RGB-D images are built
#: (OdometryOption's own default ``depth_max`` is 4 m as well).
DEPTH_TRUNC_M = 4.0


@dataclass(frozen=True)
class PeerResult:
    """One peer run on one sequence.

    ``trajectory``: ``world_from_cam`` poses at the sequence's first ``frames`` timestamps, the first
    pose the identity. ``ms_per_frame``: mean wall milliseconds the peer spent per frame (its own
    image conversion plus the odometry; the sequence's image decoding is not counted).
    ``failures``: frames where the peer reported failure and the previous relative motion was kept.
    """

    name: str
    trajectory: Trajectory
    ms_per_frame: float
    frames: int
    failures: int = 0


def _import_open3d():
    try:
        import open3d as o3d  # noqa: PLC0415 - optional, heavy dependency
    except (ImportError, OSError) as e:  # e.g. "libusb-1.0.so.0: cannot open shared object file"
        raise ImportError(
            "the Open3D peer needs open3d: pip install 'aceslam[bench]' (open3d>=0.18). Its Linux "
            "wheels also need the system library libusb-1.0 (Debian/Ubuntu: "
            f"apt-get install libusb-1.0-0). Import failed with: {e}"
        ) from e
    return o3d


def run_open3d_odometry(seq: RGBDSequence, max_frames: int | None = None, with_motion_prior: bool = False) -> PeerResult:
    """Open3D frame-to-frame RGB-D odometry (``RGBDOdometryJacobianFromHybridTerm``) on ``seq``.

    Each frame is registered against the previous one with ``OdometryOption()`` defaults and the
    relative motions are chained. With ``with_motion_prior`` each registration starts from the
    previous relative motion (constant-velocity prior) instead of the identity. When Open3D reports
    failure for a frame, the previous relative motion (identity for the second frame) is kept and
    counted in ``failures``. Lens distortion is ignored (Open3D's pinhole model). Colour is
    converted to intensity; depth (float32 metres) is passed with ``depth_scale=1`` and truncated
    at :data:`DEPTH_TRUNC_M`.
    """
    o3d = _import_open3d()
    n = len(seq) if max_frames is None else min(len(seq), int(max_frames))
    if n <= 0:
        raise ValueError(f"no frames to run on (sequence has {len(seq)}, max_frames={max_frames})")

    K = seq.intrinsics
    pinhole = o3d.camera.PinholeCameraIntrinsic(K.width, K.height, K.fx, K.fy, K.cx, K.cy)
    option = o3d.pipelines.odometry.OdometryOption()
    jacobian = o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm()

    def to_rgbd(i: int):
        f = seq.frame(i)  # decode: not timed
        t0 = time.perf_counter()
        color = o3d.geometry.Image(np.ascontiguousarray(f.rgb_HW3))
        depth = o3d.geometry.Image(np.ascontiguousarray(f.depth_HW, dtype=np.float32))
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            color, depth, depth_scale=1.0, depth_trunc=DEPTH_TRUNC_M, convert_rgb_to_intensity=True
        )
        return rgbd, time.perf_counter() - t0

    poses = [np.eye(4)]
    prev_from_cur = np.eye(4)  # last relative motion, cam_{i-1} <- cam_i
    failures = 0
    prev, spent_s = to_rgbd(0)
    for i in range(1, n):
        cur, conv_s = to_rgbd(i)
        init = prev_from_cur if with_motion_prior else np.eye(4)
        t0 = time.perf_counter()
        # source = current, target = previous: the result maps current-camera points into the
        # previous camera, i.e. prev_from_cur.
        ok, T, _info = o3d.pipelines.odometry.compute_rgbd_odometry(cur, prev, pinhole, init, jacobian, option)
        spent_s += conv_s + (time.perf_counter() - t0)
        T = np.asarray(T, dtype=np.float64)
        if ok and np.all(np.isfinite(T)):
            prev_from_cur = T
        else:
            failures += 1
        poses.append(poses[-1] @ prev_from_cur)
        prev = cur

    name = "open3d-hybrid-f2f" + ("+motion-prior" if with_motion_prior else "")
    traj = Trajectory(np.asarray(seq.timestamps_F[:n], dtype=np.float64), np.stack(poses))
    return PeerResult(name=name, trajectory=traj, ms_per_frame=1000.0 * spent_s / n, frames=n, failures=failures)


__all__ = ["PeerResult", "run_open3d_odometry", "DEPTH_TRUNC_M"]
