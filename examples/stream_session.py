"""Stream an RGB-D capture to the server in real time; it runs ACE-SLAM and sends poses back;
finishing makes it sign and register the map.

    python examples/stream_session.py                       # 60 synthetic frames, local server
    python examples/stream_session.py --frames 300 --width 640 --server URL --api-key KEY
"""

from __future__ import annotations

import argparse

import numpy as np

from _common import (
    FINISH_TIMEOUT_S,
    add_sequence_args,
    add_server_args,
    add_stream_args,
    note,
    run_example,
    server_or_local,
    stream_realtime,
)
from _frames import synthetic
from aceslam_client import Client


def main() -> None:
    p = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    add_server_args(p)
    add_sequence_args(p)
    add_stream_args(p)
    p.add_argument("--preset", default=None, help="SDK preset for the session (default: the server's)")
    args = p.parse_args()

    note(f"rendering {args.frames} frames of the synthetic room")
    seq, frames, camera = synthetic(args.frames, args.width, args.seed)
    with server_or_local(args.server, args.api_key) as server, Client(server.url, server.api_key) as client:
        extractor = client.feature_extractor()  # the server's extractor model, SHA-256 verified
        with client.session(extractor, preset=args.preset) as session:
            print(
                f"session {session.ready.session_id}: preset {session.ready.preset}, at most {session.ready.max_fps:g} frames/s"
            )

            def show(pose) -> None:
                t = pose.world_from_cam_44()[:3, 3]
                print(
                    f"  frame {pose.index:4d}  t = [{t[0]:+.2f} {t[1]:+.2f} {t[2]:+.2f}] m  "
                    f"inliers {pose.inlier_ratio:.2f}{'  keyframe' if pose.is_keyframe else ''}"
                )

            stream_realtime(session, frames, camera, show, speed=args.speed)
            note("finishing: the server refits, signs and registers the map")
            map_id = session.finish(timeout=FINISH_TIMEOUT_S)
        res = session.result
        print(
            f"map {map_id}: {res.size_bytes / 1024:.0f} KB, {res.keyframes} keyframes, {res.map_steps} map steps; "
            f"frames sent {session.frames_sent}, dropped on the device {session.frames_dropped}, "
            f"processed {res.frames_processed}, skipped by the server {res.frames_skipped}"
        )
        from aceslam.eval.ate import ate_rmse
        from aceslam.io.trajectory import poses_from_list

        est = poses_from_list(
            [k.timestamp for k in res.keyframe_poses], [np.asarray(k.world_from_cam) for k in res.keyframe_poses]
        )
        if len(est) >= 3:
            print(f"keyframe ATE vs ground truth: {ate_rmse(seq.ground_truth, est).rmse_m:.3f} m")
        else:  # a busy server skips frames: try --speed 0.5
            print(f"keyframe ATE vs ground truth: n/a ({len(est)} keyframes, 3 needed)")
        print(f"registered: {client.get_map(map_id).map_id}")


if __name__ == "__main__":
    run_example(main)
