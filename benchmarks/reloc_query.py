"""Query-side variants on maps saved by ``benchmarks/reloc.py --save-maps``: no re-mapping.

Each held-out frame's features are extracted once; every RANSAC variant then relocalizes them
against the same map, judged as in ``benchmarks/reloc.py`` (one keyframe-fitted alignment). Also
prints, per variant, the inlier counts of right and wrong returned poses, to place the "not found"
threshold.

    python benchmarks/reloc_query.py MAPS_DIR [--hypotheses 64 256 1024] [--max-points 1024 4096]
        [--threshold-m 0.10 0.05] [--refine-threshold-m 0 0.05]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from aceslam.artifact import parse  # noqa: E402
from aceslam.artifact.maps import SceneMap  # noqa: E402
from aceslam.eval.reloc import QueryOutcome, evaluate_queries, map_to_reference  # noqa: E402
from aceslam.io.holdout import indices_of, read_timestamps  # noqa: E402
from aceslam.io.trajectory import read_tum_trajectory  # noqa: E402
from reloc import make_sequence  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("maps", type=Path)
    ap.add_argument("--hypotheses", type=int, nargs="+", default=[64, 256, 1024])
    ap.add_argument("--max-points", type=int, nargs="+", default=[1024])
    ap.add_argument("--threshold-m", type=float, nargs="+", default=[0.10])
    ap.add_argument(
        "--refine-threshold-m", type=float, nargs="+", default=[0.0], help="refinement inliers on the map's points (0 = τ)"
    )
    ap.add_argument("--max-frames", type=int, default=None)
    args = ap.parse_args()
    print("map | H | points | τ cm | refine cm | R@5 % | R@10 % | returned | wrong | min inl right | max inl wrong | ms ransac")
    for d in sorted(p for p in args.maps.iterdir() if (p / "map.acemap").is_file()):
        scene, seed = d.name.rsplit("-s", 1)
        seq = make_sequence(scene, args.max_frames, int(seed))
        art = parse((d / "map.acemap").read_bytes(), None, allow_unsigned=True)
        scene_map = SceneMap(art, torch.device("cpu"))
        idx = indices_of(read_timestamps(d / "holdout.txt"), seq.timestamps_F, "holdout.txt")
        feats = [scene_map.extractor().extract(seq.frame(int(i)), seq.intrinsics) for i in idx]
        gt = seq.ground_truth
        align = map_to_reference(gt, read_tum_trajectory(d / "trajectory.txt"))
        base = scene_map.ransac
        for h in args.hypotheses:
            for m in args.max_points:
                for tau, refine in [(t, r) for t in args.threshold_m for r in args.refine_threshold_m]:
                    scene_map.ransac = replace(
                        base, hypotheses=h, max_points=m, inlier_threshold_m=tau, map_refine_threshold_m=refine
                    )
                    scene_map.generator.manual_seed(0)
                    out = []
                    for f in feats:
                        t0 = time.perf_counter()
                        r = scene_map.relocalize_features(f)
                        out.append(
                            QueryOutcome(
                                f.timestamp, r.success, r.world_from_cam, r.inliers, r.inlier_ratio, time.perf_counter() - t0
                            )
                        )
                    ev = evaluate_queries(gt, align, out)
                    s = ev.summary()
                    inl = np.array([q.inliers for q in out])
                    right = ev.returned_Q & ~ev.wrong_Q
                    print(
                        f"{d.name} | {h} | {m} | {100 * tau:.0f} | {100 * refine:.0f} | {100 * s['recall_5cm_5deg']:.1f} | {100 * s['recall_10cm_10deg']:.1f}"
                        f" | {s['returned']}/{s['queries']} | {s['wrong_returned']}"
                        f" | {inl[right].min() if right.any() else '-'} | {inl[ev.wrong_Q].max() if ev.wrong_Q.any() else '-'}"
                        f" | {1000 * np.mean([q.seconds for q in out]):.1f}",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
