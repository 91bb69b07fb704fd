"""Map capacity for saved maps: map size / training against keyframe ATE and held-out recall.

SLAM runs once per scene and seed (offline, or ``--mode realtime``, every ``--holdout-every``-th frame held out, finalize
off); the pose graph corrects the keyframes once; then each variant refits a map on those same
corrected poses and is judged as a user meets it: keyframe ATE (every keyframe relocalized against
the refitted map), held-out recall at 5 cm / 5° and 10 cm / 10° from the saved fp16 artifact,
map bytes and the refit's seconds. A variant names head fields (a new head, trained from scratch;
none: the streamed head refitted, today's finalize) and finalize fields.

    python benchmarks/map_capacity.py --scenes tum_fr1_rpy [--max-frames N] [--seeds N] [--variants ...]
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from aceslam.io.holdout import HoldoutSplit  # noqa: E402
from aceslam.presets import preset_config  # noqa: E402
from aceslam.slam.runner import run_slam  # noqa: E402
from backend_ab import copy_system, judge  # noqa: E402
from reloc import add_scene_args, make_sequence  # noqa: E402

# name -> (head overrides or None for the streamed head, finalize overrides); "-4k" etc. are exact
# step counts, "per-kf-N" the offline presets' rule (N steps per keyframe from 4,000 up)
FIXED = {"steps_per_keyframe": 0}
VARIANTS: dict[str, tuple[dict | None, dict]] = {
    "streamed-4k": (None, FIXED),
    "streamed-8k": (None, {**FIXED, "steps": 8000}),
    "streamed-12k": (None, {**FIXED, "steps": 12000}),
    "streamed-16k": (None, {**FIXED, "steps": 16000}),
    "streamed-per-kf-50": (None, {"steps_per_keyframe": 50}),
    "streamed-per-kf-80": (None, {"steps_per_keyframe": 80}),
    "streamed-4k-lr0.01": (None, {**FIXED, "lr_ratio": 0.01}),
    "streamed-4k-lr0.001": (None, {**FIXED, "lr_ratio": 0.001}),
    "streamed-1k-b1024": (None, {**FIXED, "steps": 1000, "batch_size": 1024}),
    "streamed-4k-b1024": (None, {**FIXED, "batch_size": 1024}),
    "streamed-4k-b1024-lr0.01": (None, {**FIXED, "batch_size": 1024, "lr_ratio": 0.01}),
    "fresh-128x16-12k": ({}, {**FIXED, "steps": 12000}),
    "fresh-256x16-12k": ({"hidden": 256}, {**FIXED, "steps": 12000}),
    "fresh-128x24-12k": ({"grid": 24}, {**FIXED, "steps": 12000}),
    "fresh-128x32-12k": ({"grid": 32}, {**FIXED, "steps": 12000}),
    # the same wider head through the finalize path (finalize.head_hidden), 12,000 steps up to 80 per keyframe
    "finalize-256-12k-per-kf-80": (None, {"head_hidden": 256, "steps": 12000, "steps_per_keyframe": 80}),
    "finalize-320-12k-per-kf-80": (None, {"head_hidden": 320, "steps": 12000, "steps_per_keyframe": 80}),
    # real time's streamed head is grid 8: the offline map's grid 16 with the wider head
    "fresh-256x16-12k-per-kf-80": ({"hidden": 256, "grid": 16}, {"steps": 12000, "steps_per_keyframe": 80}),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_scene_args(ap)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    ap.add_argument("--mode", choices=["offline", "realtime"], default="offline", help="how SLAM runs before the refits")
    args = ap.parse_args()
    print(f"# {platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads, torch {torch.__version__}")
    print(f"# {args.mode}, every {args.holdout_every}-th frame held out; pose graph once, then each variant refits the map")
    print(
        "scene | seed | variant | keyframes | steps | kf ATE cm | R@5 % | R@10 % | median cm | wrong | map KB | refit s | ms RANSAC"
    )
    for scene in args.scenes:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            split = HoldoutSplit(make_sequence(scene, args.max_frames, seed), args.holdout_every)
            full = preset_config(None, mode=args.mode).with_overrides(seed=seed)
            torch.manual_seed(seed)
            run = run_slam(split, full.with_overrides(finalize={"steps": 0}))
            queries = [run.extractor.extract(split.base.frame(int(i)), split.intrinsics) for i in split.held_out_indices]
            corrected = copy_system(run.system)
            corrected.config = corrected.mapper.config = full
            corrected.correct_poses()
            for name in args.variants:
                head_over, fin_over = VARIANTS[name]
                cfg = full.with_overrides(finalize=fin_over, **({"head": head_over} if head_over is not None else {}))
                system = copy_system(corrected)
                system.config = system.mapper.config = system.tracker.config = cfg
                if head_over is not None:  # a new, untrained head centred where the old one was
                    system.replace_head(system.new_head(cfg.head))
                torch.manual_seed(seed)
                t0 = time.perf_counter()
                steps = system.finalize()
                refit_s = time.perf_counter() - t0
                r = judge(system, split, queries)
                print(
                    f"{scene} | {seed} | {name} | {len(system.keyframes)} | {steps} | {r['ate_cm']:.2f} | {r['r5']:.1f} | {r['r10']:.1f} | {r['med_cm']:.1f}"
                    f" | {r['wrong']} | {r['kb']:.0f} | {refit_s:.1f} | {r['ms_query']:.0f}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
