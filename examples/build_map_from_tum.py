"""Build a signed map from a TUM-layout RGB-D folder (rgb.txt, depth.txt, camera.txt...).

    python examples/build_map_from_tum.py                              # a small synthetic TUM folder
    python examples/build_map_from_tum.py --tum ../shared/data/tum_fr1_rpy --max-frames 300 --out fr1.acemap
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from _common import add_sequence_args, synthetic

from aceslam.config import SlamConfig
from aceslam.eval.ate import ate_rmse
from aceslam.artifact.maps import signing_key_for, write_map_file
from aceslam.slam.runner import run_slam
from aceslam.io.tum import TumSequence, write_tum_sequence


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tum", type=Path, help="TUM-layout folder (default: render a synthetic one)")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--mode", choices=["offline", "realtime"], default="realtime")
    p.add_argument("--key", type=Path, help="signing key PEM (default: your per-user key)")
    p.add_argument("--out", type=Path, default=None, help="map path (default: <tmp>/map.acemap)")
    add_sequence_args(p, frames=45)
    args = p.parse_args()

    work = Path(tempfile.mkdtemp(prefix="aceslam-tum-"))
    folder = args.tum
    if folder is None:
        seq, _, _ = synthetic(args.frames, args.width, args.seed)
        folder = write_tum_sequence(seq, work / "synthetic")
        print(f"wrote a synthetic TUM folder: {folder}")
    seq = TumSequence(folder, max_frames=args.max_frames)
    run = run_slam(seq, SlamConfig(mode=args.mode, seed=0))
    print(f"{seq.name}: {run.frames_processed}/{run.frames_total} frames ({args.mode}), {len(run.system.keyframes)} keyframes")
    if seq.ground_truth is not None:
        print(f"keyframe ATE {ate_rmse(seq.ground_truth, run.keyframe_trajectory).rmse_m:.3f} m")
    key, note = signing_key_for(args.key)
    if note:
        print(note)
    out = args.out or work / "map.acemap"
    size = write_map_file(run, out, key)
    print(f"map: {out} ({size / 1024:.0f} KB)")


if __name__ == "__main__":
    main()
