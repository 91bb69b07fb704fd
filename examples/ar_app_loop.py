"""A simulated AR app: drifting on-device tracking, kept in place by relocalizing against the server.

1. Map the room: stream a capture to the server (a SLAM session) → a map id.
2. Walk the room again as an AR app would: the device's own tracking (VIO-like) accumulates drift
   on the true relative motion; every ``--reloc-every`` frames the app sends one frame's features
   to the server, gets ``map_from_cam`` and re-aligns its local world to the map
   (``map_from_local``). A virtual anchor placed in the map must stay at its physical place.
3. Print the anchor's error in the camera view (what the user sees) with and without relocalization.

    python examples/ar_app_loop.py                    # 90 frames at 320x240, local server
    python examples/ar_app_loop.py --frames 300 --width 640 --reloc-every 15
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from _common import (
    FINISH_TIMEOUT_S,
    ExampleError,
    add_sequence_args,
    add_server_args,
    add_stream_args,
    note,
    run_example,
    server_or_local,
    stream_realtime,
)
from _frames import synthetic
from aceslam_client import Client, poses

ANCHOR_IN_MAP = np.array([0.0, 0.0, 1.5])  # 1.5 m in front of the first mapped camera
MIN_RELOC_INLIER_RATIO = 0.2  # weaker answers are not trusted to re-align the app


def noisy_tracking(gt_F44: np.ndarray, rng, rot_bias_deg: float, trans_bias_m: float) -> np.ndarray:
    """``local_from_cam`` of every frame: the true frame-to-frame motion with a constant bias and
    noise composed on it (drift grows with time, as with visual-inertial odometry)."""
    axis = rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    direction = rng.standard_normal(3)
    direction /= np.linalg.norm(direction)
    out = np.empty_like(gt_F44)
    out[0] = np.eye(4)
    for i in range(1, len(gt_F44)):
        rel = poses.invert(gt_F44[i - 1]) @ gt_F44[i]
        err = np.eye(4)
        rvec = np.radians(rot_bias_deg) * axis + np.radians(rot_bias_deg) * rng.standard_normal(3)
        err[:3, :3] = cv2.Rodrigues(rvec)[0]
        err[:3, 3] = trans_bias_m * direction + trans_bias_m * rng.standard_normal(3)
        out[i] = out[i - 1] @ rel @ err
    return out


def mapping_walk(frames: list, passes: int) -> list:
    """The mapping capture: the path walked ``passes`` times (forth, back, ...), timestamps running on."""
    from aceslam.io.camera import RGBDFrame

    walk, dt = [], frames[1].timestamp - frames[0].timestamp if len(frames) > 1 else 1 / 30
    for k in range(passes):
        for f in frames if k % 2 == 0 else frames[::-1]:
            t = frames[0].timestamp + dt * len(walk)
            walk.append(RGBDFrame(f.index, t, f.rgb_HW3, f.depth_HW))
    return walk


def map_to_ground_truth(result, gt) -> np.ndarray:
    """``gt_from_map``: the session's keyframe poses fitted to the ground truth (evaluation only)."""
    from aceslam.eval.ate import pose_aligned_errors
    from aceslam.io.trajectory import poses_from_list

    est = poses_from_list(
        [k.timestamp for k in result.keyframe_poses], [np.asarray(k.world_from_cam) for k in result.keyframe_poses]
    )
    if len(est) < 3:
        raise ExampleError(
            f"the mapping session made {len(est)} keyframes (3 needed to place its map; the server skipped "
            f"{result.frames_skipped} of {result.frames_received} frames): try --speed 0.5 or more --frames"
        )
    return pose_aligned_errors(gt, est)[2]


def run_app(client, map_id, extractor, frames, camera, local_from_cam, reloc_every: int) -> tuple[np.ndarray, list]:
    """The app loop: ``map_from_cam`` as the app believes it, per frame, and the relocalization log."""
    map_from_local = None
    believed, log = [], []
    for i, f in enumerate(frames):
        if map_from_local is None or (reloc_every > 0 and i % reloc_every == 0):
            r = client.localize_frame(map_id, extractor, f.rgb_HW3, f.depth_HW, camera)
            log.append((i, r.success, r.inlier_ratio, r.timings_ms.total))
            if r.success and r.inlier_ratio >= MIN_RELOC_INLIER_RATIO:
                map_from_local = poses.map_from_local(r.world_from_cam_44(), local_from_cam[i])
        believed.append((map_from_local if map_from_local is not None else np.eye(4)) @ local_from_cam[i])
    return np.array(believed), log


def anchor_errors(believed_map_from_cam: np.ndarray, gt_F44: np.ndarray, gt_from_map: np.ndarray) -> np.ndarray:
    """Metres between where the app draws the anchor and where it is, in each camera's view."""
    errs = []
    for T_believed, T_true in zip(believed_map_from_cam, gt_F44):
        drawn = poses.transform_point(poses.invert(T_believed), ANCHOR_IN_MAP)
        true = poses.transform_point(poses.invert(T_true) @ gt_from_map, ANCHOR_IN_MAP)
        errs.append(np.linalg.norm(drawn - true))
    return np.array(errs)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_server_args(p)
    add_sequence_args(p, frames=90)
    add_stream_args(p)
    p.add_argument("--map-passes", type=int, default=2, metavar="N", help="times the mapping capture walks the path (default: 2)")
    p.add_argument("--reloc-every", type=int, default=10, metavar="N", help="frames between relocalization queries (default: 10)")
    p.add_argument(
        "--rot-drift-deg",
        type=float,
        default=0.05,
        metavar="DEG",
        help="tracking rotation bias per frame, degrees (default: 0.05)",
    )
    p.add_argument(
        "--trans-drift-mm", type=float, default=1.5, metavar="MM", help="tracking translation bias per frame, mm (default: 1.5)"
    )
    args = p.parse_args()

    note(f"rendering {args.frames} frames of the synthetic room")
    seq, frames, camera = synthetic(args.frames, args.width, args.seed)
    gt = seq.ground_truth
    with server_or_local(args.server, args.api_key) as server, Client(server.url, server.api_key) as client:
        extractor = client.feature_extractor()
        walk = mapping_walk(frames, args.map_passes)
        note(
            f"1. mapping: streaming {len(walk)} frames to a SLAM session at {args.speed:g}x real time ({len(walk) / 30 / args.speed:.0f} s), then finishing"
        )
        with client.session(extractor) as session:
            stream_realtime(session, walk, camera, speed=args.speed)
            map_id = session.finish(timeout=FINISH_TIMEOUT_S)
        print(f"mapped the room in a session: map {map_id}, {session.result.keyframes} keyframes")
        gt_from_map = map_to_ground_truth(session.result, gt)

        note(f"2. the app walks {len(frames)} frames twice: without and with relocalization every {args.reloc_every}")
        local = noisy_tracking(
            gt.world_from_cam_F44, np.random.default_rng(args.seed), args.rot_drift_deg, args.trans_drift_mm / 1000
        )
        no_reloc, _ = run_app(client, map_id, extractor, frames, camera, local, reloc_every=0)
        with_reloc, log = run_app(client, map_id, extractor, frames, camera, local, reloc_every=args.reloc_every)

    e0 = anchor_errors(no_reloc, gt.world_from_cam_F44, gt_from_map)
    e1 = anchor_errors(with_reloc, gt.world_from_cam_F44, gt_from_map)
    ok = sum(s for _, s, _, _ in log)
    print(f"relocalization: {ok}/{len(log)} queries succeeded, median {np.median([t for *_, t in log]):.0f} ms on the server")
    print("frame  anchor error without reloc   with reloc every", args.reloc_every)
    for i in range(0, len(frames), max(1, len(frames) // 10)):
        print(f"{i:5d}  {e0[i] * 100:8.1f} cm {e1[i] * 100:22.1f} cm")
    print(
        f"anchor drift without relocalization: mean {e0.mean() * 100:.1f} cm, max {e0.max() * 100:.1f} cm, final {e0[-1] * 100:.1f} cm"
    )
    print(
        f"anchor drift with relocalization:    mean {e1.mean() * 100:.1f} cm, max {e1.max() * 100:.1f} cm, final {e1[-1] * 100:.1f} cm"
    )


if __name__ == "__main__":
    run_example(main)
