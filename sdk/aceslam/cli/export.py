"""``aceslam export RUN_DIR --format nerfstudio|colmap --out DIR [--frames PATH]``: a finished run's
posed keyframes for other tools (:mod:`aceslam.io.export`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from aceslam.io.export import EXPORT_FORMATS


def add_export_command(sub: argparse._SubParsersAction, formatter: type[argparse.HelpFormatter] = argparse.HelpFormatter) -> None:
    p = sub.add_parser(
        "export",
        help="export a run's posed keyframes for nerfstudio or COLMAP",
        formatter_class=formatter,
        description="Write a finished run's keyframes (trajectory.txt) with their images and the camera "
        "intrinsics: nerfstudio's transforms.json (+ images/, depth/, points.ply) or a COLMAP text model "
        "(sparse/0/cameras.txt, images.txt, points3D.txt + images/).",
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="output folder of `aceslam run` / `aceslam demo`")
    p.add_argument("--format", choices=EXPORT_FORMATS, required=True, help="what to write")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (created when missing)")
    p.add_argument(
        "--frames",
        type=Path,
        default=None,
        metavar="PATH",
        help="the run's input (any `aceslam run --input` source); default: RUN_DIR/<sequence name>, "
        "where `aceslam demo` keeps its frames",
    )


def cmd_export(args: argparse.Namespace) -> int:
    from aceslam.io.export import export_colmap, export_nerfstudio

    export = export_nerfstudio if args.format == "nerfstudio" else export_colmap
    path = export(args.run_dir, args.out, frames=args.frames)
    print(f"{args.format} export written to {path}")
    return 0
