"""Trajectory evaluation: ATE RMSE exactly as ``evo_ape tum REF EST -a --t_max_diff 0.02``.

Association replicates evo's ``sync.associate_trajectories`` with ``SyncMethod.nearest_time``
(evo 1.38, ``evo/core/sync.py``): the trajectory with *fewer* poses (the estimate when the counts
are equal) is walked in order and each of its stamps takes the nearest stamp of the other one
within ``max_dt``. This is **not one-to-one**: two poses of the shorter trajectory may take the
same pose of the longer one. Alignment is SE(3) Umeyama without scale on the positions of the
associated pairs; the error is the translation distance (evo's default ``translation_part``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from aceslam.errors import InputError
from aceslam.geometry import umeyama
from aceslam.io.trajectory import Trajectory

logger = logging.getLogger(__name__)

#: Default association tolerance, seconds. evo's own default is 0.01 s, but the Bonn RGB-D
#: ground truth stamps lie ~13–20 ms from the colour stamps, so 0.01 s would drop most pairs.
DEFAULT_MAX_DT_S = 0.02


@dataclass(frozen=True)
class AteResult:
    """Absolute trajectory error after rigid alignment of the estimate onto the reference.

    ``rmse_m``/``mean_m``/``median_m``/``max_m``: statistics of the per-pair translation errors
    ``errors_m_N`` (metres) over ``num_pairs`` associated pairs. ``world_from_est_44`` maps the
    estimate's world frame into the reference's (``p_ref ≈ T @ p_est``). ``aligned_estimate`` is
    the *whole* estimate (all its poses and timestamps) left-multiplied by that transform.
    """

    rmse_m: float
    mean_m: float
    median_m: float
    max_m: float
    num_pairs: int
    aligned_estimate: Trajectory
    world_from_est_44: np.ndarray
    errors_m_N: np.ndarray


def _matching_time_indices(stamps_1: np.ndarray, stamps_2: np.ndarray, max_diff: float) -> tuple[np.ndarray, np.ndarray]:
    """evo's ``matching_time_indices`` (offset 0): for each stamp of 1, the nearest of 2 within max_diff.

    Returns index arrays ``(idx_1_M, idx_2_M)`` in order of ``stamps_1``. Ties prefer the earlier
    stamp of 2; when ``stamps_2`` is not sorted evo falls back to a linear argmin search.
    """
    s1 = np.asarray(stamps_1, dtype=np.float64)
    s2 = np.asarray(stamps_2, dtype=np.float64)
    if len(s1) == 0 or len(s2) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    if not np.all(np.diff(s2) >= 0):
        logger.warning("timestamps aren't sorted, using linear matching (as evo)")
        idx_1, idx_2 = [], []
        for i, t in enumerate(s1):
            diffs = np.abs(s2 - t)
            j = int(np.argmin(diffs))
            if diffs[j] <= max_diff:
                idx_1.append(i)
                idx_2.append(j)
        return np.asarray(idx_1, dtype=np.int64), np.asarray(idx_2, dtype=np.int64)
    in_range = ~((s1 < s2[0] - max_diff) | (s1 > s2[-1] + max_diff))
    idx = np.minimum(np.searchsorted(s2, s1, side="right"), len(s2) - 1)
    diff_ub = s2[idx] - s1
    diff_lb = np.where(idx > 0, s1 - s2[np.maximum(idx - 1, 0)], np.inf)
    take_ub = (diff_ub <= max_diff) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_diff) & (diff_lb <= diff_ub)
    keep = in_range & (take_ub | take_lb)
    best = np.where(take_ub, idx, idx - 1)
    return np.nonzero(keep)[0].astype(np.int64), best[keep].astype(np.int64)


def associate_like_evo(reference: Trajectory, estimate: Trajectory, max_dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(ref_idx_M, est_idx_M)`` as ``evo_ape tum REF EST --t_max_diff max_dt``."""
    est_longer = len(estimate) > len(reference)
    if est_longer:
        ref_idx, est_idx = _matching_time_indices(reference.timestamps_F, estimate.timestamps_F, max_dt)
    else:
        est_idx, ref_idx = _matching_time_indices(estimate.timestamps_F, reference.timestamps_F, max_dt)
    return ref_idx, est_idx


def _transform(traj: Trajectory, T_44: np.ndarray) -> Trajectory:
    return Trajectory(traj.timestamps_F.copy(), np.einsum("ij,fjk->fik", T_44, traj.world_from_cam_F44))


def ate_rmse(reference: Trajectory, estimate: Trajectory, max_dt: float = DEFAULT_MAX_DT_S) -> AteResult:
    """ATE of ``estimate`` against ``reference`` (both world_from_cam, metres, stamps in seconds).

    Equals ``evo_ape tum REF EST -a --t_max_diff max_dt`` (evo's nearest-time association, SE(3)
    Umeyama without scale, translation error). ``max_dt`` defaults to 0.02 s (evo: 0.01 s) because
    the Bonn ground truth stamps are ~13–20 ms from the colour stamps. Raises InputError when fewer
    than 3 pose pairs associate.
    """
    ref_idx, est_idx = associate_like_evo(reference, estimate, max_dt)
    if len(ref_idx) < 3:
        raise InputError(
            f"only {len(ref_idx)} poses of the estimate ({len(estimate)}) and the reference "
            f"({len(reference)}) match within {max_dt * 1000:.0f} ms; ATE needs at least 3"
        )
    p_ref = reference.positions_F3[ref_idx]
    p_est = estimate.positions_F3[est_idx]
    world_from_est, _ = umeyama(p_est, p_ref, with_scale=False)
    p_aligned = p_est @ world_from_est[:3, :3].T + world_from_est[:3, 3]
    err = np.linalg.norm(p_aligned - p_ref, axis=1)
    logger.debug("ATE over %d pairs: rmse %.4f m", len(err), float(np.sqrt(np.mean(err**2))))
    return AteResult(
        rmse_m=float(np.sqrt(np.mean(err**2))),
        mean_m=float(np.mean(err)),
        median_m=float(np.median(err)),
        max_m=float(np.max(err)),
        num_pairs=int(len(err)),
        aligned_estimate=_transform(estimate, world_from_est),
        world_from_est_44=world_from_est,
        errors_m_N=err,
    )


def relocalization_errors(
    reference: Trajectory, estimate: Trajectory, max_dt: float = DEFAULT_MAX_DT_S
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pose errors of ``estimate`` in the reference's own frame, *without* alignment.

    Pairs are associated as in :func:`ate_rmse`. Returns ``(trans_err_m_N, rot_err_deg_N)``: the
    position distance in metres and the angle of ``R_ref^T R_est`` in degrees, in pair order.
    """
    ref_idx, est_idx = associate_like_evo(reference, estimate, max_dt)
    T_ref = reference.world_from_cam_F44[ref_idx]
    T_est = estimate.world_from_cam_F44[est_idx]
    trans = np.linalg.norm(T_est[:, :3, 3] - T_ref[:, :3, 3], axis=1)
    R_delta = np.einsum("fji,fjk->fik", T_ref[:, :3, :3], T_est[:, :3, :3])
    cos = (np.trace(R_delta, axis1=1, axis2=2) - 1.0) / 2.0
    rot = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return trans, rot


def _rigid_pose_fit(T_ref_F44: np.ndarray, T_est_F44: np.ndarray, robust: bool = False) -> np.ndarray:
    """``ref_from_est`` minimising orientation (chordal) and then position offsets of the pairs.

    ``robust``: the per-axis median position offset instead of the mean (first pass, outliers in).
    """
    M = np.einsum("fij,fkj->ik", T_ref_F44[:, :3, :3], T_est_F44[:, :3, :3])  # Σ R_ref R_estᵀ
    U, _, Vt = np.linalg.svd(M)
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    T = np.eye(4)
    T[:3, :3] = R
    offsets = T_ref_F44[:, :3, 3] - T_est_F44[:, :3, 3] @ R.T
    T[:3, 3] = np.median(offsets, axis=0) if robust else np.mean(offsets, axis=0)
    return T


def pose_aligned_errors(
    reference: Trajectory,
    estimate: Trajectory,
    max_dt: float = DEFAULT_MAX_DT_S,
    inlier_trans_m: float = 0.1,
    inlier_rot_deg: float = 10.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Relocalization errors after one rigid transform between the map's frame and the reference's.

    A map's world frame is its own (the first mapped camera), so relocalized poses are compared
    with the ground truth through one ``ref_from_map`` transform fitted to the poses themselves:
    rotation = chordal mean of the orientation offsets, translation = median, then mean, position
    offset. It is fitted on all pairs, then refitted on the pairs within ``inlier_trans_m`` / ``inlier_rot_deg``
    (so failed or wild queries cannot drag it). Unlike a position-only Umeyama fit (ATE), this
    uses orientations, which a short or mostly-rotating trajectory leaves unconstrained (measured:
    a position-only fit left a constant 4° offset on a 5 s synthetic sequence whose relative
    rotations were right to 0.6°). Returns ``(trans_err_m_N, rot_err_deg_N, ref_from_map_44)``.
    """
    ref_idx, est_idx = associate_like_evo(reference, estimate, max_dt)
    if len(ref_idx) < 3:
        raise InputError(f"only {len(ref_idx)} relocalized poses match the reference; need at least 3")
    T_ref = reference.world_from_cam_F44[ref_idx]
    T_est = estimate.world_from_cam_F44[est_idx]
    T = _rigid_pose_fit(T_ref, T_est, robust=True)
    for _ in range(3):
        aligned = Trajectory(estimate.timestamps_F[est_idx], np.einsum("ij,fjk->fik", T, T_est))
        trans, rot = relocalization_errors(Trajectory(reference.timestamps_F[ref_idx], T_ref), aligned, max_dt)
        good = (trans <= inlier_trans_m) & (rot <= inlier_rot_deg)
        if good.sum() < 3:
            break
        T = _rigid_pose_fit(T_ref[good], T_est[good])
    aligned = Trajectory(estimate.timestamps_F[est_idx], np.einsum("ij,fjk->fik", T, T_est))
    trans, rot = relocalization_errors(Trajectory(reference.timestamps_F[ref_idx], T_ref), aligned, max_dt)
    return trans, rot, T


def recall(trans_err_m: np.ndarray, rot_err_deg: np.ndarray, max_trans_m: float = 0.05, max_rot_deg: float = 5.0) -> float:
    """Fraction of poses with error ≤ ``max_trans_m`` **and** ≤ ``max_rot_deg`` (default 5 cm, 5°).

    Count failed queries by passing ``inf`` (or NaN) for them: non-finite entries never count.
    Returns 0.0 for empty input.
    """
    t = np.asarray(trans_err_m, dtype=np.float64)
    r = np.asarray(rot_err_deg, dtype=np.float64)
    if t.shape != r.shape:
        raise InputError(f"recall: {t.shape} translation errors vs {r.shape} rotation errors")
    if t.size == 0:
        return 0.0
    ok = np.isfinite(t) & np.isfinite(r) & (t <= max_trans_m) & (r <= max_rot_deg)
    return float(np.mean(ok))
