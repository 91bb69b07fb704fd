"""Named presets: what each one changes, and a clear error for an unknown name."""

import pytest

from aceslam.errors import ConfigError
from aceslam.presets import PRESETS, preset_config


def test_crowd_is_cpu_fast_plus_the_keyframe_rule_and_the_map_check():
    base, crowd = preset_config("cpu-fast", "cpu", "offline"), preset_config("crowd", "cpu", "offline")
    assert crowd.preset == "crowd" and crowd.mode == "offline"
    assert crowd.mapping.keyframe_min_static_share == 0.7 and crowd.mapping.moving_map_check
    # the default leaves both off
    assert base.mapping.keyframe_min_static_share == 0.0 and not base.mapping.moving_map_check
    # otherwise the same configuration
    assert crowd.with_overrides(preset="cpu-fast", mapping={"keyframe_min_static_share": 0.0, "moving_map_check": False}) == base
    # real time keeps the moving mask off, so the rule has nothing to act on
    assert preset_config("crowd", "cpu", "realtime").mapping.moving_threshold_m == 0.0


def test_every_preset_builds_and_an_unknown_name_is_a_config_error():
    for name in PRESETS:
        assert preset_config(name, "cpu", "offline").preset == name
    with pytest.raises(ConfigError, match="unknown preset"):
        preset_config("crowded", "cpu", "offline")
