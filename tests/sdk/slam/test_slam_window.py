"""Bookkeeping of one optimisation cycle: which window frames have their poses moved."""

import dataclasses

import numpy as np
import pytest
import torch

from aceslam.config import SlamConfig
from aceslam.errors import ConfigError
from aceslam.features.extractors import FrameFeatures
from aceslam.reloc.heads import build_head
from aceslam.reloc.ransac import RelocResult
from aceslam.slam.mapper import Mapper
from aceslam.slam.system import AceSlam


def _frame(i: int, rng: np.random.Generator) -> FrameFeatures:
    n = 64
    return FrameFeatures(
        index=i,
        timestamp=0.2 * i,  # every frame is past the keyframe interval: all become keyframes
        descriptors_ND=torch.as_tensor(rng.normal(size=(n, 8)), dtype=torch.float32),
        points_cam_N3=torch.as_tensor(rng.uniform(-1, 1, size=(n, 3)) + [0, 0, 2], dtype=torch.float32),
        pixels_N2=np.zeros((n, 2), np.float32),
        colors_N3=np.zeros((n, 3), np.uint8),
    )


def _system(refine_global: bool, frames: int = 8) -> AceSlam:
    cfg = SlamConfig(mode="offline").with_overrides(
        mapping={"refine_global_poses": refine_global, "window_local": 2, "window_global": 2, "bootstrap_steps": 1}
    )
    system = AceSlam(cfg, descriptor_dim=8, device=torch.device("cpu"))
    rng = np.random.default_rng(0)
    # tracking is not under test: every new frame localizes at the last pose
    # (tracking passes its hypotheses (P, 4, 4), the last pose last)
    system.tracker.relocalize = lambda feats, prior=None, **kw: RelocResult(True, prior.reshape(-1, 4, 4)[-1].copy(), 0.9, 58, 64)
    for i in range(frames):
        system.insert(_frame(i, rng))
    # every relocalization "succeeds" with a pose 1 m away: any pose the cycle may move, moves
    moved = np.eye(4)
    moved[0, 3] = 1.0
    system.tracker.relocalize = lambda feats, prior=None, generator=None, **kw: RelocResult(True, prior @ moved, 0.5, 32, 64)
    return system


@pytest.mark.parametrize("refine_global", [False, True])
def test_cycle_moves_global_keyframe_poses_only_when_configured(refine_global):
    system = _system(refine_global)
    assert len(system.keyframes) == 8
    before = [kf.world_from_cam.copy() for kf in system.keyframes]
    system.cycle()
    changed = [not np.array_equal(b, kf.world_from_cam) for b, kf in zip(before, system.keyframes)]
    assert changed[-2:] == [True, True]  # the newest W_L are always refined
    # λ is refreshed for every window frame either way (it drives window and feature sampling)
    sampled = [kf.inlier_ratio != 0.9 for kf in system.keyframes[:-2]]  # λ at insertion: 0.9
    assert sum(sampled) == 2  # W_G sampled older keyframes
    assert not changed[0]  # the first keyframe defines the world: never moved
    assert changed[1:-2] == (sampled[1:] if refine_global else [False] * 5)


def test_a_prepared_window_is_applied_without_relocalizing_again():
    system = _system(refine_global=False)
    assert system.prepare_window()
    assert not system.prepare_window()  # one waits already
    calls = []
    system.tracker.relocalize = lambda feats, prior=None, generator=None, **kw: calls.append(1)
    before = [kf.world_from_cam.copy() for kf in system.keyframes]
    system.cycle()
    assert calls == []
    changed = [not np.array_equal(b, kf.world_from_cam) for b, kf in zip(before, system.keyframes)]
    assert changed == [False] * 6 + [True, True]  # W_L = 2 newest moved, W_G = 2 older kept
    assert system.map_steps_done > 1  # the cycle trained the map


@pytest.mark.parametrize("async_window", [False, True])
def test_realtime_run_with_and_without_window_preparation(async_window):
    from slowed import Slowed

    from aceslam.io.synthetic import SyntheticSequence, preset
    from aceslam.slam.runner import run_slam

    # 30 frames over 6 s of wall clock (a camera at 5 Hz): the camera thread's flow and three
    # threads on a loaded machine (the SLAM thread at lower priority) still leave the map time to
    # bootstrap and the extraction thread idle time (3 s failed beside a test suite)
    seq = Slowed(SyntheticSequence(preset("tiny")), 6.0)
    # finalizing is not under test here (and 4000 steps would be most of the run)
    # windows are prepared only once the map exists and between frames: a one-step bootstrap and at
    # most 3 frames/s leave the extraction thread idle time within the 1 s stream even on a loaded
    # machine (a 40-step bootstrap there outlasted the stream)
    cfg = SlamConfig(mode="realtime", realtime_async_window=async_window, realtime_max_fps=3.0).with_overrides(
        mapping={"bootstrap_steps": 1}, finalize={"steps": 0}
    )
    run = run_slam(seq, cfg)
    indices = [r.index for r in run.online]
    assert indices == sorted(set(indices)) and 0 < len(indices) <= len(seq)
    assert len(run.final) == len(run.system.keyframes) >= 1
    prepared = run.timer.summary().get("window_prepare", {}).get("calls", 0)
    # the extraction thread has idle time between frames on a 160x120 scene: it prepares windows
    assert (prepared > 0) == async_window


def test_finalize_trains_every_keyframe_then_restores_the_learning_rate():
    system = _system(refine_global=False)
    mapper = system.mapper
    mapper.config = mapper.config.with_overrides(mapping={"steps_per_cycle": 16}, finalize={"steps": 40})
    seen = []
    mapper._sample = lambda frames, total: (seen.append(len(frames)), Mapper._sample(mapper, frames, total))[1]
    before = system.map_steps_done
    assert system.finalize() == 48  # whole cycles: 3 x 16
    assert system.map_steps_done - before == 48
    assert seen == [len(system.keyframes)] * 3  # every keyframe, every cycle
    assert mapper.optimizer.param_groups[0]["lr"] == mapper.config.mapping.learning_rate
    mapper.config = mapper.config.with_overrides(finalize={"steps": 0})
    assert system.finalize() == 0


def test_finalize_takes_more_steps_for_more_keyframes_up_to_its_cap():
    system = _system(refine_global=False)
    mapper, n = system.mapper, len(system.keyframes)
    assert n >= 2
    over = {"mapping": {"steps_per_cycle": 4}}
    # 16 per keyframe from 8 up: 16 n steps (whole cycles of 4)
    mapper.config = mapper.config.with_overrides(**over, finalize={"steps": 8, "steps_per_keyframe": 16})
    before = system.map_steps_done
    assert system.finalize() == 16 * n == system.map_steps_done - before
    # capped: never more than max_steps from the per-keyframe rule, never fewer than steps
    mapper.config = mapper.config.with_overrides(**over, finalize={"steps": 8, "steps_per_keyframe": 16, "max_steps": 12})
    assert system.finalize() == 12
    mapper.config = mapper.config.with_overrides(**over, finalize={"steps": 20, "steps_per_keyframe": 16, "max_steps": 12})
    assert system.finalize() == 20


def test_finalize_with_head_hidden_fits_a_new_wider_head_from_scratch():
    """finalize.head_hidden: the refit trains a fresh head of that width (seeded, centred where the
    streamed one was), which then is the map everywhere; the streamed head is left as it was."""
    system = _system(refine_global=False)
    old = system.head
    before_old = [p.detach().clone() for p in old.parameters()]
    cfg = system.config.with_overrides(mapping={"steps_per_cycle": 4}, finalize={"steps": 8, "head_hidden": 32})
    system.config = system.mapper.config = cfg
    wide = dataclasses.replace(system.config.head, hidden=32)
    fresh = [p.detach().clone() for p in system.new_head(wide).parameters()]
    assert all(torch.equal(a, b) for a, b in zip(fresh, system.new_head(wide).parameters()))  # seeded
    assert system.finalize() == 8
    new = system.head
    assert new is not old and new.config.hidden == 32 and torch.equal(new.centre_3, old.centre_3)
    assert system.final_tracker.head is new and system.mapper.head is new
    assert any(not torch.equal(a, b) for a, b in zip(fresh, new.parameters()))  # trained from its seeded start
    assert all(torch.equal(a, b) for a, b in zip(before_old, old.parameters()))
    system.config = system.mapper.config = cfg.with_overrides(finalize={"steps": 0, "head_hidden": 64})
    assert system.finalize() == 0 and system.head is new  # no refit, no new head


@pytest.mark.parametrize(
    ("steps", "per_keyframe", "cap", "keyframes", "total"),
    [
        (4000, 50, 20000, 0, 0),
        (4000, 50, 20000, 10, 4000),
        (4000, 50, 20000, 190, 9500),
        (4000, 50, 20000, 1000, 20000),
        (0, 50, 20000, 190, 0),
        (4000, 0, 20000, 190, 4000),
        (30000, 50, 20000, 190, 30000),
    ],
)
def test_finalize_total_steps(steps, per_keyframe, cap, keyframes, total):
    from aceslam.config import FinalizeConfig

    assert FinalizeConfig(steps=steps, steps_per_keyframe=per_keyframe, max_steps=cap).total_steps(keyframes) == total


def test_finalize_batch_size_sets_the_features_per_step():
    system = _system(refine_global=False)
    mapper = system.mapper
    for batch, per_step in [(0, mapper.config.mapping.batch_size), (32, 32)]:
        mapper.config = mapper.config.with_overrides(mapping={"steps_per_cycle": 4}, finalize={"steps": 8, "batch_size": batch})
        before = mapper.samples_seen
        assert system.finalize() == 8
        assert mapper.samples_seen - before == 8 * per_step


@pytest.mark.parametrize(
    "bad",
    [
        {"finalize": {"steps": -1}},
        {"finalize": {"lr_ratio": 0.0}},
        {"finalize": {"lr_ratio": 1.5}},
        {"finalize": {"batch_size": -1}},
        {"finalize": {"steps_per_keyframe": -1}},
        {"finalize": {"max_steps": -1}},
        {"finalize": {"head_hidden": -1}},
        {"tracking": {"motion_model_max_gap_s": -0.1}},
        {"tracking": {"motion_model_max_ratio": 0.0}},
        {"tracking": {"max_consecutive_failures": -1}},
        {"moving": {"threshold_m": -0.1}},
        {"moving": {"radius_m": 0.0}},
        {"moving": {"max_rotation_deg": -1.0}},
        {"keyframes": {"min_static_share": -0.1}},
        {"keyframes": {"min_static_share": 1.5}},
        {"keyframes": {"max_wait_s": -1.0}},
        {"keyframes": {"wait_max_speed_mps": -0.1}},
        {"keyframes": {"crowd_clear_s": -1.0}},
        {"mapping": {"loss": "l1"}},
    ],
)
def test_bad_finalize_and_motion_model_settings_are_config_errors(bad):
    from aceslam.errors import ConfigError

    with pytest.raises(ConfigError):
        SlamConfig().with_overrides(**bad)


def _priors(system: AceSlam, timestamp: float) -> np.ndarray:
    return system.tracker.priors(system.latest, system.previous, timestamp)


def test_tracking_prior_predicts_at_constant_velocity_first_then_the_last_pose():
    cfg = SlamConfig(mode="offline").with_overrides(mapping={"bootstrap_steps": 1})
    system = AceSlam(cfg, descriptor_dim=8, device=torch.device("cpu"))
    rng = np.random.default_rng(0)
    step = np.eye(4)
    step[:3, 3] = [0.02, 0.0, 0.01]  # 2 cm / 1 cm per 0.2 s frame
    system.tracker.relocalize = lambda feats, prior=None, **kw: RelocResult(True, prior.reshape(-1, 4, 4)[-1] @ step, 0.9, 58, 64)
    for i in range(3):
        system.insert(_frame(i, rng))
    last = system.latest.world_from_cam
    priors = _priors(system, system.latest.features.timestamp + 0.1)  # half an interval on
    assert priors.shape == (2, 4, 4) and np.array_equal(priors[1], last)
    assert np.allclose(priors[0][:3, 3], last[:3, 3] + [0.01, 0.0, 0.005])
    # frames too far apart in time for a velocity, or the model off: the last pose alone
    system.insert(dataclasses.replace(_frame(3, rng), timestamp=2.0))  # 1.6 s after the one before
    assert _priors(system, 2.2).shape == (1, 4, 4)
    # a timestamp that steps back predicts no backward motion: the prediction is the last pose
    system.insert(dataclasses.replace(_frame(4, rng), timestamp=2.2))
    back = _priors(system, 2.1)
    assert back.shape == (2, 4, 4) and np.allclose(back[0], back[1])
    off = AceSlam(cfg.with_overrides(tracking={"motion_model_max_gap_s": 0.0}), descriptor_dim=8, device=torch.device("cpu"))
    off.tracker.relocalize = system.tracker.relocalize
    for i in range(3):
        off.insert(_frame(i, rng))
    assert _priors(off, 0.5).shape == (1, 4, 4)


@pytest.mark.parametrize(
    "section, field",
    [("ransac", "ray_iterations"), ("ransac", "map_refine_threshold_m"), ("finalize", "refine_threshold_m")],
)
def test_negative_refinement_settings_are_a_config_error(section, field):
    from aceslam.errors import ConfigError

    with pytest.raises(ConfigError, match=field):
        SlamConfig().with_overrides(**{section: {field: -1}})


def test_keyframes_against_the_final_map_refine_as_queries_while_tracking_keeps_ray_steps():
    """docs/design.md#query_ray_iterations: plain Kabsch against a finished map, ray-weighted
    steps in tracking; both on the same map and the same random stream."""
    from aceslam.artifact.maps import SceneMap
    from aceslam.artifact.model import build_artifact
    from aceslam.config import QUERY_RAY_ITERATIONS

    system = AceSlam(SlamConfig(), 8, torch.device("cpu"))
    assert system.tracker.config.ransac.ray_iterations == SlamConfig().ransac.ray_iterations > 0
    assert system.final_tracker.config.ransac.ray_iterations == QUERY_RAY_ITERATIONS == 0
    assert system.final_tracker.head is system.head and system.final_tracker.generator is system.tracker.generator
    # and its refinement on the map's closest points (docs/design.md#finalize.refine_threshold_m)
    assert system.final_tracker.config.ransac.map_refine_threshold_m == SlamConfig().finalize.refine_threshold_m > 0
    assert system.tracker.config.ransac.map_refine_threshold_m == 0
    art = build_artifact(system.head, "xfeat-dense", "0" * 64, 8, {"feature_scale": 0.5})
    query = SceneMap(art, torch.device("cpu")).ransac
    assert query.ray_iterations == QUERY_RAY_ITERATIONS and query.map_refine_threshold_m == 0


def test_masked_features_the_map_explains_are_static_again():
    """A feature flagged as moving whose map prediction lies within τ of its observed world
    point (at the frame's pose) is static after all; the others stay masked."""
    from aceslam.slam.frames import Keyframe

    system = AceSlam(SlamConfig(mode="offline"), descriptor_dim=8, device=torch.device("cpu"))
    feats = _frame(0, np.random.default_rng(0))
    pose = np.eye(4)
    pose[:3, 3] = [0.5, -0.2, 1.0]
    observed = feats.points_cam_N3 + torch.tensor([0.5, -0.2, 1.0])
    predicted = observed.clone()
    predicted[1::2] += torch.tensor([0.0, 0.0, 0.3])  # odd features: the map has them 30 cm away
    system.moving.head = lambda desc: predicted[torch.cdist(desc, feats.descriptors_ND).argmin(1)]
    frame = Keyframe(feats, pose, 0.5)
    static = torch.ones(len(feats), dtype=torch.bool)
    static[:32] = False  # the first half flagged as moving
    frame.static_N = static.clone()
    system.moving._unmask_mapped(frame)
    expected = static.clone()
    expected[0:32:2] = True  # flagged, but explained by the map
    assert torch.equal(frame.static_N, expected)
    assert frame.static_share == pytest.approx(48 / 64)


def test_a_view_mostly_on_moving_content_waits_to_become_a_keyframe():
    """With ``keyframes.min_static_share``, a frame whose static share is below it is no keyframe
    until the last keyframe is older than ``keyframes.max_wait_s``; off (0), every frame past the
    keyframe interval is one."""

    def run(min_share):
        cfg = SlamConfig(mode="offline").with_overrides(
            keyframes={
                "min_static_share": min_share,
                "max_wait_s": 0.5,
                "wait_max_speed_mps": 0.0,  # always wait (the speed gate: the next test)
            },
            mapping={"bootstrap_steps": 1},
        )
        system = AceSlam(cfg, descriptor_dim=8, device=torch.device("cpu"))
        system.tracker.relocalize = lambda feats, prior=None, **kw: RelocResult(
            True, prior.reshape(-1, 4, 4)[-1].copy(), 0.9, 58, 64
        )

        def half_moving(frame, posed, guess_world_from_cam=None):  # frames 2-9: half of the features on moving content
            if posed and 2 <= frame.features.index <= 9:
                frame.static_N = torch.arange(len(frame.features)) % 2 == 0

        system.moving.mark = half_moving
        rng = np.random.default_rng(0)
        return [system.insert(_frame(i, rng)) for i in range(12)]  # 0.2 s apart

    off = run(0.0)
    assert all(r.is_keyframe for r in off) and off[3].static_share == 0.5
    on = run(0.7)
    # frame 1 (0.2 s) is the last keyframe before the moving stretch; 0.5 s later frame 4 may be one
    assert [r.index for r in on if r.is_keyframe] == [0, 1, 4, 7, 10, 11]


def test_a_view_filled_with_moving_content_waits_only_when_the_camera_was_slow():
    """With ``keyframes.wait_max_speed_mps``, the wait applies only when the camera moved slower
    than that (measured when the view filled, from the clear frames before): a camera that is
    exploring keeps adding keyframes; a slow one waits as without it. A stretch that starts before
    the speed can be measured does not wait until it can."""

    def run(step_m, first, last):
        cfg = SlamConfig(mode="offline").with_overrides(
            keyframes={"min_static_share": 0.7, "max_wait_s": 0.5, "wait_max_speed_mps": 0.2},
            mapping={"bootstrap_steps": 1},
        )
        system = AceSlam(cfg, descriptor_dim=8, device=torch.device("cpu"))
        step = np.eye(4)
        step[0, 3] = step_m  # per 0.2 s frame
        system.tracker.relocalize = lambda feats, prior=None, **kw: RelocResult(
            True, prior.reshape(-1, 4, 4)[-1] @ step, 0.9, 58, 64
        )

        def half_moving(frame, posed, guess_world_from_cam=None):  # frames first..last: half of the features on moving content
            if posed and first <= frame.features.index <= last:
                frame.static_N = torch.arange(len(frame.features)) % 2 == 0

        system.moving.mark = half_moving
        rng = np.random.default_rng(0)
        return [r.index for r in (system.insert(_frame(i, rng)) for i in range(17)) if r.is_keyframe]

    assert run(0.08, 7, 14) == list(range(17))  # 0.4 m/s: every frame stays a keyframe
    # 0.05 m/s: frame 6 is the last keyframe before the stretch, then 0.5 s waits
    assert run(0.01, 7, 14) == [0, 1, 2, 3, 4, 5, 6, 9, 12, 15, 16]
    # a stretch from frame 2 (0.4 s in): no wait until 0.3 s of speed history (frame 5), then waits
    assert run(0.01, 2, 9) == [0, 1, 2, 3, 4, 7, 10, 11, 12, 13, 14, 15, 16]


def test_replaced_head_is_the_map_everywhere():
    """A head swapped in (a bigger map refitted from scratch) is the one every part predicts with and
    the only one training moves."""
    system = _system(refine_global=False)
    old = system.head
    new = build_head(old.descriptor_dim, dataclasses.replace(system.config.head, hidden=32))
    new.set_bounds(old.centre_3)
    before_old = [p.detach().clone() for p in old.parameters()]
    before_new = [p.detach().clone() for p in new.parameters()]
    system.replace_head(new)
    assert all(
        h is new for h in (system.head, system.tracker.head, system.final_tracker.head, system.moving.head, system.mapper.head)
    )
    system.mapper.map_steps(system.keyframes, 3)
    assert all(torch.equal(a, b) for a, b in zip(before_old, old.parameters()))
    assert any(not torch.equal(a, b) for a, b in zip(before_new, new.parameters()))
    with pytest.raises(ConfigError, match="16-d"):  # another extractor's head: refused, the map kept
        system.replace_head(build_head(16, system.config.head))
    assert system.head is new and system.mapper.head is new
