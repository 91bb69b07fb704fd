"""``aceslam`` commands about map files and keys: keys, sign, verify, inspect, relocalize."""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from aceslam.errors import InputError


def add_map_commands(sub: argparse._SubParsersAction, formatter: type[argparse.HelpFormatter] = argparse.HelpFormatter) -> None:
    def command(name: str, help: str, description: str | None = None) -> argparse.ArgumentParser:
        return sub.add_parser(
            name, help=help, description=description or help[0].upper() + help[1:] + ".", formatter_class=formatter
        )

    trusted_help = "trusted .pub files or folders of them (default: your own public key)"
    unsigned_help = "accept unsigned or unknown-signer maps"

    keys = command("keys", "signing keys")
    ksub = keys.add_subparsers(dest="keys_command", required=True, metavar="COMMAND")
    gen = ksub.add_parser(
        "generate",
        help="write DIR/signing_key.pem (0600) and DIR/signing_key.pub",
        formatter_class=formatter,
        description="Write a new Ed25519 key pair: DIR/signing_key.pem (private, mode 0600) and DIR/signing_key.pub.",
    )
    gen.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder for the key pair (created when missing)")
    gen.add_argument("--overwrite", action="store_true", help="replace existing key files")

    sign = command("sign", "sign a map file with a private key", "Sign a map file in place with a private key.")
    sign.add_argument("map", type=Path, help="the .acemap file")
    sign.add_argument("--key", type=Path, required=True, metavar="PEM", help="Ed25519 private key (PEM)")

    ver = command(
        "verify",
        "verify a map against trusted public keys (exit 3 when invalid)",
        "Verify a map's signature and contents against trusted public keys: exit 0 when valid, 3 when "
        "tampered, unsigned or signed by another key, 2 when the file cannot be read.",
    )
    ver.add_argument("map", type=Path, help="the .acemap file")
    ver.add_argument("--trusted", type=Path, nargs="+", required=True, help=".pub files or folders of them")

    ins = command("inspect", "print a map's metadata as JSON (no weights)")
    ins.add_argument("map", type=Path, help="the .acemap file")
    ins.add_argument("--trusted", type=Path, nargs="*", default=None, help="also check the signature against these .pub files")

    rel = command(
        "relocalize",
        "relocalize frames of a TUM folder against a map",
        "Relocalize the listed frames (--frames, e.g. a run's holdout.txt) or every K-th frame of a TUM-layout "
        "folder against a map; writes OUT/poses.txt and OUT/summary.json (with recall, median errors and wrong "
        "poses when the folder has ground truth, after one rigid map->ground-truth transform fitted on the map's "
        "keyframe trajectory).",
    )
    rel.add_argument("--map", type=Path, required=True, help="the .acemap file")
    rel.add_argument("--tum", type=Path, required=True, metavar="DIR", help="TUM-layout folder of the query frames")
    rel.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    rel.add_argument(
        "--frames",
        type=Path,
        default=None,
        metavar="FILE",
        help="query exactly the frames whose timestamps this file lists, one per line (e.g. a run's holdout.txt)",
    )
    rel.add_argument("--every", type=int, default=1, metavar="K", help="without --frames: query every K-th frame")
    rel.add_argument(
        "--min-inlier-ratio",
        type=float,
        default=None,
        metavar="λ",
        help="return a pose only at this inlier ratio or more, else 'not found' (default: the SDK's query gate, "
        "0.20; higher trades recall for fewer wrong poses: docs/design.md#query_min_inlier_ratio)",
    )
    rel.add_argument(
        "--keyframes",
        type=Path,
        default=None,
        metavar="TRAJECTORY",
        help="the map's keyframe trajectory (TUM) that the one map->ground-truth alignment is fitted on "
        "(default: trajectory.txt beside the map, else the poses stored in the map)",
    )
    rel.add_argument("--trusted", type=Path, nargs="*", default=None, help=trusted_help)
    rel.add_argument("--allow-unsigned", action="store_true", help=unsigned_help)
    rel.add_argument(
        "--device", choices=("auto", "cpu", "cuda"), default="auto", help="where torch runs; auto = CUDA when available"
    )
    rel.add_argument("--max-frames", type=int, default=None, metavar="N", help="use only the first N frames (default: all)")
    rel.add_argument(
        "--exclude",
        type=Path,
        default=None,
        metavar="TRAJECTORY",
        help="TUM trajectory whose timestamps are skipped (e.g. the run's trajectory.txt: its keyframes)",
    )

    onx = command("export-onnx", "write the feature extractor (and a map's head) as ONNX")
    onx.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    onx.add_argument("--map", type=Path, default=None, help="also export this map's head; its extractor is used")
    onx.add_argument("--trusted", type=Path, nargs="*", default=None, help=trusted_help)
    onx.add_argument("--allow-unsigned", action="store_true", help=unsigned_help)
    onx.add_argument("--features", choices=("xfeat", "ace"), default="xfeat", help="extractor when no --map is given")
    onx.add_argument("--ace-weights", type=Path, default=None, help="ACE encoder weights for --features ace")
    onx.add_argument(
        "--feature-scale",
        type=float,
        default=None,
        help="resize factor recorded for the device (default: the map's, else the SDK default)",
    )


def cmd_keys(args: argparse.Namespace) -> int:
    from aceslam.artifact import generate_keypair, key_id, load_public_key

    priv, pub = generate_keypair(args.out, overwrite=args.overwrite)
    print(f"wrote {priv} (private, mode 0600) and {pub}; key id {key_id(load_public_key(pub))}")
    return 0


def cmd_sign(args: argparse.Namespace) -> int:
    from aceslam.artifact import key_id, load_private_key, sign_file

    key = load_private_key(args.key)
    art = sign_file(args.map, key)
    print(f"signed {args.map} (map {art.map_id}) with key {key_id(key)}")
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    from aceslam.artifact import load_trusted_keys, verify_file

    art = verify_file(args.map, load_trusted_keys(args.trusted))
    print(f"valid: map {art.map_id} signed by {art.signer_key_id}")
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    from aceslam.artifact import inspect_file, load_trusted_keys

    trusted = load_trusted_keys(args.trusted) if args.trusted else None
    print(json.dumps(inspect_file(args.map, trusted), indent=2))
    return 0


def _own_public_keys() -> list[Path]:
    from aceslam.artifact import default_user_key

    _, path, _ = default_user_key()
    pub = Path(path).with_suffix(".pub")
    return [pub] if pub.exists() else []


def cmd_relocalize(args: argparse.Namespace) -> int:
    from aceslam.artifact.maps import load_map
    from aceslam.eval.reloc import QueryOutcome
    from aceslam.fileio import atomic_write_bytes
    from aceslam.io.holdout import indices_of, read_timestamps
    from aceslam.io.trajectory import poses_from_list, write_tum_trajectory
    from aceslam.io.tum import TumSequence

    if args.every < 1:
        raise InputError("--every must be at least 1")
    if args.frames is not None and (args.every != 1 or args.exclude is not None):
        raise InputError("--frames lists the queries itself: it does not combine with --every or --exclude")
    if args.min_inlier_ratio is not None and not 0.0 <= args.min_inlier_ratio <= 1.0:
        raise InputError(f"--min-inlier-ratio is a share in [0, 1], got {args.min_inlier_ratio}")
    trusted = args.trusted if args.trusted else _own_public_keys()
    scene_map = load_map(args.map, trusted, allow_unsigned=args.allow_unsigned, device=args.device)
    if args.min_inlier_ratio is not None:
        scene_map.ransac = replace(scene_map.ransac, min_inlier_ratio=args.min_inlier_ratio)
    seq = TumSequence(args.tum, max_frames=args.max_frames)
    frame_stamps = seq.timestamps_F
    skipped = 0
    if args.frames is not None:
        indices = indices_of(read_timestamps(args.frames), frame_stamps, str(args.frames))
    else:
        excluded = _excluded_stamps(args.exclude)
        every = np.arange(0, len(seq), args.every)
        keep = np.array([not (excluded.size and np.abs(excluded - frame_stamps[i]).min() < 1e-4) for i in every], bool)
        indices, skipped = every[keep], int((~keep).sum())
    outcomes = []
    for i in indices:
        frame = seq.frame(int(i))
        t0 = time.perf_counter()
        r = scene_map.relocalize(frame, seq.intrinsics)
        outcomes.append(
            QueryOutcome(frame.timestamp, r.success, r.world_from_cam, r.inliers, r.inlier_ratio, time.perf_counter() - t0)
        )
    args.out.mkdir(parents=True, exist_ok=True)
    ok = [q for q in outcomes if q.success]
    write_tum_trajectory(args.out / "poses.txt", poses_from_list([q.timestamp for q in ok], [q.world_from_cam for q in ok]))
    summary: dict = {
        "map_id": scene_map.map_id,
        "map_bytes": args.map.stat().st_size,
        "queries": len(outcomes),
        "failed": len(outcomes) - len(ok),
        "excluded": skipped,
        "min_inlier_ratio": scene_map.ransac.min_inlier_ratio,
        "ms_per_query": 1000 * float(np.mean([q.seconds for q in outcomes])) if outcomes else None,
    }
    if seq.ground_truth is not None and outcomes:
        summary.update(_judge(seq.ground_truth, outcomes, _keyframe_trajectory(args, scene_map)))
    atomic_write_bytes(args.out / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())
    print(json.dumps(summary, indent=2))
    return 0


def _keyframe_trajectory(args: argparse.Namespace, scene_map):
    """The map's keyframe trajectory, for the one map→ground-truth alignment: ``--keyframes``, else
    ``trajectory.txt`` beside the map (a run's output folder), else the poses stored in the map."""
    from aceslam.io.trajectory import Trajectory, read_tum_trajectory

    if args.keyframes is not None:
        return read_tum_trajectory(args.keyframes)
    beside = args.map.parent / "trajectory.txt"
    if beside.is_file():
        return read_tum_trajectory(beside)
    stored = scene_map.artifact.keyframe_poses
    if stored:
        return Trajectory(np.array([k.t for k in stored]), np.stack([k.matrix() for k in stored]))
    return None


def _judge(gt, outcomes, keyframes) -> dict:
    """Recall and errors after one rigid map→ground-truth transform fitted on the map's keyframes."""
    from aceslam.eval.reloc import evaluate_queries, map_to_reference

    if keyframes is None:  # the poses are still written; only the judging needs the alignment
        note = "recall not computed: no keyframe trajectory to align the map with the ground truth (pass --keyframes)"
        print(f"note: {note}", file=sys.stderr)
        return {"pose_alignment": None, "note": note}
    ev = evaluate_queries(gt, map_to_reference(gt, keyframes), outcomes)
    return {
        **ev.summary(),
        "pose_alignment": "one rigid transform map->ground truth fitted on the map's keyframe trajectory",
    }


def _excluded_stamps(path: Path | None) -> np.ndarray:
    if path is None:
        return np.zeros(0)
    from aceslam.io.trajectory import read_tum_trajectory

    return read_tum_trajectory(path).timestamps_F


def cmd_export_onnx(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from aceslam.artifact.maps import load_map
    from aceslam.config import FeatureConfig
    from aceslam.features.onnx_export import export_extractor, export_head

    scene_map = None
    if args.map is not None:
        trusted = args.trusted if args.trusted else _own_public_keys()
        scene_map = load_map(args.map, trusted, allow_unsigned=args.allow_unsigned, device="cpu")
        config = scene_map.feature_config
    else:
        config = FeatureConfig(kind=args.features)
    if args.ace_weights is not None:
        config = replace(config, ace_weights=str(args.ace_weights))
    if args.feature_scale is not None:
        config = replace(config, scale=args.feature_scale)
    model, info = export_extractor(args.out, config)
    print(f"wrote {model} (extractor {info.extractor_id}, onnx sha256 {info.onnx_sha256})")
    if scene_map is not None:
        from aceslam.artifact import check_extractor

        check_extractor(scene_map.artifact, info.extractor_id, info.weights_sha256, info.descriptor_dim)
        print(f"wrote {export_head(args.out, scene_map.artifact)} (map {scene_map.map_id})")
    return 0


MAP_HANDLERS = {
    "keys": cmd_keys,
    "sign": cmd_sign,
    "verify": cmd_verify,
    "inspect": cmd_inspect,
    "relocalize": cmd_relocalize,
    "export-onnx": cmd_export_onnx,
}
