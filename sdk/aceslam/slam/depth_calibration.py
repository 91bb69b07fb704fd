"""The depth sensor's fixed error pattern, fitted from the pose graph's own matches.

After the pose graph has solved (:mod:`aceslam.slam.backend`), every edge's keypoint matches are
seen from two keyframes whose poses are known. A fixed pattern in the depth shows there as
inverse depths that disagree by where in the image each view saw the point; the fit finds the
:class:`~aceslam.io.depth_correction.DepthCorrection` that makes them agree (Gauss–Newton,
Huber weights, both directions of every match). No ground truth and no calibration target: the
views of the room are the target (as CLAMS, Teichman et al. 2013, calibrates depth from SLAM).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from aceslam.geometry import inverse_depth_residuals
from aceslam.io.depth_correction import TERMS, DepthCorrection

log = logging.getLogger(__name__)

# a fitted log scale larger than this anywhere the matches are (20%) is no sensor's pattern but
# pose error taken for one: refused (first rounds' largest in the image corners: Bonn ~0.08,
# fr1/rpy ~0.02)
MAX_LOG_SCALE = 0.2
# one edge's matches: (keyframe i, keyframe j, j's points (M, 3), i's points (M, 3)), camera frames, metres
EdgeMatches = tuple[int, int, np.ndarray, np.ndarray]


@dataclass(frozen=True)
class DepthFit:
    """A fitted correction and how well the views' inverse depths agreed before and after it
    (robust sigma, 1/m, over ``residuals`` match directions)."""

    correction: DepthCorrection
    residuals: int
    sigma_before_per_m: float
    sigma_after_per_m: float
    rounds: int = 1

    def then(self, later: DepthFit) -> DepthFit:
        """This fit followed by ``later`` (fitted on points this one corrected): the log scales add."""
        coeffs = tuple(a + b for a, b in zip(self.correction.coeffs, later.correction.coeffs))
        return DepthFit(
            DepthCorrection(coeffs), later.residuals, self.sigma_before_per_m, later.sigma_after_per_m, self.rounds + 1
        )


def _stacked(matches: list[EdgeMatches], poses_K44: list[np.ndarray], threshold_m: float):
    """Per match: j's point, i's point, and i_from_j's rotation and translation; only the matches
    that agree in 3D within ``threshold_m`` at the given poses."""
    a, b, R, t = [], [], [], []
    for i, j, pj, pi in matches:
        T = np.linalg.inv(poses_K44[i]) @ poses_K44[j]
        close = (np.linalg.norm(pj @ T[:3, :3].T + T[:3, 3] - pi, axis=1) < threshold_m) & (pj[:, 2] > 0) & (pi[:, 2] > 0)
        a.append(pj[close])
        b.append(pi[close])
        R.append(np.broadcast_to(T[:3, :3], (int(close.sum()), 3, 3)))
        t.append(np.broadcast_to(T[:3, 3], (int(close.sum()), 3)))
    if not a:
        return None
    return np.concatenate(a), np.concatenate(b), np.concatenate(R), np.concatenate(t)


def _residuals(coeffs: np.ndarray, a: np.ndarray, b: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Inverse-depth disagreement (1/m) of each match both ways under the correction ``coeffs``."""
    corr = DepthCorrection(tuple(float(v) for v in coeffs))
    return inverse_depth_residuals(R, t, corr.apply(a), corr.apply(b))


def _robust_sigma(r: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(r)))


def fit_depth_correction(
    matches: list[EdgeMatches],
    poses_K44: list[np.ndarray],
    threshold_m: float,
    min_residuals: int,
    iterations: int = 8,
) -> DepthFit | None:
    """The correction that makes the matched views' inverse depths agree at ``poses_K44``
    (``world_from_cam`` per keyframe); None with fewer than ``min_residuals`` match directions
    within ``threshold_m`` (3D, metres) or a degenerate system."""
    stacked = _stacked(matches, poses_K44, threshold_m)
    if stacked is None or 2 * len(stacked[0]) < min_residuals:
        return None
    a, b, R, t = stacked
    c = np.zeros(len(TERMS))
    r = _residuals(c, a, b, R, t)
    before = _robust_sigma(r)
    step = 1e-5  # forward differences: 5 unknowns, the residuals are smooth in them
    for _ in range(iterations):
        J = np.stack([(_residuals(c + step * e, a, b, R, t) - r) / step for e in np.eye(len(c))], 1)
        s = max(_robust_sigma(r), 1e-9)
        w = np.sqrt(np.minimum(1.0, 1.5 * s / np.maximum(np.abs(r), 1e-12)))  # Huber at 1.5 sigma
        dc, *_, rank, _ = np.linalg.lstsq(J * w[:, None], -r * w, rcond=None)
        if rank < len(c):
            return None
        c = c + dc
        r = _residuals(c, a, b, R, t)
        if np.abs(dc).max() < 1e-6:
            break
    corr = DepthCorrection(tuple(float(v) for v in c))
    largest = float(np.abs(np.concatenate([corr.log_scale_N(p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]) for p in (a, b)])).max())
    if largest > MAX_LOG_SCALE:
        log.warning("depth correction refused: a log scale of %.3f is no sensor's pattern", largest)
        return None
    fit = DepthFit(corr, len(r), before, _robust_sigma(r))
    log.info("depth correction: %s", fit)
    return fit
