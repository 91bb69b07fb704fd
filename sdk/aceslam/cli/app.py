"""The ``aceslam`` command line.

Exit codes: 0 success; 2 bad input (one-line ``error:`` message, no traceback); 3 a map that fails
verification (``aceslam verify``).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from aceslam import __version__
from aceslam.config import FEATURE_KINDS, HEAD_KINDS, MODES, SlamConfig
from aceslam.errors import AceSlamError, ArtifactError, InputError
from aceslam.presets import PRESETS, preset_config

log = logging.getLogger("aceslam")

EXIT_BAD_INPUT = 2
EXIT_BAD_MAP = 3


class _Progress:
    """A tqdm bar on stderr fed with (done, total) callbacks from any thread."""

    def __init__(self, desc: str, total: int, enabled: bool, done_note: str | None = None) -> None:
        self.desc, self.total, self.enabled = desc, total, enabled
        self.bar = None  # created at the first frame, so set-up errors stay one-line messages
        self.done_note = done_note  # printed once the last frame is in (the work that follows)

    def __call__(self, done: int, total: int) -> None:
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=self.desc, unit="frame", file=sys.stderr, disable=not self.enabled, leave=False)
        self.bar.update(done - self.bar.n)
        if done >= total and self.done_note and self.enabled:
            self.bar.close()
            print(self.done_note, file=sys.stderr)
            self.done_note = None

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _slam_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=False, help="output folder")
    p.add_argument("--mode", choices=MODES, default=None, help="realtime (default) or offline")
    p.add_argument("--preset", choices=sorted(PRESETS), default=None, help="named config preset (default: cpu-fast on CPU, gpu on CUDA)")
    p.add_argument("--head", choices=HEAD_KINDS, default=None)
    p.add_argument("--features", choices=FEATURE_KINDS, default=None)
    p.add_argument("--feature-scale", type=float, default=None, help="resize factor before feature extraction (1.0 = full)")
    p.add_argument("--ace-weights", type=Path, default=None, help="ACE encoder weights (user-supplied; not bundled)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--key", type=Path, default=None, help="Ed25519 signing key (PEM) for the map; default: your per-user key")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="aceslam", description="ACE-SLAM: real-time RGB-D SLAM with scene coordinate regression maps")
    ap.add_argument("--version", action="version", version=f"aceslam {__version__}")
    ap.add_argument("-v", "--verbose", action="store_true", help="log INFO messages")
    sub = ap.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="render the built-in synthetic room and run SLAM on it")
    _slam_args(demo)
    demo.add_argument("--scene", default="demo", help="synthetic scene preset: demo, dynamic, sweep")
    run = sub.add_parser("run", help="run SLAM on a TUM-layout RGB-D folder")
    run.add_argument("--tum", type=Path, required=True, help="TUM-layout folder (rgb.txt, depth.txt, ...)")
    _slam_args(run)
    from aceslam.cli.maps import add_map_commands

    add_map_commands(sub)
    return ap


def _config_from_args(args: argparse.Namespace) -> SlamConfig:
    cfg = preset_config(args.preset, args.device, args.mode)
    feats: dict = {}
    if args.features:
        feats["kind"] = args.features
    if args.feature_scale is not None:
        feats["scale"] = args.feature_scale
    if args.ace_weights is not None:
        feats["ace_weights"] = str(args.ace_weights)
    over: dict = {"features": feats, "device": args.device, "seed": args.seed}
    if args.head:
        over["head"] = {"kind": args.head}
    if args.mode:
        over["mode"] = args.mode
    return cfg.with_overrides(**over)


def _run_and_report(sequence, args: argparse.Namespace) -> int:
    from aceslam.artifact.maps import signing_key_for, write_map_file
    from aceslam.eval.report import write_outputs
    from aceslam.slam.runner import run_slam

    config = _config_from_args(args)
    key, key_note = signing_key_for(args.key)
    steps = config.mapping.final_steps
    note = f"finalizing the map: {steps} map steps over all keyframes, then relocalizing them" if steps else None
    bar = _Progress(f"{config.mode} SLAM", len(sequence), not args.no_progress, note)
    try:
        run = run_slam(sequence, config, progress=bar)
    finally:
        bar.close()
    summary = write_outputs(run, sequence, args.out, lambda r, path: write_map_file(r, path, key))
    print(summary.table())
    print(f"outputs written to {args.out}")
    if key_note:  # after the run, so an input error stays a one-line message
        print(key_note, file=sys.stderr)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from aceslam.io.synthetic import SyntheticSequence, preset
    from aceslam.io.tum import TumSequence, write_tum_sequence

    args.out = args.out or Path("aceslam-demo")
    scene = SyntheticSequence(preset(args.scene, seed=args.seed))
    seq_dir = args.out / scene.name  # the rendered frames, in TUM layout (reusable with `run --tum`)
    n = len(scene) if args.max_frames is None else min(args.max_frames, len(scene))
    print(f"rendering {n} frames of the synthetic scene {scene.name!r} into {seq_dir}", file=sys.stderr)
    write_tum_sequence(scene, seq_dir, max_frames=n)
    return _run_and_report(TumSequence(seq_dir), args)


def cmd_run(args: argparse.Namespace) -> int:
    from aceslam.io.tum import TumSequence

    if args.out is None:
        raise InputError("--out DIR is required")
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError("--max-frames must be at least 1")
    return _run_and_report(TumSequence(args.tum, max_frames=args.max_frames), args)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    handlers = {"demo": cmd_demo, "run": cmd_run}
    from aceslam.cli.maps import MAP_HANDLERS

    handlers.update(MAP_HANDLERS)
    try:
        return handlers[args.command](args)
    except ArtifactError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_MAP if args.command == "verify" else EXIT_BAD_INPUT
    except AceSlamError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
