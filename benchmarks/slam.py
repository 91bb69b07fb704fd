"""SLAM benchmark: ATE, online ATE, RT-factor, % frames, per-stage ms and map size, with a peer.

Runs the synthetic static and dynamic scenes and ../shared/data/{tum_fr1_rpy,bonn_crowd_head}
(skipping what is absent), in both modes and with both heads, plus Open3D's frame-to-frame RGB-D
odometry (hybrid term) on the same sequences when open3d is installed (``pip install
'aceslam[bench]'``; needs libusb-1.0). Prints one table; ``--json FILE`` also writes its rows.

    python benchmarks/slam.py [--modes realtime offline] [--heads trimlp hommlp] [--max-frames N] [--seeds N] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import torch

from aceslam.artifact.maps import write_map_file  # noqa: E402
from aceslam.errors import InputError  # noqa: E402
from aceslam.eval.ate import ate_rmse  # noqa: E402
from aceslam.eval.report import camera_rate_summary  # noqa: E402
from aceslam.io.synthetic import SyntheticSequence, preset  # noqa: E402
from aceslam.io.tum import TumSequence  # noqa: E402
from aceslam.presets import preset_config  # noqa: E402
from aceslam.slam.runner import run_slam  # noqa: E402
from overrides import parse_overrides  # noqa: E402

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def sequences(max_frames: int | None, names: list[str]):
    n = max_frames or 300
    makers = {
        "synthetic-static": lambda: SyntheticSequence(preset("demo", num_frames=n, seed=7)),
        "synthetic-dynamic": lambda: SyntheticSequence(preset("dynamic", num_frames=n, seed=8)),
        "synthetic-crowd": lambda: SyntheticSequence(preset("crowd", num_frames=n, seed=9)),  # people fill the view
        "tum_fr1_rpy": lambda: TumSequence(SHARED / "tum_fr1_rpy", max_frames=max_frames),
        "bonn_crowd_head": lambda: TumSequence(SHARED / "bonn_crowd_head", max_frames=max_frames),
    }
    for name in names:
        if name.startswith(("tum", "bonn")) and not (SHARED / name).is_dir():
            print(f"# skipping {name}: {SHARED / name} absent", file=sys.stderr)
            continue
        yield name, makers[name]()


def materialise(name: str, seq, tmp: Path):
    """Synthetic scenes are rendered to disk first, so every run decodes files like a real one."""
    if not name.startswith("synthetic"):
        return seq
    from aceslam.io.tum import write_tum_sequence

    return TumSequence(write_tum_sequence(seq, tmp / name))


def run_ours(seq, mode: str, head: str, seed: int, tmp: Path, overrides: dict | None = None) -> dict:
    over = overrides or {}
    cfg = preset_config(None, mode=mode).with_overrides(mode=mode, seed=seed, **over)
    cfg = cfg.with_overrides(head={**over.get("head", {}), "kind": head})
    run = run_slam(seq, cfg)
    gt = seq.ground_truth
    t = run.timer.summary()
    ms = lambda k: t[k]["ms_per_call"] if k in t else None  # noqa: E731
    map_bytes = write_map_file(run, tmp / f"map-{mode}-{head}.acemap", None)
    cam = camera_rate_summary(run, gt) or {}
    return {
        "ate_m": _ate(gt, run.keyframe_trajectory),
        # right after the last frame, before finalizing the map (the paper's protocol)
        "ate_before_finalize_m": _ate(gt, run.keyframe_trajectory_before_finalize) if run.final_before_finalize else None,
        "finalize_s": run.finalize_s,
        "online_ate_m": _ate(gt, run.online_trajectory),
        "rt_factor": run.rt_factor,
        "frames_pct": 100.0 * run.frames_processed / run.frames_total,
        # real time: every camera frame's pose on arrival (flow), its latency, and SLAM's map steps/s
        "posed_pct": 100.0 * cam["share_posed"] if cam else None,
        "posed_ate_m": cam.get("posed_ate_rmse_m"),
        "latency_p50_ms": cam.get("latency_ms_p50"),
        "latency_p95_ms": cam.get("latency_ms_p95"),
        "frames_late": cam.get("frames_late"),
        "map_steps_per_s": run.extra["map_steps"] / run.wall_s if run.wall_s > 0 else None,
        "ms_features": ms("features"),
        "ms_reloc": ms("relocalize"),
        "ms_map_step": ms("map_step"),
        "map_kb": map_bytes / 1024,
        "keyframes": len(run.system.keyframes),
        "wall_s": run.wall_s,
        # the live graph (off: None): share of its nodes solved when the stream ended
        "live_solved_pct": _solved_pct(run.extra.get("live_graph")),
    }


def _solved_pct(live: dict | None) -> float | None:
    return None if not live or not live["nodes"] else 100.0 * live["solved"] / live["nodes"]


def _mean(runs: list[dict]) -> dict:
    """Mean of each number over the seeds, plus the keyframe ATE of every seed (``ate_runs_m``)."""
    out = {k: (None if any(r[k] is None for r in runs) else sum(r[k] for r in runs) / len(runs)) for k in runs[0]}
    out["ate_runs_m"] = [r["ate_m"] for r in runs]
    return out


def _ate(gt, traj) -> float | None:
    """ATE, or None when tracking was lost so early that fewer than 3 poses exist."""
    try:
        return ate_rmse(gt, traj).rmse_m
    except InputError:
        return None


def run_peer(seq) -> dict | None:
    try:
        from peers import run_open3d_odometry
    except ImportError:
        return None
    try:
        res = run_open3d_odometry(seq)
    except ImportError as e:
        print(f"# peer skipped: {e}", file=sys.stderr)
        return None
    return {"ate_m": ate_rmse(seq.ground_truth, res.trajectory).rmse_m, "ms_per_frame": res.ms_per_frame}


def fmt(v, d=3):
    if isinstance(v, list):
        return " / ".join(fmt(x, d) for x in v)
    return "-" if v is None else (f"{v:.{d}f}" if isinstance(v, float) else str(v))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--modes", nargs="+", default=["realtime", "offline"])
    ap.add_argument("--heads", nargs="+", default=["trimlp", "hommlp"])
    ap.add_argument("--sequences", nargs="+", default=["synthetic-static", "synthetic-dynamic", "tum_fr1_rpy", "bonn_crowd_head"])
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--no-peer", action="store_true")
    ap.add_argument("--seed", type=int, default=0, help="first SLAM seed")
    ap.add_argument("--seeds", type=int, default=1, help="runs per row (seeds seed..seed+N-1); numbers are means")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows here (as reloc.py: nothing by default)")
    ap.add_argument(
        "--set", nargs="*", default=[], metavar="SECTION.FIELD=VALUE", help="config overrides, e.g. flow.enabled=false"
    )
    args = ap.parse_args()
    if args.seeds < 1:
        ap.error("--seeds must be at least 1")
    rows = []
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        for name, raw in sequences(args.max_frames, args.sequences):
            seq = materialise(name, raw, tmp)
            for mode in args.modes:
                for head in args.heads:
                    runs = []
                    for seed in range(args.seed, args.seed + args.seeds):
                        t0 = time.time()
                        runs.append(run_ours(seq, mode, head, seed, tmp, parse_overrides(args.set)))
                        print(
                            f"# {name} {mode} {head} seed {seed}: {json.dumps(runs[-1])} ({time.time() - t0:.0f} s)",
                            file=sys.stderr,
                            flush=True,
                        )
                    rows.append({"sequence": name, "method": f"ace-slam {head}", "mode": mode, **_mean(runs)})
            if not args.no_peer:
                p = run_peer(seq)
                if p:
                    print(f"# {name} open3d: {json.dumps(p)}", file=sys.stderr, flush=True)
                    rows.append(
                        {
                            "sequence": name,
                            "method": "open3d f2f hybrid",
                            "mode": "every frame",
                            "ate_m": p["ate_m"],
                            "ms_per_frame": p["ms_per_frame"],
                        }
                    )
    hw = f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads, torch {torch.__version__}, {'CUDA ' + torch.cuda.get_device_name() if torch.cuda.is_available() else 'CPU only'}"
    cols = [
        "sequence",
        "method",
        "mode",
        "ate_m",
        "ate_runs_m",
        "ate_before_finalize_m",
        "online_ate_m",
        "rt_factor",
        "frames_pct",
        "posed_pct",
        "posed_ate_m",
        "latency_p50_ms",
        "latency_p95_ms",
        "frames_late",
        "map_steps_per_s",
        "ms_features",
        "ms_reloc",
        "ms_map_step",
        "ms_per_frame",
        "map_kb",
    ]
    print(f"\nhardware: {hw}\n")
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rows:
        one = ("frames_pct", "posed_pct", "map_kb", "latency_p50_ms", "latency_p95_ms", "map_steps_per_s")
        print("| " + " | ".join(fmt(r.get(c), 1 if c in one else 3) for c in cols) + " |")
    if args.json is None:
        return
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"hardware": hw, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
