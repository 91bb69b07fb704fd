"""Keyframe pose graph: drift removed from the keyframe poses before the map's final refit.

Tracking chains each frame to its recent keyframes, so its errors add up (drift); the map learns
the drifted poses and relocalizes new views against them. The keyframes of a room see the same
places again and again: 3D–3D matches of their tracking keypoints (depth on both sides) give
relative poses between keyframes far apart in time, which tracking never compared. This module
builds those edges (sequential ones to the previous keyframes, loop ones to older keyframes whose
pose is near; each RANSAC fit refined on its inliers' reprojection error), solves the pose graph
with GTSAM (Levenberg–Marquardt, a Huber kernel on each edge so a wrong edge cannot pull the
graph), the first keyframe fixed, and moves the keyframes to the solution.
:meth:`~aceslam.slam.mapper.Mapper.finalize` then refits the map on the corrected poses.

Edges are computed once per pair and kept (:meth:`PoseGraphBackend.cached_edge`): the live graph
of :mod:`aceslam.slam.drift` builds them while the stream runs, and the graph after the last frame
adds only the pairs it has not tried. A live graph that takes the 3D–3D fits alone (real time) leaves
their refinement on pixels to the graph after the last frame, from the kept matches.

GTSAM rather than pypose (docs/design.md#backend): a maintained factor-graph library whose
``Pose3`` graph with robust noise models is exactly this problem, solved in milliseconds for a
few hundred keyframes on the CPU, with no autograd graph to build.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np
import torch

from aceslam.config import BackendConfig, RansacConfig
from aceslam.features.matching import mutual_matches
from aceslam.geometry import inverse_depth_spread, reprojection_refine
from aceslam.reloc.ransac import ransac_pose
from aceslam.slam.depth_calibration import DepthFit, fit_depth_correction
from aceslam.slam.frames import Keyframe

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Edge:
    """A relative pose between keyframes ``i`` < ``j``: ``i_from_j`` (4×4, metres) from ``inliers`` matches;
    ``points_j_M3`` / ``points_i_M3``: the matched keypoints (each keyframe's camera frame, metres),
    which calibrate the depth (:mod:`aceslam.slam.depth_calibration`); None for tracking's edges."""

    i: int
    j: int
    i_from_j: np.ndarray
    inliers: int
    points_j_M3: np.ndarray | None = None
    points_i_M3: np.ndarray | None = None


@dataclass(frozen=True)
class BackendResult:
    """What the pose graph did: edges used (sequential / loop), the largest keyframe move (m),
    and the graph error before and after (GTSAM's robust cost)."""

    sequential_edges: int
    loop_edges: int
    max_move_m: float
    error_before: float
    error_after: float
    depth: DepthFit | None = None  # the depth's fixed pattern found and corrected (None: not fitted)


def _static_keypoints(kf: Keyframe) -> tuple[torch.Tensor, torch.Tensor] | None:
    """Descriptors ``(K, D)`` and camera points ``(K, 3)`` of a keyframe's tracking keypoints not on moving content."""
    f = kf.features
    if f.track_descriptors_KD is None or f.track_points_K3 is None:
        return None
    if kf.moving_K is None:
        return f.track_descriptors_KD, f.track_points_K3
    keep = ~kf.moving_K
    return f.track_descriptors_KD[keep], f.track_points_K3[keep]


class PoseGraphBackend:
    """Builds keyframe edges from tracking-keypoint matches and corrects the poses with GTSAM."""

    def __init__(self, config: BackendConfig, ransac: RansacConfig, min_similarity: float, seed: int) -> None:
        """``ransac``: tracking's (its ray-weighted refinement: depth noise grows along the ray), with
        the edge thresholds of ``config``; ``min_similarity``: descriptor matches as tracking takes them."""
        self.config = config
        self.min_similarity = min_similarity
        self.generator = torch.Generator().manual_seed(seed + 2)
        self.ransac = replace(
            ransac,
            hypotheses=128,
            inlier_threshold_m=config.inlier_threshold_m,
            refine_iterations=3,
            min_inliers=config.min_inliers,
            min_inlier_ratio=config.min_inlier_ratio,
        )
        # every pair tried, its 3D–3D edge or None, and the refined edges asked for: keyframes are
        # only appended, so an index names one keyframe for the whole run, and the graph after the
        # last frame reuses the live graph's edges
        self._edges: dict[tuple[int, int], Edge | None] = {}
        self._refined: dict[tuple[int, int], Edge] = {}

    def edge(self, keyframes: list[Keyframe], i: int, j: int, refine: bool = True) -> Edge | None:
        """The relative pose of keyframes ``i`` and ``j`` from their keypoint matches, or None;
        ``refine``: on the reprojection error (else the 3D–3D fit)."""
        rel = self._matched(keyframes[i], keyframes[j])
        if rel is None:
            return None
        fit = Edge(i, j, *rel)
        return self._refined_edge(fit) if refine else fit

    def relative(self, older: Keyframe, newer: Keyframe, refine: bool = True) -> tuple[np.ndarray, int] | None:
        """``older_from_newer`` (4×4, metres) and its inlier count from the two frames' static
        tracking-keypoint matches (3D–3D; ``refine``: then on their reprojection error), or None when too few agree."""
        e = self.edge([older, newer], 0, 1, refine)
        return None if e is None else (e.i_from_j, e.inliers)

    def _matched(self, older: Keyframe, newer: Keyframe) -> tuple[np.ndarray, int, np.ndarray, np.ndarray] | None:
        """The 3D–3D fit ``older_from_newer`` and its inlier count, with the matched points of
        ``newer`` and ``older`` (float64, ``(M, 3)``), or None when too few agree."""
        kp_i, kp_j = _static_keypoints(older), _static_keypoints(newer)
        if kp_i is None or kp_j is None:
            return None
        in_j, in_i = mutual_matches(kp_j[0], kp_i[0], self.min_similarity)
        if len(in_j) < self.config.min_inliers:
            return None
        # j's points mapped into i's camera: the "world" of this RANSAC is keyframe i's camera
        pts_j, pts_i = kp_j[1][in_j], kp_i[1][in_i]
        r = ransac_pose(pts_j, pts_i, self.ransac, self.generator)
        if not r.success:
            return None
        pj, pi = pts_j.double().cpu().numpy(), pts_i.double().cpu().numpy()
        return r.world_from_cam, r.inliers, pj, pi

    def _refined_edge(self, fit: Edge) -> Edge:
        """``fit`` (a 3D–3D edge, its matches kept) refined on pixels: :meth:`_reprojection_refined`."""
        assert fit.points_j_M3 is not None and fit.points_i_M3 is not None  # every fitted edge keeps them
        return replace(fit, i_from_j=self._reprojection_refined(fit.i_from_j, fit.points_j_M3, fit.points_i_M3))

    def _reprojection_refined(self, i_from_j: np.ndarray, pj: np.ndarray, pi: np.ndarray) -> np.ndarray:
        """``i_from_j`` refined on the reprojection error of its 3D inliers (docs/design.md#backend.edge_refine_iterations):
        a sensor's pixel is more trustworthy than the depth behind it, most of all at a distance;
        where the two views' depths agree as no sensor's do (rendered depth), the 3D–3D fit stays."""
        cfg = self.config
        if cfg.edge_refine_iterations == 0:
            return i_from_j
        inlier = np.linalg.norm(pj @ i_from_j[:3, :3].T + i_from_j[:3, 3] - pi, axis=1) < cfg.inlier_threshold_m
        pj, pi = pj[inlier], pi[inlier]
        if len(pj) < 6:  # RANSAC counted its inliers otherwise (ray-weighted); too few to refine on
            return i_from_j
        refined = reprojection_refine(i_from_j, pj, pi, cfg.edge_depth_baseline_m, cfg.edge_refine_iterations)
        return i_from_j if inverse_depth_spread(refined, pj, pi) < cfg.edge_exact_depth_per_m else refined

    def candidates(self, keyframes: list[Keyframe]) -> list[tuple[int, int, bool]]:
        """Pairs ``(i, j, is_loop)``: each keyframe with its previous ``sequential`` keyframes, and
        with up to ``loop_candidates`` older ones whose camera is near (position and viewing direction)."""
        poses = np.stack([kf.world_from_cam for kf in keyframes])
        return [pair for j in range(1, len(keyframes)) for pair in self.pairs_of(poses, j)]

    def pairs_of(
        self, poses_K44: np.ndarray, j: int, sequential: int | None = None, loop_candidates: int | None = None
    ) -> list[tuple[int, int, bool]]:
        """The candidate pairs ``(i, j, is_loop)`` of keyframe ``j`` with older keyframes ``i``, given
        the poses ``(K, 4, 4)`` of keyframes ``0..K-1`` (K > j; see :meth:`candidates`);
        ``sequential`` / ``loop_candidates``: other counts than the config's (the live graph's)."""
        cfg = self.config
        n_seq = cfg.sequential if sequential is None else sequential
        n_loop = cfg.loop_candidates if loop_candidates is None else loop_candidates
        first_seq = max(0, j - n_seq)
        pairs = [(i, j, False) for i in range(first_seq, j)]
        if n_loop == 0 or first_seq == 0:
            return pairs
        centres, axes = poses_K44[:, :3, 3], poses_K44[:, :3, 2]
        cos_max = np.cos(np.radians(cfg.loop_max_angle_deg))
        dist = np.linalg.norm(centres[:first_seq] - centres[j], axis=1)
        near = np.flatnonzero((dist < cfg.loop_max_distance_m) & (axes[:first_seq] @ axes[j] > cos_max))
        if len(near) > n_loop:  # spread over time, not the nearest cluster only
            near = near[np.linspace(0, len(near) - 1, n_loop).round().astype(int)]
        return pairs + [(int(i), j, True) for i in near]

    def cached_edge(self, keyframes: list[Keyframe], i: int, j: int, refine: bool = True) -> Edge | None:
        """:meth:`edge`, its matches fitted once per pair and refined once when asked."""
        key = (i, j)
        if key not in self._edges:
            self._edges[key] = self.edge(keyframes, i, j, refine=False)
        raw = self._edges[key]
        if not refine or raw is None:
            return raw
        if key not in self._refined:
            self._refined[key] = self._refined_edge(raw)
        return self._refined[key]

    def export_edges(self) -> tuple[dict[tuple[int, int], Edge | None], dict[tuple[int, int], Edge]]:
        """The edge cache (pairs tried: their 3D–3D edge or None; the refined edges), e.g. to hand
        over from the live graph's process."""
        return dict(self._edges), dict(self._refined)

    def import_edges(self, cache: tuple[dict[tuple[int, int], Edge | None], dict[tuple[int, int], Edge]]) -> None:
        """Take another backend's :meth:`export_edges` over the same keyframes into this cache."""
        self._edges.update(cache[0])
        self._refined.update(cache[1])

    def optimize(self, keyframes: list[Keyframe]) -> BackendResult | None:
        """Correct ``keyframes``' poses in place (the first stays); None when there is no graph to solve."""
        if len(keyframes) < 3:
            return None
        edges: list[tuple[Edge, bool]] = []
        for i, j, is_loop in self.candidates(keyframes):
            e = self.cached_edge(keyframes, i, j)
            if e is not None:
                edges.append((e, is_loop))
        if not any(is_loop for _, is_loop in edges):
            log.info("pose graph: no loop edge among %d keyframes; poses left as tracked", len(keyframes))
            return None
        tracked = [kf.world_from_cam for kf in keyframes]
        solved, before, after = self.solve(tracked, [e for e, _ in edges])
        depth = None
        for _ in range(self.config.depth_calibration_rounds):  # each round fits what the last one left
            fit = self._calibrate_depth(keyframes, [e for e, _ in edges], solved)
            if fit is None:
                break
            depth = fit if depth is None else depth.then(fit)
            edges = [(e, loop) for e, loop in ((self.cached_edge(keyframes, e.i, e.j), loop) for e, loop in edges) if e]
            solved, _, after = self.solve(solved, [e for e, _ in edges])
        moves = [float(np.linalg.norm(p[:3, 3] - t[:3, 3])) for p, t in zip(solved, tracked)]
        for p, kf in zip(solved, keyframes):
            kf.world_from_cam = p
        result = BackendResult(
            sequential_edges=sum(not loop for _, loop in edges),
            loop_edges=sum(loop for _, loop in edges),
            max_move_m=max(moves),
            error_before=before,
            error_after=after,
            depth=depth,
        )
        log.info("pose graph: %s", result)
        return result

    def _calibrate_depth(self, keyframes: list[Keyframe], edges: list[Edge], solved: list[np.ndarray]) -> DepthFit | None:
        """Fit the depth's fixed pattern from ``edges``' matches at the ``solved`` poses and correct
        every keyframe's camera points with it (docs/design.md#backend.depth_calibration); the
        edge cache is emptied so the edges are fitted again. None when too little to fit on, or
        when the views' depths already agree as rendered depth does."""
        cfg = self.config
        matches = [(e.i, e.j, e.points_j_M3, e.points_i_M3) for e in edges if e.points_j_M3 is not None]
        fit = fit_depth_correction(matches, solved, cfg.depth_calibration_threshold_m, cfg.depth_calibration_min_points)  # type: ignore[arg-type]
        if fit is None or fit.sigma_before_per_m < cfg.edge_exact_depth_per_m:
            return None  # rendered depth has no sensor's pattern: a fit would only absorb pose error
        for kf in keyframes:
            kf.features = fit.correction.applied_to(kf.features)
        self._edges.clear()
        self._refined.clear()
        return fit

    def solve(
        self, initial: list[np.ndarray], edges: list[Edge], weak: list[Edge] | None = None, weak_scale: float = 1.0
    ) -> tuple[list[np.ndarray], float, float]:
        """The graph of ``edges`` over poses starting at ``initial`` (4×4 each; the first fixed):
        the solved poses and the robust graph error before and after. ``weak``: more edges, their
        noise ``weak_scale`` times the config's (e.g. tracking's relative poses)."""
        import gtsam  # imported here: only the backend needs it

        cfg = self.config
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        for k, pose in enumerate(initial):
            values.insert(k, gtsam.Pose3(pose))
        graph.add(gtsam.NonlinearEqualityPose3(0, gtsam.Pose3(initial[0])))  # the world frame
        sigmas = np.array([np.radians(cfg.sigma_rot_deg)] * 3 + [cfg.sigma_trans_m] * 3)
        noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(1.345), gtsam.noiseModel.Diagonal.Sigmas(sigmas)
        )
        for e in edges:
            graph.add(gtsam.BetweenFactorPose3(e.i, e.j, gtsam.Pose3(e.i_from_j), noise))
        if weak:
            weak_noise = gtsam.noiseModel.Robust.Create(
                gtsam.noiseModel.mEstimator.Huber.Create(1.345), gtsam.noiseModel.Diagonal.Sigmas(weak_scale * sigmas)
            )
            for e in weak:
                graph.add(gtsam.BetweenFactorPose3(e.i, e.j, gtsam.Pose3(e.i_from_j), weak_noise))
        before = graph.error(values)
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(50)
        solution = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        after = graph.error(solution)
        return [solution.atPose3(k).matrix() for k in range(len(initial))], float(before), float(after)
