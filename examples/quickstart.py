"""Quick start: build a map of a synthetic room with the SDK, save it signed, relocalize frames.

python examples/quickstart.py                 # 60 frames at 320x240 in real time, then the final refit (minutes)
python examples/quickstart.py --frames 30 --width 160 --final-steps 200     # seconds
python examples/quickstart.py --frames 300 --width 640 --mode offline --out out/quickstart
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from _common import add_final_steps_arg, add_sequence_args, note, run_example, run_slam_with_progress, slam_config
from _frames import demo_sequence


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_sequence_args(p)
    p.add_argument(
        "--mode",
        choices=["offline", "realtime"],
        default="realtime",
        help="SLAM mode: realtime skips late frames, offline takes every frame (default: realtime)",
    )
    p.add_argument("--out", type=Path, metavar="DIR", help="output folder (default: a temporary one)")
    add_final_steps_arg(p)
    args = p.parse_args()

    from aceslam.artifact.keys import generate_keypair, load_private_key
    from aceslam.artifact.maps import load_map, write_map_file
    from aceslam.eval.ate import ate_rmse, pose_aligned_errors, recall
    from aceslam.io.trajectory import poses_from_list

    out = args.out or Path(tempfile.mkdtemp(prefix="aceslam-quickstart-"))
    out.mkdir(parents=True, exist_ok=True)
    seq = demo_sequence(args.frames, args.width, args.seed)
    run = run_slam_with_progress(seq, slam_config(args.mode, final_steps=args.final_steps))
    kf = run.keyframe_trajectory
    ate = f"{ate_rmse(seq.ground_truth, kf).rmse_m:.3f} m" if len(kf) >= 3 else "n/a (fewer than 3 keyframes)"
    print(
        f"{args.mode}: {run.frames_processed}/{run.frames_total} frames, {len(kf)} keyframes, "
        f"keyframe ATE {ate}, RT-factor {run.rt_factor:.2f}"
    )

    priv, pub = generate_keypair(out / "key", overwrite=True)
    size = write_map_file(run, out / "map.acemap", load_private_key(priv))
    print(f"map: {out / 'map.acemap'} ({size / 1024:.0f} KB, signed with {pub})")

    scene = load_map(out / "map.acemap", trusted_keys=[pub], device="cpu")
    queries = list(range(1, len(seq), 4))
    note(f"relocalizing {len(queries)} frames against the saved map")
    results = [scene.relocalize(seq.frame(i), seq.intrinsics) for i in queries]
    found = [(i, r) for i, r in zip(queries, results) if r.success]
    print(f"relocalized {len(found)}/{len(queries)} frames against the saved map")
    if len(found) >= 3:
        est = poses_from_list([seq.timestamps_F[i] for i, _ in found], [r.world_from_cam for _, r in found])
        trans, rot, _ = pose_aligned_errors(seq.ground_truth, est)  # the map's world is its own
        print(
            f"  median error {np.median(trans) * 100:.1f} cm / {np.median(rot):.1f} deg, "
            f"recall at 5 cm / 5 deg: {recall(trans, rot):.0%}"
        )


if __name__ == "__main__":
    run_example(main)
