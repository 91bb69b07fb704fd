"""Named presets: what each one changes, and a clear error for an unknown name."""

import pytest

from aceslam.errors import ConfigError
from aceslam.presets import PRESETS, preset_config


def test_crowd_is_cpu_fast_that_always_waits():
    base, crowd = preset_config("cpu-fast", "cpu", "offline"), preset_config("crowd", "cpu", "offline")
    assert crowd.preset == "crowd" and crowd.mode == "offline"
    # the default waits only for a slow camera; crowd always
    assert base.keyframes.wait_max_speed_mps == 0.2 and crowd.keyframes.wait_max_speed_mps == 0.0
    assert base.keyframes.min_static_share == 0.7 and base.moving.map_check
    # otherwise the same configuration
    assert crowd.with_overrides(preset="cpu-fast", keyframes={"wait_max_speed_mps": 0.2}) == base
    # real time masks moving content too (docs/design.md#moving.threshold_m), so the rule acts live
    for name in ("crowd", "cpu-fast", "gpu"):
        assert preset_config(name, "cpu", "realtime").moving == base.moving


def test_every_preset_builds_and_an_unknown_name_is_a_config_error():
    for name in PRESETS:
        assert preset_config(name, "cpu", "offline").preset == name
    with pytest.raises(ConfigError, match="unknown preset"):
        preset_config("crowded", "cpu", "offline")


def test_offline_waits_ten_failed_frames_before_taking_one_real_time_three():
    """docs/design.md#tracking.max_consecutive_failures: offline the views filled by people stay
    out of the map longer; real time keeps the SDK default."""
    assert preset_config("cpu-fast", "cpu", "offline").tracking.max_consecutive_failures == 10
    assert preset_config("crowd", "cpu", "offline").tracking.max_consecutive_failures == 10
    assert preset_config("cpu-fast", "cpu", "realtime").tracking.max_consecutive_failures == 3


def test_the_final_refit_grows_with_the_session_into_a_new_head_on_the_cpu():
    """docs/design.md#finalize.steps_per_keyframe: 80 steps per keyframe; on the CPU, in both modes,
    from 12,000 up into a new 256-wide head (docs/design.md#finalize.head_hidden); on CUDA offline
    from 4,000 up into the streamed head (already 256 wide), in real time 4,000."""
    for name, least, hidden in (("cpu-fast", 12000, 256), ("crowd", 12000, 256), ("accurate", 12000, 256), ("gpu", 4000, 0)):
        offline = preset_config(name, "cpu", "offline").finalize
        assert offline.total_steps(40) == least and offline.total_steps(190) == 15200, name
        assert offline.total_steps(10_000) == offline.max_steps == 20000, name
        assert offline.head_hidden == hidden, name
    for name in ("cpu-fast", "crowd", "accurate"):
        assert preset_config(name, "cpu", "realtime").finalize == preset_config(name, "cpu", "offline").finalize, name
    gpu_realtime = preset_config("gpu", "cpu", "realtime").finalize
    assert gpu_realtime.total_steps(190) == 4000 and gpu_realtime.head_hidden == 0
