"""Fixtures for the server tests: signing keys, a trained map of a short synthetic sequence (built
once per session), and an app with three API keys (two tenants)."""

from __future__ import annotations

import pytest

from aceslam.artifact import build_artifact, serialize
from aceslam.config import SlamConfig
from aceslam.io.synthetic import SyntheticSequence, preset
from aceslam.slam.runner import run_slam
from server_helpers import Env, EveryOther, Signer, TrainedMap, _signer, make_env


@pytest.fixture(scope="session")
def signer(tmp_path_factory) -> Signer:
    return _signer(tmp_path_factory.mktemp("signer"))


@pytest.fixture(scope="session")
def other_signer(tmp_path_factory) -> Signer:
    return _signer(tmp_path_factory.mktemp("other-signer"))


@pytest.fixture(scope="session")
def trained_map(signer) -> TrainedMap:
    """ACE-SLAM offline on the even frames of a 40-frame synthetic orbit (320×240), features of the odd frames; a short finalize (1,000 steps)."""
    seq = SyntheticSequence(preset("demo", num_frames=40, width=320, height=240, fx=262.5, fy=262.5))
    cfg = SlamConfig(mode="offline", seed=0).with_overrides(features={"scale": 1.0}, finalize={"steps": 1000})
    run = run_slam(EveryOther(seq, 0), cfg)
    ex = run.extractor
    art = build_artifact(run.system.head, ex.extractor_id, ex.weights_sha256, ex.descriptor_dim, {"feature_scale": 1.0})
    held_out = {i: ex.extract(seq.frame(i), seq.intrinsics) for i in range(1, len(seq), 2)}
    return TrainedMap(seq, art, serialize(art, signer.private_key), ex, held_out, seq.frame(1))


@pytest.fixture()
def env(tmp_path, signer) -> Env:
    e = make_env(tmp_path, signer)
    yield e
    e.close()


@pytest.fixture()
def env_factory(tmp_path, signer):
    """``env_factory(name, **settings)`` → an :class:`Env` on its own data dir; all closed after the test."""
    made: list[Env] = []

    def factory(name: str = "custom", **overrides) -> Env:
        made.append(make_env(tmp_path / name, signer, **overrides))
        return made[-1]

    yield factory
    for e in made:
        e.close()
