"""Relocalization benchmark: held-out recall of our map beside a keypoint-map baseline.

For each sequence and seed: every K-th frame is held out of SLAM entirely (``--holdout-every``,
the protocol of ``aceslam run --holdout-every``); offline SLAM maps the rest; the saved map (fp16
artifact, as a user downloads it) relocalizes each held-out frame from scratch, extraction
included; poses are judged after ONE rigid map→ground-truth transform fitted on the map's keyframe
trajectory. In the same run, the keypoint baseline (``benchmarks/keypoint_map.py``: XFeat sparse
points placed at ground-truth poses, brute-force matching, Kabsch RANSAC) answers the same frames,
at full size and shrunk to ``--baseline-bytes``. Also printed: keyframe ATE, offline seconds per
frame over the first and last 50 frames (constant cost), wrong poses returned (> 25 cm / 10°).

    python benchmarks/reloc.py [--scenes ...] [--seeds N] [--max-frames N] [--holdout-every K] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from aceslam.artifact import build_artifact, parse, serialize  # noqa: E402
from aceslam.artifact.maps import SceneMap, run_training_stats  # noqa: E402
from aceslam.eval.ate import DEFAULT_MAX_DT_S, ate_rmse  # noqa: E402
from aceslam.eval.reloc import QueryOutcome, evaluate_queries, map_to_reference  # noqa: E402
from aceslam.io.holdout import HoldoutSplit  # noqa: E402
from aceslam.io.synthetic import SyntheticSequence, preset  # noqa: E402
from aceslam.io.tum import TumSequence  # noqa: E402
from aceslam.presets import preset_config  # noqa: E402
from aceslam.slam.runner import run_slam  # noqa: E402
from keypoint_map import KeypointBaseline  # noqa: E402
from overrides import parse_overrides  # noqa: E402

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
SCENES = ("synthetic-static", "synthetic-dynamic", "synthetic-crowd", "tum_fr1_rpy", "bonn_crowd_head")


def make_sequence(name: str, max_frames: int | None, seed: int, gt_depth_sync: bool = False):
    """The scene's sequence; ``gt_depth_sync``: real depth re-rendered at the colour time (gt_depth_sync.py)."""
    n = max_frames or 300
    if name == "synthetic-static":
        return SyntheticSequence(preset("demo", num_frames=n, seed=7 + seed))
    if name == "synthetic-dynamic":
        return SyntheticSequence(preset("dynamic", num_frames=n, seed=8 + seed))
    if name == "synthetic-crowd":  # 7 people crossing close in front of a slow camera
        return SyntheticSequence(preset("crowd", num_frames=n, seed=9 + seed))
    if gt_depth_sync:
        from gt_depth_sync import GroundTruthSyncedDepth

        return GroundTruthSyncedDepth(SHARED / name, max_frames=max_frames)
    return TumSequence(SHARED / name, max_frames=max_frames)


def add_scene_args(ap: argparse.ArgumentParser) -> None:
    """--scenes / --seeds / --max-frames / --holdout-every, as the held-out benchmarks take them."""
    ap.add_argument("--scenes", nargs="+", default=["tum_fr1_rpy"], choices=SCENES)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--first-seed", type=int, default=0, help="seeds S, S+1, ... (held-out checks on unseen seeds)")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--holdout-every", type=int, default=10)


class FrameClock:
    """Offline progress callback: seconds spent on each frame (extraction + tracking + its cycles)."""

    def __init__(self) -> None:
        self.stamps: list[float] = []

    def __call__(self, done: int, total: int) -> None:
        self.stamps.append(time.perf_counter())

    def per_frame_s(self) -> np.ndarray:
        return np.diff(np.asarray(self.stamps))


def ours(
    split: HoldoutSplit, seed: int, save: Path | None = None, overrides: dict | None = None
) -> tuple[dict, list[QueryOutcome]]:
    cfg = preset_config(None, mode="offline").with_overrides(seed=seed, **(overrides or {}))
    clock = FrameClock()
    torch.manual_seed(seed)
    run = run_slam(split, cfg, progress=clock)
    ex = run.extractor
    stats = run_training_stats(run)  # its depth correction with it: queries are corrected as the map was
    blob = serialize(build_artifact(run.system.head, ex.extractor_id, ex.weights_sha256, ex.descriptor_dim, stats), None)
    if save is not None:  # the map, its keyframes and the held-out list: query variants without re-mapping
        from aceslam.io.holdout import write_timestamps
        from aceslam.io.trajectory import write_tum_trajectory

        save.mkdir(parents=True, exist_ok=True)
        (save / "map.acemap").write_bytes(blob)
        write_tum_trajectory(save / "trajectory.txt", run.keyframe_trajectory)
        write_timestamps(save / "holdout.txt", split.held_out_timestamps)
    scene_map = SceneMap(parse(blob, None, allow_unsigned=True), torch.device("cpu"), feature_config=cfg.features, seed=seed)
    outcomes = []
    base = split.base
    for i in split.held_out_indices:
        frame = base.frame(int(i))
        t0 = time.perf_counter()
        r = scene_map.relocalize(frame, base.intrinsics)
        outcomes.append(
            QueryOutcome(frame.timestamp, r.success, r.world_from_cam, r.inliers, r.inlier_ratio, time.perf_counter() - t0)
        )
    onnx_ms = _onnx_query_ms(scene_map, split, cfg)
    per_frame = clock.per_frame_s()
    gt = split.ground_truth
    row = {
        "map_bytes": len(blob),
        "ate_m": ate_rmse(gt, run.keyframe_trajectory).rmse_m,
        "s_per_frame_first50": float(np.mean(per_frame[:50])),
        "s_per_frame_last50": float(np.mean(per_frame[-50:])),
        "finalize_s": run.finalize_s,
    }
    align = map_to_reference(gt, run.keyframe_trajectory)
    ev = evaluate_queries(gt, align, outcomes)
    row.update(ev.summary())
    row["ms_per_query"] = 1000 * float(np.mean([q.seconds for q in outcomes[1:] or outcomes]))  # first one warms up
    row["ms_per_query_onnx"] = onnx_ms
    row["confidence"] = _confidence_table(gt, align, outcomes)
    return row, outcomes


def _onnx_query_ms(scene_map: SceneMap, split: HoldoutSplit, cfg) -> float:
    """Mean ms per held-out query as an app makes it: the client's ONNX extractor (onnxruntime,
    all cores) on the RGB-D frame, then the map's RANSAC; the first query warms up."""
    import tempfile

    from aceslam.features.onnx_export import export_extractor
    from aceslam_client.features import FeatureExtractor
    from aceslam_client.protocol.wire import CameraModel

    with tempfile.TemporaryDirectory() as tmp:
        model_path, _ = export_extractor(tmp, cfg.features)
        ex = FeatureExtractor(model_path, num_threads=0)
    K = split.intrinsics
    camera = CameraModel(K.fx, K.fy, K.cx, K.cy, tuple(K.dist))
    seconds = []
    for i in split.held_out_indices:
        frame = split.base.frame(int(i))
        t0 = time.perf_counter()
        f = ex.extract(frame.rgb_HW3, frame.depth_HW, camera)
        scene_map.relocalize_points(torch.from_numpy(f.descriptors_ND), torch.from_numpy(f.points_cam_N3))
        seconds.append(time.perf_counter() - t0)
    return 1000 * float(np.mean(seconds[1:] or seconds))


def _confidence_table(reference, ref_from_map_44: np.ndarray, outcomes: list[QueryOutcome]) -> list[dict]:
    """Per query with a pose (returned or rejected by the λ gate): inliers, λ, error — for
    calibrating the "not found" threshold below the gate too (``benchmarks/confidence.py``)."""
    posed = [q for q in outcomes if q.inliers > 0 and reference.pose_near(q.timestamp, DEFAULT_MAX_DT_S) is not None]
    ev = evaluate_queries(reference, ref_from_map_44, [replace(q, success=True) for q in posed])
    return [
        {"returned": q.success, "inliers": q.inliers, "ratio": q.inlier_ratio, "t_err_m": float(te), "r_err_deg": float(re)}
        for q, te, re in zip(posed, ev.trans_err_m_Q, ev.rot_err_deg_Q)
    ]


def baseline(split: HoldoutSplit, max_bytes: int | None, stride: int, seed: int) -> dict:
    kb = KeypointBaseline(torch.device("cpu"), seed=seed)
    kmap = kb.build(split.base, split.kept_indices[::stride], max_bytes)
    outcomes = []
    for i in split.held_out_indices:
        r, s = kb.relocalize(kmap, split.base, int(i))
        outcomes.append(
            QueryOutcome(float(split.base.timestamps_F[i]), r.success, r.world_from_cam, r.inliers, r.inlier_ratio, s)
        )
    ev = evaluate_queries(split.ground_truth, np.eye(4), outcomes)  # the map is in the ground truth's frame
    row = {"map_bytes": kmap.bytes, "frames_in_map": kmap.frames_used, **ev.summary()}
    row["ms_per_query"] = 1000 * float(np.mean([q.seconds for q in outcomes[1:] or outcomes]))
    return row


def fmt(v, d=3) -> str:
    return "n/a" if v is None else (f"{v:.{d}f}" if isinstance(v, float) else str(v))


def print_row(scene: str, who: str, r: dict) -> None:
    cells = [
        scene,
        who,
        f"{100 * r['recall_5cm_5deg']:.1f}",
        f"{100 * r['recall_10cm_10deg']:.1f}",
        fmt(100 * r["median_trans_err_m"] if np.isfinite(r["median_trans_err_m"]) else None, 1),
        fmt(r["median_rot_err_deg"] if np.isfinite(r["median_rot_err_deg"]) else None, 2),
        str(r["wrong_returned"]),
        f"{r['ms_per_query']:.0f}" + (f" ({r['ms_per_query_onnx']:.0f})" if "ms_per_query_onnx" in r else ""),
        f"{r['map_bytes'] / 1024:.0f}",
        fmt(100 * r["ate_m"], 2) if "ate_m" in r else "",
        f"{r['s_per_frame_first50']:.2f}/{r['s_per_frame_last50']:.2f}" if "s_per_frame_first50" in r else "",
    ]
    print(" | ".join(cells), flush=True)


def mean_rows(rows: list[dict]) -> dict:
    keys = [k for k, v in rows[0].items() if isinstance(v, (int, float)) and v is not None]
    out = {k: float(np.mean([r[k] for r in rows])) for k in keys}
    out["wrong_returned"] = int(sum(r["wrong_returned"] for r in rows))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", default=list(SCENES), choices=SCENES)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--first-seed", type=int, default=0, help="seeds S, S+1, ... (held-out checks on unseen seeds)")
    ap.add_argument("--max-frames", type=int, default=None, help="first N frames (synthetic: N frames; default 300 / all)")
    ap.add_argument("--holdout-every", type=int, default=10)
    ap.add_argument("--baseline-stride", type=int, default=2, help="baseline maps every S-th mapping frame")
    ap.add_argument("--baseline-bytes", type=int, default=1_000_000, help="the shrunk baseline's size budget")
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument(
        "--set", nargs="*", default=[], metavar="SECTION.FIELD=VALUE", help="config overrides of ours, e.g. head.grid=24"
    )
    ap.add_argument("--gt-depth-sync", action="store_true", help="what-if: real depth warped to the colour time by ground truth")
    ap.add_argument(
        "--save-maps", type=Path, default=None, metavar="DIR", help="write each map with its trajectory.txt and holdout.txt"
    )
    args = ap.parse_args()

    print(f"# {platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads, torch {torch.__version__}")
    print(f"# held out: every {args.holdout_every}-th frame; {args.seeds} seed(s); recall after one keyframe-fitted alignment")
    if args.gt_depth_sync:
        print("# real depth warped to each colour image's time by ground truth (a what-if, not a real run)")
    if args.set:
        print(f"# ours with {' '.join(args.set)}")
    print(
        "scene | method | R@5cm5° % | R@10cm10° % | med cm | med ° | wrong | ms/query (ONNX features) | map KB | kf ATE cm | s/frame first/last 50"
    )
    results: dict = {}
    for scene in args.scenes:
        if scene.startswith(("tum", "bonn")) and not (SHARED / scene).is_dir():
            print(f"# skipping {scene}: {SHARED / scene} absent", file=sys.stderr)
            continue
        ours_rows, base_rows, small_rows = [], [], []
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            split = HoldoutSplit(make_sequence(scene, args.max_frames, seed, args.gt_depth_sync), args.holdout_every)
            row, _ = ours(split, seed, args.save_maps / f"{scene}-s{seed}" if args.save_maps else None, parse_overrides(args.set))
            ours_rows.append(row)
            print_row(scene, f"ours seed {seed}", row)
            if not args.no_baseline and seed == args.first_seed:  # the baseline's map is built from ground truth: one seed
                base_rows.append(baseline(split, None, args.baseline_stride, seed))
                print_row(scene, "keypoint map", base_rows[-1])
                small_rows.append(baseline(split, args.baseline_bytes, args.baseline_stride, seed))
                print_row(scene, f"keypoint map <= {args.baseline_bytes / 1e6:.1f} MB", small_rows[-1])
        if args.seeds > 1:
            print_row(scene, f"ours mean of {args.seeds}", mean_rows(ours_rows))
        results[scene] = {"ours": ours_rows, "keypoint_map": base_rows, "keypoint_map_small": small_rows}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
