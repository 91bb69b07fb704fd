"""The SLAM config a streaming session runs with (the sessions themselves: tests/client/test_session.py)."""

import pytest

from aceslam.errors import AceSlamError
from aceslam.presets import preset_config
from aceslam_client.protocol.messages import StartMessage
from aceslam_server.sessions import session_config
from aceslam_server.settings import Settings


def _start(**kw) -> StartMessage:
    return StartMessage(extractor_id="xfeat-dense", descriptor_dim=64, **kw)


def test_the_client_sets_seed_scale_and_preset_over_the_server_default(tmp_path):
    settings = Settings(data_dir=tmp_path, session_preset="accurate")
    assert session_config(settings, _start(), "cpu").preset == "accurate"
    config = session_config(settings, _start(preset="cpu-fast", seed=7, feature_scale=0.25), "cpu")
    assert (config.preset, config.seed, config.features.scale, config.device) == ("cpu-fast", 7, 0.25, "cpu")
    # without a cap the final refit is the preset's own
    assert config.finalize == preset_config("cpu-fast", "cpu").finalize and config.finalize.steps == 12000


def test_the_server_caps_the_final_refit(tmp_path):
    config = session_config(Settings(data_dir=tmp_path, session_final_steps=500), _start(preset="cpu-fast"), "cpu")
    assert config.finalize.steps == 500 and config.mapping == preset_config("cpu-fast", "cpu").mapping
    # exactly that many, also with a preset that adds steps per keyframe
    capped = session_config(Settings(data_dir=tmp_path, session_final_steps=500), _start(preset="accurate"), "cpu")
    assert preset_config("accurate", "cpu").finalize.total_steps(300) > 4000
    assert capped.finalize.total_steps(300) == 500
    # and into the streamed head: the CPU presets' new, wider head needs thousands of steps
    assert preset_config("accurate", "cpu").finalize.head_hidden == 256 and capped.finalize.head_hidden == 0
    with pytest.raises(ValueError):
        Settings(data_dir=tmp_path, session_final_steps=-1)


def test_an_unknown_preset_is_an_sdk_error(tmp_path):
    with pytest.raises(AceSlamError):
        session_config(Settings(data_dir=tmp_path), _start(preset="warp-speed"), "cpu")
