"""``aceslam keys / sign / verify / inspect / relocalize`` as a user runs them, good and bad input."""

import json

import pytest
import torch

from aceslam.artifact import build_artifact, load_private_key, save_map
from aceslam.cli.app import main
from aceslam.config import HeadConfig
from aceslam.features.extractors import XFeatDense, sha256_file, xfeat_weights_path
from aceslam.io.synthetic import SyntheticSequence, preset
from aceslam.io.tum import write_tum_sequence
from aceslam.reloc.heads import build_head


@pytest.fixture()
def keys_dir(tmp_path, capsys):
    assert main(["keys", "generate", "--out", str(tmp_path / "keys")]) == 0
    capsys.readouterr()
    return tmp_path / "keys"


def _map_file(path, key_path, extractor_id=XFeatDense.extractor_id):
    torch.manual_seed(0)
    head = build_head(64, HeadConfig(hidden=32, layers=2, grid=8))
    art = build_artifact(head, extractor_id, sha256_file(xfeat_weights_path()), 64, {"feature_scale": 0.5})
    save_map(path, art, load_private_key(key_path) if key_path else None)
    return path


def _one_line(err):
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1 and lines[0].startswith("error:") and "Traceback" not in err, err
    return lines[0]


def test_keys_generate_writes_private_0600_and_public(keys_dir):
    assert (keys_dir / "signing_key.pem").stat().st_mode & 0o777 == 0o600
    assert (keys_dir / "signing_key.pub").is_file()


def test_verify_valid_tampered_and_untrusted(keys_dir, tmp_path, capsys):
    m = _map_file(tmp_path / "m.acemap", keys_dir / "signing_key.pem")
    assert main(["verify", str(m), "--trusted", str(keys_dir / "signing_key.pub")]) == 0
    capsys.readouterr()
    data = bytearray(m.read_bytes())
    data[len(data) // 2] ^= 0x01
    bad = tmp_path / "tampered.acemap"
    bad.write_bytes(bytes(data))
    assert main(["verify", str(bad), "--trusted", str(keys_dir / "signing_key.pub")]) == 3
    _one_line(capsys.readouterr().err)
    assert main(["keys", "generate", "--out", str(tmp_path / "other")]) == 0
    capsys.readouterr()
    assert main(["verify", str(m), "--trusted", str(tmp_path / "other" / "signing_key.pub")]) == 3
    _one_line(capsys.readouterr().err)


def test_sign_then_inspect(keys_dir, tmp_path, capsys):
    m = _map_file(tmp_path / "u.acemap", None)
    assert main(["verify", str(m), "--trusted", str(keys_dir / "signing_key.pub")]) == 3  # unsigned
    capsys.readouterr()
    assert main(["sign", str(m), "--key", str(keys_dir / "signing_key.pem")]) == 0
    assert main(["verify", str(m), "--trusted", str(keys_dir / "signing_key.pub")]) == 0
    capsys.readouterr()
    assert main(["inspect", str(m)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["header"]["extractor"]["id"] == "xfeat-dense"


def test_relocalize_rejects_garbage_and_wrong_extractor(keys_dir, tmp_path, capsys):
    seq = write_tum_sequence(SyntheticSequence(preset("tiny")), tmp_path / "seq", max_frames=4)
    junk = tmp_path / "junk.acemap"
    junk.write_bytes(b"definitely not a map")
    args = ["relocalize", "--tum", str(seq), "--out", str(tmp_path / "o"), "--trusted", str(keys_dir / "signing_key.pub")]
    assert main(args + ["--map", str(junk)]) == 2
    _one_line(capsys.readouterr().err)
    # a valid, signed map trained with another extractor: refused before any query
    wrong = _map_file(tmp_path / "w.acemap", keys_dir / "signing_key.pem", extractor_id="ace-encoder")
    assert main(args + ["--map", str(wrong)]) == 2
    _one_line(capsys.readouterr().err)


def test_relocalize_runs_and_reports(keys_dir, tmp_path, capsys):
    seq = write_tum_sequence(SyntheticSequence(preset("tiny")), tmp_path / "seq", max_frames=6)
    m = _map_file(tmp_path / "m.acemap", keys_dir / "signing_key.pem")
    out = tmp_path / "o"
    code = main(
        [
            "relocalize",
            "--map",
            str(m),
            "--tum",
            str(seq),
            "--out",
            str(out),
            "--every",
            "2",
            "--trusted",
            str(keys_dir / "signing_key.pub"),
        ]
    )
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["queries"] == 3 and summary["ms_per_query"] > 0
    assert (out / "poses.txt").is_file()


def test_relocalize_excludes_the_keyframes_of_a_trajectory(keys_dir, tmp_path, capsys):
    import numpy as np

    from aceslam.io.trajectory import poses_from_list, write_tum_trajectory
    from aceslam.io.tum import TumSequence

    seq = write_tum_sequence(SyntheticSequence(preset("tiny")), tmp_path / "seq", max_frames=6)
    stamps = TumSequence(seq).timestamps_F
    write_tum_trajectory(tmp_path / "kf.txt", poses_from_list([stamps[0], stamps[2]], [np.eye(4), np.eye(4)]))
    m = _map_file(tmp_path / "m.acemap", keys_dir / "signing_key.pem")
    out = tmp_path / "o"
    assert (
        main(
            [
                "relocalize",
                "--map",
                str(m),
                "--tum",
                str(seq),
                "--out",
                str(out),
                "--every",
                "2",
                "--exclude",
                str(tmp_path / "kf.txt"),
                "--trusted",
                str(keys_dir / "signing_key.pub"),
            ]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["queries"] == 1 and summary["excluded"] == 2


def test_verify_of_a_missing_file_is_bad_input_not_tampered(keys_dir, tmp_path, capsys):
    assert main(["verify", str(tmp_path / "nope.acemap"), "--trusted", str(keys_dir / "signing_key.pub")]) == 2
    assert "nope.acemap" in _one_line(capsys.readouterr().err)


def test_inspect_into_a_closed_pipe_exits_quietly(tmp_path):
    """``aceslam inspect MAP | head``: the reader goes away before the output is written."""
    import os
    import subprocess
    import sys

    m = _map_file(tmp_path / "m.acemap", None)
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before the CLI writes a byte
    try:
        p = subprocess.run(
            [sys.executable, "-m", "aceslam.cli", "inspect", str(m)],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            timeout=900,
        )
    finally:
        os.close(write_end)
    assert p.returncode == 141 and p.stderr == "", p.stderr


def test_relocalize_frames_list_errors_are_one_line(keys_dir, tmp_path, capsys):
    seq = write_tum_sequence(SyntheticSequence(preset("tiny")), tmp_path / "seq", max_frames=4)
    m = _map_file(tmp_path / "m.acemap", keys_dir / "signing_key.pem")
    base = ["relocalize", "--map", str(m), "--tum", str(seq), "--out", str(tmp_path / "o")]
    base += ["--trusted", str(keys_dir / "signing_key.pub")]
    (tmp_path / "junk.txt").write_text("0.0\nnot a stamp\n")
    (tmp_path / "absent.txt").write_text("12345.0\n")
    for frames, needle in [("junk.txt", "junk.txt:2"), ("absent.txt", "not frames of the sequence"), ("nope.txt", "cannot read")]:
        assert main(base + ["--frames", str(tmp_path / frames)]) == 2
        assert needle in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "o" / "summary.json").exists()  # nothing half-written


def test_relocalize_takes_its_gate_on_lambda_and_refuses_a_bad_one(keys_dir, tmp_path, capsys):
    """``--min-inlier-ratio``: the default is the SDK's query gate, a stricter one reaches the
    queries and is recorded; a value outside [0, 1] is a one-line error and writes nothing."""
    from aceslam.config import QUERY_MIN_INLIER_RATIO

    seq = write_tum_sequence(SyntheticSequence(preset("tiny")), tmp_path / "seq", max_frames=4)
    m = _map_file(tmp_path / "m.acemap", keys_dir / "signing_key.pem")
    base = ["relocalize", "--map", str(m), "--tum", str(seq), "--trusted", str(keys_dir / "signing_key.pub")]
    assert main(base + ["--out", str(tmp_path / "d")]) == 0
    assert json.loads((tmp_path / "d" / "summary.json").read_text())["min_inlier_ratio"] == QUERY_MIN_INLIER_RATIO
    assert main(base + ["--out", str(tmp_path / "s"), "--min-inlier-ratio", "1.0"]) == 0
    strict = json.loads((tmp_path / "s" / "summary.json").read_text())
    assert strict["min_inlier_ratio"] == 1.0 and strict["failed"] == strict["queries"] == 4
    capsys.readouterr()
    for bad in ("1.5", "-0.1"):
        assert main(base + ["--out", str(tmp_path / "b"), "--min-inlier-ratio", bad]) == 2
        assert "--min-inlier-ratio" in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "b").exists()
