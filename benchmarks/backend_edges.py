"""The pose graph's edges against ground truth, and backend variants on one cached tracking run.

SLAM runs once per scene and seed (finalize off, every ``--holdout-every``-th frame held out, as
``benchmarks/backend_ab.py``); the keyframes' tracking keypoints and poses are cached in
``--cache`` so variants of :class:`~aceslam.config.BackendConfig` are compared on the very same
keyframes without tracking again. Prints, per variant: keyframe-pose ATE after the graph (no map
refit: the graph's effect alone), edges used, and how many of them are wrong against ground truth
(relative pose off by more than 5 cm or 3°), with the error of the tracked relative poses beside.

    python benchmarks/backend_edges.py --scenes bonn_crowd_head --max-frames 300 [--variants default loose]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from aceslam.eval.ate import ate_rmse  # noqa: E402
from aceslam.features.extractors import FrameFeatures  # noqa: E402
from aceslam.geometry import rotation_angle_deg  # noqa: E402
from aceslam.io.holdout import HoldoutSplit  # noqa: E402
from aceslam.io.trajectory import poses_from_list  # noqa: E402
from aceslam.presets import preset_config  # noqa: E402
from aceslam.slam.backend import PoseGraphBackend  # noqa: E402
from aceslam.slam.runner import run_slam  # noqa: E402
from reloc import SCENES, make_sequence  # noqa: E402

WRONG_M, WRONG_DEG = 0.05, 3.0

VARIANTS: dict[str, dict] = {
    "default": {},
    "depth-cal": {"depth_calibration_rounds": 3},  # the depth's fixed pattern fitted 3 times (default 2)
    "depth-cal-1": {"depth_calibration_rounds": 1},
    "depth-cal-3cm": {"depth_calibration_rounds": 3, "depth_calibration_threshold_m": 0.03},
    "kabsch": {"edge_refine_iterations": 0},  # edges as the 3D–3D RANSAC fits them (before 2026-12-23)
    "pixels-only": {"edge_depth_baseline_m": 0.0},
    "depth-heavy": {"edge_depth_baseline_m": 1.0},
    "strict": {"min_inliers": 80, "min_inlier_ratio": 0.5},
    "wide": {"loop_max_distance_m": 1.2, "loop_candidates": 10},
}


def tracked_keyframes(scene: str, max_frames: int | None, seed: int, every: int, mode: str, cache: Path):
    """Light keyframes (features, pose, moving mask) and their ground-truth poses; cached on disk."""
    path = cache / f"{scene}-{max_frames or 'all'}-s{seed}-h{every}-{mode}.pt"
    split = HoldoutSplit(make_sequence(scene, max_frames, seed), every)
    if not path.exists():
        config = preset_config(None, mode=mode).with_overrides(seed=seed, finalize={"steps": 0})
        torch.manual_seed(seed)
        run = run_slam(split, config)
        rows = [
            {
                "t": kf.features.timestamp,
                "pose": kf.world_from_cam,
                "desc": kf.features.track_descriptors_KD,
                "pts": kf.features.track_points_K3,
                "moving": kf.moving_K,
            }
            for kf in run.system.keyframes
        ]
        cache.mkdir(parents=True, exist_ok=True)
        torch.save({"rows": rows, "config": config}, path)
    saved = torch.load(path, weights_only=False)
    gt = split.ground_truth
    kfs, gts = [], []
    for r in saved["rows"]:
        g = gt.pose_near(r["t"], 0.02)
        if g is None:
            continue
        feats = FrameFeatures(  # the tracking keypoints only: the graph never reads the dense features
            index=0,
            timestamp=r["t"],
            descriptors_ND=torch.empty(0, r["desc"].shape[1]),
            points_cam_N3=torch.empty(0, 3),
            pixels_N2=np.empty((0, 2), np.float32),
            colors_N3=np.empty((0, 3), np.uint8),
            track_descriptors_KD=r["desc"],
            track_points_K3=r["pts"],
        )
        kfs.append(SimpleNamespace(features=feats, world_from_cam=np.array(r["pose"]), moving_K=r["moving"]))
        gts.append(g)
    return kfs, gts, gt, saved["config"]


def relative_error(a_from_b: np.ndarray, gt_a: np.ndarray, gt_b: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (deg) error of a relative pose against ground truth."""
    d = np.linalg.inv(np.linalg.inv(gt_a) @ gt_b) @ a_from_b
    return float(np.linalg.norm(d[:3, 3])), float(rotation_angle_deg(d[:3, :3]))


def kf_ate_cm(gt, kfs) -> float:
    traj = poses_from_list([k.features.timestamp for k in kfs], [k.world_from_cam for k in kfs])
    return 100 * ate_rmse(gt, traj).rmse_m


def run_variant(name: str, overrides: dict, kfs, gts, gt, config) -> str:
    kfs = [SimpleNamespace(**vars(k)) for k in kfs]  # poses are replaced, never mutated in place
    backend_cfg = replace(config.backend, **overrides)
    backend = PoseGraphBackend(backend_cfg, config.ransac, config.tracking.match_min_similarity, config.seed)
    tracked = [k.world_from_cam.copy() for k in kfs]
    edges = [(backend.edge(kfs, i, j), loop) for i, j, loop in backend.candidates(kfs)]
    kept = [(e, loop) for e, loop in edges if e is not None]
    wrong = [relative_error(e.i_from_j, gts[e.i], gts[e.j]) for e, _ in kept]
    n_wrong = sum(t > WRONG_M or r > WRONG_DEG for t, r in wrong)
    n_wrong_loop = sum((t > WRONG_M or r > WRONG_DEG) and loop for (t, r), (_, loop) in zip(wrong, kept))
    odo = [relative_error(np.linalg.inv(tracked[e.i]) @ tracked[e.j], gts[e.i], gts[e.j]) for e, _ in kept]
    before = kf_ate_cm(gt, kfs)
    result = backend.optimize(kfs)
    after = kf_ate_cm(gt, kfs)
    depth = result.depth if result else None
    med = lambda xs: 100 * float(np.median(xs)) if xs else float("nan")  # noqa: E731
    return (
        f"{name} | {before:.2f} | {after:.2f} | {sum(not lp for _, lp in kept)}/{sum(lp for _, lp in kept)}"
        f" | {n_wrong} ({n_wrong_loop} loop) | {med([t for t, _ in wrong]):.1f} | {med([t for t, _ in odo]):.1f}"
        f" | {100 * result.max_move_m if result else float('nan'):.1f}"
        + (f" | {1000 * depth.sigma_before_per_m:.2f} → {1000 * depth.sigma_after_per_m:.2f}" if depth else " | –")
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", default=["bonn_crowd_head"], choices=SCENES)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--max-frames", type=int, default=300, help="first N frames (0: the whole sequence)")
    ap.add_argument("--holdout-every", type=int, default=10)
    ap.add_argument("--mode", choices=("offline", "realtime"), default="offline")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    ap.add_argument("--cache", type=Path, default=Path("out/backend_cache"))
    args = ap.parse_args()
    print(f"# {args.mode}, first {args.max_frames} frames, every {args.holdout_every}-th held out; wrong edge > 5 cm or 3°")
    print(
        "scene | seed | variant | kf ATE tracked cm | kf ATE graph cm | edges seq/loop | wrong | edge err med cm | odometry err med cm | max move cm | depth fit sigma 1e-3/m"
    )
    for scene in args.scenes:
        for seed in range(args.seeds):
            kfs, gts, gt, config = tracked_keyframes(
                scene, args.max_frames or None, seed, args.holdout_every, args.mode, args.cache
            )
            for name in args.variants:
                print(f"{scene} | {seed} | " + run_variant(name, VARIANTS[name], kfs, gts, gt, config), flush=True)


if __name__ == "__main__":
    main()
