"""Held-out frames: the view hides exactly every K-th frame; timestamp files round-trip; bad lists are typed errors."""

import numpy as np
import pytest

from aceslam.errors import InputError
from aceslam.io.holdout import HoldoutSplit, held_out_indices, indices_of, read_timestamps, write_timestamps
from aceslam.io.synthetic import SyntheticSequence, preset


def test_every_kth_frame_is_held_out_and_the_first_is_mapped():
    assert held_out_indices(10, 3).tolist() == [2, 5, 8]
    with pytest.raises(InputError, match="at least 2"):
        held_out_indices(10, 1)


def test_view_skips_the_held_out_frames():
    base = SyntheticSequence(preset("tiny"))
    view = HoldoutSplit(base, 4)
    n = len(base)
    assert len(view) + len(view.held_out_indices) == n
    assert not set(view.timestamps_F) & set(view.held_out_timestamps)
    assert np.array_equal(np.sort(np.concatenate([view.timestamps_F, view.held_out_timestamps])), base.timestamps_F)
    # frame i of the view is the base's kept frame, not the base's frame i
    assert view.frame(3).timestamp == base.frame(4).timestamp
    assert len(view.ground_truth) == n and view.intrinsics == base.intrinsics


def test_timestamps_round_trip_and_map_to_frame_indices(tmp_path):
    stamps = np.array([1.0, 1.0333333, 2.5])
    write_timestamps(tmp_path / "h.txt", stamps)
    back = read_timestamps(tmp_path / "h.txt")
    assert np.allclose(back, stamps, atol=1e-6)
    frames = np.array([0.9, 1.0, 1.0333333, 2.0, 2.5])
    assert indices_of(back, frames, "h.txt").tolist() == [1, 2, 4]


def test_bad_frame_lists_are_typed_errors(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        read_timestamps(tmp_path / "missing.txt")
    (tmp_path / "empty.txt").write_text("# only a comment\n\n")
    with pytest.raises(InputError, match="lists no frames"):
        read_timestamps(tmp_path / "empty.txt")
    (tmp_path / "junk.txt").write_text("1.0\nhello\n")
    with pytest.raises(InputError, match="junk.txt:2"):
        read_timestamps(tmp_path / "junk.txt")
    with pytest.raises(InputError, match="not frames of the sequence"):
        indices_of(np.array([1.0, 7.0]), np.array([1.0, 2.0]), "list")
