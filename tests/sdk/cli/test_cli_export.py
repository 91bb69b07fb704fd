"""``aceslam export``'s parser and handler (cli/export.py), on a run folder the test writes."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from aceslam.cli.app import HelpFormatter
from aceslam.cli.export import add_export_command, cmd_export
from aceslam.errors import InputError
from aceslam.io.synthetic import SyntheticSequence, preset
from aceslam.io.trajectory import write_tum_trajectory
from aceslam.io.tum import write_tum_sequence


def _parse(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="aceslam")
    add_export_command(ap.add_subparsers(dest="command", required=True), HelpFormatter)
    return ap.parse_args(argv)


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    scene = SyntheticSequence(preset("tiny", num_frames=3))
    write_tum_sequence(scene, tmp_path / "run" / "fake")
    assert scene.ground_truth is not None
    write_tum_trajectory(tmp_path / "run" / "trajectory.txt", scene.ground_truth)
    (tmp_path / "run" / "summary.json").write_text(json.dumps({"sequence": "fake"}))
    return tmp_path / "run"


@pytest.mark.parametrize("fmt, written", [("nerfstudio", "transforms.json"), ("colmap", "sparse/0/images.txt")])
def test_export_command(run_dir: Path, tmp_path: Path, fmt: str, written: str, capsys) -> None:
    args = _parse(["export", str(run_dir), "--format", fmt, "--out", str(tmp_path / fmt)])
    assert cmd_export(args) == 0
    assert (tmp_path / fmt / written).is_file()
    assert f"{fmt} export written to" in capsys.readouterr().out


def test_frames_option_and_bad_input(run_dir: Path, tmp_path: Path) -> None:
    args = _parse(["export", str(run_dir), "--format", "colmap", "--out", str(tmp_path / "o"), "--frames", str(run_dir / "fake")])
    assert cmd_export(args) == 0
    with pytest.raises(InputError, match="input not found"):  # the CLI's main prints it as one line, exit 2
        cmd_export(
            _parse(["export", str(run_dir), "--format", "colmap", "--out", str(tmp_path / "o"), "--frames", str(tmp_path / "no")])
        )
    with pytest.raises(SystemExit):
        _parse(["export", str(run_dir), "--format", "ply", "--out", "x"])
