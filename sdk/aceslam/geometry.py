"""Rigid-body geometry: quaternions, rigid transforms, Kabsch–Umeyama (numpy and batched torch).

All poses are ``world_from_cam`` style 4×4 matrices: ``p_world = T[:3, :3] @ p_cam + T[:3, 3]``.
Quaternions are scalar-last ``(qx, qy, qz, qw)`` as in the TUM format.

The numpy basics (quaternion ↔ matrix, make / invert / apply a pose, unprojection, the descriptor
cell grid) live in the light client's :mod:`aceslam_client.geometry`, shared with the server, and
are re-exported here; this module adds what needs more (SO(3) log/exp, Umeyama, torch).
"""

from __future__ import annotations

import numpy as np
import torch

from aceslam_client.geometry import (
    cell_centres,
    invert_pose,
    make_pose,
    matrix_to_quat_xyzw,
    quat_xyzw_to_matrix,
    transform_points,
    unproject,
)

__all__ = [
    "cell_centres",
    "extrapolate_pose",
    "invert_pose",
    "kabsch_batched",
    "make_pose",
    "matrix_to_quat_xyzw",
    "quat_xyzw_to_matrix",
    "ray_weighted_refine",
    "rotation_angle_deg",
    "rotation_exp",
    "rotation_log",
    "transform_points",
    "umeyama",
    "unproject",
]


def rotation_angle_deg(R_33: np.ndarray) -> float:
    """Angle of a rotation matrix in degrees."""
    c = (np.trace(R_33) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def rotation_log(R_33: np.ndarray) -> np.ndarray:
    """Axis-angle vector (radians) of a rotation matrix."""
    angle = np.arccos(np.clip((np.trace(R_33) - 1.0) / 2.0, -1.0, 1.0))
    w = np.array([R_33[2, 1] - R_33[1, 2], R_33[0, 2] - R_33[2, 0], R_33[1, 0] - R_33[0, 1]])
    if angle < 1e-8:
        return w / 2.0
    if np.pi - angle < 1e-4:  # near 180°: the antisymmetric part vanishes; axis from R + I
        B = (R_33 + np.eye(3)) / 2.0
        axis = B[:, int(np.argmax(np.diag(B)))]
        return angle * axis / np.linalg.norm(axis)
    return angle * w / (2.0 * np.sin(angle))


def rotation_exp(w_3: np.ndarray) -> np.ndarray:
    """Rotation matrix of an axis-angle vector (Rodrigues)."""
    angle = float(np.linalg.norm(w_3))
    if angle < 1e-12:
        return np.eye(3)
    k = w_3 / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def extrapolate_pose(prev_world_from_cam: np.ndarray, last_world_from_cam: np.ndarray, ratio: float) -> np.ndarray:
    """Constant-velocity prediction: ``last`` moved on by ``ratio`` times the motion from ``prev``
    to ``last``, expressed in ``last``'s camera frame (rotation vector and translation scaled)."""
    delta = invert_pose(prev_world_from_cam) @ last_world_from_cam  # cam_prev_from_cam_last
    step = make_pose(rotation_exp(ratio * rotation_log(delta[:3, :3])), ratio * delta[:3, 3])
    return last_world_from_cam @ step


def umeyama(src_N3: np.ndarray, dst_N3: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, float]:
    """Least-squares similarity/rigid transform ``T`` with ``dst ≈ s R src + t`` (Umeyama 1991).

    Returns ``(T_44, scale)``; ``scale`` is 1 when ``with_scale`` is False.
    """
    src = np.asarray(src_N3, dtype=np.float64)
    dst = np.asarray(dst_N3, dtype=np.float64)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    scale = 1.0
    if with_scale:
        var_s = (xs**2).sum() / len(src)
        scale = float(np.trace(np.diag(D) @ S) / var_s)
    t = mu_d - scale * R @ mu_s
    return make_pose(R, t), scale


def kabsch_batched(src_BN3: torch.Tensor, dst_BN3: torch.Tensor, weights_BN: torch.Tensor | None = None) -> torch.Tensor:
    """Batched weighted Kabsch: rigid ``T_B44`` minimising ``Σ w ||R src + t - dst||²`` per batch.

    ``src`` are points in the source frame (e.g. camera), ``dst`` in the target frame (world), so
    the result is ``target_from_source``. Works on any device; reflections are corrected.
    """
    if weights_BN is None:
        weights_BN = torch.ones(src_BN3.shape[:2], dtype=src_BN3.dtype, device=src_BN3.device)
    w = weights_BN / weights_BN.sum(dim=1, keepdim=True).clamp_min(1e-12)
    mu_s = (w[..., None] * src_BN3).sum(1)
    mu_d = (w[..., None] * dst_BN3).sum(1)
    xs = src_BN3 - mu_s[:, None]
    xd = dst_BN3 - mu_d[:, None]
    cov_B33 = torch.einsum("bn,bni,bnj->bij", w, xd, xs)
    U, _, Vh = torch.linalg.svd(cov_B33)
    det = torch.det(U @ Vh)
    S = torch.ones(len(det), 3, dtype=src_BN3.dtype, device=src_BN3.device)
    S[:, 2] = torch.sign(det) + (det == 0).to(det.dtype)
    R = U @ (S[..., None] * Vh)
    t = mu_d - torch.einsum("bij,bj->bi", R, mu_s)
    T = torch.zeros(len(R), 4, 4, dtype=src_BN3.dtype, device=src_BN3.device)
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    T[:, 3, 3] = 1
    return T


def _skew_N33(v_N3: torch.Tensor) -> torch.Tensor:
    z = torch.zeros_like(v_N3[:, 0])
    return torch.stack(
        [
            torch.stack([z, -v_N3[:, 2], v_N3[:, 1]], -1),
            torch.stack([v_N3[:, 2], z, -v_N3[:, 0]], -1),
            torch.stack([-v_N3[:, 1], v_N3[:, 0], z], -1),
        ],
        -2,
    )


def _so3_exp_torch(w_3: torch.Tensor) -> torch.Tensor:
    angle = torch.linalg.norm(w_3)
    if float(angle) < 1e-12:
        return torch.eye(3, dtype=w_3.dtype, device=w_3.device)
    K = _skew_N33((w_3 / angle)[None])[0]
    return torch.eye(3, dtype=w_3.dtype, device=w_3.device) + torch.sin(angle) * K + (1 - torch.cos(angle)) * (K @ K)


def ray_weighted_refine(
    world_from_cam_44: torch.Tensor,
    cam_N3: torch.Tensor,
    world_N3: torch.Tensor,
    depth_weight: float | torch.Tensor,
    iterations: int,
) -> torch.Tensor:
    """Gauss–Newton on ``Σ eᵀ W e`` with ``e = R cam + t − world`` and ``W = I − (1 − w) u uᵀ``,
    ``u`` the viewing ray of the camera point (in world axes), ``w = depth_weight`` in (0, 1]
    (a float, or (N,) per point).

    The residual along the ray (the depth sensor's error, which grows with distance) counts
    ``w`` times the residual across it (the pixel's, small and known). Plain Kabsch (w = 1)
    weighs both alike, so in a far scene a small rotation and an opposite sideways translation
    trade off almost freely. Returns the refined ``world_from_cam`` (4, 4), dtype of the input;
    the input itself when the system is degenerate.
    """
    dt = world_from_cam_44.dtype
    T = world_from_cam_44.double()
    R, t = T[:3, :3].clone(), T[:3, 3].clone()
    p, X = cam_N3.double(), world_N3.double()
    u = p / torch.linalg.norm(p, dim=1, keepdim=True).clamp_min(1e-9)
    c = (1.0 - torch.as_tensor(depth_weight, dtype=torch.float64, device=p.device)).expand(len(p))[:, None]
    eye = torch.eye(3, dtype=torch.float64, device=p.device)
    for _ in range(iterations):
        # normal equations of J = [-[q]x, I] and W = I - c u u^T in closed form (v = u x q):
        # H_rr = sum(|q|^2 I - q q^T) - sum(c v v^T), H_rt = [sum q]x + sum(c v u^T), H_tt = N I - sum(c u u^T)
        q = p @ R.T
        uw = u @ R.T
        e = q + t - X
        We = e - c * uw * (uw * e).sum(-1, keepdim=True)
        v = torch.linalg.cross(uw, q)
        cv, cu = c * v, c * uw
        H = torch.empty(6, 6, dtype=torch.float64, device=p.device)
        H[:3, :3] = (q * q).sum() * eye - q.T @ q - cv.T @ v
        H[:3, 3:] = _skew_N33(q.sum(0)[None])[0] + cv.T @ uw
        H[3:, :3] = H[:3, 3:].T
        H[3:, 3:] = len(q) * eye - cu.T @ uw
        g = torch.cat([torch.linalg.cross(q, We).sum(0), We.sum(0)])
        try:
            delta = -torch.linalg.solve(H, g)
        except RuntimeError:  # singular: too few or collinear points
            break
        if not bool(torch.isfinite(delta).all()):
            break
        R, t = _so3_exp_torch(delta[:3]) @ R, t + delta[3:]
    out = torch.eye(4, dtype=torch.float64, device=p.device)
    out[:3, :3], out[:3, 3] = R, t
    return out.to(dt)


def _skew_np(v_N3: np.ndarray) -> np.ndarray:
    return _skew_N33(torch.from_numpy(np.ascontiguousarray(v_N3))).numpy()


def _projection_rows(
    X_N3: np.ndarray, dX_N36: np.ndarray, seen_N3: np.ndarray, baseline_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Residuals and Jacobians of points ``X`` (camera frame, d/dξ ``dX``) against the camera's
    own points ``seen``: normalized image offset (2 per point) and, for ``baseline_m`` > 0, the
    inverse-depth offset times ``baseline_m`` (1 per point)."""
    z = X_N3[:, 2]
    J = np.zeros((len(X_N3), 3, 3))
    J[:, 0, 0] = J[:, 1, 1] = 1 / z
    J[:, 0, 2] = -X_N3[:, 0] / z**2
    J[:, 1, 2] = -X_N3[:, 1] / z**2
    J[:, 2, 2] = -baseline_m / z**2
    r = np.concatenate(
        [X_N3[:, :2] / z[:, None] - seen_N3[:, :2] / seen_N3[:, 2:3], (baseline_m / z - baseline_m / seen_N3[:, 2])[:, None]], 1
    )
    rows = 3 if baseline_m > 0 else 2
    return r[:, :rows].reshape(-1), (J[:, :rows] @ dX_N36).reshape(-1, 6)


def reprojection_refine(
    b_from_a_44: np.ndarray,
    a_N3: np.ndarray,
    b_N3: np.ndarray,
    depth_baseline_m: float,
    iterations: int,
    huber: float = 0.004,
) -> np.ndarray:
    """Gauss–Newton (Huber IRLS) on the reprojection error of matched camera points of two RGB-D
    frames, both ways: ``a``'s points (its camera frame, metres, ``(N, 3)``) projected into ``b``
    against ``b``'s own rays, and ``b``'s into ``a``; normalized image units (pixels / focal), so a
    far point's depth noise does not outweigh its pixel. ``depth_baseline_m`` > 0 adds each side's
    inverse-depth error times it, as a stereo camera of that baseline would (0 = depth only
    through the points being projected). ``huber``: the kernel's width, normalized units.

    Returns the refined ``b_from_a`` (4, 4) float64; the input when the system is degenerate.
    """
    T = np.asarray(b_from_a_44, np.float64).copy()
    a, b = np.asarray(a_N3, np.float64), np.asarray(b_N3, np.float64)
    eye = np.broadcast_to(np.eye(3), (len(a), 3, 3))
    for _ in range(iterations):
        R, t = T[:3, :3], T[:3, 3]
        # update T <- (exp(w), tau) T: a's points X = R a + t move by -[X]x w + tau; b's points
        # seen from a, Y = R^T (b - t), by R^T ([b]x w - tau)
        X = a @ R.T + t
        Y = (b - t) @ R
        ok = (X[:, 2] > 1e-3) & (Y[:, 2] > 1e-3)
        if ok.sum() < 3:
            break
        r_x, J_x = _projection_rows(X[ok], np.concatenate([-_skew_np(X[ok]), eye[ok]], 2), b[ok], depth_baseline_m)
        dY = R.T[None] @ np.concatenate([_skew_np(b[ok]), -eye[ok]], 2)
        r_y, J_y = _projection_rows(Y[ok], dY, a[ok], depth_baseline_m)
        r, J = np.concatenate([r_x, r_y]), np.concatenate([J_x, J_y])
        w = huber / np.maximum(np.abs(r), huber)
        H = J.T @ (J * w[:, None])
        try:
            delta = -np.linalg.solve(H, J.T @ (w * r))
        except np.linalg.LinAlgError:  # singular: too few or collinear points
            break
        if not np.isfinite(delta).all():
            break
        Q = _so3_exp_torch(torch.from_numpy(delta[:3])).numpy()
        T[:3, :3], T[:3, 3] = Q @ R, Q @ t + delta[3:]
        if np.linalg.norm(delta) < 1e-10:
            break
    return T


def inverse_depth_residuals(R, t, a_N3: np.ndarray, b_N3: np.ndarray) -> np.ndarray:
    """Each matched point's inverse depth carried into the other camera minus the inverse depth
    that camera measured there (1/m), ``a`` into ``b`` then ``b`` into ``a``, ``(2N,)``; ``R``, ``t``:
    ``b_from_a``'s rotation ``(3, 3)`` and translation ``(3,)``, or one per match ``(N, 3, 3)`` / ``(N, 3)``."""
    X = (R @ a_N3[..., None])[..., 0] + t
    Y = (np.swapaxes(R, -1, -2) @ (b_N3 - t)[..., None])[..., 0]
    return np.concatenate([1 / X[:, 2] - 1 / b_N3[:, 2], 1 / Y[:, 2] - 1 / a_N3[:, 2]])


def inverse_depth_spread(b_from_a_44: np.ndarray, a_N3: np.ndarray, b_N3: np.ndarray) -> float:
    """How well two RGB-D views' depths agree under ``b_from_a``: 1.4826 × the median absolute
    :func:`inverse_depth_residuals` (a robust sigma, 1/m); points ``(N, 3)`` metres."""
    diff = inverse_depth_residuals(b_from_a_44[:3, :3], b_from_a_44[:3, 3], a_N3, b_N3)
    return float(1.4826 * np.median(np.abs(diff[np.isfinite(diff)])))
