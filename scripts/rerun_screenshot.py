"""Screenshot of a Rerun recording, without a display: a headless viewer opens the ``.rrd`` and saves a PNG.

    .venv/bin/python scripts/rerun_screenshot.py RUN.rrd OUT.png [--wait-s 25]

Needs a graphics adapter; on a machine without a GPU, Mesa's software Vulkan driver (lavapipe:
``apt-get install mesa-vulkan-drivers`` on Debian/Ubuntu). The viewer renders at 1920x1080 with
the recording's default layout (``aceslam.viz.recording.default_blueprint``), the time cursor at
the end of the run.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import rerun as rr


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd", type=Path)
    ap.add_argument("png", type=Path)
    ap.add_argument(
        "--wait-s",
        type=float,
        default=25.0,
        help="seconds to let the viewer load and render before the shot (8 s left a 3 MB recording half drawn here)",
    )
    ap.add_argument("--port", type=int, default=9877, help="the headless viewer's gRPC port")
    args = ap.parse_args()
    viewer = rr.Viewer.spawn(headless=True, port=args.port, executable_path=str(Path(sys.executable).with_name("rerun")))
    try:
        viewer.open(str(args.rrd.resolve()))
        time.sleep(args.wait_s)
        viewer.save_screenshot(str(args.png.resolve()))
    finally:
        viewer.quit()
    print(f"screenshot written to {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
