"""Synthetic RGB-D generator: determinism, geometry of the rendered depth, trajectories, the moving object."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from aceslam.errors import ConfigError, InputError
from aceslam.geometry import rotation_angle_deg
from aceslam.io.camera import RGBDFrame
from aceslam.io.synthetic import CLEARANCE_M, SyntheticConfig, SyntheticSequence, preset
from aceslam.io.synthetic.scene import _overlap, lane_box, walker_box

TRAJS = ("orbit", "sweep", "random")


def tiny(**kw) -> SyntheticSequence:
    return SyntheticSequence(preset("tiny", **kw))


def small_dynamic(moving: bool) -> SyntheticSequence:
    """The full 10 s dynamic preset at 80×60 with coarse textures (fast to render)."""
    return SyntheticSequence(preset("dynamic", moving_object=moving, width=80, height=60, fx=65.625, fy=65.625, texel_m=0.02))


def unproject_world(seq: SyntheticSequence, i: int, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points ``(N, 3)`` of the valid pixels of ``depth`` seen from frame ``i``, and their mask."""
    K, T = seq.intrinsics, seq.ground_truth.world_from_cam_F44[i]
    mask = depth > 0
    v, u = np.nonzero(mask)
    z = depth[v, u].astype(np.float64)
    pc = np.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z], 1)
    return pc @ T[:3, :3].T + T[:3, 3], mask


def test_shapes_dtypes_and_metadata():
    seq = tiny()
    K = seq.intrinsics
    assert (K.width, K.height, K.cx, K.cy, K.fx) == (160, 120, 79.5, 59.5, 131.25)
    assert len(seq) == 30 and seq.name == "synthetic-orbit-s0"
    np.testing.assert_allclose(seq.timestamps_F, np.arange(30) / 30.0)
    assert seq.timestamps_F[0] == 0.0 and seq.duration_s == pytest.approx(1.0)
    f = seq.frame(3)
    assert isinstance(f, RGBDFrame) and f.index == 3 and f.timestamp == pytest.approx(0.1)
    assert f.rgb_HW3.shape == (120, 160, 3) and f.rgb_HW3.dtype == np.uint8
    assert f.depth_HW.shape == (120, 160) and f.depth_HW.dtype == np.float32
    assert np.all(f.depth_HW > 0) and f.rgb_HW3.std() > 20  # closed room: every ray hits; textured
    gt = seq.ground_truth
    assert len(gt) == 30 and np.array_equal(gt.timestamps_F, seq.timestamps_F)
    with pytest.raises(InputError):
        seq.frame(30)


def test_same_seed_same_frames_other_seed_differs():
    a, b, c = tiny(seed=4), tiny(seed=4), tiny(seed=5)
    fa, fb, fc = a.frame(7), b.frame(7), c.frame(7)
    assert np.array_equal(fa.rgb_HW3, fb.rgb_HW3) and np.array_equal(fa.depth_HW, fb.depth_HW)
    assert np.array_equal(a.frame(7).rgb_HW3, fa.rgb_HW3)  # re-rendering is deterministic too
    assert a.objects == b.objects and a.objects != c.objects
    assert not np.allclose(a.ground_truth.world_from_cam_F44, c.ground_truth.world_from_cam_F44)
    assert np.mean(np.abs(fa.rgb_HW3.astype(int) - fc.rgb_HW3)) > 20


@pytest.mark.parametrize("traj", TRAJS)
def test_depth_points_lie_on_the_scene_surfaces(traj):
    """Unprojected depth with the GT pose lands on the room walls or an object face (< 1 mm)."""
    seq = tiny(trajectory=traj, seed=1)
    X, Y, Z = seq.config.room_size_m
    for i in (0, 17):
        p, _ = unproject_world(seq, i, seq.frame(i).depth_HW)
        d_room = np.min(np.abs(np.concatenate([p - [-X / 2, 0, -Z / 2], p - [X / 2, Y, Z / 2]], 1)), 1)
        d_obj = np.min([b.distance_to(p) for b in seq.objects], 0)
        assert np.mean(np.minimum(d_room, d_obj) < 1e-3) > 0.999


@pytest.mark.parametrize("traj", TRAJS)
def test_depth_reprojects_consistently_between_frames(traj):
    """Frame i's depth, moved to frame j with the GT poses, matches frame j's depth (static scene)."""
    seq = tiny(trajectory=traj, seed=2)
    K, T = seq.intrinsics, seq.ground_truth.world_from_cam_F44
    i, j = 10, 16
    dj = seq.frame(j).depth_HW
    p, _ = unproject_world(seq, i, seq.frame(i).depth_HW)
    pj = (p - T[j, :3, 3]) @ T[j, :3, :3]
    uj, vj = (pj[:, 0] / pj[:, 2] * K.fx + K.cx), (pj[:, 1] / pj[:, 2] * K.fy + K.cy)
    inv = (1.0 / dj).astype(np.float32)  # inverse depth is affine in the image on a plane
    edge = (cv2.dilate(inv, np.ones((3, 3))) - cv2.erode(inv, np.ones((3, 3)))) > 0.05 * inv
    at = lambda img, mode: cv2.remap(img, uj.astype(np.float32)[:, None], vj.astype(np.float32)[:, None], mode, borderValue=0)[
        :, 0
    ]
    inside = (pj[:, 2] > 0) & (uj > 0) & (uj < K.width - 1) & (vj > 0) & (vj < K.height - 1)
    ok = inside & (at(edge.astype(np.float32), cv2.INTER_NEAREST) == 0)
    assert ok.sum() > 0.2 * K.width * K.height
    err = np.abs(1.0 / at(inv, cv2.INTER_LINEAR)[ok] - pj[ok, 2])
    assert np.median(err) < 1e-3 and np.mean(err < 0.01) > 0.98


@pytest.mark.parametrize("traj", TRAJS)
def test_ground_truth_is_smooth_realistic_and_valid(traj):
    seq = SyntheticSequence(SyntheticConfig(trajectory=traj, seed=3))
    T = seq.ground_truth.world_from_cam_F44
    R = T[:, :3, :3]
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    assert np.all(T[:, 3] == [0, 0, 0, 1])
    fps = seq.config.fps
    speed = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1) * fps
    rate = np.array([rotation_angle_deg(R[k].T @ R[k + 1]) for k in range(len(R) - 1)]) * fps
    assert speed.max() < 1.0 and rate.max() < 90  # handheld, m/s and deg/s
    if traj == "sweep":
        assert speed.mean() < 0.15 and rate.max() > 30
    else:
        assert (0.1 if traj == "random" else 0.25) < speed.mean() < 0.5
    accel = np.linalg.norm(np.diff(T[:, :3, 3], 2, axis=0), axis=1) * fps**2
    assert accel.max() < 3.0  # continuous velocity: no jumps between frames (m/s²)


@pytest.mark.parametrize("traj", TRAJS)
def test_camera_stays_inside_room_and_clear_of_objects(traj):
    for seed in range(4):
        seq = SyntheticSequence(SyntheticConfig(trajectory=traj, seed=seed, moving_object=True))
        X, Y, Z = seq.config.room_size_m
        c = seq.ground_truth.positions_F3
        lo, hi = np.array([-X / 2, 0.0, -Z / 2]), np.array([X / 2, Y, Z / 2])
        assert np.min(np.minimum(c - lo, hi - c)) > 0.3
        assert len(seq.objects) == 6
        assert min(b.distance_to(c).min() for b in seq.objects) >= CLEARANCE_M
        mover = [seq.moving_box(i).distance_to(c[i : i + 1])[0] for i in range(len(seq))]
        assert min(mover) >= CLEARANCE_M


def test_moving_object_only_occludes_the_static_scene():
    """Static and dynamic configs of a seed differ only where the walking person is."""
    stat, dyn = small_dynamic(False), small_dynamic(True)
    assert stat.objects == dyn.objects and stat.moving_box(0) is None
    areas = []
    for i in range(0, len(dyn), 10):
        fs, fd = stat.frame(i), dyn.frame(i)
        assert np.all(fd.depth_HW <= fs.depth_HW + 1e-6)
        changed = (fd.depth_HW < fs.depth_HW - 1e-4) | np.any(fd.rgb_HW3 != fs.rgb_HW3, axis=-1)
        p, _ = unproject_world(dyn, i, np.where(changed, fd.depth_HW, 0))
        assert np.all(dyn.moving_box(i).distance_to(p) < 1e-3)
        assert not np.any(fd.rgb_HW3[~changed] != fs.rgb_HW3[~changed])
        areas.append(changed.mean())
    areas = np.array(areas)
    assert np.mean(areas > 0.01) > 0.3 and areas.max() > 0.1  # often seen, sometimes large
    centres = np.array([dyn.moving_box(i).centre_3 for i in range(len(dyn))])
    assert np.ptp(centres[:, [0, 2]], axis=0).max() > 1.0  # it walks across the room


def small_crowd(walkers: int, **kw) -> SyntheticSequence:
    """The crowd preset at 80×60 with coarse textures (fast to render)."""
    return SyntheticSequence(preset("crowd", walkers=walkers, width=80, height=60, fx=65.625, fy=65.625, texel_m=0.02, **kw))


def test_crowd_walkers_cross_the_view_once_and_keep_clear():
    for seed in range(3):
        seq = small_crowd(6, seed=seed)
        c = seq.ground_truth.positions_F3
        assert len(seq._walkers) == 6 and seq.name.endswith(f"-crowd6-s{seed}")
        counts = np.array([len(seq.moving_boxes(i)) for i in range(len(seq))])
        assert counts.max() >= 3  # several people at once
        for i in range(len(seq)):
            assert all(b.distance_to(c[i : i + 1])[0] >= CLEARANCE_M for b in seq.moving_boxes(i))
        for walk in seq._walkers:  # one crossing: present over one contiguous span of frames
            present = np.flatnonzero([walker_box(walk, float(t)) is not None for t in seq.timestamps_F])
            assert 0 < len(present) < len(seq) and np.all(np.diff(present) == 1)
        # static objects keep out of every lane
        assert all(not _overlap(o, lane_box(w)) for o in seq.objects for w in seq._walkers)


def test_crowd_people_occlude_only_where_they_are_and_keep_their_texture():
    crowd = small_crowd(6)
    shares = []
    for i in range(0, len(crowd), 15):
        f = crowd.frame(i)
        _, empty = crowd._render(crowd.ground_truth.world_from_cam_F44[i], [None] * len(crowd._movers(i)))
        changed = f.depth_HW < empty - 1e-4
        p, _ = unproject_world(crowd, i, np.where(changed, f.depth_HW, 0))
        boxes = crowd.moving_boxes(i)
        assert len(p) == 0 or np.all(np.min([b.distance_to(p) for b in boxes], axis=0) < 1e-3)
        shares.append(changed.mean())
    assert np.mean(shares) > 0.2 and max(shares) > 0.5  # the view is often half people
    # each walker looks the same whether or not the others are there (its own texture slot)
    checked = 0
    for i in range(0, len(crowd), 20):
        slots, pose = crowd._movers(i), crowd.ground_truth.world_from_cam_F44[i]
        rgb_all, depth_all = crowd._render(pose, slots)
        for k in [n for n, b in enumerate(slots) if b is not None]:
            rgb_alone, depth_alone = crowd._render(pose, [b if n == k else None for n, b in enumerate(slots)])
            p, mask = unproject_world(crowd, i, depth_alone)
            on_k = np.zeros_like(mask)
            on_k[mask] = slots[k].distance_to(p) < 1e-3
            same = on_k & (np.abs(depth_all - depth_alone) < 1e-6)
            if same.sum() > 20:
                assert np.array_equal(rgb_all[same], rgb_alone[same])
                checked += 1
    assert checked >= 5


def test_crowd_config_is_checked():
    with pytest.raises(ConfigError, match="walkers"):
        SyntheticConfig(walkers=-1)


def test_sensor_options():
    clean = tiny().frame(5)
    noisy = tiny(depth_noise_m=0.003, depth_max_m=2.5, jpeg_quality=80).frame(5)
    assert np.array_equal(noisy.rgb_HW3, tiny(depth_noise_m=0.003, depth_max_m=2.5, jpeg_quality=80).frame(5).rgb_HW3)
    assert np.all(noisy.depth_HW[clean.depth_HW > 2.6] == 0) and np.all(noisy.depth_HW <= 2.5)
    near = (clean.depth_HW < 2.4) & (noisy.depth_HW > 0)
    resid = (noisy.depth_HW - clean.depth_HW)[near] / clean.depth_HW[near] ** 2
    assert 0.002 < resid.std() < 0.004  # sigma = 3 mm × z²
    diff = np.abs(noisy.rgb_HW3.astype(int) - clean.rgb_HW3)
    assert 0 < diff.mean() < 12


def test_demo_preset_full_resolution():
    seq = SyntheticSequence(preset("demo"))
    assert len(seq) == 300 and seq.duration_s == pytest.approx(10.0)
    for i in (0, 150, 299):
        d = seq.frame(i).depth_HW
        assert d.shape == (480, 640) and np.mean((d > 0.5) & (d < 5.0)) > 0.95
    atlas, table = seq._textures()
    assert atlas.nbytes < 300e6


def test_config_validation_and_presets():
    for bad in (
        {"trajectory": "spiral"},
        {"num_frames": 0},
        {"seed": -1},
        {"room_size_m": (1.0, 3.0, 4.0)},
        {"jpeg_quality": 101},
        {"fx": 0.0},
    ):
        with pytest.raises(ConfigError):
            SyntheticConfig(**bad)
    with pytest.raises(ConfigError):
        preset("nope")
    assert preset("dynamic").moving_object and preset("sweep").trajectory == "sweep"
    assert preset("tiny", seed=9).seed == 9 and not preset("demo").moving_object
