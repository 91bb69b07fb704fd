"""Relocalization: RANSAC over 3-point Kabsch hypotheses, batched in torch (paper §3.3).

Given local points ``y`` (camera frame) and the map's world points ``ỹ = M(f)`` of one frame, it
draws ``H`` random triplets, solves each with Kabsch–Umeyama in one batched call, scores every
hypothesis on all points at once (no Python loop over hypotheses), keeps the largest inlier
ratio λ (residual distance < τ) and refines on the inliers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from aceslam.config import RansacConfig
from aceslam.geometry import kabsch_batched, ray_weighted_refine


@dataclass(frozen=True)
class RelocResult:
    """Outcome of relocalizing one frame.

    ``world_from_cam`` 4×4 (float64, metres); ``inlier_ratio`` λ in [0, 1]; ``inliers`` count;
    ``num_points`` scored; ``success`` is False when λ or the inlier count is below the config's
    minimum ("no pose found" is a result, not an exception).
    """

    success: bool
    world_from_cam: np.ndarray
    inlier_ratio: float
    inliers: int
    num_points: int


def _failed(num_points: int) -> RelocResult:
    return RelocResult(False, np.eye(4), 0.0, 0, num_points)


def _gen_device(generator: torch.Generator | None) -> torch.device | str:
    return generator.device if generator is not None else "cpu"


def ransac_pose(
    points_cam_N3: torch.Tensor,
    points_world_N3: torch.Tensor,
    config: RansacConfig,
    generator: torch.Generator | None = None,
    prior_world_from_cam: np.ndarray | None = None,
    extra_cam_K3: torch.Tensor | None = None,
    extra_world_K3: torch.Tensor | None = None,
) -> RelocResult:
    """Robust ``world_from_cam`` from 3D–3D correspondences (same device, float32).

    ``prior_world_from_cam`` (optional, (4, 4) or (P, 4, 4) best first) joins the random
    hypotheses, so a pose that is still the best explanation is kept rather than replaced by a
    worse random one; the first prior alone is tried first when ``prior_accept_ratio`` > 0. ``extra_*`` (optional):
    more correspondences (e.g. descriptor matches to a posed keyframe) that are sampled, scored
    and refined with the map's; λ and ``inliers`` count the map's points only, so they keep
    saying how well the map explains the frame.
    """
    n = int(points_cam_N3.shape[0])
    n_extra = 0 if extra_cam_K3 is None else int(extra_cam_K3.shape[0])
    if n + n_extra < max(3, config.min_inliers):
        return _failed(n)
    dev = points_cam_N3.device
    if n > config.max_points:
        keep = torch.randperm(n, generator=generator, device=_gen_device(generator))[: config.max_points].to(dev)
        points_cam_N3, points_world_N3 = points_cam_N3[keep], points_world_N3[keep]
        n = config.max_points
    if n_extra and extra_cam_K3 is not None and extra_world_K3 is not None:
        if n_extra > config.max_points:
            keep = torch.randperm(n_extra, generator=generator, device=_gen_device(generator))[: config.max_points].to(dev)
            extra_cam_K3, extra_world_K3 = extra_cam_K3[keep], extra_world_K3[keep]
        points_cam_N3 = torch.cat([points_cam_N3, extra_cam_K3])
        points_world_N3 = torch.cat([points_world_N3, extra_world_K3])
    thr2 = config.inlier_threshold_m**2
    priors = None
    if prior_world_from_cam is not None:
        priors = torch.as_tensor(prior_world_from_cam, dtype=points_cam_N3.dtype, device=dev).reshape(-1, 4, 4)
    if priors is not None and config.prior_accept_ratio > 0:
        prior = priors[0]
        result, ratio_all = _refined(
            prior, _inliers(prior, points_cam_N3, points_world_N3, thr2), points_cam_N3, points_world_N3, config, n
        )
        # with matches, all correspondences judge the prior (λ of a young map is low everywhere)
        if (ratio_all if n_extra else result.inlier_ratio) >= config.prior_accept_ratio:
            return result
    h = config.hypotheses
    idx = torch.randint(0, int(points_cam_N3.shape[0]), (h, 3), generator=generator, device=_gen_device(generator)).to(dev)
    T = kabsch_batched(points_cam_N3[idx], points_world_N3[idx])  # (H, 4, 4)
    if priors is not None:
        T = torch.cat([T, priors])
    # residuals of every point under every hypothesis: (H, N)
    pred = torch.einsum("hij,nj->hni", T[:, :3, :3], points_cam_N3) + T[:, None, :3, 3]
    inl = (pred - points_world_N3[None]).square().sum(-1) < thr2
    best = int(torch.argmax(inl.sum(1)))
    return _refined(T[best], inl[best], points_cam_N3, points_world_N3, config, n)[0]


def _inliers(pose_44: torch.Tensor, cam_N3: torch.Tensor, world_N3: torch.Tensor, thr2: float) -> torch.Tensor:
    return (cam_N3 @ pose_44[:3, :3].T + pose_44[:3, 3] - world_N3).square().sum(-1) < thr2


def _refined(
    pose: torch.Tensor, mask: torch.Tensor, cam_N3: torch.Tensor, world_N3: torch.Tensor, config: RansacConfig, n_map: int
) -> tuple[RelocResult, float]:
    """Kabsch on the inliers, ``refine_iterations`` times: the typed result with its success flag,
    and the inlier ratio over all correspondences. The first ``n_map`` points are the map's: λ
    and the inlier count are theirs."""
    thr2 = config.inlier_threshold_m**2
    # tighter inliers than τ in the refinement, so near-misses bias the pose less: with extra
    # (precise) correspondences moving content's, on the map's alone its coarsest predictions
    # (docs/design.md#ransac.map_refine_threshold_m)
    refine_m = config.refine_threshold_m if int(cam_N3.shape[0]) > n_map else config.map_refine_threshold_m
    refine2 = refine_m**2 if refine_m > 0 else thr2
    for _ in range(config.refine_iterations):
        if int(mask.sum()) < 3:
            break
        pose = kabsch_batched(cam_N3[mask][None], world_N3[mask][None])[0]
        mask = _inliers(pose, cam_N3, world_N3, refine2)
    if config.ray_iterations > 0 and int(mask.sum()) >= 6:
        w = _ray_weights(pose, cam_N3, world_N3, mask, n_map)[mask]
        if float(w.min()) < 0.99:  # all ≈ 1 (exact depth): Kabsch already solved this
            w = _inflated(w, config.ray_noise_inflation)
            pose = ray_weighted_refine(pose, cam_N3[mask], world_N3[mask], w, config.ray_iterations)
            mask = _inliers(pose, cam_N3, world_N3, refine2)
    if refine2 != thr2:
        mask = _inliers(pose, cam_N3, world_N3, thr2)  # λ is always counted at τ
    total = int(cam_N3.shape[0])
    count_all = int(mask.sum())
    count = int(mask[:n_map].sum())
    ratio = count / max(n_map, 1)
    pose_np = pose.double().cpu().numpy()
    # success on all correspondences: the extra ones may carry a frame the map cannot yet explain
    ok = count_all >= config.min_inliers and count_all / total >= config.min_inlier_ratio and bool(np.isfinite(pose_np).all())
    return RelocResult(ok, pose_np, ratio, count, n_map), count_all / total


def _inflated(w_N: torch.Tensor, inflation: float) -> torch.Tensor:
    """Weights ``σ_across² / (σ_across² + c·k²d⁴)`` from the fitted ``σ_across² / (σ_across² + k²d⁴)``:
    the depth term counted ``c`` = ``inflation`` times (its error is a fixed pattern, not only
    the scatter the fit sees)."""
    if inflation == 1.0:
        return w_N
    return (1.0 / (1.0 + inflation * (1.0 / w_N - 1.0))).clamp_min(1e-3)


def _ray_weights(
    pose: torch.Tensor, cam_N3: torch.Tensor, world_N3: torch.Tensor, mask: torch.Tensor, n_map: int
) -> torch.Tensor:
    """(N,) weight of each residual along its viewing ray relative to across it, from a noise
    model fitted to this frame's inliers: ``σ_along² = σ_across² + k² d⁴`` (depth noise grows with
    the square of the distance ``d``), weight ``σ_across² / σ_along²`` in [0.02, 1].

    Fitted on the tracking-match inliers when there are 30 or more (their world points come from
    another frame's depth, so they carry the sensor's noise; the map's predictions are smoother),
    else on all inliers. Exact depth (synthetic scenes) fits ``k ≈ 0``: weights ≈ 1, plain Kabsch.
    """
    sel = mask.clone()
    sel[:n_map] = False
    if int(sel.sum()) < 30:
        sel = mask
    e = cam_N3 @ pose[:3, :3].T + pose[:3, 3] - world_N3
    ray = (cam_N3 / cam_N3.norm(dim=1, keepdim=True).clamp_min(1e-9)) @ pose[:3, :3].T
    along2 = (e * ray).sum(-1).square()
    across2 = (e.square().sum(-1) - along2) / 2  # per lateral axis
    d4 = cam_N3.norm(dim=1).pow(4)
    s_across = across2[sel].mean()
    k2 = (((along2[sel] - s_across) * d4[sel]).sum() / d4[sel].square().sum().clamp_min(1e-12)).clamp_min(0)
    return (s_across / (s_across + k2 * d4).clamp_min(1e-12)).clamp(0.02, 1.0)
