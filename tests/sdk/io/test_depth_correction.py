"""The depth correction: points move along their rays by a scale, and a map records it as numbers."""

import numpy as np
import pytest
import torch

from aceslam.errors import InputError
from aceslam.io.depth_correction import STATS_PREFIX, TERMS, DepthCorrection

PATTERN = DepthCorrection((0.02, -0.02, 0.1, 0.08, -0.05))


def _points(n: int = 200, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xy, z = rng.uniform(-0.6, 0.6, (n, 2)), rng.uniform(0.5, 5.0, n)
    return np.column_stack([xy * z[:, None], z])


def test_points_move_along_their_rays_by_the_depth_scale():
    p = _points()
    q = PATTERN.apply(p)
    x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    assert np.allclose(q[:, 0] / q[:, 2], x) and np.allclose(q[:, 1] / q[:, 2], y)  # same pixel
    assert np.allclose(np.log(q[:, 2] / p[:, 2]), 0.02 * x - 0.02 * y + 0.1 * x * x + 0.08 * x * y - 0.05 * y * y)
    assert np.allclose(DepthCorrection(tuple(-c for c in PATTERN.coeffs)).apply(q), p)  # corrections compose by adding


def test_torch_points_keep_their_type_and_match_numpy():
    p = _points()
    q = PATTERN.apply(torch.from_numpy(p).float())
    assert isinstance(q, torch.Tensor) and q.dtype == torch.float32
    assert np.allclose(q.numpy(), PATTERN.apply(p), atol=1e-5)
    assert PATTERN.apply(torch.empty(0, 3)).shape == (0, 3)


def test_a_map_records_the_coefficients_and_refuses_a_partial_record():
    stats = {"keyframes": 12, **PATTERN.to_stats()}
    assert DepthCorrection.from_stats(stats) == PATTERN
    assert DepthCorrection.from_stats({"keyframes": 12}) is None
    with pytest.raises(InputError, match="part of its depth correction"):
        DepthCorrection.from_stats({STATS_PREFIX + TERMS[0]: 0.1})


def test_non_finite_or_wrongly_sized_coefficients_are_input_errors():
    with pytest.raises(InputError):
        DepthCorrection((0.0, float("nan"), 0.0, 0.0, 0.0))
    with pytest.raises(InputError):
        DepthCorrection((0.0, 0.0))
