"""A/B of the keyframe pose graph on one mapping run: the same stream, finished with and without it.

SLAM runs once over the mapping frames (every ``--holdout-every``-th frame held out) with the
finalize off; the system is then copied and finished twice: as tracked, and with the pose graph
before the final refit. Prints keyframe ATE, held-out recall and the pose graph's edges per
variant, so the difference is the backend's alone (same tracking, same random streams).
``--variant NAME:SECTION.FIELD=VALUE,...`` adds a finish with the pose graph under those overrides
(e.g. ``loop16:backend.loop_candidates=16,backend.loop_max_distance_m=1.6``); the held-out
queries go through the saved map as a user's do (its depth correction, if any, applied).

    python benchmarks/backend_ab.py --scenes tum_fr1_rpy [--max-frames N] [--seeds N] [--mode realtime]
        [--variant NAME:OVERRIDES ...] [--no-as-tracked]
"""

from __future__ import annotations

import argparse
import copy
import platform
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
from overrides import parse_overrides  # noqa: E402
from reloc import add_scene_args, make_sequence  # noqa: E402


def copy_system(system):
    """A deep copy of a streamed system (its locks replaced by fresh ones: they cannot be copied)."""
    locks = [system.timer._lock, system.mapper._prepared_lock]
    if system.live_graph is not None:
        locks.append(system.live_graph._lock)
    return copy.deepcopy(system, memo={id(lock): threading.Lock() for lock in locks})


def finish(system, config, split: HoldoutSplit, extractor, with_backend: bool) -> dict:
    system = copy_system(system)
    system.config = system.mapper.config = config
    system.backend.config = config.backend  # its edge cache (the live graph's edges) kept
    t0 = time.perf_counter()
    graph = system.correct_poses() if with_backend else None
    graph_s = time.perf_counter() - t0
    system.finalize()
    return {**judge(system, split, extractor=extractor), "graph": graph, "graph_s": graph_s}


def judge(system, split: HoldoutSplit, queries=None, extractor=None) -> dict:
    """A finished system as a user meets it: keyframe ATE (keyframes relocalized against its map),
    held-out recall from the saved fp16 artifact, map KB, mean ms per query (with extraction for frames). ``queries``:
    the held-out frames' features, relocalized as they are; None: the held-out RGB-D frames through
    the map's own extraction (``extractor``: the run's) and depth correction, as a user's queries go."""
    gt = split.ground_truth
    traj = keyframe_trajectory(system.final_keyframe_results())
    stats = {"feature_scale": system.config.features.scale}
    if system.depth_correction is not None:
        stats |= system.depth_correction.to_stats()
    ex_id, ex_sha = (extractor.extractor_id, extractor.weights_sha256) if extractor is not None else ("xfeat-dense", "0" * 64)
    blob = serialize(build_artifact(system.head, ex_id, ex_sha, system.head.descriptor_dim, stats), None)
    scene_map = SceneMap(
        parse(blob, None, allow_unsigned=True), torch.device("cpu"), feature_config=system.config.features, seed=0
    )
    out = []
    for k, i in enumerate(split.held_out_indices):
        frame = split.base.frame(int(i)) if queries is None else None
        t0 = time.perf_counter()
        r = scene_map.relocalize(frame, split.intrinsics) if frame is not None else scene_map.relocalize_features(queries[k])
        seconds = time.perf_counter() - t0
        ts = frame.timestamp if frame is not None else queries[k].timestamp
        out.append(QueryOutcome(ts, r.success, r.world_from_cam, r.inliers, r.inlier_ratio, seconds))
    ev = evaluate_queries(gt, map_to_reference(gt, traj), out).summary()
    return {
        "ate_cm": 100 * ate_rmse(gt, traj).rmse_m,
        "r5": 100 * ev["recall_5cm_5deg"],
        "r10": 100 * ev["recall_10cm_10deg"],
        "med_cm": 100 * ev["median_trans_err_m"],
        "wrong": ev["wrong_returned"],
        "kb": len(blob) / 1024,
        "ms_query": 1000 * float(np.mean([q.seconds for q in out[1:] or out])),
    }


def parse_variant(text: str) -> tuple[str, dict]:
    """``NAME:SECTION.FIELD=VALUE,...`` → (NAME, nested overrides)."""
    name, _, rest = text.partition(":")
    if not name or not rest:
        raise SystemExit(f"--variant wants NAME:SECTION.FIELD=VALUE,..., got {text!r}")
    return name, parse_overrides(rest.split(","))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_scene_args(ap)
    ap.add_argument("--mode", choices=("offline", "realtime"), default="offline")
    ap.add_argument("--variant", action="append", default=[], help="NAME:SECTION.FIELD=VALUE,... (pose graph on)")
    ap.add_argument("--no-as-tracked", action="store_true", help="skip the finish without the pose graph")
    args = ap.parse_args()
    variants = [parse_variant(v) for v in args.variant]
    print(
        f"# {args.mode}, every {args.holdout_every}-th frame held out; {platform.processor() or platform.machine()}, torch {torch.__version__}"
    )
    print(
        "scene | seed | variant | kf ATE cm | R@5 % | R@10 % | median cm | wrong | edges seq/loop | max move cm | graph s | refit+judge s"
    )
    for scene in args.scenes:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            split = HoldoutSplit(make_sequence(scene, args.max_frames, seed), args.holdout_every)
            full = preset_config(None, mode=args.mode).with_overrides(seed=seed)
            stream = full.with_overrides(finalize={"steps": 0})
            torch.manual_seed(seed)
            run = run_slam(split, stream)
            run.system.head_dim = run.extractor.descriptor_dim
            arms = [] if args.no_as_tracked else [("as tracked", full, False)]
            arms += [("pose graph", full, True)] + [(n, full.with_overrides(**o), True) for n, o in variants]
            for name, config, with_backend in arms:
                t0 = time.perf_counter()
                r = finish(run.system, config, split, run.extractor, with_backend)
                g = r["graph"]
                edges = f"{g.sequential_edges}/{g.loop_edges}" if g else "-"
                move = f"{100 * g.max_move_m:.1f}" if g else "-"
                print(
                    f"{scene} | {seed} | {name} | {r['ate_cm']:.2f} | {r['r5']:.1f} | {r['r10']:.1f} | {r['med_cm']:.2f}"
                    f" | {r['wrong']} | {edges} | {move} | {r['graph_s']:.1f} | {time.perf_counter() - t0:.0f}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
