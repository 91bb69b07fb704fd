"""Localize RGB-D frames against a map on the server with the light client (uploading the map first when needed).

    python examples/upload_and_query.py --map out/demo/map.acemap
        # the map of `aceslam demo --out out/demo`, a local server, frames of the same synthetic room
    python examples/upload_and_query.py --server URL --api-key KEY --map-id ID --frames-dir out/demo/synthetic-orbit-s0
        # a map already on a server, frames from a TUM-layout folder: needs only the client installed
    python examples/upload_and_query.py --frames 60 --width 320 --final-steps 500
        # no map given: build a small one with the SDK first (about a minute)

Without --frames-dir the queries are frames of the synthetic demo room, rendered with the SDK; the
defaults (--frames 300 --width 640 --seed 0) are exactly the frames `aceslam demo` maps. --map
uploads a signed .acemap, or uses it when the server already has it. A local server trusts your
per-user signing key (the one `aceslam demo` signs with) or --trust PUB.

Exit status 1 with one `error:` line when every query fails (frames of another scene than the
map's), the server cannot be reached, the key is refused or the map is missing.
"""

from __future__ import annotations

import argparse
import json
import struct
import tempfile
from pathlib import Path

import numpy as np

from _common import (
    ExampleError,
    add_final_steps_arg,
    add_sequence_args,
    add_server_args,
    note,
    run_example,
    run_slam_with_progress,
    server_or_local,
    slam_config,
    trust,
)
from _frames import DEMO_FRAMES, DEMO_FRAMES_DIR, DEMO_SEED, DEMO_WIDTH, SyntheticFrames, TumFrames
from aceslam_client import Client, ConflictError

ACEMAP_MAGIC = b"ACEMAP\x00\x01"


def map_id_of(path: Path) -> str:
    """The map id in a ``.acemap`` file's header (docs/artifact.md: 8-byte magic, u32 LE header
    length, canonical JSON). Reads the header only; the server verifies the rest."""
    try:
        with open(path, "rb") as f:
            start = f.read(12)
            size = struct.unpack("<I", start[8:12])[0] if len(start) == 12 and start[:8] == ACEMAP_MAGIC else None
            if size is None or size > 1 << 20:
                raise ExampleError(f"{path} is not an .acemap map file")
            return str(json.loads(f.read(size))["map_id"])
    except (OSError, ValueError, KeyError) as e:
        raise ExampleError(f"cannot read the map id of {path}: {e}") from None


def user_public_key() -> Path | None:
    """Your per-user public signing key (written by the SDK on first use), if there is one."""
    from aceslam.artifact.keys import PUBLIC_KEY_NAME, default_key_dir

    pub = default_key_dir() / PUBLIC_KEY_NAME
    return pub if pub.is_file() else None


def build_map(source, frames_dir: Path | None, mode: str, final_steps: int | None, out_dir: Path) -> Path:
    """A map of the frames made with the SDK, signed with your per-user key."""
    from aceslam.artifact.maps import signing_key_for, write_map_file

    if frames_dir is not None:
        from aceslam.io.tum import TumSequence

        sequence = TumSequence(frames_dir)
    else:
        sequence = source.sequence
    run = run_slam_with_progress(sequence, slam_config(mode, final_steps=final_steps))
    key, key_note = signing_key_for(None)
    if key_note:
        note(key_note)
    out_dir.mkdir(parents=True, exist_ok=True)
    size = write_map_file(run, out_dir / "map.acemap", key)
    note(f"wrote {out_dir / 'map.acemap'} ({size / 1024:.0f} KB, {len(run.system.keyframes)} keyframes)")
    return out_dir / "map.acemap"


def upload_or_reuse(client: Client, path: Path):
    """Upload ``path``; when the server already has this map, use it."""
    try:
        info = client.upload_map(path)
        print(
            f"uploaded {info.map_id}: {info.size_bytes / 1024:.0f} KB, head {info.head_kind}, "
            f"extractor {info.extractor.id}, signer {info.signer_key_id}"
        )
        return info
    except ConflictError as e:
        if e.code != "map_exists":
            raise
    info = client.get_map(map_id_of(path))
    print(f"map {info.map_id} is already on the server: using it")
    return info


def query(client: Client, info, source, count: int) -> None:
    """Localize ``count`` frames spread over the source, then one RGB-only query."""
    extractor = client.feature_extractor(info.map_id)  # the map's extractor and feature scale
    gt = source.world_from_cam_F44
    picks = np.unique(np.linspace(1 if len(source) > 1 else 0, len(source) - 1, count).astype(int))
    note(f"localizing {len(picks)} frames of {source.name} against map {info.map_id}")
    found = []
    for i in picks:
        f = source.frame(int(i))
        r = client.localize_frame(info.map_id, extractor, f.rgb_HW3, f.depth_HW, source.camera)
        t = r.world_from_cam_44()[:3, 3]
        moved = "" if gt is None else f", ground truth moved {np.linalg.norm(gt[i][:3, 3] - gt[0][:3, 3]):.2f} m"
        print(
            f"  frame {i:3d}: success {r.success}, inliers {r.inlier_ratio:.2f}, t = [{t[0]:+.2f} {t[1]:+.2f} "
            f"{t[2]:+.2f}] m (|t| {np.linalg.norm(t):.2f}{moved}), {r.timings_ms.total:.0f} ms on the server"
        )
        if r.success:
            found.append(f)
    if not found:
        raise ExampleError(
            f"all {len(picks)} queries failed: are the frames of the map's scene? (the demo map: "
            f"the defaults, or --frames-dir OUT/{DEMO_FRAMES_DIR})"
        )
    print(f"localized {len(found)}/{len(picks)} frames")
    f = found[len(found) // 2]
    rgb_only = client.localize_rgb(info.map_id, extractor.extract(f.rgb_HW3, f.depth_HW, source.camera), source.camera)
    print(f"RGB-only query (no depth sent, PnP): success {rgb_only.success}, inliers {rgb_only.inlier_ratio:.2f}")


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n".join(__doc__.splitlines()[1:]),
    )
    add_server_args(p)
    which = p.add_mutually_exclusive_group()
    which.add_argument("--map", type=Path, metavar="PATH", help="a signed .acemap to upload (or use, when the server has it)")
    which.add_argument("--map-id", metavar="ID", help="a map already on the server")
    p.add_argument(
        "--frames-dir",
        type=Path,
        metavar="DIR",
        help="query frames of this TUM-layout folder (numpy + OpenCV only; default: render the synthetic demo room with the SDK)",
    )
    add_sequence_args(p, frames=DEMO_FRAMES, width=DEMO_WIDTH, seed=DEMO_SEED)
    p.add_argument("--queries", type=int, default=8, metavar="N", help="frames to localize (default: 8)")
    p.add_argument(
        "--trust", type=Path, metavar="PUB", help="a local server trusts this signer (.pub) (default: your per-user key)"
    )
    p.add_argument(
        "--mode",
        choices=["offline", "realtime"],
        default="realtime",
        help="SLAM mode when the example builds the map (default: realtime)",
    )
    add_final_steps_arg(p)
    args = p.parse_args()
    if args.queries < 1 or args.frames < 1:
        p.error("--queries and --frames must be at least 1")
    return args


def main() -> None:
    args = parse_args()
    if args.map is not None and not args.map.is_file():
        raise ExampleError(f"map file not found: {args.map}")
    source = TumFrames(args.frames_dir) if args.frames_dir else SyntheticFrames(args.frames, args.width, args.seed)
    map_path = args.map
    with server_or_local(args.server, args.api_key) as server:
        if map_path is None and args.map_id is None:
            map_path = build_map(
                source, args.frames_dir, args.mode, args.final_steps, Path(tempfile.mkdtemp(prefix="aceslam-upload-"))
            )
        if not args.server and map_path is not None:  # what an operator does once per signer
            pub = args.trust or user_public_key()
            if pub is not None:
                trust(server.data_dir, pub)
        with Client(server.url, server.api_key) as client:
            info = client.get_map(args.map_id) if args.map_id else upload_or_reuse(client, map_path)
            print(f"the tenant has {client.list_maps().total} map(s)")
            query(client, info, source, args.queries)


if __name__ == "__main__":
    run_example(main)
