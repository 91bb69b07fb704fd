"""Camera-rate poses by flow (aceslam.slam.flow) for every frame, as in real time, with ground truth.

Every ``--every``-th frame stands for a frame SLAM tracked: its ground-truth pose and the
real-time extractor's tracking keypoints reach the tracker ``--lag`` frames later (SLAM answers
~0.1–0.3 s after a frame arrives), exactly like the camera thread. Every frame is posed on
arrival by :class:`~aceslam.slam.flow.FlowTracker`; beside it, what an app gets without it: the
newest SLAM pose held. Prints share posed, median / p95 position and rotation error, and ms per
frame of the tracker (flow + rotation, one OpenCV thread).

    python benchmarks/flow.py [--scenes tum_fr1_rpy bonn_crowd_head synthetic-static] [--every 3] [--lag 6]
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
from overrides import parse_overrides  # noqa: E402
from reloc import SCENES, make_sequence  # noqa: E402


def pose_error(est: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    d = np.linalg.inv(gt) @ est
    return 100 * float(np.linalg.norm(est[:3, 3] - gt[:3, 3])), float(rotation_angle_deg(d[:3, :3]))


def run_scene(name: str, max_frames: int, every: int, lag: int, config: FlowConfig) -> list[str]:
    seq = make_sequence(name, max_frames, 0)
    gt = seq.ground_truth
    tracker = FlowTracker(config, seq.intrinsics)
    extractor = build_extractor(preset_config(None, mode="realtime").features, torch.device("cpu"), None)
    flow_err: list = []
    hold_err: list = []
    ms: list = []
    pending: dict[int, tuple] = {}  # frame index the reference arrives at -> (grey, points, pose, time)
    held = None
    posed = asked = 0
    for i in range(len(seq)):
        frame = seq.frame(i)
        gray = to_gray(frame.rgb_HW3)
        g = gt.pose_near(frame.timestamp, 0.02)
        if i in pending:  # SLAM's answer for an older frame arrives now
            ref = pending.pop(i)
            tracker.set_reference(*ref)
            held = ref[2]
        if g is not None and i % every == 0:
            points = extractor.extract(frame, seq.intrinsics).track_points_K3.numpy()
            pending[i + lag] = (gray, points, g, frame.timestamp)
        if g is None or held is None:
            continue
        asked += 1
        t0 = time.perf_counter()
        r = tracker.track(gray, frame.timestamp)
        ms.append((time.perf_counter() - t0) * 1000)
        hold_err.append(pose_error(held, g))
        if r.success:
            posed += 1
            flow_err.append(pose_error(r.world_from_cam, g))

    def stats(errs) -> str:
        if not errs:
            return "- | - | - | -"
        t, a = np.array(errs).T
        return f"{np.median(t):.2f} | {np.percentile(t, 95):.2f} | {np.median(a):.2f} | {np.percentile(a, 95):.2f}"

    return [
        f"{name} | flow | {100 * posed / max(asked, 1):.1f} | {stats(flow_err)} | {np.median(ms):.1f} | {np.percentile(ms, 95):.1f}",
        f"{name} | hold newest SLAM pose | 100.0 | {stats(hold_err)} | 0 | 0",
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", default=["tum_fr1_rpy", "bonn_crowd_head", "synthetic-static"], choices=SCENES)
    ap.add_argument("--every", type=int, default=3, help="a SLAM-tracked frame every N frames (3 = 10 Hz of 30)")
    ap.add_argument("--lag", type=int, default=6, help="frames until SLAM's pose of it arrives (6 = 0.2 s at 30 Hz)")
    ap.add_argument("--max-frames", type=int, default=300)
    ap.add_argument("--set", nargs="*", default=[], metavar="flow.FIELD=VALUE", help="FlowConfig overrides")
    args = ap.parse_args()
    config = FlowConfig(**parse_overrides(args.set).get("flow", {}))
    cv2.setNumThreads(1)
    print(
        f"# {platform.processor() or platform.machine()}, OpenCV {cv2.__version__}, 1 thread; "
        f"SLAM frame every {args.every}, its pose {args.lag} frames later"
    )
    print("scene | poses | posed % | t med cm | t p95 cm | r med deg | r p95 deg | ms p50 | ms p95")
    for scene in args.scenes:
        for row in run_scene(scene, args.max_frames, args.every, args.lag, config):
            print(row, flush=True)


if __name__ == "__main__":
    main()
