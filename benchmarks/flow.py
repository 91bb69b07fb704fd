"""Camera-rate poses by flow + PnP (aceslam.slam.flow) on the frames between those SLAM takes.

Every ``--every``-th frame is a reference with its ground-truth pose and the real-time extractor's
tracking keypoints (as if SLAM had tracked it
exactly: this isolates the in-between error); the frames after it, up to the next reference, are
posed by :class:`~aceslam.slam.flow.FlowTracker`. Beside it, what an app gets without it: the
reference pose held until the next SLAM pose. Prints share posed, median / p95 translation and
rotation error, and ms per frame (grey conversion + flow + PnP, one OpenCV thread).

    python benchmarks/flow.py [--scenes tum_fr1_rpy bonn_crowd_head synthetic-static] [--every 3] [--max-frames 300]
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from aceslam.config import FlowConfig  # noqa: E402
from aceslam.features.extractors import build_extractor  # noqa: E402
from aceslam.geometry import rotation_angle_deg  # noqa: E402
from aceslam.presets import preset_config  # noqa: E402
from aceslam.slam.flow import FlowTracker, to_gray  # noqa: E402
from reloc import SCENES, make_sequence  # noqa: E402


def pose_error(est: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    d = np.linalg.inv(gt) @ est
    return 100 * float(np.linalg.norm(est[:3, 3] - gt[:3, 3])), float(rotation_angle_deg(d[:3, :3]))


def run_scene(name: str, max_frames: int, every: int, config: FlowConfig, hold: bool) -> list[str]:
    seq = make_sequence(name, max_frames, 0)
    gt = seq.ground_truth
    tracker = FlowTracker(config, seq.intrinsics)
    extractor = build_extractor(preset_config(None, mode="realtime").features, torch.device("cpu"), None)
    flow_err: list = []
    hold_err: list = []
    ms: list = []
    posed = asked = 0
    ref_pose = None
    for i in range(len(seq)):
        frame = seq.frame(i)
        g = gt.pose_near(frame.timestamp, 0.02)
        if g is None:
            continue
        if i % every == 0 or ref_pose is None:
            gray = to_gray(frame.rgb_HW3)
            points = extractor.extract(frame, seq.intrinsics).track_points_K3.numpy()  # what real time uses
            tracker.set_reference(gray, points, g, frame.timestamp)
            ref_pose = g
            continue
        asked += 1
        t0 = time.perf_counter()
        r = tracker.track(to_gray(frame.rgb_HW3), frame.timestamp)
        ms.append((time.perf_counter() - t0) * 1000)
        hold_err.append(pose_error(ref_pose, g))
        if r.success:
            posed += 1
            flow_err.append(pose_error(r.world_from_cam, g))

    def stats(errs) -> str:
        if not errs:
            return "- | - | - | -"
        t, a = np.array(errs).T
        return f"{np.median(t):.2f} | {np.percentile(t, 95):.2f} | {np.median(a):.2f} | {np.percentile(a, 95):.2f}"

    rows = [
        f"{name} | flow ({config.model}) | {100 * posed / max(asked, 1):.1f} | {stats(flow_err)} | {np.median(ms):.1f} | {np.percentile(ms, 95):.1f}",
    ]
    return rows + ([f"{name} | hold last pose | 100.0 | {stats(hold_err)} | 0 | 0"] if hold else [])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", default=["tum_fr1_rpy", "bonn_crowd_head", "synthetic-static"], choices=SCENES)
    ap.add_argument("--every", type=int, default=3, help="a SLAM-tracked reference every N frames (3 = 10 Hz of 30)")
    ap.add_argument("--max-frames", type=int, default=300)
    ap.add_argument("--models", nargs="+", default=["rotation", "pnp"], choices=("rotation", "pnp"))
    args = ap.parse_args()
    cv2.setNumThreads(1)
    print(
        f"# {platform.processor() or platform.machine()}, OpenCV {cv2.__version__}, 1 thread; reference every {args.every} frames"
    )
    print("scene | poses | posed % | t med cm | t p95 cm | r med deg | r p95 deg | ms p50 | ms p95")
    for scene in args.scenes:
        for k, model in enumerate(args.models):
            for row in run_scene(scene, args.max_frames, args.every, FlowConfig(model=model), hold=k == 0):
                print(row, flush=True)


if __name__ == "__main__":
    main()
