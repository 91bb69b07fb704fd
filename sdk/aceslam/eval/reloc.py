"""Relocalization recall against ground truth, judged the way a user meets the map.

A map's world frame is its own (its first camera). Query poses are compared with the ground truth
through ONE rigid ``ref_from_map`` transform fitted on the map's keyframe trajectory, never on the
query results themselves (a fit on the results would forgive a map that is consistently off).
Failed queries count as misses; a returned pose off by more than ``WRONG_TRANS_M`` / ``WRONG_ROT_DEG``
is a *wrong* pose (the worst outcome for an AR app: content anchored in the wrong place).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aceslam.errors import InputError
from aceslam.eval.ate import DEFAULT_MAX_DT_S, pose_aligned_errors, recall
from aceslam.geometry import invert_pose, rotation_angle_deg
from aceslam.io.trajectory import Trajectory

#: a returned pose further off than this is wrong, not merely inaccurate
WRONG_TRANS_M = 0.25
WRONG_ROT_DEG = 10.0


@dataclass(frozen=True)
class QueryOutcome:
    """One query: its timestamp (s), whether a pose was returned, the pose (``world_from_cam`` in
    the map's frame, 4×4) with its inlier count and ratio λ, and the seconds it took."""

    timestamp: float
    success: bool
    world_from_cam: np.ndarray
    inliers: int
    inlier_ratio: float
    seconds: float


@dataclass(frozen=True)
class RelocEvaluation:
    """Per-query errors (``inf`` for failed queries; metres, degrees) and their summary.

    ``wrong``: returned poses off by more than 25 cm or 10°. ``no_ground_truth``: queries whose
    timestamp has no ground-truth pose within ``max_dt`` (left out of every rate).
    """

    trans_err_m_Q: np.ndarray
    rot_err_deg_Q: np.ndarray
    returned_Q: np.ndarray
    ref_from_map_44: np.ndarray
    no_ground_truth: int

    @property
    def queries(self) -> int:
        return int(len(self.trans_err_m_Q))

    def recall(self, max_trans_m: float, max_rot_deg: float) -> float:
        return recall(self.trans_err_m_Q, self.rot_err_deg_Q, max_trans_m, max_rot_deg)

    @property
    def wrong_Q(self) -> np.ndarray:
        return self.returned_Q & ((self.trans_err_m_Q > WRONG_TRANS_M) | (self.rot_err_deg_Q > WRONG_ROT_DEG))

    def summary(self) -> dict[str, float | int | None]:
        """Recall at 5 cm / 5° and 10 cm / 10°, median errors (failures count as infinite), counts."""
        te, re = self.trans_err_m_Q, self.rot_err_deg_Q
        returned = int(self.returned_Q.sum())
        return {
            "queries": self.queries,
            "returned": returned,
            "recall_5cm_5deg": self.recall(0.05, 5.0),
            "recall_10cm_10deg": self.recall(0.10, 10.0),
            "median_trans_err_m": float(np.median(te)) if te.size else None,
            "median_rot_err_deg": float(np.median(re)) if re.size else None,
            "wrong_returned": int(self.wrong_Q.sum()),
            "precision_25cm_10deg": float(1.0 - self.wrong_Q.sum() / returned) if returned else None,
            "no_ground_truth": self.no_ground_truth,
        }


def map_to_reference(reference: Trajectory, keyframes: Trajectory, max_dt: float = DEFAULT_MAX_DT_S) -> np.ndarray:
    """``ref_from_map`` (4×4) fitted on the map's keyframe poses against the reference (the
    orientation-and-position fit of :func:`~aceslam.eval.ate.pose_aligned_errors`, outliers refitted out)."""
    if len(keyframes) < 3:
        raise InputError(f"the map's keyframe trajectory has {len(keyframes)} poses; the alignment needs at least 3")
    return pose_aligned_errors(reference, keyframes, max_dt)[2]


def evaluate_queries(
    reference: Trajectory, ref_from_map_44: np.ndarray, outcomes: list[QueryOutcome], max_dt: float = DEFAULT_MAX_DT_S
) -> RelocEvaluation:
    """Errors of each query's pose after ``ref_from_map_44`` (failed queries: ``inf``)."""
    te, re, returned = [], [], []
    no_gt = 0
    for q in outcomes:
        ref = reference.pose_near(q.timestamp, max_dt)
        if ref is None:
            no_gt += 1
            continue
        returned.append(q.success)
        if not q.success:
            te.append(np.inf)
            re.append(np.inf)
            continue
        d = invert_pose(ref) @ ref_from_map_44 @ q.world_from_cam
        te.append(float(np.linalg.norm(d[:3, 3])))
        re.append(rotation_angle_deg(d[:3, :3]))
    return RelocEvaluation(
        trans_err_m_Q=np.asarray(te, np.float64),
        rot_err_deg_Q=np.asarray(re, np.float64),
        returned_Q=np.asarray(returned, bool),
        ref_from_map_44=ref_from_map_44,
        no_ground_truth=no_gt,
    )
