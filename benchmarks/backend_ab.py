"""A/B of the keyframe pose graph on one mapping run: the same stream, finished with and without it.

SLAM runs once over the mapping frames (every ``--holdout-every``-th frame held out) with the
finalize off; the system is then copied and finished twice: as tracked, and with the pose graph
before the final refit. Prints keyframe ATE, held-out recall and the pose graph's edges per
variant, so the difference is the backend's alone (same tracking, same random streams).

    python benchmarks/backend_ab.py --scenes tum_fr1_rpy [--max-frames N] [--seeds N] [--mode realtime]
"""

from __future__ import annotations

import argparse
import copy
import sys
import threading
import time
from pathlib import Path

import numpy as np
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
from reloc import add_scene_args, make_sequence  # noqa: E402


def copy_system(system):
    """A deep copy of a streamed system (its locks replaced by fresh ones: they cannot be copied)."""
    locks = [system.timer._lock, system.mapper._prepared_lock]
    if system.live_graph is not None:
        locks.append(system.live_graph._lock)
    return copy.deepcopy(system, memo={id(lock): threading.Lock() for lock in locks})


def finish(system, config, split: HoldoutSplit, queries, with_backend: bool) -> dict:
    system = copy_system(system)
    system.config = system.mapper.config = config
    t0 = time.perf_counter()
    graph = system.backend.optimize(system.keyframes) if with_backend else None
    graph_s = time.perf_counter() - t0
    system.finalize()
    return {**judge(system, split, queries), "graph": graph, "graph_s": graph_s}


def judge(system, split: HoldoutSplit, queries) -> dict:
    """A finished system as a user meets it: keyframe ATE (keyframes relocalized against its map),
    held-out recall from the saved fp16 artifact, map KB, mean RANSAC ms per query."""
    gt = split.ground_truth
    traj = keyframe_trajectory(system.final_keyframe_results())
    blob = serialize(build_artifact(system.head, "xfeat-dense", "0" * 64, system.head.descriptor_dim, {}), None)
    scene_map = SceneMap(parse(blob, None, allow_unsigned=True), torch.device("cpu"), seed=0)
    out = []
    for f in queries:
        t0 = time.perf_counter()
        r = scene_map.relocalize_features(f)
        out.append(QueryOutcome(f.timestamp, r.success, r.world_from_cam, r.inliers, r.inlier_ratio, time.perf_counter() - t0))
    ev = evaluate_queries(gt, map_to_reference(gt, traj), out).summary()
    return {
        "ate_cm": 100 * ate_rmse(gt, traj).rmse_m,
        "r5": 100 * ev["recall_5cm_5deg"],
        "r10": 100 * ev["recall_10cm_10deg"],
        "med_cm": 100 * ev["median_trans_err_m"],
        "wrong": ev["wrong_returned"],
        "kb": len(blob) / 1024,
        "ms_ransac": 1000 * float(np.mean([q.seconds for q in out[1:] or out])),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_scene_args(ap)
    ap.add_argument("--mode", choices=("offline", "realtime"), default="offline")
    args = ap.parse_args()
    print(f"# {args.mode}, every {args.holdout_every}-th frame held out")
    print("scene | seed | variant | kf ATE cm | R@5 % | R@10 % | wrong | edges seq/loop | max move cm | graph s")
    for scene in args.scenes:
        for seed in range(args.seeds):
            split = HoldoutSplit(make_sequence(scene, args.max_frames, seed), args.holdout_every)
            full = preset_config(None, mode=args.mode).with_overrides(seed=seed)
            stream = full.with_overrides(finalize={"steps": 0})
            torch.manual_seed(seed)
            run = run_slam(split, stream)
            run.system.head_dim = run.extractor.descriptor_dim
            queries = [run.extractor.extract(split.base.frame(int(i)), split.intrinsics) for i in split.held_out_indices]
            for with_backend in (False, True):
                r = finish(run.system, full, split, queries, with_backend)
                g = r["graph"]
                edges = f"{g.sequential_edges}/{g.loop_edges}" if g else "-"
                move = f"{100 * g.max_move_m:.1f}" if g else "-"
                name = "pose graph" if with_backend else "as tracked"
                print(
                    f"{scene} | {seed} | {name} | {r['ate_cm']:.2f} | {r['r5']:.1f} | {r['r10']:.1f} | {r['wrong']}"
                    f" | {edges} | {move} | {r['graph_s']:.1f}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
