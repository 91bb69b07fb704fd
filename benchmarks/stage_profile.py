"""Profile of the real-time loop: where the wall time goes, per stage, and whether cost per cycle is constant.

Runs ACE-SLAM in real-time mode on a sequence (the synthetic demo by default, rendered to disk
first so frames are decoded like a camera's) and prints, per stage: calls, total ms, ms per call
and share of wall time, plus map steps/s, samples/s, frames processed/s and % of frames
processed. Two threads run at once (extraction; tracking + mapping), so shares add up to more
than 100%: read each against its own thread (``thread`` column).

``--long N`` adds the constant-cost check: a real-time run over an N-frame synthetic sweep, with
the median ms per cycle around frame 100 and around frame N (target: within 10%).

    python benchmarks/stage_profile.py [--tum DIR] [--max-frames N] [--preset cpu-fast] [--long 1000] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

# this file is named like the stdlib's `profile` (which torch imports via cProfile): take its own
# folder off the import path before anything imports it
import numpy as np  # noqa: E402
import torch  # noqa: E402

from aceslam.io.synthetic import SyntheticSequence, preset  # noqa: E402
from aceslam.io.tum import TumSequence, write_tum_sequence  # noqa: E402
from aceslam.presets import preset_config  # noqa: E402
from aceslam.slam.runner import run_slam  # noqa: E402

# (stage, thread, what it is), in pipeline order; "cycle" contains window_* , feature_sampling, map_step
STAGES = [
    ("decode", "extraction", "read + decode colour and depth"),
    ("features_preprocess", "extraction", "grayscale, resize, to tensor"),
    ("features_net", "extraction", "XFeat forward"),
    ("unproject", "extraction", "depth lookup, validity, unprojection"),
    ("relocalize", "tracking", "relocalize the new frame (MLP + RANSAC)"),
    ("bootstrap", "tracking", "first-frame map fit"),
    ("window_select", "mapping", "window sampling (bookkeeping)"),
    ("window_relocalize", "mapping", "relocalize window frames"),
    ("window_anchor_ratio", "mapping", "λ of anchor frames at their fixed poses"),
    ("feature_sampling", "mapping", "sample training features"),
    ("map_step", "mapping", "one minibatch step (fwd + bwd + Adam)"),
    ("cycle", "mapping", "whole cycle (incl. the three above and insertions)"),
    ("final_relocalize", "after", "keyframes against the final map (after the run)"),
]


def hardware() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__}, cuda={torch.cuda.is_available()}"


def profile_realtime(seq, preset_name: str, device: str) -> dict:
    # the real-time loop only: finalizing the map after the stream is not profiled here
    config = preset_config(preset_name, device).with_overrides(mode="realtime", device=device, finalize={"steps": 0})
    run = run_slam(seq, config)
    t = run.timer.summary()
    wall_ms = run.wall_s * 1000
    rows = []
    for name, thread, what in STAGES:
        if name in t:
            s = t[name]
            rows.append(
                {
                    "stage": name,
                    "thread": thread,
                    "what": what,
                    "calls": s["calls"],
                    "total_ms": s["total_ms"],
                    "ms_per_call": s["ms_per_call"],
                    "share_of_wall": s["total_ms"] / wall_ms,
                }
            )
    busy_map = sum(t[k]["total_ms"] for k in ("cycle", "relocalize", "bootstrap") if k in t)
    return {
        "sequence": seq.name,
        "frames_total": run.frames_total,
        "frames_processed": run.frames_processed,
        "pct_frames": 100.0 * run.frames_processed / run.frames_total,
        "frames_per_s": run.frames_processed / run.wall_s,
        "rt_factor": run.rt_factor,
        "wall_s": run.wall_s,
        "map_steps": run.system.map_steps_done,
        "map_steps_per_s": run.system.map_steps_done / run.wall_s,
        "samples_per_s": run.system.samples_seen / run.wall_s,
        "mapping_thread_busy": busy_map / wall_ms,
        "keyframes": len(run.system.keyframes),
        "stages": rows,
        "preset": config.preset,
    }


def cycle_cost(num_frames: int, preset_name: str, device: str, tmp: Path, seed: int = 3) -> dict:
    """Real-time run over a long synthetic sweep: median ms per cycle near frame 100 and near the end.

    A cycle's frame is the stream position (30 Hz) when it ended, from its wall-clock time.
    """
    synth = SyntheticSequence(preset("sweep", num_frames=num_frames, seed=seed))
    seq = TumSequence(write_tum_sequence(synth, tmp / synth.name))
    # the real-time loop only: finalizing the map after the stream is not profiled here
    config = preset_config(preset_name, device).with_overrides(mode="realtime", device=device, finalize={"steps": 0})
    start = time.perf_counter()
    run = run_slam(seq, config)
    fps = (len(seq) - 1) / max(1e-9, float(seq.timestamps_F[-1] - seq.timestamps_F[0]))
    trace = np.asarray(run.timer.traces["cycle"])  # (cycles, 2): end time, ms
    frame_of_cycle = (trace[:, 0] - start) * fps

    def around(frame: int, half: int = 50) -> float:
        sel = np.abs(frame_of_cycle - frame) <= half
        return float(np.median(trace[sel, 1])) if sel.any() else float("nan")

    early, late = around(100), around(num_frames - 51)
    return {
        "frames": num_frames,
        "ms_per_cycle_at_100": early,
        "ms_per_cycle_at_end": late,
        "ratio": late / early,
        "keyframes": len(run.system.keyframes),
        "rt_factor": run.rt_factor,
    }


def print_table(p: dict) -> None:
    print(f"\n## real-time profile: {p['sequence']} (preset {p['preset']}), {hardware()}")
    print(
        f"frames {p['frames_processed']}/{p['frames_total']} ({p['pct_frames']:.0f}%), {p['frames_per_s']:.1f} frames/s, "
        f"RT-factor {p['rt_factor']:.2f}, map steps {p['map_steps']} ({p['map_steps_per_s']:.0f}/s, "
        f"{p['samples_per_s']:.0f} samples/s), keyframes {p['keyframes']}, mapping thread busy {100 * p['mapping_thread_busy']:.0f}%"
    )
    print("| stage | thread | calls | total ms | ms/call | % of wall |")
    print("|---|---|---|---|---|---|")
    for r in p["stages"]:
        print(
            f"| {r['stage']} | {r['thread']} | {r['calls']} | {r['total_ms']:.0f} | {r['ms_per_call']:.2f} | {100 * r['share_of_wall']:.1f} |"
        )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tum", type=Path, default=None, help="TUM-layout folder (default: the synthetic demo)")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--preset", default=None, help="cpu-fast | gpu | accurate (default: by device)")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--long", type=int, default=0, help="also measure ms/cycle at frame 100 vs this frame")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        if args.tum is None:
            synth = SyntheticSequence(preset("demo", seed=7))
            seq = TumSequence(write_tum_sequence(synth, Path(tmp) / synth.name, max_frames=args.max_frames))
        else:
            seq = TumSequence(args.tum, max_frames=args.max_frames)
        result = {"hardware": hardware(), "realtime": profile_realtime(seq, args.preset, args.device)}
        print_table(result["realtime"])
        if args.long:
            c = cycle_cost(args.long, args.preset, args.device, Path(tmp))
            result["cycle_cost"] = c
            print(
                f"\n## cost per cycle (real-time sweep, {c['frames']} frames, {c['keyframes']} keyframes, RT-factor "
                f"{c['rt_factor']:.2f}): median {c['ms_per_cycle_at_100']:.1f} ms around frame 100, "
                f"{c['ms_per_cycle_at_end']:.1f} ms around frame {c['frames'] - 51} (ratio {c['ratio']:.2f})"
            )
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
