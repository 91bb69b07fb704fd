"""The CLI contract: outputs of ``aceslam run`` and one-line errors with exit 2 for bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest

from aceslam.cli.app import main
from aceslam.io.synthetic import SyntheticSequence, preset
from aceslam.io.tum import write_tum_sequence

SUMMARY_KEYS = {
    "ate_rmse_m",
    "online_ate_rmse_m",
    "rt_factor",
    "fps_equivalent",
    "frames_total",
    "frames_processed",
    "keyframes",
    "map_bytes",
    "wall_s",
    "sequence_s",
    "ms",
    "config",
    "device",
}


@pytest.fixture(scope="module")
def small_tum(tmp_path_factory):
    root = tmp_path_factory.mktemp("seq")
    seq = SyntheticSequence(preset("demo", num_frames=30, width=320, height=240, fx=262.5, fy=262.5))
    return write_tum_sequence(seq, root / "synthetic_small")


def _run_cli(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.slow
def test_run_writes_every_output(small_tum, tmp_path, capsys, monkeypatch):
    from aceslam.cli import app

    # a shorter final refit: the outputs are the same files; the default 4000 steps cost ~35 s here
    configure = app._config_from_args
    monkeypatch.setattr(app, "_config_from_args", lambda args: configure(args).with_overrides(finalize={"steps": 500}))
    out = tmp_path / "out"
    code, stdout, _ = _run_cli(
        ["run", "--tum", str(small_tum), "--out", str(out), "--mode", "offline", "--feature-scale", "1.0", "--no-progress"],
        capsys,
    )
    assert code == 0
    for name in ("trajectory.txt", "online_trajectory.txt", "map.acemap", "points.ply", "trajectory.png", "summary.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) >= SUMMARY_KEYS
    assert summary["frames_total"] == summary["frames_processed"] == 30
    assert summary["map_bytes"] == (out / "map.acemap").stat().st_size
    assert summary["ate_rmse_m"] is not None and np.isfinite(summary["ate_rmse_m"])
    assert {"features", "relocalize", "map_step"} <= set(summary["ms"])
    graph = summary["pose_graph"]  # the default finish: the keyframe pose graph, then the refit
    assert graph["loop_edges"] > 0 and graph["error_after"] < graph["error_before"]
    moving = summary["moving_content"]
    assert 0.0 <= moving["crowded_frames"] <= 1.0 and 0.0 < moving["mean_static_share"] <= 1.0
    assert "ATE RMSE" in stdout
    lines = [line for line in (out / "online_trajectory.txt").read_text().splitlines() if not line.startswith("#")]
    assert len(lines) == 30 and all(len(line.split()) == 8 for line in lines)


def _assert_one_line_error(code, err, needle):
    assert code == 2
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1 and lines[0].startswith("error:"), err
    assert "Traceback" not in err
    assert needle in lines[0], lines[0]


def test_missing_folder(tmp_path, capsys):
    code, _, err = _run_cli(["run", "--tum", str(tmp_path / "nope"), "--out", str(tmp_path / "o")], capsys)
    _assert_one_line_error(code, err, "nope")


def test_no_depth(small_tum, tmp_path, capsys):
    bad = tmp_path / "nodepth"
    bad.mkdir()
    (bad / "rgb.txt").write_text((small_tum / "rgb.txt").read_text())
    (bad / "camera.txt").write_text((small_tum / "camera.txt").read_text())
    code, _, err = _run_cli(["run", "--tum", str(bad), "--out", str(tmp_path / "o")], capsys)
    _assert_one_line_error(code, err, "depth")


def test_empty_sequence(small_tum, tmp_path, capsys):
    bad = tmp_path / "empty"
    bad.mkdir()
    for name in ("rgb.txt", "depth.txt"):
        (bad / name).write_text("# nothing\n")
    (bad / "camera.txt").write_text((small_tum / "camera.txt").read_text())
    code, _, err = _run_cli(["run", "--tum", str(bad), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and err.startswith("error:") and "Traceback" not in err


def test_unreadable_image(small_tum, tmp_path, capsys):
    import shutil

    bad = tmp_path / "corrupt"
    shutil.copytree(small_tum, bad)
    first_rgb = sorted((bad / "rgb").iterdir())[0]
    first_rgb.write_bytes(b"not an image")
    code, _, err = _run_cli(["run", "--tum", str(bad), "--out", str(tmp_path / "o"), "--no-progress"], capsys)
    _assert_one_line_error(code, err, first_rgb.name)


def test_mismatched_image_size(small_tum, tmp_path, capsys):
    import shutil

    import cv2

    bad = tmp_path / "mismatch"
    shutil.copytree(small_tum, bad)
    first_depth = sorted((bad / "depth").iterdir())[0]
    cv2.imwrite(str(first_depth), np.zeros((10, 10), np.uint16))
    code, _, err = _run_cli(["run", "--tum", str(bad), "--out", str(tmp_path / "o"), "--no-progress"], capsys)
    _assert_one_line_error(code, err, first_depth.name)


def test_ace_without_weights(small_tum, tmp_path, capsys):
    code, _, err = _run_cli(["run", "--tum", str(small_tum), "--out", str(tmp_path / "o"), "--features", "ace"], capsys)
    _assert_one_line_error(code, err, "--ace-weights")


def test_bad_max_frames(small_tum, tmp_path, capsys):
    code, _, err = _run_cli(["run", "--tum", str(small_tum), "--out", str(tmp_path / "o"), "--max-frames", "0"], capsys)
    _assert_one_line_error(code, err, "max-frames")


def test_bad_threads(small_tum, tmp_path, capsys):
    code, _, err = _run_cli(["run", "--tum", str(small_tum), "--out", str(tmp_path / "o"), "--threads", "0"], capsys)
    _assert_one_line_error(code, err, "--threads")
    assert not (tmp_path / "o").exists()


def test_console_script_reports_errors_without_traceback(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "aceslam.cli", "run", "--tum", str(tmp_path / "missing"), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=900,  # a guard against a hang, not a speed check
    )
    assert p.returncode == 2 and "Traceback" not in p.stderr and p.stderr.startswith("error:")


def test_run_needs_out_and_demo_has_a_default(small_tum, capsys):
    with pytest.raises(SystemExit) as e:
        main(["run", "--tum", str(small_tum)])
    assert e.value.code == 2 and "--out" in capsys.readouterr().err
    from aceslam.cli.app import DEMO_OUT, build_parser

    assert build_parser().parse_args(["demo"]).out == DEMO_OUT


def test_help_gives_every_option_a_text_and_its_default(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())  # unwrapped
    assert "(--input PATH | --tum DIR) --out DIR [" in text  # --out is not shown as optional
    for needle in (
        "--head {trimlp,hommlp} map network",
        "(default: trimlp)",
        "(default: xfeat)",
        "(default: auto)",
        "random seed of the SLAM run",
        "(default: 0)",
        "use only the first N frames (default: all)",
    ):
        assert needle in text, needle
    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    assert "(default: aceslam-demo)" in " ".join(capsys.readouterr().out.split())


def test_finalize_progress_is_passed_where_run_slam_takes_it():
    from aceslam.cli.app import _takes_finalize_progress
    from aceslam.slam.runner import run_slam

    assert not _takes_finalize_progress(lambda sequence, config, progress=None: None)
    assert _takes_finalize_progress(lambda sequence, config, progress=None, finalize_progress=None: None)
    assert _takes_finalize_progress(run_slam)  # the SDK's (issue 18)


@pytest.mark.parametrize("keep", [True, False])
def test_demo_announces_its_frames_and_can_delete_them(tmp_path, capsys, monkeypatch, keep):
    import aceslam.cli.app as app

    seen = []
    monkeypatch.setattr(app, "_run_and_report", lambda sequence, args: seen.append(len(sequence)) or 0)
    flag = "--keep-frames" if keep else "--no-keep-frames"
    assert main(["demo", "--scene", "tiny", "--max-frames", "3", "--out", str(tmp_path), "--no-progress", flag]) == 0
    err = capsys.readouterr().err
    folder = tmp_path / "synthetic-orbit-s0"
    assert seen == [3] and f"rendered 3 frames of 'synthetic-orbit-s0' into {folder} (" in err and " MB, " in err
    assert folder.is_dir() == keep


@pytest.mark.slow
def test_holdout_frames_stay_out_of_slam_and_relocalize_against_the_map(small_tum, tmp_path, capsys, monkeypatch):
    from aceslam.cli import app
    from aceslam.io.holdout import read_timestamps
    from aceslam.io.trajectory import read_tum_trajectory
    from aceslam.io.tum import TumSequence

    # a shorter final refit (the default 4000 steps take most of a minute here; the map is 23 frames)
    configure = app._config_from_args
    monkeypatch.setattr(app, "_config_from_args", lambda args: configure(args).with_overrides(finalize={"steps": 500}))
    out = tmp_path / "out"
    args = ["run", "--tum", str(small_tum), "--out", str(out), "--mode", "offline", "--holdout-every", "4", "--no-progress"]
    code, stdout, _ = _run_cli(args, capsys)
    assert code == 0 and "7 frames held out" in stdout
    stamps = TumSequence(small_tum).timestamps_F
    held = read_timestamps(out / "holdout.txt")
    assert np.allclose(held, stamps[3::4], atol=1e-6)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames_total"] == 23 and summary["holdout"] == {"every": 4, "frames": 7, "file": "holdout.txt"}
    online = read_tum_trajectory(out / "online_trajectory.txt").timestamps_F
    assert len(online) == 23 and np.abs(online[:, None] - held[None, :]).min() > 1e-3  # never tracked

    rel = tmp_path / "rel"
    code, stdout, _ = _run_cli(
        ["relocalize", "--map", str(out / "map.acemap"), "--tum", str(small_tum), "--frames", str(out / "holdout.txt"),
         "--out", str(rel)],
        capsys,
    )  # fmt: skip
    assert code == 0
    result = json.loads((rel / "summary.json").read_text())
    assert result["queries"] == 7 and "keyframe trajectory" in result["pose_alignment"]
    # the held-out views lie between mapped ones: the map answers them, judged against ground truth
    assert result["recall_10cm_10deg"] >= 0.8 and result["wrong_returned"] == 0, result
    # --frames names the queries: --every beside it is refused with a one-line error
    code, _, err = _run_cli(
        ["relocalize", "--map", str(out / "map.acemap"), "--tum", str(small_tum), "--frames", str(out / "holdout.txt"),
         "--every", "2", "--out", str(rel)],
        capsys,
    )  # fmt: skip
    assert code == 2 and err.startswith("error:")


def test_holdout_every_below_two_is_refused_before_any_work(small_tum, tmp_path, capsys):
    code, _, err = _run_cli(["run", "--tum", str(small_tum), "--out", str(tmp_path / "o"), "--holdout-every", "1"], capsys)
    assert code == 2 and "--holdout-every" in err and not (tmp_path / "o").exists()


def test_demo_unknown_scene_is_a_clean_error(tmp_path, capsys):
    assert main(["demo", "--scene", "mob", "--max-frames", "3", "--out", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "'crowd'" in err and "Traceback" not in err
    assert not any(tmp_path.iterdir())  # nothing rendered
