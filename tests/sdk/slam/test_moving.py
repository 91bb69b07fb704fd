"""Moving content: moved keypoints, inherited flags, the static mask of dense features."""

import numpy as np
import torch

from aceslam.config import SlamConfig
from aceslam.features.extractors import FrameFeatures
from aceslam.geometry import rotation_exp
from aceslam.reloc.heads import build_head
from aceslam.slam.frames import Keyframe
from aceslam.slam.moving import MovingContent, inherited_flags, moved_keypoints, static_features
from aceslam.slam.tracker import Tracker
from aceslam.timing import StageTimer


def _pose(t):
    T = np.eye(4)
    T[:3, 3] = t
    return T


def test_moved_keypoints_flags_only_matches_whose_world_point_moved():
    pts_b = torch.tensor([[0.0, 0.0, 2.0], [1.0, 0.0, 3.0], [0.0, 1.0, 4.0]])
    # frame a is 10 cm to the right of b: static points appear 10 cm to the left
    pts_a = pts_b - torch.tensor([0.1, 0.0, 0.0])
    pts_a[1] += torch.tensor([0.3, 0.0, 0.0])  # this one walked 30 cm
    pts_a = torch.cat([pts_a, torch.tensor([[5.0, 5.0, 5.0]])])  # unmatched keypoint
    ia, ib = torch.tensor([0, 1, 2]), torch.tensor([0, 1, 2])
    moved = moved_keypoints(pts_a, _pose([0.1, 0, 0]), pts_b, _pose([0, 0, 0]), ia, ib, 0.15)
    assert moved.tolist() == [False, True, False, False]
    # the wrong relative pose makes everything look moved: the test does depend on the poses
    assert moved_keypoints(pts_a, _pose([0.5, 0, 0]), pts_b, _pose([0, 0, 0]), ia, ib, 0.15)[:3].all()


def test_flags_are_inherited_through_matches_only():
    flags_b = torch.tensor([True, False, True])
    out = inherited_flags(flags_b, 4, torch.tensor([3, 0]), torch.tensor([0, 1]))
    assert out.tolist() == [False, False, False, True]
    assert not inherited_flags(None, 2, torch.tensor([0]), torch.tensor([0])).any()


def test_static_mask_covers_the_mover_and_stops_at_its_depth_edge():
    # dense features: a person 1.5 m away (x in [-0.2, 0.2]) in front of a wall at 4 m
    xs = torch.linspace(-1.0, 1.0, 21)
    person = torch.stack([xs[8:13], torch.zeros(5), torch.full((5,), 1.5)], 1)
    wall = torch.stack([xs, torch.zeros(21), torch.full((21,), 4.0)], 1)
    dense = torch.cat([person, wall])
    kps = torch.tensor([[-0.1, 0.0, 1.5], [0.1, 0.0, 1.5], [0.0, 0.0, 4.0], [0.5, 0.0, 4.0]])
    moving = torch.tensor([True, True, False, False])
    matched = torch.ones(4, dtype=torch.bool)
    static = static_features(dense, kps, moving, matched, radius_m=0.2)
    assert not static[:5].any()  # the whole person, also the cells between its two keypoints
    assert static[5:].all()  # the wall behind it, at the same pixels, stays
    # where static matched keypoints outnumber moving ones (a mismatch), nothing is dropped
    crowd = torch.tensor([[0.0, 0.0, 4.0]] * 3 + [[0.02, 0.0, 4.0]])
    assert static_features(wall, crowd, torch.tensor([False, False, False, True]), torch.ones(4, dtype=torch.bool), 0.2).all()
    assert static_features(dense, kps, torch.zeros(4, dtype=torch.bool), matched, 0.2) is None


def test_crowd_gate_measures_the_camera_speed_from_median_positions():
    from aceslam.slam.moving import CrowdGate

    gate = CrowdGate(min_share=0.7, max_speed_mps=0.2, clear_s=1.0)
    assert gate.camera_speed(0.0) is None  # no history
    rng = np.random.default_rng(0)
    for i in range(60):  # 2 s at 30 Hz, 0.3 m/s along x, 2 cm of jitter
        pose = np.eye(4)
        pose[:3, 3] = [0.3 * i / 30, 0.0, 0.0] + rng.normal(0, 0.02, 3)
        gate.remember(i / 30, pose)
        if i == 5:
            assert gate.camera_speed(6 / 30) is None  # 0.2 s of history: too little
    assert abs(gate.camera_speed(2.0) - 0.3) < 0.05
    assert gate.update(2.0, share=0.5)  # fast when the view filled: no wait


def _frame(points_K3: torch.Tensor, descriptors_KD: torch.Tensor, index: int) -> FrameFeatures:
    n = len(points_K3)
    return FrameFeatures(
        index,
        0.1 * index,
        descriptors_KD,
        points_K3,
        np.zeros((n, 2), np.float32),
        np.zeros((n, 3), np.uint8),
        descriptors_KD,
        points_K3,
    )


def _rot_y(deg: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation_exp(np.array([0.0, np.radians(deg), 0.0]))
    return T


def test_no_mask_across_a_turn_larger_than_the_limit():
    """Matches across a large turn are mostly wrong, so a frame turned from its reference by more
    than ``moving.max_rotation_deg`` (at its last and its estimated pose) is not masked; below the
    limit the mover is found."""
    gen = torch.Generator().manual_seed(0)
    desc = torch.nn.functional.normalize(torch.randn(40, 64, generator=gen), dim=1)
    ref_pts = torch.rand(40, 3, generator=gen) * torch.tensor([2.0, 2.0, 1.0]) + torch.tensor([-1.0, -1.0, 2.0])
    config = SlamConfig().with_overrides(moving={"max_rotation_deg": 25.0, "map_check": False})
    head = build_head(64, config.head)
    moving = MovingContent(config, head, Tracker(config, head, gen), StageTimer())
    ref = Keyframe(_frame(ref_pts, desc, 0), np.eye(4), 1.0)

    def marked(world_from_cam: np.ndarray, last_world_from_cam: np.ndarray | None = None) -> Keyframe:
        # the same world points seen from ``world_from_cam``; the first 10 walked 40 cm along x
        world = ref_pts.double().numpy()
        world[:10, 0] += 0.4
        cam = (world - world_from_cam[:3, 3]) @ world_from_cam[:3, :3]
        frame = Keyframe(_frame(torch.as_tensor(cam, dtype=torch.float32), desc, 1), world_from_cam, 0.0, ref=ref)
        last = world_from_cam if last_world_from_cam is None else last_world_from_cam
        moving.mark(frame, posed=True, guess_world_from_cam=last)
        return frame

    small = marked(_rot_y(20.0))
    assert small.moving_K is not None and small.moving_K.tolist() == [True] * 10 + [False] * 30
    assert small.static_share < 1.0
    large = marked(_rot_y(30.0))
    assert large.moving_K is None and large.static_share == 1.0
    # one estimate turned by 30 deg while the last pose was not: the mask stays
    assert marked(_rot_y(30.0), last_world_from_cam=_rot_y(10.0)).moving_K is not None
    # the same turn without a limit is masked: the limit, not the geometry, let it through
    unlimited = MovingContent(
        config.with_overrides(moving={"max_rotation_deg": 0.0, "map_check": False}), head, moving.tracker, StageTimer()
    )
    frame = Keyframe(large.features, large.world_from_cam, 0.0, ref=ref)
    unlimited.mark(frame, posed=True)
    assert frame.moving_K is not None and int(frame.moving_K.sum()) == 10
