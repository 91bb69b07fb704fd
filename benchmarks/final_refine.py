"""The refinement threshold against a finished map: the same maps relocalized at several thresholds.

For each scene and seed, SLAM maps the sequence once (every ``--holdout-every``-th frame held out,
as ``benchmarks/reloc.py``); then, on that one map, the keyframes are relocalized against it with
the refinement on the map's points within each ``--thresholds`` value (0 = τ), which gives the
keyframe ATE and the map→ground-truth alignment, and the held-out frames are queried with the
query default (τ) and with the same threshold. Everything but the threshold is shared.

    python benchmarks/final_refine.py --scenes synthetic-static tum_fr1_rpy [--max-frames 300]
        [--seeds 2] [--thresholds 0 0.05 0.03] [--mode realtime]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from aceslam.artifact import build_artifact, parse, serialize  # noqa: E402
from aceslam.artifact.maps import SceneMap  # noqa: E402
from aceslam.eval.ate import ate_rmse  # noqa: E402
from aceslam.eval.reloc import QueryOutcome, evaluate_queries, map_to_reference  # noqa: E402
from aceslam.io.holdout import HoldoutSplit  # noqa: E402
from aceslam.presets import preset_config  # noqa: E402
from aceslam.slam.frames import keyframe_trajectory  # noqa: E402
from aceslam.slam.runner import run_slam  # noqa: E402
from aceslam.slam.tracker import Tracker  # noqa: E402
from reloc import add_scene_args, make_sequence  # noqa: E402


def query_all(scene_map: SceneMap, feats: list, seed: int) -> list[QueryOutcome]:
    scene_map.generator.manual_seed(seed)
    out = []
    for f in feats:
        t0 = time.perf_counter()
        r = scene_map.relocalize_features(f)
        out.append(QueryOutcome(f.timestamp, r.success, r.world_from_cam, r.inliers, r.inlier_ratio, time.perf_counter() - t0))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_scene_args(ap)
    ap.add_argument("--thresholds", type=float, nargs="+", default=[0.0, 0.05, 0.03])
    ap.add_argument("--mode", choices=["offline", "realtime"], default="offline")
    args = ap.parse_args()
    print(f"# {args.mode}; every {args.holdout_every}-th frame held out; recall after one keyframe-fitted alignment")
    print("scene | seed | threshold cm | kf ATE cm | queries at | R@5cm5° % | R@10cm10° % | median cm / ° | wrong")
    print("---|---|---|---|---|---|---|---|---")
    for scene in args.scenes:
        for seed in range(args.seeds):
            split = HoldoutSplit(make_sequence(scene, args.max_frames, seed), args.holdout_every)
            cfg = preset_config(None, mode=args.mode).with_overrides(seed=seed)
            run = run_slam(split, cfg)
            system, gt = run.system, split.ground_truth
            ex = run.extractor
            blob = serialize(build_artifact(system.head, ex.extractor_id, ex.weights_sha256, ex.descriptor_dim, {}), None)
            scene_map = SceneMap(parse(blob, None, allow_unsigned=True), torch.device("cpu"), feature_config=cfg.features)
            base = split.base
            feats = [scene_map.extractor().extract(base.frame(int(i)), base.intrinsics) for i in split.held_out_indices]
            query_default = scene_map.ransac
            for thr in args.thresholds:
                final_cfg = cfg.with_overrides(ransac={"ray_iterations": 0, "map_refine_threshold_m": thr})
                tracker = Tracker(final_cfg, system.head, torch.Generator().manual_seed(seed + 11))
                final = [
                    (kf, tracker.relocalize(kf.features, kf.world_from_cam, frame=kf, matches=False)) for kf in system.keyframes
                ]
                trajectory = keyframe_trajectory(final)
                align = map_to_reference(gt, trajectory)
                for q_thr in sorted({query_default.map_refine_threshold_m, thr}):
                    scene_map.ransac = replace(query_default, map_refine_threshold_m=q_thr)
                    s = evaluate_queries(gt, align, query_all(scene_map, feats, seed)).summary()
                    print(
                        f"{scene} | {seed} | {100 * thr:.1f} | {100 * ate_rmse(gt, trajectory).rmse_m:.3f} | {100 * q_thr:.1f}"
                        f" | {100 * s['recall_5cm_5deg']:.1f} | {100 * s['recall_10cm_10deg']:.1f}"
                        f" | {100 * s['median_trans_err_m']:.2f} / {s['median_rot_err_deg']:.2f} | {s['wrong_returned']}",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
