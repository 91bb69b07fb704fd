"""Writing a run's outputs: trajectories, map, point cloud, plot and ``summary.json``."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from aceslam.config import KeyframeConfig
from aceslam.errors import InputError
from aceslam.eval.ate import ate_rmse
from aceslam.eval.outputs import plot_trajectory_png, write_ply
from aceslam.fileio import atomic_write_bytes
from aceslam.io.holdout import HOLDOUT_FILE, HoldoutSplit, write_timestamps
from aceslam.io.sequence import RGBDSequence
from aceslam.io.trajectory import Trajectory, write_tum_trajectory
from aceslam.slam.runner import SlamRun

log = logging.getLogger(__name__)

# stage names reported under "ms" (mean milliseconds per call)
REPORTED_STAGES = ("decode", "features", "relocalize", "window_relocalize", "feature_sampling", "map_step", "cycle")

MapWriter = Callable[[SlamRun, Path], int]  # writes the map file, returns its size in bytes


@dataclass(frozen=True)
class RunSummary:
    data: dict[str, Any]

    def table(self) -> str:
        """A short human-readable table of the headline numbers."""
        d = self.data

        def fmt(v: Any, unit: str = "", digits: int = 3) -> str:
            return "n/a" if v is None else (f"{v:.{digits}f}{unit}" if isinstance(v, float) else f"{v}{unit}")

        rows = [
            ("sequence", d["sequence"]),
            (
                "mode / head / features",
                f"{d['config']['mode']} / {d['config']['head']['kind']} / {d['config']['features']['kind']}",
            ),
            ("ATE RMSE, keyframes (m)", fmt(d["ate_rmse_m"], digits=4)),
            ("ATE RMSE, keyframes before finalizing (m)", fmt(d["ate_before_finalize_m"], digits=4)),
            ("ATE RMSE, online (m)", fmt(d["online_ate_rmse_m"], digits=4)),
            *_camera_rows(d.get("camera_rate"), fmt),
            (
                "frames processed",
                f"{d['frames_processed']} / {d['frames_total']} ({100 * d['frames_processed'] / max(1, d['frames_total']):.0f}%)",
            ),
            ("keyframes", str(d["keyframes"])),
            ("RT-factor", fmt(d["rt_factor"], digits=2)),
            ("equivalent FPS", fmt(d["fps_equivalent"], digits=1)),
            (
                "ms features / reloc / map step",
                " / ".join(fmt(d["ms"].get(k), digits=1) for k in ("features", "relocalize", "map_step")),
            ),
            ("map size", f"{d['map_bytes'] / 1024:.0f} KB"),
            ("device", d["device"]),
        ]
        w = max(len(k) for k, _ in rows)
        return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)


def _camera_rows(c: dict | None, fmt) -> list[tuple[str, str]]:
    if not c:
        return []
    return [
        (
            "frames posed on arrival",
            f"{c['frames_posed']} ({100 * c['share_posed']:.0f}%), ATE {fmt(c['ate_rmse_m'], digits=4)} m",
        ),
        ("pose latency p50 / p95", f"{c['latency_ms_p50']:.1f} / {c['latency_ms_p95']:.1f} ms, {c['frames_late']} late"),
    ]


def _ate_or_none(reference: Trajectory | None, estimate: Trajectory) -> float | None:
    if reference is None or len(estimate) < 3:
        return None
    try:
        return float(ate_rmse(reference, estimate).rmse_m)
    except InputError as e:  # e.g. ground truth that does not overlap the frames
        log.warning("ATE not computed: %s", e)
        return None


def write_outputs(run: SlamRun, sequence: RGBDSequence, out_dir: Path, map_writer: MapWriter) -> RunSummary:
    """Write every output of a run into ``out_dir`` and return the summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    kf_traj, online_traj = run.keyframe_trajectory, run.online_trajectory
    write_tum_trajectory(out_dir / "trajectory.txt", kf_traj)
    # every posed frame: with camera-rate poses (real time) those of the frames SLAM did not take too
    write_tum_trajectory(out_dir / "online_trajectory.txt", run.posed_trajectory if run.camera_poses else online_traj)
    map_bytes = map_writer(run, out_dir / "map.acemap")
    points, colors = _inlier_cloud(run)
    write_ply(out_dir / "points.ply", points, colors)
    gt = sequence.ground_truth
    plot_trajectory_png(out_dir / "trajectory.png", kf_traj, gt)
    timer = run.timer.summary()
    data = {
        "sequence": sequence.name,
        "ate_rmse_m": _ate_or_none(gt, kf_traj),
        "online_ate_rmse_m": _ate_or_none(gt, online_traj),
        # the keyframes right after the last frame, before the map was finalized (the paper's
        # protocol); null without ground truth or when finalization is off
        "ate_before_finalize_m": _ate_or_none(gt, before) if (before := run.keyframe_trajectory_before_finalize) else None,
        "finalize_s": run.finalize_s,
        "rt_factor": run.rt_factor,
        "fps_equivalent": run.fps_equivalent,
        "frames_total": run.frames_total,
        "frames_processed": run.frames_processed,
        "keyframes": len(run.system.keyframes),
        "map_bytes": map_bytes,
        "wall_s": run.wall_s,
        "sequence_s": run.sequence_s,
        "ms": {k: timer[k]["ms_per_call"] for k in REPORTED_STAGES if k in timer},
        "stages": timer,
        "map_steps": run.extra["map_steps"],  # while frames came in
        "final_steps": run.extra["final_steps"],  # finalizing the map after the last frame
        "map_steps_per_s": run.extra["map_steps"] / run.wall_s if run.wall_s > 0 else None,
        "camera_rate": camera_rate_summary(run, gt),
        "pose_graph": run.extra.get("pose_graph"),  # edges and the largest keyframe move (null: not run)
        "live_graph": run.extra.get("live_graph"),  # nodes, edges and solves of the live graph (null: off)
        "samples_trained": run.system.samples_seen,
        "mean_final_inlier_ratio": float(np.mean([r.inlier_ratio for _, r in run.final])) if run.final else None,
        "moving_content": moving_content_summary(run),
        "preset": run.config.preset,
        "config": run.config.to_dict(),
        "device": run.device,
        "extractor": {"id": run.extractor.extractor_id, "weights_sha256": run.extractor.weights_sha256},
    }
    if isinstance(sequence, HoldoutSplit):  # the frames kept out of SLAM, for `aceslam relocalize --frames`
        write_timestamps(out_dir / HOLDOUT_FILE, sequence.held_out_timestamps)
        data["holdout"] = {"every": sequence.every, "frames": len(sequence.held_out_indices), "file": HOLDOUT_FILE}
    atomic_write_bytes(out_dir / "summary.json", (json.dumps(data, indent=2) + "\n").encode())
    return RunSummary(data)


def camera_rate_summary(run: SlamRun, gt: Trajectory | None) -> dict[str, Any] | None:
    """Real time: the share of frames posed when they arrived, pose latency (arrival → pose) p50 /
    p95 ms, frames late (posed after the next one arrived, or never looked at), and the ATE of
    those arrival poses; None offline."""
    if not run.camera_poses:
        return None
    poses = run.camera_poses
    latency = np.array([p.latency_ms for p in poses])
    stamps = np.asarray([p.timestamp for p in poses])
    interval_ms = 1000 * float(np.median(np.diff(stamps))) if len(stamps) > 1 else float("inf")
    posed = sum(p.world_from_cam is not None for p in poses)
    return {
        "frames_posed": posed,
        "share_posed": posed / max(1, run.frames_total),
        "latency_ms_p50": float(np.percentile(latency, 50)),
        "latency_ms_p95": float(np.percentile(latency, 95)),
        "frames_late": int(np.sum(latency > interval_ms)) + run.camera_late,
        "frames_never_seen": run.camera_late,
        "ate_rmse_m": _ate_or_none(gt, run.camera_trajectory),
        "posed_ate_rmse_m": _ate_or_none(gt, run.posed_trajectory),
    }


def moving_content_summary(run: SlamRun) -> dict[str, Any]:
    """How much of the processed frames lay on moving content (the moving mask; off in real time
    on CPU, then every share is 1.0): the mean static share, and the share of frames whose static
    share is below the default keyframe rule's threshold (``crowded_frames``: how often moving content
    filled the view, not whether that hurt)."""
    threshold = KeyframeConfig().min_static_share  # fixed: comparable across configs
    shares = np.array([r.static_share for r in run.online], dtype=np.float64)
    return {
        "mean_static_share": float(shares.mean()) if len(shares) else None,
        "crowded_threshold": threshold,
        "crowded_frames": float(np.mean(shares < threshold)) if len(shares) else None,
    }


def _inlier_cloud(run: SlamRun) -> tuple[np.ndarray, np.ndarray]:
    pts, cols = [], []
    for kf, r in run.final:
        p, c = run.system.inlier_points(kf, r.world_from_cam if r.success else kf.world_from_cam)
        pts.append(p)
        cols.append(c)
    if not pts:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
    return np.concatenate(pts).astype(np.float32), np.concatenate(cols).astype(np.uint8)
