"""SLAM on a busy machine: offline s/frame and real-time frames posed, idle vs one core kept busy.

The competing load is started and stopped by this script: one process that spins on one core for
a bounded time (``--busy-s``, killed at the end of each run at the latest). Offline runs compare
the thread choice: ``auto`` (SlamConfig.cpu_threads=None: the CPUs other programs leave free) vs
``2 threads`` fixed, the old behaviour. Rows alternate idle / busy so drift of a shared machine
falls on both.

    python benchmarks/busy.py [--sequences synthetic-static tum_fr1_rpy bonn_crowd_head] [--frames 40] [--realtime-frames 150]
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from aceslam.eval.ate import ate_rmse
from aceslam.eval.report import camera_rate_summary
from aceslam.io.tum import TumSequence
from aceslam.presets import preset_config
from aceslam.slam.runner import run_slam
from slam import materialise, sequences

SPIN = "import time, sys\nend = time.monotonic() + float(sys.argv[1])\nwhile time.monotonic() < end:\n    pass\n"


class CompetingLoad:
    """One process spinning on one core for at most ``seconds``; stopped on exit of the block."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.proc: subprocess.Popen | None = None

    def __enter__(self) -> CompetingLoad:
        self.proc = subprocess.Popen([sys.executable, "-c", SPIN, str(self.seconds)])
        time.sleep(0.5)  # let it occupy its core before the thread choice samples the machine
        return self

    def __exit__(self, *exc) -> None:
        assert self.proc is not None
        self.proc.kill()
        self.proc.wait()


def one_run(seq, mode: str, threads: int | None, busy_s: float | None) -> dict:
    cfg = preset_config(None, mode=mode).with_overrides(seed=0, cpu_threads=threads, finalize={"steps": 0})
    if busy_s is None:
        run = run_slam(seq, cfg)
    else:
        with CompetingLoad(busy_s):
            run = run_slam(seq, cfg)
    cam = camera_rate_summary(run, seq.ground_truth) or {}
    return {
        "s_per_frame": run.wall_s / run.frames_total,
        "slam": 100 * run.frames_processed / run.frames_total,
        "posed": 100 * cam.get("share_posed", run.frames_processed / run.frames_total),
        "p95": cam.get("latency_ms_p95"),
        "rt": run.rt_factor,
        "ate_cm": 100 * ate_rmse(seq.ground_truth, run.online_trajectory).rmse_m,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sequences", nargs="+", default=["synthetic-static"], help="as benchmarks/slam.py names them")
    ap.add_argument("--frames", type=int, default=40, help="offline frames per run")
    ap.add_argument("--realtime-frames", type=int, default=150, help="real-time frames per run (0 = skip)")
    ap.add_argument("--busy-s", type=float, default=900.0, help="upper bound of one competing load, seconds")
    args = ap.parse_args()
    print(
        f"# {platform.processor() or platform.machine()}, torch {torch.__version__}, {torch.get_num_threads()} threads by default"
    )
    print(
        "sequence | mode | threads | machine | s/frame | frames SLAM took % | frames posed % | latency p95 ms"
        " | RT-factor | online ATE cm"
    )
    rows = [("offline", t, b) for t in (None, 2) for b in (None, args.busy_s)]
    if args.realtime_frames:
        rows += [("realtime", None, None), ("realtime", None, args.busy_s)]
    n = max(args.frames, args.realtime_frames)
    with tempfile.TemporaryDirectory() as tmp:
        for name, seq in sequences(n, args.sequences):
            root = materialise(name, seq, Path(tmp)).folder
            for mode, threads, busy in rows:
                frames = args.frames if mode == "offline" else args.realtime_frames
                r = one_run(TumSequence(root, max_frames=frames), mode, threads, busy)
                p95 = "-" if r["p95"] is None else f"{r['p95']:.0f}"
                print(
                    f"{name} | {mode} | {'auto' if threads is None else threads} | {'one core busy' if busy else 'idle'}"
                    f" | {r['s_per_frame']:.3f} | {r['slam']:.0f} | {r['posed']:.0f}"
                    f" | {p95} | {r['rt']:.2f} | {r['ate_cm']:.2f}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
