"""The depth pattern's fit on matches seen from known poses (numpy only, no SLAM)."""

import numpy as np

from aceslam.geometry import rotation_exp
from aceslam.io.depth_correction import DepthCorrection
from aceslam.slam.depth_calibration import MAX_LOG_SCALE, fit_depth_correction


def _views(pattern: DepthCorrection, n_views: int = 8, seed: int = 0):
    """Matches of a room's points between consecutive views, each view's depth scaled by
    ``pattern``, with a little inverse-depth noise; the true ``world_from_cam`` poses."""
    rng = np.random.default_rng(seed)
    world = rng.uniform([-3, -2, 1], [3, 2, 6], (3000, 3))
    poses = []
    for _ in range(n_views):
        T = np.eye(4)
        T[:3, :3] = rotation_exp(rng.normal(0, 0.15, 3))
        T[:3, 3] = rng.normal(0, 0.3, 3)
        poses.append(T)
    matches = []
    for i, j in zip(range(n_views - 1), range(1, n_views)):
        cams = [(world - poses[k][:3, 3]) @ poses[k][:3, :3] for k in (i, j)]
        seen = (cams[0][:, 2] > 0.5) & (cams[1][:, 2] > 0.5)
        for c in cams:
            seen &= (np.abs(c[:, 0] / c[:, 2]) < 0.6) & (np.abs(c[:, 1] / c[:, 2]) < 0.45)
        sensed = []
        for c in cams:
            p = pattern.apply(c[seen])
            inv = 1 / p[:, 2] + rng.normal(0, 0.002, len(p))
            sensed.append(p * ((1 / inv) / p[:, 2])[:, None])
        matches.append((i, j, sensed[1], sensed[0]))
    return matches, poses


def test_the_pattern_is_recovered_from_matches_at_known_poses():
    pattern = DepthCorrection((0.02, -0.02, 0.1, 0.08, -0.05))
    matches, poses = _views(pattern)
    fit = fit_depth_correction(matches, poses, threshold_m=0.3, min_residuals=1000)
    assert fit is not None and fit.residuals > 1000
    assert np.allclose(fit.correction.coeffs, [-c for c in pattern.coeffs], atol=0.01), fit.correction
    assert fit.sigma_after_per_m < fit.sigma_before_per_m


def test_depth_without_a_pattern_fits_none_to_speak_of():
    matches, poses = _views(DepthCorrection((0.0,) * 5))
    fit = fit_depth_correction(matches, poses, threshold_m=0.3, min_residuals=1000)
    assert fit is not None and np.abs(fit.correction.coeffs).max() < 0.01, fit.correction


def test_too_few_matches_or_an_implausible_pattern_fit_nothing():
    matches, poses = _views(DepthCorrection((0.05, 0.0, 0.0, 0.0, 0.0)))
    assert fit_depth_correction(matches, poses, threshold_m=0.3, min_residuals=10**7) is None
    huge = DepthCorrection((0.0, 0.0, 2 * MAX_LOG_SCALE / 0.36, 0.0, 0.0))  # twice the limit at the image's side
    matches, poses = _views(huge)
    assert fit_depth_correction(matches, poses, threshold_m=1.0, min_residuals=1000) is None
