"""The SDK on CUDA (skipped without a GPU): same results as on CPU where they must agree, and a short SLAM run."""

import numpy as np
import pytest
import torch

from aceslam.config import HeadConfig, RansacConfig
from aceslam.eval.ate import ate_rmse
from aceslam.geometry import make_pose
from aceslam.io.synthetic import SyntheticSequence, preset
from aceslam.presets import preset_config
from aceslam.reloc.heads import build_head
from aceslam.reloc.ransac import ransac_pose
from aceslam.slam.runner import run_slam

pytestmark = [pytest.mark.cuda, pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")]


def test_head_on_cuda_equals_cpu():
    torch.manual_seed(0)
    head = build_head(64, HeadConfig())
    with torch.no_grad():
        head.logits.weight.normal_(0, 0.5)
    x = torch.nn.functional.normalize(torch.randn(512, 64), dim=1)
    with torch.no_grad():
        cpu = head(x)
        gpu = head.cuda()(x.cuda()).cpu()
    assert torch.allclose(cpu, gpu, atol=1e-4)


def test_ransac_on_cuda_recovers_a_pose():
    rng = np.random.default_rng(0)
    pts = torch.tensor(rng.uniform(-1, 1, (2000, 3)) + [0, 0, 3], dtype=torch.float32, device="cuda")
    T = make_pose(np.eye(3), [0.2, -0.1, 0.3])
    world = pts @ torch.tensor(T[:3, :3].T, dtype=torch.float32, device="cuda") + torch.tensor(
        T[:3, 3], dtype=torch.float32, device="cuda"
    )
    world[:600] += torch.randn(600, 3, device="cuda")  # 30% outliers
    r = ransac_pose(pts, world, RansacConfig(max_points=2048), torch.Generator(device="cuda").manual_seed(0))
    assert r.success and np.abs(r.world_from_cam - T).max() < 1e-3


def test_realtime_slam_on_cuda_tracks_a_short_scene():
    seq = SyntheticSequence(preset("demo", num_frames=90, seed=2))
    run = run_slam(seq, preset_config("gpu").with_overrides(mode="realtime", device="cuda"))
    assert run.device.startswith("cuda")
    assert 0.95 <= run.rt_factor <= 1.10
    assert ate_rmse(seq.ground_truth, run.online_trajectory).rmse_m < 0.10
