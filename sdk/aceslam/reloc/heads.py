"""Scene coordinate regression heads — the map: descriptor ``(N, D)`` → world point ``(N, 3)``.

* :class:`TriMLP` (paper §3.2): an MLP gives logits over three ``r×r`` grids of fixed basis
  coordinates on the XY, XZ and YZ planes; a softmax per plane; each plane votes the
  softmax-weighted mean of its basis; each axis averages its two votes.
* :class:`HomMLP`: the ACE-style baseline — the same hidden layers with residual skips and a
  homogeneous output ``(x, y, z, w)`` dehomogenised around the scene centre.

Both take the basis/scene bounds ``centre_3`` and ``half_extent_m`` (world frame, metres) as
buffers so a saved map is self-contained.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from aceslam.config import HeadConfig

#: logits more than this below a plane's largest are clamped before exp (see TriMLP.plane_votes)
LOGIT_FLOOR = -80.0


class SceneHead(nn.Module):
    """Common base: holds the scene centre and extent (world frame, metres)."""

    centre_3: torch.Tensor  # buffers (declared for the type checker)
    half_extent: torch.Tensor

    def __init__(self, descriptor_dim: int, config: HeadConfig) -> None:
        super().__init__()
        self.descriptor_dim = descriptor_dim
        self.config = config
        self.register_buffer("centre_3", torch.zeros(3))
        self.register_buffer("half_extent", torch.tensor(float(config.basis_half_extent_m)))

    def set_bounds(self, centre_3: torch.Tensor) -> None:
        """Centre the basis on ``centre_3`` (e.g. the centroid of the first frame's points)."""
        self.centre_3.copy_(centre_3.to(self.centre_3))


class TriMLP(SceneHead):
    basis_r: torch.Tensor
    basis_pairs: torch.Tensor

    def __init__(self, descriptor_dim: int, config: HeadConfig) -> None:
        super().__init__(descriptor_dim, config)
        r, h = config.grid, config.hidden
        dims = [descriptor_dim] + [h] * config.layers
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.logits = nn.Linear(h, 3 * r * r)
        nn.init.zeros_(self.logits.weight)  # start with uniform votes: every point at the centre
        nn.init.zeros_(self.logits.bias)
        # unit basis coordinates in [-1, 1] along one grid axis; scaled by the extent at run time
        self.register_buffer("basis_r", torch.linspace(-1.0, 1.0, r))
        # (r*r, 2): the two unit coordinates of flat grid cell i*r + j, so a plane's vote is one
        # matmul; derived from basis_r, hence not saved
        pairs = torch.stack([self.basis_r.repeat_interleave(r), self.basis_r.repeat(r)], dim=1)
        self.register_buffer("basis_pairs", pairs, persistent=False)

    def plane_votes(self, logits_N3rr: torch.Tensor) -> torch.Tensor:
        """Softmax per plane and its weighted-mean vote in unit coordinates.

        ``logits_N3rr``: ``(N, 3, r, r)`` for planes (XY, XZ, YZ), first grid index = first axis.
        Returns ``(N, 3, 2)``: per plane, its two coordinates (XY → x, y; XZ → x, z; YZ → y, z).
        """
        n, _, r, _ = logits_N3rr.shape
        logits = logits_N3rr.reshape(n, 3, r * r)
        # softmax-weighted mean written as exp-weights @ basis / Σ exp: 2.3x faster forward +
        # backward on CPU than F.softmax and marginal sums (measured: 7.3 → 3.2 ms at N=256, r=16)
        # The clamp keeps exp off its slow path: torch's CPU exp of inputs below about -87 (results
        # under fp32's normal range) runs ~200x slower (measured 16 ms vs 0.08 ms for 256x768),
        # and a trained map's logits reach there: offline map steps slowed 10 → 29 ms over whole
        # fr1/rpy. e^-80 beside the max's e^0 = 1 is below fp32's resolution: the votes are unchanged.
        w = (logits - logits.amax(dim=-1, keepdim=True).detach()).clamp(min=LOGIT_FLOOR).exp()
        return (w @ self.basis_pairs) / w.sum(dim=-1, keepdim=True)

    @staticmethod
    def combine_votes(votes_N32: torch.Tensor) -> torch.Tensor:
        """x = (x_XY + x_XZ)/2, y = (y_XY + y_YZ)/2, z = (z_XZ + z_YZ)/2 → ``(N, 3)``."""
        x = 0.5 * (votes_N32[:, 0, 0] + votes_N32[:, 1, 0])
        y = 0.5 * (votes_N32[:, 0, 1] + votes_N32[:, 2, 0])
        z = 0.5 * (votes_N32[:, 1, 1] + votes_N32[:, 2, 1])
        return torch.stack([x, y, z], dim=1)

    def forward(self, desc_ND: torch.Tensor) -> torch.Tensor:
        x = desc_ND
        for layer in self.hidden:
            x = F.relu(layer(x))
        r = self.config.grid
        votes = self.plane_votes(self.logits(x).reshape(-1, 3, r, r))
        return self.centre_3 + self.half_extent * self.combine_votes(votes)


class HomMLP(SceneHead):
    def __init__(self, descriptor_dim: int, config: HeadConfig) -> None:
        super().__init__(descriptor_dim, config)
        h = config.hidden
        self.inp = nn.Linear(descriptor_dim, h)
        self.hidden = nn.ModuleList(nn.Linear(h, h) for _ in range(config.layers - 1))
        self.out = nn.Linear(h, 4)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, desc_ND: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.inp(desc_ND))
        for layer in self.hidden:
            x = x + F.relu(layer(x))  # residual skip, as in ACE's head
        o = self.out(x)
        # homogeneous output: w in (0.5, 1.5) keeps the division well conditioned at start
        w = 0.5 + torch.sigmoid(o[:, 3:4])
        return self.centre_3 + self.half_extent * o[:, :3] / w


def build_head(descriptor_dim: int, config: HeadConfig) -> SceneHead:
    return {"trimlp": TriMLP, "hommlp": HomMLP}[config.kind](descriptor_dim, config)
