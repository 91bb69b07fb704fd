import pytest
import torch

from aceslam.config import HeadConfig
from aceslam.reloc.heads import HomMLP, TriMLP, build_head


def test_trimlp_vote_math_matches_the_paper_formula():
    torch.manual_seed(0)
    cfg = HeadConfig(kind="trimlp", hidden=16, layers=2, grid=5, basis_half_extent_m=2.0)
    head = TriMLP(8, cfg)
    r = cfg.grid
    logits = torch.randn(4, 3, r, r)
    votes = head.plane_votes(logits)
    basis = torch.linspace(-1, 1, r)
    # explicit sum over the grid B^{IJ} ⊙ C^{IJ}
    for p in range(3):
        C = torch.softmax(logits[:, p].reshape(4, -1), -1).reshape(4, r, r)
        bi = basis[:, None].expand(r, r)
        bj = basis[None, :].expand(r, r)
        assert torch.allclose(votes[:, p, 0], (C * bi).sum((1, 2)), atol=1e-6)
        assert torch.allclose(votes[:, p, 1], (C * bj).sum((1, 2)), atol=1e-6)
    xyz = head.combine_votes(votes)
    assert torch.allclose(xyz[:, 0], (votes[:, 0, 0] + votes[:, 1, 0]) / 2)  # x from XY and XZ
    assert torch.allclose(xyz[:, 1], (votes[:, 0, 1] + votes[:, 2, 0]) / 2)  # y from XY and YZ
    assert torch.allclose(xyz[:, 2], (votes[:, 1, 1] + votes[:, 2, 1]) / 2)  # z from XZ and YZ


def test_trimlp_one_hot_votes_land_on_a_basis_point_within_bounds():
    cfg = HeadConfig(kind="trimlp", hidden=16, layers=1, grid=4, basis_half_extent_m=3.0)
    head = TriMLP(8, cfg)
    head.set_bounds(torch.tensor([1.0, 2.0, 3.0]))
    logits = torch.full((1, 3, 4, 4), -1e4)
    logits[0, 0, 3, 0] = 1e4  # XY: x=+1, y=-1
    logits[0, 1, 3, 3] = 1e4  # XZ: x=+1, z=+1
    logits[0, 2, 0, 3] = 1e4  # YZ: y=-1, z=+1
    xyz = head.combine_votes(head.plane_votes(logits))
    assert torch.allclose(xyz, torch.tensor([[1.0, -1.0, 1.0]]))


def test_trimlp_votes_of_sharp_logits_equal_the_softmax_despite_the_clamp():
    # a trained map's logits sit far below each plane's largest; the clamp that keeps exp fast
    # must not move the votes (the softmax weight of anything below the floor is < 1e-34)
    torch.manual_seed(1)
    cfg = HeadConfig(kind="trimlp", hidden=16, layers=1, grid=8, basis_half_extent_m=2.0)
    head = TriMLP(8, cfg)
    logits = torch.randn(64, 3, 8, 8) * 60.0  # spreads of a few hundred: many entries below the floor
    votes = head.plane_votes(logits)
    basis = torch.linspace(-1, 1, 8)
    C = torch.softmax(logits.reshape(64, 3, -1).double(), -1).reshape(64, 3, 8, 8)
    want_i = (C * basis.double()[:, None]).sum((2, 3))
    want_j = (C * basis.double()[None, :]).sum((2, 3))
    assert (logits.reshape(64, 3, -1) - logits.reshape(64, 3, -1).amax(-1, keepdim=True) < -80).float().mean() > 0.3
    assert torch.allclose(votes[..., 0].double(), want_i, atol=1e-6)
    assert torch.allclose(votes[..., 1].double(), want_j, atol=1e-6)


@pytest.mark.parametrize("kind", ["trimlp", "hommlp"])
def test_heads_start_at_the_centre_and_learn(kind):
    torch.manual_seed(0)
    cfg = HeadConfig(kind=kind, hidden=32, layers=2, grid=8, basis_half_extent_m=2.0)
    head = build_head(16, cfg)
    head.set_bounds(torch.tensor([0.5, 0.0, 1.0]))
    x = torch.randn(64, 16)
    assert torch.allclose(head(x), torch.tensor([0.5, 0.0, 1.0]).expand(64, 3), atol=1e-6)
    target = torch.randn(64, 3) * 0.5 + torch.tensor([0.5, 0.0, 1.0])
    opt = torch.optim.Adam(head.parameters(), lr=1e-2)
    first = None
    for _ in range(300):
        loss = (head(x) - target).square().sum(-1).mean()
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.1 * first
    assert isinstance(head, TriMLP if kind == "trimlp" else HomMLP)
    assert len(head.hidden) == (2 if kind == "trimlp" else 1)  # same depth: HomMLP has inp + 1 hidden
