"""Moving-content flags against the turn from the reference keyframe, at estimated and true poses.

For every tracked frame: its tracking-keypoint matches to its reference keyframe, tested for
motion (``moving.threshold_m``) once at the poses SLAM estimated and once at the ground-truth
poses; binned by the true turn between the frame and its reference. On a static scene every
match "moved" at ground-truth poses is a wrong match (docs/design.md#moving.max_rotation_deg).
Frames the limit leaves unmasked are not tested; ``--set moving.max_rotation_deg=0`` shows them.

    python benchmarks/moving_turns.py [--sequences tum_fr1_rpy bonn_crowd_head] [--mode realtime] [--seed 1] [--set ...]
"""

from __future__ import annotations

import argparse

import numpy as np

from aceslam.geometry import rotation_angle_deg
from aceslam.io.tum import TumSequence
from aceslam.presets import preset_config
from aceslam.slam import moving
from aceslam.slam.frames import Keyframe
from aceslam.slam.runner import run_slam
from overrides import parse_overrides
from slam import SHARED

BINS_DEG = [0, 10, 20, 30, 180]


class Recorder:
    """Wraps ``MovingContent.mark``: after each posed mark, the match test at both poses."""

    def __init__(self, gt, threshold_m: float) -> None:
        self.gt, self.threshold_m = gt, threshold_m
        self.rows: list[tuple[float, float, float, float]] = []  # turn deg, moved est, moved gt, ref age s

    def _gt_pose(self, t: float) -> np.ndarray | None:
        i = int(np.argmin(np.abs(self.gt.timestamps_F - t)))
        return self.gt.world_from_cam_F44[i] if abs(self.gt.timestamps_F[i] - t) < 0.02 else None

    def _moved_share(self, frame: Keyframe, ref_from_frame: np.ndarray) -> float:
        ia, ib = frame.ref_matches
        pa = frame.features.track_points_K3[ia].double().cpu().numpy()
        pb = frame.ref.features.track_points_K3[ib].double().cpu().numpy()
        q = pa @ ref_from_frame[:3, :3].T + ref_from_frame[:3, 3]
        return float(np.mean(np.linalg.norm(q - pb, axis=1) > self.threshold_m))

    def after_mark(self, frame: Keyframe, posed: bool) -> None:
        if not posed or frame.ref is None or frame.ref_matches is None or len(frame.ref_matches[0]) == 0:
            return
        ga, gr = self._gt_pose(frame.features.timestamp), self._gt_pose(frame.ref.features.timestamp)
        if ga is None or gr is None:
            return
        true_rel = np.linalg.inv(gr) @ ga
        est_rel = np.linalg.inv(frame.ref.world_from_cam) @ frame.world_from_cam
        age = frame.features.timestamp - frame.ref.features.timestamp
        self.rows.append(
            (rotation_angle_deg(true_rel[:3, :3]), self._moved_share(frame, est_rel), self._moved_share(frame, true_rel), age)
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sequences", nargs="+", default=["tum_fr1_rpy", "bonn_crowd_head"])
    ap.add_argument("--mode", default="realtime", choices=["realtime", "offline"])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--max-frames", type=int, default=300)
    ap.add_argument("--set", nargs="*", default=[], metavar="SECTION.FIELD=VALUE")
    args = ap.parse_args()
    print("sequence | turn from reference | frames | moved at estimated poses | moved at true poses | reference age (median)")
    original = moving.MovingContent.mark
    for name in args.sequences:
        seq = TumSequence(SHARED / name, max_frames=args.max_frames)
        cfg = preset_config(None, mode=args.mode).with_overrides(
            seed=args.seed, finalize={"steps": 0}, **parse_overrides(args.set)
        )
        rec = Recorder(seq.ground_truth, cfg.moving.threshold_m)

        def mark(self, frame, posed, guess_world_from_cam=None, _rec=rec):
            original(self, frame, posed, guess_world_from_cam)
            _rec.after_mark(frame, posed)

        moving.MovingContent.mark = mark
        try:
            run_slam(seq, cfg)
        finally:
            moving.MovingContent.mark = original
        rows = np.array(rec.rows).reshape(-1, 4)
        for lo, hi in zip(BINS_DEG[:-1], BINS_DEG[1:]):
            sel = (rows[:, 0] >= lo) & (rows[:, 0] < hi)
            if sel.any():
                print(
                    f"{name} | {lo}–{hi}° | {int(sel.sum())} | {100 * rows[sel, 1].mean():.0f}% | {100 * rows[sel, 2].mean():.0f}%"
                    f" | {np.median(rows[sel, 3]):.2f} s",
                    flush=True,
                )


if __name__ == "__main__":
    main()
