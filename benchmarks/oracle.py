"""How much of the error is tracking drift? Train the map on ground-truth keyframe poses.

Runs the offline loop (every frame, the preset's cycles per frame) with one change: every
keyframe's pose is its ground truth and window relocalization only refreshes inlier ratios. The
final keyframes are then relocalized against the map as in a normal run. The keyframe ATE of this
"oracle" is what the map and the relocalizer alone allow; a normal run's excess is tracking drift.

    python benchmarks/oracle.py [--sequence tum_fr1_rpy|bonn_crowd_head|synthetic-static] [--max-frames N] [--seed N]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

# benchmarks/profile.py must not shadow the stdlib module torch imports
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from aceslam.device import resolve_device
from aceslam.eval.ate import ate_rmse
from aceslam.features.extractors import build_extractor
from aceslam.geometry import invert_pose
from aceslam.presets import preset_config
from aceslam.slam.runner import keyframe_trajectory, run_slam
from aceslam.slam.system import AceSlam
from aceslam.io.synthetic import SyntheticSequence, preset
from aceslam.io.tum import TumSequence

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


class GroundTruthPosesSlam(AceSlam):
    """AceSlam whose keyframe poses are the ground truth (expressed in the first frame's frame)."""

    def __init__(self, *args, pose_at, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._pose_at = pose_at  # timestamp -> world_from_cam (4x4)
        self._in_cycle = False

    def insert(self, feats):
        result = super().insert(feats)
        for frame in (self.latest, self.keyframes[-1]):
            if frame is not None and frame.features is feats:
                frame.world_from_cam = self._pose_at(feats.timestamp)
        return result

    def relocalize(self, feats, prior_world_from_cam=None, generator=None, **kwargs):
        r = super().relocalize(feats, prior_world_from_cam, generator, **kwargs)
        if self._in_cycle:  # keep the pose, refresh λ
            return dataclasses.replace(r, world_from_cam=prior_world_from_cam.copy(), success=True)
        return r

    def cycle(self) -> None:
        self._in_cycle = True
        try:
            super().cycle()
        finally:
            self._in_cycle = False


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
    device = resolve_device(cfg.device)
    extractor = build_extractor(cfg.features, device)
    system = GroundTruthPosesSlam(cfg, extractor.descriptor_dim, device, pose_at=ground_truth_lookup(seq.ground_truth))
    for i in range(len(seq)):
        system.insert(extractor.extract(seq.frame(i), seq.intrinsics))
        for _ in range(cfg.mapping.offline_cycles_per_frame):
            system.cycle()
    if cfg.mapping.final_steps > 0:  # as run_slam does
        system.finalize()
    return ate_rmse(seq.ground_truth, keyframe_trajectory(system.final_keyframe_results())).rmse_m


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
    print(f"| sequence | frames | oracle ATE (m) | tracked ATE (m) |\n|---|---|---|---|\n| {args.sequence} | {len(seq)} | {oracle:.3f} | {tracked:.3f} |")


if __name__ == "__main__":
    main()
