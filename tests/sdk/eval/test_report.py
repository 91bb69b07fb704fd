"""The moving-content block of summary.json."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from aceslam.config import KeyframeConfig
from aceslam.eval.report import moving_content_summary
from aceslam.slam.frames import FrameResult


def _run(shares: list[float]) -> SimpleNamespace:
    online = [FrameResult(i, i / 30, np.eye(4), 0.5, 100, True, False, s) for i, s in enumerate(shares)]
    return SimpleNamespace(online=online)


def test_moving_content_summary_counts_frames_below_the_keyframe_rule_threshold() -> None:
    threshold = KeyframeConfig().min_static_share
    shares = [1.0, 0.9, threshold - 0.01, 0.3, threshold]  # the threshold itself is not crowded
    m = moving_content_summary(_run(shares))
    assert m["crowded_threshold"] == threshold
    assert m["crowded_frames"] == 2 / 5
    assert np.isclose(m["mean_static_share"], np.mean(shares))


def test_moving_content_summary_of_no_frames_is_null() -> None:
    m = moving_content_summary(_run([]))
    assert m["mean_static_share"] is None and m["crowded_frames"] is None
