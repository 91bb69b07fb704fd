"""Does a sequence's ground truth describe the camera's optical centre? A diagnostic.

ATE compares positions. If the ground truth tracks a point rigidly offset from the optical
centre (a mocap marker, a mis-applied hand-eye calibration), even a perfect trajectory scores
``|R_k d - mean|`` against it. This fits one constant camera-frame offset ``d`` (metres) that
minimises the ATE of an estimated trajectory (``est_k + R_k d``), then reports what that offset
alone would cost a perfect trajectory over the first N frames.

    python benchmarks/gt_offset.py --tum ../shared/data/bonn_crowd_head \
        --estimate out/bonn/online_trajectory.txt [--frames 150] [--floor-frames 300 450]

Fit it on a stretch where the estimate is trusted (no moving people); compare with a sequence
whose ground truth is known good (TUM fr1/rpy: a 2 cm offset).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from aceslam.evaluation import ate_rmse
from aceslam.trajectory import Trajectory, read_tum_trajectory
from aceslam.tum import TumSequence


def with_offset(traj: Trajectory, offset_3: np.ndarray) -> Trajectory:
    """Positions moved by ``R_k @ offset`` (the offset is in each camera's frame)."""
    T = traj.world_from_cam_F44.copy()
    T[:, :3, 3] += T[:, :3, :3] @ offset_3
    return Trajectory(traj.timestamps_F, T)


def fit_offset(reference: Trajectory, estimate: Trajectory, start_step_m: float = 0.2) -> tuple[np.ndarray, float]:
    """Pattern search for the camera-frame offset minimising ATE; returns (offset, ATE m)."""
    best_d, best = np.zeros(3), ate_rmse(reference, estimate).rmse_m
    step = start_step_m
    while step > 0.002:
        improved = False
        for axis in range(3):
            for sign in (-1.0, 1.0):
                d = best_d.copy()
                d[axis] += sign * step
                ate = ate_rmse(reference, with_offset(estimate, d)).rmse_m
                if ate < best:
                    best_d, best, improved = d, ate, True
        if not improved:
            step /= 2
    return best_d, best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tum", type=Path, required=True)
    ap.add_argument("--estimate", type=Path, required=True, help="TUM trajectory of the same sequence")
    ap.add_argument("--frames", type=int, default=150, help="fit on the estimate's first N poses")
    ap.add_argument("--floor-frames", type=int, nargs="*", default=[150, 300, 450])
    args = ap.parse_args()
    seq = TumSequence(args.tum)
    gt = seq.ground_truth
    if gt is None:
        raise SystemExit(f"{args.tum}: no groundtruth.txt")
    est = read_tum_trajectory(args.estimate)
    est = Trajectory(est.timestamps_F[: args.frames], est.world_from_cam_F44[: args.frames])
    d, ate = fit_offset(gt, est)
    before = ate_rmse(gt, est).rmse_m
    print(f"{args.tum.name}: {len(est.timestamps_F)} poses, ATE {before * 100:.1f} cm; with a camera-frame offset "
          f"d = {np.round(d, 3).tolist()} m (|d| = {np.linalg.norm(d):.2f} m): {ate * 100:.1f} cm")
    corrected = with_offset(gt, -d)  # where the optical centre would be if d is real
    stamps = seq.timestamps_F
    print("| frames | ATE of a perfect trajectory against this ground truth, if d is real |")
    print("|---|---|")
    for n in args.floor_frames:
        keep = gt.timestamps_F <= stamps[min(n, len(stamps)) - 1] + 0.01
        floor = ate_rmse(gt, Trajectory(corrected.timestamps_F[keep], corrected.world_from_cam_F44[keep])).rmse_m
        print(f"| {min(n, len(stamps))} | {floor * 100:.1f} cm |")


if __name__ == "__main__":
    main()
