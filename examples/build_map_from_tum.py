"""Build a signed map from a TUM-layout RGB-D folder (rgb.txt, depth.txt, camera.txt...).

python examples/build_map_from_tum.py                              # a small synthetic TUM folder
python examples/build_map_from_tum.py --frames 30 --width 160 --final-steps 200   # seconds
python examples/build_map_from_tum.py --tum ../shared/data/tum_fr1_rpy --max-frames 300 --out fr1.acemap
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from _common import add_final_steps_arg, add_sequence_args, note, run_example, run_slam_with_progress, slam_config
from _frames import demo_sequence


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tum", type=Path, metavar="DIR", help="TUM-layout folder (default: render a synthetic one)")
    p.add_argument("--max-frames", type=int, default=None, metavar="N", help="use only the first N frames (default: all)")
    p.add_argument(
        "--mode",
        choices=["offline", "realtime"],
        default="realtime",
        help="SLAM mode: realtime skips late frames, offline takes every frame (default: realtime)",
    )
    p.add_argument("--key", type=Path, metavar="PEM", help="signing key PEM (default: your per-user key)")
    p.add_argument("--out", type=Path, default=None, metavar="PATH", help="map path (default: <tmp>/map.acemap)")
    add_sequence_args(p, frames=45)
    add_final_steps_arg(p)
    args = p.parse_args()

    from aceslam.artifact.maps import signing_key_for, write_map_file
    from aceslam.eval.ate import ate_rmse
    from aceslam.io.tum import TumSequence, write_tum_sequence

    work = Path(tempfile.mkdtemp(prefix="aceslam-tum-"))
    folder = args.tum
    if folder is None:
        note(f"rendering {args.frames} synthetic frames into a TUM folder")
        folder = write_tum_sequence(demo_sequence(args.frames, args.width, args.seed), work / "synthetic")
        print(f"wrote a synthetic TUM folder: {folder}")
    seq = TumSequence(folder, max_frames=args.max_frames)
    run = run_slam_with_progress(seq, slam_config(args.mode, final_steps=args.final_steps))
    print(f"{seq.name}: {run.frames_processed}/{run.frames_total} frames ({args.mode}), {len(run.system.keyframes)} keyframes")
    if seq.ground_truth is not None and len(run.keyframe_trajectory) >= 3:
        print(f"keyframe ATE {ate_rmse(seq.ground_truth, run.keyframe_trajectory).rmse_m:.3f} m")
    key, key_note = signing_key_for(args.key)
    if key_note:
        print(key_note)
    out = args.out or work / "map.acemap"
    size = write_map_file(run, out, key)
    print(f"map: {out} ({size / 1024:.0f} KB)")


if __name__ == "__main__":
    run_example(main)
