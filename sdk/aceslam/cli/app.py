"""The ``aceslam`` command line.

Exit codes: 0 success; 2 bad input (one-line ``error:`` message, no traceback); 3 a map that fails
verification (``aceslam verify``); 141 the reader of the output went away (``aceslam inspect MAP |
head``: a quiet exit, as Unix tools do on SIGPIPE); 130 interrupted.
"""

from __future__ import annotations

import argparse
import inspect
import logging
import os
import shutil
import sys
from pathlib import Path
from typing import Any

from aceslam import __version__
from aceslam.config import FEATURE_KINDS, HEAD_KINDS, MODES, SlamConfig
from aceslam.errors import AceSlamError, ArtifactError, ArtifactUnreadableError, InputError
from aceslam.io.sequence import RGBDSequence
from aceslam.presets import PRESETS, preset_config

log = logging.getLogger("aceslam")

EXIT_BAD_INPUT = 2
EXIT_BAD_MAP = 3
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE
DEMO_OUT = Path("aceslam-demo")


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows ``(default: X)`` after an option's help unless the default is None or False (those
    options say in words what happens without them)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.default is False or "default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


class _Progress:
    """A tqdm bar on stderr fed with (done, total) callbacks from any thread."""

    def __init__(
        self, desc: str, enabled: bool, done_note: str | None = None, unit: str = "frame", follows: _Progress | None = None
    ) -> None:
        self.desc, self.enabled, self.unit = desc, enabled, unit
        self.bar: Any = None  # a tqdm bar, created at the first call, so set-up errors stay one-line messages
        self.done_note = done_note  # printed once the work is done (the work that follows)
        self.follows = follows  # the bar of the work before, closed when this one starts (no nested bars)

    def __call__(self, done: int, total: int) -> None:
        if self.bar is None:
            from tqdm import tqdm

            if self.follows is not None:
                self.follows.close()

            self.bar = tqdm(total=total, desc=self.desc, unit=self.unit, file=sys.stderr, disable=not self.enabled, leave=False)
        self.bar.update(done - self.bar.n)
        if done >= total and self.done_note and self.enabled:
            self.bar.close()
            print(self.done_note, file=sys.stderr)
            self.done_note = None

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()  # tqdm: closing twice is harmless


class _Announced(RGBDSequence):
    """``base`` reporting ``on_frame(frames rendered, total)`` as frames are rendered."""

    def __init__(self, base: RGBDSequence, total: int, on_frame) -> None:
        self.base, self.total, self.on_frame = base, total, on_frame
        self.name, self.rendered = base.name, 0

    @property
    def intrinsics(self):
        return self.base.intrinsics

    @property
    def timestamps_F(self):
        return self.base.timestamps_F

    @property
    def ground_truth(self):
        return self.base.ground_truth

    def frame(self, i: int):
        frame = self.base.frame(i)
        self.rendered += 1
        self.on_frame(self.rendered, self.total)
        return frame


def _slam_args(p: argparse.ArgumentParser, out_help: str, out_default: Path | None) -> None:
    p.add_argument("--out", type=Path, required=out_default is None, default=out_default, metavar="DIR", help=out_help)
    p.add_argument(
        "--mode",
        choices=MODES,
        default=None,
        help="realtime: frames arrive at the camera rate and late ones are skipped; offline: every frame "
        "(default: the preset's, realtime for cpu-fast and gpu, offline for accurate and crowd)",
    )
    p.add_argument(
        "--preset", choices=sorted(PRESETS), default=None, help="named config preset (default: cpu-fast on CPU, gpu on CUDA)"
    )
    p.add_argument("--head", choices=HEAD_KINDS, default=None, help="map network: TriMLP (triplanes) or HomMLP (default: trimlp)")
    p.add_argument(
        "--features",
        choices=FEATURE_KINDS,
        default=None,
        help="feature extractor: XFeat dense, XFeat sparse keypoints, ACE encoder (needs --ace-weights) (default: xfeat)",
    )
    p.add_argument(
        "--feature-scale",
        type=float,
        default=None,
        help="resize factor before feature extraction, 1.0 = full "
        "resolution (default: the preset's: 0.5 for cpu-fast and crowd, 1.0 for gpu and accurate)",
    )
    p.add_argument(
        "--ace-weights",
        type=Path,
        default=None,
        metavar="FILE",
        help="ACE encoder weights for --features ace (user-supplied; not bundled)",
    )
    p.add_argument(
        "--device", choices=("auto", "cpu", "cuda"), default="auto", help="where torch runs; auto = CUDA when available"
    )
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        metavar="N",
        help="torch CPU threads offline and when finishing (default: the CPUs other programs leave free)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed of the SLAM run (demo: also of the synthetic scene)")
    p.add_argument("--max-frames", type=int, default=None, metavar="N", help="use only the first N frames (default: all)")
    p.add_argument(
        "--holdout-every",
        type=int,
        default=None,
        metavar="K",
        help="keep every K-th frame out of SLAM entirely (never tracked or trained on) and list their timestamps "
        "in OUT/holdout.txt, for `aceslam relocalize --frames OUT/holdout.txt` (default: use every frame)",
    )
    p.add_argument(
        "--key", type=Path, default=None, metavar="PEM", help="Ed25519 signing key (PEM) for the map (default: your per-user key)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    from aceslam.cli.view import add_viz_options

    add_viz_options(p)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="aceslam",
        description="ACE-SLAM: real-time RGB-D SLAM with scene coordinate regression maps",
        formatter_class=HelpFormatter,
    )
    ap.add_argument("--version", action="version", version=f"aceslam {__version__}")
    ap.add_argument("-v", "--verbose", action="store_true", help="log INFO messages")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    demo = sub.add_parser(
        "demo",
        help="render the built-in synthetic room and run SLAM on it",
        formatter_class=HelpFormatter,
        description="Render a synthetic room (TUM layout, into OUT/<scene name>), run SLAM on it and "
        "write the outputs of `aceslam run` into OUT.",
    )
    _slam_args(demo, "output folder; the rendered frames go to DIR/<scene name>", DEMO_OUT)
    demo.add_argument(
        "--scene", default="demo", help="synthetic scene preset: demo, dynamic, crowd (people filling the view), sweep"
    )
    demo.add_argument(
        "--keep-frames",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="keep the rendered frames for `aceslam run --tum` and `aceslam relocalize` "
        "(about 0.66 MB a frame at 640x480; default: keep them)",
    )
    run = sub.add_parser(
        "run",
        help="run SLAM on a recorded RGB-D sequence (TUM, 7-Scenes, ScanNet, Replica, .bag, .r3d)",
        formatter_class=HelpFormatter,
        description="Run SLAM on a recorded RGB-D sequence and write trajectory.txt, online_trajectory.txt, "
        "map.acemap, points.ply, trajectory.png and summary.json into OUT.",
    )
    from aceslam.io.sources import SUPPORTED_KINDS

    src = run.add_mutually_exclusive_group(required=True)
    src.add_argument("--input", metavar="PATH", help="recorded RGB-D input, its kind detected: " + "; ".join(SUPPORTED_KINDS))
    src.add_argument(
        "--tum",
        type=Path,
        metavar="DIR",
        help="TUM-layout folder (rgb.txt, depth.txt, camera.txt, groundtruth.txt); same as --input",
    )
    _slam_args(run, "output folder (required)", None)
    from aceslam.cli.export import add_export_command
    from aceslam.cli.maps import add_map_commands

    add_map_commands(sub, HelpFormatter)
    add_export_command(sub, HelpFormatter)
    from aceslam.cli.view import add_view_command

    add_view_command(sub, HelpFormatter)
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
    over: dict = {"features": feats, "device": args.device, "seed": args.seed, "cpu_threads": args.threads}
    if args.head:
        over["head"] = {"kind": args.head}
    if args.mode:
        over["mode"] = args.mode
    return cfg.with_overrides(**over)


def _takes_finalize_progress(run_slam) -> bool:
    """Whether ``run_slam`` reports the final refit (``finalize_progress(done, total)``)."""
    return "finalize_progress" in inspect.signature(run_slam).parameters


def _run_and_report(sequence, args: argparse.Namespace) -> int:
    from aceslam.artifact.maps import signing_key_for, write_map_file
    from aceslam.eval.report import write_outputs
    from aceslam.slam.runner import run_slam

    config = _config_from_args(args)
    if args.holdout_every is not None:
        from aceslam.io.holdout import HoldoutSplit

        sequence = HoldoutSplit(sequence, args.holdout_every)
    key, key_note = signing_key_for(args.key)
    steps, show = config.finalize.steps, not args.no_progress
    with_final_bar = _takes_finalize_progress(run_slam)
    note = None  # with a finalize bar, the bar tells
    if steps and not with_final_bar:
        note = f"finalizing the map: {steps} map steps over all keyframes, then relocalizing them"
    bar = _Progress(f"{config.mode} SLAM", show, note)
    final_bar = _Progress(
        "finalizing: map steps over all keyframes", show, "relocalizing the keyframes against the final map", "step", bar
    )
    kwargs: dict = {"finalize_progress": final_bar} if with_final_bar else {}
    from aceslam.cli.view import finish_viz, start_viz

    viz = start_viz(args, sequence, config)  # None without --viz / --viz-save
    if viz is not None:
        kwargs["on_result"] = viz.on_result
        kwargs["on_camera_pose"] = viz.on_camera_pose
    try:
        run = run_slam(sequence, config, progress=bar, **kwargs)
    finally:
        bar.close()
        final_bar.close()
    summary = write_outputs(run, sequence, args.out, lambda r, path: write_map_file(r, path, key))
    print(summary.table())
    if "holdout" in summary.data:
        h = summary.data["holdout"]
        print(f"{h['frames']} frames held out (every {h['every']}-th), listed in {args.out / h['file']}")
    print(f"outputs written to {args.out}")
    if viz is not None:
        finish_viz(viz, args.out, sequence, args.viz_save)
    if key_note:  # after the run, so an input error stays a one-line message
        print(key_note, file=sys.stderr)
    return 0


def _folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def _check_counts(args: argparse.Namespace) -> None:
    """Reject bad frame counts before any work (a demo renders its frames first)."""
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError("--max-frames must be at least 1")
    if args.holdout_every is not None and args.holdout_every < 2:
        raise InputError(f"--holdout-every must be at least 2 (every K-th frame held out), got {args.holdout_every}")
    if getattr(args, "threads", None) is not None and args.threads < 1:
        raise InputError(f"--threads must be at least 1, got {args.threads}")


def cmd_demo(args: argparse.Namespace) -> int:
    from aceslam.io.synthetic import SyntheticSequence, preset
    from aceslam.io.tum import TumSequence, write_tum_sequence

    _check_counts(args)
    scene = SyntheticSequence(preset(args.scene, seed=args.seed))
    seq_dir = args.out / scene.name  # the rendered frames, in TUM layout (reusable with `run --tum`)
    n = len(scene) if args.max_frames is None else min(args.max_frames, len(scene))
    bar = _Progress(f"rendering {scene.name}", not args.no_progress)
    try:
        write_tum_sequence(_Announced(scene, n, bar), seq_dir, max_frames=n)
    finally:
        bar.close()
    kept = "kept for `aceslam run --tum`; --no-keep-frames deletes them" if args.keep_frames else "deleted after the run"
    print(
        f"rendered {n} frames of {scene.name!r} into {seq_dir} ({_folder_bytes(seq_dir) / 1e6:.0f} MB, {kept})", file=sys.stderr
    )
    try:
        return _run_and_report(TumSequence(seq_dir), args)
    finally:
        if not args.keep_frames:
            shutil.rmtree(seq_dir, ignore_errors=True)


def cmd_run(args: argparse.Namespace) -> int:
    from aceslam.io.sources import open_sequence

    _check_counts(args)
    return _run_and_report(open_sequence(args.input or args.tum, max_frames=args.max_frames), args)


def _quiet_broken_pipe() -> int:
    """The reader closed stdout (``| head``): exit without a traceback, and keep the interpreter's
    final flush from failing again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    return EXIT_BROKEN_PIPE


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    handlers = {"demo": cmd_demo, "run": cmd_run}
    from aceslam.cli.maps import MAP_HANDLERS

    handlers.update(MAP_HANDLERS)
    from aceslam.cli.export import cmd_export

    handlers["export"] = cmd_export
    from aceslam.cli.view import check_viz_options, cmd_view

    handlers["view"] = cmd_view
    try:
        if args.command in ("demo", "run"):
            check_viz_options(args)  # before rendering or reading any frame
        code = handlers[args.command](args)
        sys.stdout.flush()  # here, so a closed pipe is handled below, not at interpreter exit
        return code
    except BrokenPipeError:
        return _quiet_broken_pipe()
    except ArtifactError as e:
        print(f"error: {e}", file=sys.stderr)
        tampered = args.command == "verify" and not isinstance(e, ArtifactUnreadableError)  # a missing file is bad input
        return EXIT_BAD_MAP if tampered else EXIT_BAD_INPUT
    except AceSlamError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
