"""The Rerun viewer on the command line: ``aceslam run/demo ... --viz / --viz-save FILE.rrd`` and
``aceslam view RUN_DIR [--save FILE.rrd] [--frames PATH]`` (:mod:`aceslam.viz`).

A live run logs every emitted pose, λ, inliers and static share from ``run_slam``'s ``on_result``
callback (on the tracking/mapping thread: poses and numbers only); after the run the final
keyframes with their images (decoded from the input then, not on the mapping thread), the map's
points and the summary.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from aceslam.config import SlamConfig
from aceslam.errors import InputError
from aceslam.io.sequence import RGBDSequence
from aceslam.viz.logger import RerunLogger


def add_viz_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--viz", action="store_true", help="stream the run to a Rerun viewer (spawned, or one already running; needs a display)"
    )
    p.add_argument(
        "--viz-save",
        type=Path,
        default=None,
        metavar="FILE.rrd",
        help="write a Rerun recording of the run (open: rerun FILE.rrd)",
    )


def _check_rrd(path: Path | None, option: str) -> None:
    if path is not None and path.suffix != ".rrd":
        raise InputError(f"{option} expects a FILE.rrd, got {path}")


def check_viz_options(args: argparse.Namespace) -> None:
    """Fail before any work when the viewer is asked for but cannot run (rerun-sdk missing, no display, a bad file name)."""
    from aceslam.viz.recording import check_display, import_rerun

    if args.viz or args.viz_save is not None:
        _check_rrd(args.viz_save, "--viz-save")
        import_rerun()
    if args.viz:
        check_display()


def start_viz(args: argparse.Namespace, sequence: RGBDSequence, config: SlamConfig) -> RerunLogger | None:
    """A logger for the run of ``config`` on ``sequence`` (ground truth logged), or None without ``--viz`` / ``--viz-save``."""
    from aceslam.viz.recording import open_recording

    if not (args.viz or args.viz_save is not None):
        return None
    rec = open_recording(
        sequence.name,
        spawn=args.viz,
        save_path=args.viz_save,
        latency=config.mode == "realtime",
        moving_mask=config.moving.threshold_m > 0,
    )
    t0 = float(sequence.timestamps_F[0])
    logger = RerunLogger(rec, sequence.intrinsics, t0=t0)
    if sequence.ground_truth is not None:
        logger.log_ground_truth(sequence.ground_truth, t0)
    return logger


def finish_viz(logger: RerunLogger, out_dir: Path, sequence: RGBDSequence, save_path: Path | None) -> None:
    """After ``write_outputs``: the final keyframes with images, the map's points, the summary."""
    from aceslam.viz.run_outputs import log_finished_run, read_run_outputs

    log_finished_run(logger, read_run_outputs(out_dir), sequence, with_online=False)
    logger.close()
    if save_path is not None:
        print(f"Rerun recording written to {save_path} (open it with: rerun {save_path})", file=sys.stderr)


def add_view_command(sub: argparse._SubParsersAction, formatter: type[argparse.HelpFormatter] = argparse.HelpFormatter) -> None:
    p = sub.add_parser(
        "view",
        help="open a finished run's outputs in the Rerun viewer (or write an .rrd)",
        formatter_class=formatter,
        description="Show a run folder in Rerun: the online trajectory, the keyframes (with their images and "
        "the ground truth when the run's frames are found), the map's points and the summary numbers.",
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="output folder of `aceslam run` / `aceslam demo`")
    p.add_argument("--save", type=Path, default=None, metavar="FILE.rrd", help="write a recording instead of opening the viewer")
    p.add_argument(
        "--frames",
        type=Path,
        default=None,
        metavar="PATH",
        help="the run's input (any `aceslam run --input` source); default: RUN_DIR/<sequence name> when there",
    )


def cmd_view(args: argparse.Namespace) -> int:
    from aceslam.viz.recording import open_recording
    from aceslam.viz.run_outputs import find_run_frames, log_finished_run, read_run_outputs

    _check_rrd(args.save, "--save")
    outputs = read_run_outputs(args.run_dir)
    sequence = find_run_frames(outputs, args.frames)
    name = str(outputs.summary.get("sequence") or args.run_dir.name)
    rec = open_recording(name, spawn=args.save is None, save_path=args.save)
    logger = RerunLogger(rec, sequence.intrinsics if sequence is not None else None)
    log_finished_run(logger, outputs, sequence, with_online=True)
    logger.close()
    print(f"Rerun recording written to {args.save}" if args.save is not None else "sent to the Rerun viewer")
    return 0
