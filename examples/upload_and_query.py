"""Upload a signed map to the server and localize frames against it with the light client.

    python examples/upload_and_query.py                # builds a small map, local server
    python examples/upload_and_query.py --map room.acemap --server URL --api-key KEY
                                                       # (the server must trust the map's signer)
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from _common import add_sequence_args, add_server_args, server_or_local, synthetic, trust

from aceslam_client import Client


def build_map(seq, out_dir: Path) -> tuple[Path, Path]:
    """A signed map of ``seq`` made with the SDK (real time), and its signer's public key."""
    from aceslam.config import SlamConfig
    from aceslam.artifact.keys import generate_keypair, load_private_key
    from aceslam.artifact.maps import write_map_file
    from aceslam.slam.runner import run_slam

    run = run_slam(seq, SlamConfig(mode="realtime", seed=0))
    priv, pub = generate_keypair(out_dir / "key")
    write_map_file(run, out_dir / "map.acemap", load_private_key(priv))
    return out_dir / "map.acemap", pub


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_server_args(p)
    add_sequence_args(p)
    p.add_argument("--map", type=Path, help="a signed .acemap (default: build one of the synthetic room)")
    p.add_argument("--queries", type=int, default=8, help="frames to localize")
    args = p.parse_args()

    seq, frames, camera = synthetic(args.frames, args.width, args.seed)
    with server_or_local(args.server, args.api_key) as server:
        map_path = args.map
        if map_path is None:
            map_path, pub = build_map(seq, Path(tempfile.mkdtemp(prefix="aceslam-upload-")))
            if not args.server:
                trust(server.data_dir, pub)  # what an operator does once per signer
        with Client(server.url, server.api_key) as client:
            info = client.upload_map(map_path)
            print(f"uploaded {info.map_id}: {info.size_bytes / 1024:.0f} KB, head {info.head_kind}, "
                  f"extractor {info.extractor.id}, signer {info.signer_key_id}")
            print(f"the tenant has {client.list_maps().total} map(s)")
            extractor = client.feature_extractor(info.map_id)  # the map's extractor and feature scale
            gt = seq.ground_truth.world_from_cam_F44
            picks = np.linspace(1, len(frames) - 1, args.queries).astype(int)
            for i in picks:
                f = frames[i]
                r = client.localize_frame(info.map_id, extractor, f.rgb_HW3, f.depth_HW, camera)
                t = r.world_from_cam_44()[:3, 3]
                moved = np.linalg.norm(gt[i][:3, 3] - gt[0][:3, 3])
                print(f"  frame {i:3d}: success {r.success}, inliers {r.inlier_ratio:.2f}, t = [{t[0]:+.2f} {t[1]:+.2f} "
                      f"{t[2]:+.2f}] m (|t| {np.linalg.norm(t):.2f}, ground truth moved {moved:.2f} m), "
                      f"{r.timings_ms.total:.0f} ms on the server")
            f = frames[picks[len(picks) // 2]]
            rgb_only = client.localize_rgb(info.map_id, extractor.extract(f.rgb_HW3, f.depth_HW, camera), camera)
            print(f"RGB-only query (no depth sent, PnP): success {rgb_only.success}, inliers {rgb_only.inlier_ratio:.2f}")


if __name__ == "__main__":
    main()
