"""Streaming session vs local SDK, both in strict real time, on the same synthetic sequence.

* local:   ``run_slam`` in real time (extraction thread + tracking/mapping thread, one process).
* session: the light client extracts features with onnxruntime (1 thread) and streams them over
  the WebSocket to a server subprocess on 127.0.0.1 (1 torch thread), which runs ``LiveSlam``.

Frames are rendered into memory first, so neither side pays for rendering. Both share this
machine's cores: on a 2-core CPU client extraction and server SLAM compete, as do the two
threads of the local run. Prints a table and writes ``benchmarks/results/session.json``.

    python benchmarks/session.py                       # 300 frames, 640x480, demo seed 7
    python benchmarks/session.py --frames 90 --width 320 --repeats 1
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))

from _common import local_server, stream_realtime  # noqa: E402
from aceslam.eval.ate import ate_rmse  # noqa: E402
from aceslam.io.sequence import RGBDSequence  # noqa: E402
from aceslam.io.synthetic import SyntheticSequence, preset  # noqa: E402
from aceslam.io.trajectory import poses_from_list  # noqa: E402
from aceslam.presets import preset_config  # noqa: E402
from aceslam.slam.runner import run_slam  # noqa: E402
from aceslam_client import CameraModel, Client  # noqa: E402


class InMemory(RGBDSequence):
    """A sequence rendered once into memory (decoding costs nothing in either run)."""

    def __init__(self, base: RGBDSequence) -> None:
        self.name = base.name
        self._intr, self._stamps, self._gt = base.intrinsics, base.timestamps_F, base.ground_truth
        self.frames = [base.frame(i) for i in range(len(base))]

    @property
    def intrinsics(self):
        return self._intr

    @property
    def timestamps_F(self):
        return self._stamps

    @property
    def ground_truth(self):
        return self._gt

    def frame(self, i: int):
        return self.frames[i]


def run_local(seq: InMemory, seed: int) -> dict:
    run = run_slam(seq, preset_config("cpu-fast", "cpu").with_overrides(mode="realtime", device="cpu", seed=seed))
    return {
        "ate_kf_m": ate_rmse(seq.ground_truth, run.keyframe_trajectory).rmse_m,
        "ate_online_m": ate_rmse(seq.ground_truth, run.online_trajectory).rmse_m,
        "frames_processed": run.frames_processed,
        "keyframes": len(run.system.keyframes),
        "map_steps": run.extra["map_steps"],
        "wall_s": run.wall_s,
    }


def run_session(seq: InMemory, url: str, key: str, seed: int, cache: Path) -> dict:
    K = seq.intrinsics
    camera = CameraModel(K.fx, K.fy, K.cx, K.cy, tuple(K.dist))
    with Client(url, key) as client:
        extractor = client.feature_extractor(cache_dir=cache, num_threads=1)
        with client.session(extractor, preset="cpu-fast", seed=seed) as s:
            t0 = time.perf_counter()
            stream_realtime(s, seq.frames, camera)
            stream_s = time.perf_counter() - t0
            s.finish()
    res = s.result
    kf = poses_from_list([k.timestamp for k in res.keyframe_poses], [np.asarray(k.world_from_cam) for k in res.keyframe_poses])
    online = poses_from_list([p.timestamp for p in s.poses_received], [p.world_from_cam_44() for p in s.poses_received])
    return {
        "ate_kf_m": ate_rmse(seq.ground_truth, kf).rmse_m,
        "ate_online_m": ate_rmse(seq.ground_truth, online).rmse_m,
        "frames_processed": res.frames_processed,
        "keyframes": res.keyframes,
        "map_steps": res.map_steps,
        "wall_s": stream_s,
        "frames_sent": s.frames_sent,
        "dropped_on_device": s.frames_dropped,
        "skipped_by_server": res.frames_skipped,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--seed", type=int, default=7, help="synthetic demo room and path")
    p.add_argument("--repeats", type=int, default=2, help="runs of each (real time on a shared CPU is noisy)")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "session.json")
    args = p.parse_args()

    f = 525.0 * args.width / 640
    seq = InMemory(
        SyntheticSequence(
            preset("demo", num_frames=args.frames, width=args.width, height=args.width * 3 // 4, fx=f, fy=f, seed=args.seed)
        )
    )
    rows = []
    with local_server() as server:
        cache = server.data_dir / "client-cache"
        for rep in range(args.repeats):
            rows.append({"method": "local SDK", "run": rep, **run_local(seq, rep)})
            rows.append({"method": "session", "run": rep, **run_session(seq, server.url, server.api_key, rep, cache)})
            print(f"run {rep}: local {rows[-2]['ate_kf_m']:.3f} m, session {rows[-1]['ate_kf_m']:.3f} m", flush=True)

    cols = ["method", "run", "ate_kf_m", "ate_online_m", "frames_processed", "keyframes", "map_steps", "wall_s"]
    print(
        f"\n{args.frames} frames {args.width}x{args.width * 3 // 4} @ 30 Hz, demo seed {args.seed}, {platform.machine()} "
        f"{__import__('os').cpu_count()} cores"
    )
    print("| " + " | ".join(cols) + " |\n|" + "---|" * len(cols))
    for r in rows:
        print("| " + " | ".join(f"{r[c]:.3f}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")
    mean = {m: float(np.mean([r["ate_kf_m"] for r in rows if r["method"] == m])) for m in ("local SDK", "session")}
    print(
        f"mean keyframe ATE: local {mean['local SDK']:.3f} m, session {mean['session']:.3f} m, "
        f"ratio {mean['session'] / mean['local SDK']:.2f}"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps({"frames": args.frames, "width": args.width, "seed": args.seed, "rows": rows, "mean_ate_kf_m": mean}, indent=2)
        + "\n"
    )


if __name__ == "__main__":
    main()
