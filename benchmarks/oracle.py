"""How much of the error is tracking drift? Train the map on ground-truth keyframe poses.

Runs the offline loop (every frame, the preset's cycles per frame) with one change, injected as
the run's pose source: every keyframe's pose is its ground truth and window relocalization only
refreshes inlier ratios. The map is finalized and the keyframes relocalized as in a normal run.
The keyframe ATE of this "oracle" is what the map and the relocalizer alone allow; a normal
run's excess is tracking drift.

    python benchmarks/oracle.py [--sequence tum_fr1_rpy|bonn_crowd_head|synthetic-static] [--max-frames N] [--seed N]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from aceslam.eval.ate import ate_rmse
from aceslam.geometry import invert_pose
from aceslam.io.synthetic import SyntheticSequence, preset
from aceslam.io.tum import TumSequence
from aceslam.presets import preset_config
from aceslam.slam.runner import run_slam

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


class GroundTruthPoses:
    """A pose source (:class:`aceslam.slam.system.PoseSource`): every usable frame keeps its
    ground-truth pose, expressed in the first frame's frame; window relocalization refreshes λ only."""

    moves_poses = False

    def __init__(self, gt) -> None:
        self._pose_at = ground_truth_lookup(gt)

    def pose(self, feats, tracked_world_from_cam: np.ndarray) -> np.ndarray:
        return self._pose_at(feats.timestamp)


def ground_truth_lookup(gt):
    """world_from_cam at the nearest ground-truth stamp, in the frame of the first lookup."""
    base: list[np.ndarray] = []

    def pose_at(t: float) -> np.ndarray:
        T = gt.world_from_cam_F44[int(np.argmin(np.abs(gt.timestamps_F - t)))]
        if not base:
            base.append(invert_pose(T))
        return base[0] @ T

    return pose_at


def run_oracle(seq, cfg) -> float:
    """Keyframe ATE (m) of a run whose map trains on ground-truth poses (finalized as any run)."""
    run = run_slam(seq, cfg, poses=GroundTruthPoses(seq.ground_truth))
    return ate_rmse(seq.ground_truth, run.keyframe_trajectory).rmse_m


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sequence", default="tum_fr1_rpy")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--oracle-only", action="store_true", help="skip the tracked run")
    args = ap.parse_args()
    if args.sequence == "synthetic-static":
        seq = SyntheticSequence(preset("demo", num_frames=args.max_frames or 300, seed=7))
    elif (SHARED / args.sequence).is_dir():
        seq = TumSequence(SHARED / args.sequence, max_frames=args.max_frames)
    else:
        sys.exit(f"no sequence {args.sequence!r} (synthetic-static or a folder of {SHARED})")
    cfg = preset_config(None, mode="offline").with_overrides(seed=args.seed)
    oracle = run_oracle(seq, cfg)
    tracked = float("nan") if args.oracle_only else ate_rmse(seq.ground_truth, run_slam(seq, cfg).keyframe_trajectory).rmse_m
    print(
        f"| sequence | frames | oracle ATE (m) | tracked ATE (m) |\n|---|---|---|---|\n| {args.sequence} | {len(seq)} | {oracle:.3f} | {tracked:.3f} |"
    )


if __name__ == "__main__":
    main()
