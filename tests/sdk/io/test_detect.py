"""open_sequence: each kind detected from what is on disk; unknown inputs and missing live packages are errors."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from source_files import BagSpec, write_r3d, write_realsense_bag, write_replica, write_scannet, write_seven_scenes

from aceslam.errors import InputError, SequenceError
from aceslam.io.sources import SUPPORTED_KINDS, open_sequence
from aceslam.io.sources.replica import ReplicaSequence
from aceslam.io.sources.scannet import ScanNetSequence
from aceslam.io.sources.sevenscenes import SevenScenesSequence
from aceslam.io.tum import TumSequence, write_tum_sequence


def test_folders(tmp_path: Path) -> None:
    write_seven_scenes(tmp_path / "chess" / "seq-01", n=2)
    write_scannet(tmp_path / "scene0000_00", n=2)
    write_replica(tmp_path / "room0", n=2)
    assert isinstance(open_sequence(tmp_path / "chess" / "seq-01"), SevenScenesSequence)
    assert isinstance(open_sequence(str(tmp_path / "scene0000_00")), ScanNetSequence)
    assert isinstance(open_sequence(tmp_path / "room0"), ReplicaSequence)
    tum = write_tum_sequence(open_sequence(tmp_path / "scene0000_00"), tmp_path / "tum")
    seq = open_sequence(tum, max_frames=1)
    assert isinstance(seq, TumSequence) and len(seq) == 1


def test_files(tmp_path: Path) -> None:
    pytest.importorskip("rosbags")
    pytest.importorskip("lzfse")
    write_realsense_bag(tmp_path / "a.bag", BagSpec(n=2))
    write_r3d(tmp_path / "b.r3d", n=2)
    assert type(open_sequence(tmp_path / "a.bag")).__name__ == "RealSenseBagSequence"
    assert len(open_sequence(tmp_path / "b.r3d", max_frames=1)) == 1


def test_unknown_inputs_list_the_supported_kinds(tmp_path: Path) -> None:
    with pytest.raises(SequenceError, match="input not found"):
        open_sequence(tmp_path / "missing")
    with pytest.raises(
        SequenceError, match=r"not a recognised RGB-D folder; supported inputs: TUM folder .*Record3D export \(\.r3d\)"
    ):
        open_sequence(tmp_path)
    (tmp_path / "x.mp4").write_bytes(b"")
    with pytest.raises(SequenceError, match=r"not a \.bag or \.r3d file"):
        open_sequence(tmp_path / "x.mp4")
    assert len(SUPPORTED_KINDS) == 6


@pytest.mark.parametrize("name, package", [("realsense", "pyrealsense2"), ("record3d", "record3d")])
def test_live_sources_say_what_they_need(name: str, package: str, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, package, None)  # the device package is not importable
    with pytest.raises(InputError, match=f"needs the {package} package: pip install {package}"):
        open_sequence(name)
