"""``aceslam demo --viz-save`` end to end, ``aceslam view RUN_DIR --save``, and the options' input errors;
each ``.rrd`` read back with Rerun's own loader."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from aceslam.cli import app
from aceslam.eval.outputs import write_ply
from aceslam.io.synthetic import SyntheticSequence, preset
from aceslam.io.trajectory import Trajectory, write_tum_trajectory
from aceslam.io.tum import write_tum_sequence

pytest.importorskip("rerun", reason="the viz extra (rerun-sdk) is not installed")

#: map steps of the final refit in the end-to-end run: the map's quality is not under test here
#: (the default 4000 take ~50 s on a 2-core CPU)
FINALIZE_STEPS = 100


def _one_line_error(capsys, needle: str) -> None:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and needle in err[0], err


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    """A run folder as `aceslam demo` leaves it: frames in RUN/fake, every 3rd frame a keyframe."""
    scene = SyntheticSequence(preset("tiny", num_frames=7))
    run = tmp_path / "run"
    write_tum_sequence(scene, run / "fake")
    gt = scene.ground_truth
    assert gt is not None
    write_tum_trajectory(run / "online_trajectory.txt", gt)
    write_tum_trajectory(run / "trajectory.txt", Trajectory(gt.timestamps_F[::3], gt.world_from_cam_F44[::3]))
    write_ply(run / "points.ply", np.zeros((5, 3), np.float32), np.full((5, 3), 200, np.uint8))
    (run / "summary.json").write_text(json.dumps({"sequence": "fake", "ate_rmse_m": 0.01}))
    return run


def test_view_writes_a_recording_of_the_run_folder(run_dir: Path, tmp_path: Path, rrd_rows, entities_with) -> None:
    path = tmp_path / "view.rrd"
    assert app.main(["view", str(run_dir), "--save", str(path)]) == 0
    rows = rrd_rows(path)
    assert rows["/world/online/camera", "Transform3D:translation"] == 7
    assert rows["/world/ground_truth", "LineStrips3D:strips"] == 1
    kfs = {"/world/keyframes/kf_000000", "/world/keyframes/kf_000003", "/world/keyframes/kf_000006"}
    assert entities_with(rows, "/world/keyframes/kf_", "Transform3D:translation") == kfs
    assert {f"{p}/image" for p in kfs} == entities_with(rows, "/world/keyframes/kf_", "EncodedImage:blob")
    assert rrd_rows(path, instances=True)["/world/map/points", "Points3D:positions"] == 5
    assert rows["/summary", "TextDocument:text"] == 1


def test_view_without_the_frames_shows_poses_points_and_numbers(run_dir: Path, tmp_path: Path, rrd_rows, entities_with) -> None:
    (run_dir / "summary.json").write_text(json.dumps({"sequence": "gone"}))
    path = tmp_path / "view.rrd"
    assert app.main(["view", str(run_dir), "--save", str(path)]) == 0
    rows = rrd_rows(path)
    assert rows["/world/online/camera", "Transform3D:translation"] == 7
    assert len(entities_with(rows, "/world/keyframes/kf_", "Transform3D:translation")) == 3  # named by their line
    assert not entities_with(rows, "/world", "EncodedImage:blob")
    assert not entities_with(rows, "/world", "Pinhole:image_from_camera")  # no intrinsics without the frames
    assert ("/world/ground_truth", "LineStrips3D:strips") not in rows


def test_bad_viewer_options_are_one_line_errors(run_dir: Path, tmp_path: Path, capsys) -> None:
    assert app.main(["view", str(tmp_path / "nope"), "--save", str(tmp_path / "v.rrd")]) == 2
    _one_line_error(capsys, "run folder not found")
    assert app.main(["view", str(run_dir), "--save", str(tmp_path / "v.txt")]) == 2
    _one_line_error(capsys, "FILE.rrd")
    # checked before the demo renders anything
    out = tmp_path / "demo"
    assert app.main(["demo", "--out", str(out), "--max-frames", "2", "--no-progress", "--viz-save", str(tmp_path / "x")]) == 2
    _one_line_error(capsys, "--viz-save")
    assert not out.exists()


@pytest.mark.slow
def test_demo_viz_save_records_the_run(tmp_path: Path, monkeypatch, rrd_rows, entities_with) -> None:
    config_from_args = app._config_from_args
    monkeypatch.setattr(
        app, "_config_from_args", lambda args: config_from_args(args).with_overrides(finalize={"steps": FINALIZE_STEPS})
    )
    out, path = tmp_path / "demo", tmp_path / "demo.rrd"
    argv = ["demo", "--out", str(out), "--max-frames", "8", "--mode", "offline", "--no-progress", "--viz-save", str(path)]
    assert app.main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    rows = rrd_rows(path)
    n = summary["frames_processed"]
    assert n == 8
    assert rows["/world/online/camera", "Transform3D:translation"] == n
    for name in ("inlier_ratio", "inliers", "static_share"):
        assert rows[f"/metrics/{name}", "Scalars:scalars"] == n, name
    assert rows["/world/ground_truth", "LineStrips3D:strips"] == 1
    kf_lines = [ln for ln in (out / "trajectory.txt").read_text().splitlines() if not ln.startswith("#")]
    kfs = entities_with(rows, "/world/keyframes/kf_", "Transform3D:translation")
    assert len(kfs) == len(kf_lines) == summary["keyframes"]
    assert entities_with(rows, "/world/keyframes/kf_", "EncodedImage:blob") == {f"{p}/image" for p in kfs}
    n_points = (out / "points.ply").read_bytes().split(b"element vertex ")[1].split(b"\n")[0]
    assert rrd_rows(path, instances=True)["/world/map/points", "Points3D:positions"] == int(n_points) > 0
    assert rows["/summary", "TextDocument:text"] == 1
