"""Does a sequence's depth carry a fixed error pattern that a 3D–3D fit reads as rotation?

Independent of our SLAM. For frame pairs ``gap`` frames apart, ORB matches are lifted with each
frame's own depth. With the ground-truth relative motion it prints, per image column band, the
median disagreement of the two depths of the same point (a fixed pattern shows as a trend over
the columns). Then it estimates each pair's relative rotation from the same matches: PnP (pixels
of one frame, depth of the other), 3D–3D Kabsch, and Kabsch refined with the along-ray residual
weighted ``w`` (``aceslam.geometry.ray_weighted_refine``), and prints each one's rotation angle as
a ratio of the ground truth's (1.00 = right). This is the measurement behind
``RansacConfig.ray_noise_inflation``.

    python benchmarks/depth_rotation_check.py --tum ../shared/data/bonn_crowd_head --gap 30
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from aceslam.errors import AceSlamError  # noqa: E402
from aceslam.geometry import invert_pose, kabsch_batched, ray_weighted_refine, rotation_angle_deg  # noqa: E402
from aceslam.io.tum import TumSequence  # noqa: E402
from gt_frame_check import relative_motion  # noqa: E402  (PnP-RANSAC of a frame pair)

WEIGHTS = (0.3, 0.1, 0.03, 0.01)


def _matches(seq: TumSequence, i: int, j: int, orb, matcher) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """ORB matches of frames i and j with valid depth in both: (pixels_i, pixels_j, points_i, points_j)."""
    K = seq.intrinsics
    out = []
    frames = [seq.frame(i), seq.frame(j)]
    kd = [orb.detectAndCompute(cv2.cvtColor(f.rgb_HW3, cv2.COLOR_RGB2GRAY), None) for f in frames]
    m = matcher.match(kd[0][1], kd[1][1])
    for f, (kps, _), side in zip(frames, kd, ("queryIdx", "trainIdx")):
        p = np.array([kps[getattr(x, side)].pt for x in m]).reshape(-1, 2)
        z = f.depth_HW[np.rint(p[:, 1]).astype(int).clip(0, K.height - 1), np.rint(p[:, 0]).astype(int).clip(0, K.width - 1)]
        out.append((p, np.stack([(p[:, 0] - K.cx) / K.fx * z, (p[:, 1] - K.cy) / K.fy * z, z], 1)))
    ok = (out[0][1][:, 2] > 0.1) & (out[1][1][:, 2] > 0.1)
    return out[0][0][ok], out[1][0][ok], out[0][1][ok], out[1][1][ok]


def _ransac_kabsch(X_j: np.ndarray, X_i: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """cam_i_from_cam_j by 3-point RANSAC (5 cm) + Kabsch on the inliers, (4, 4)."""
    a, b = torch.tensor(X_j), torch.tensor(X_i)
    idx = torch.tensor(rng.integers(0, len(a), (500, 3)))
    T = kabsch_batched(a[idx], b[idx])
    res = (torch.einsum("hij,nj->hni", T[:, :3, :3], a) + T[:, None, :3, 3] - b).norm(dim=-1)
    inl = (res < 0.05)[int(torch.argmax((res < 0.05).sum(1)))]
    return kabsch_batched(a[inl][None], b[inl][None])[0].numpy(), inl.numpy()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tum", required=True)
    ap.add_argument("--gap", type=int, default=30)
    ap.add_argument("--max-frames", type=int, default=240)
    args = ap.parse_args()
    try:
        seq = TumSequence(args.tum, max_frames=args.max_frames)
    except AceSlamError as e:  # missing folder, no depth, bad camera.txt: one line, no traceback
        sys.exit(f"error: {e}")
    gt, K = seq.ground_truth, seq.intrinsics
    if gt is None:
        sys.exit("this check needs groundtruth.txt")
    orb, bf = cv2.ORB_create(3000), cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
    rng = np.random.default_rng(0)

    def gt_pose(i: int) -> np.ndarray | None:
        k = int(np.argmin(np.abs(gt.timestamps_F - seq.timestamps_F[i])))
        return gt.world_from_cam_F44[k] if abs(gt.timestamps_F[k] - seq.timestamps_F[i]) < 0.02 else None

    angles: dict[str, list[float]] = {"ground truth": [], "PnP": [], "Kabsch": [], **{f"ray w={w}": [] for w in WEIGHTS}}
    columns: list[tuple[float, float, float]] = []  # (column in frame i, depth disagreement, depth)
    for i in range(0, len(seq) - args.gap, 5):
        j = i + args.gap
        g_i, g_j = gt_pose(i), gt_pose(j)
        if g_i is None or g_j is None:
            continue
        p_i, _, X_i, X_j = _matches(seq, i, j, orb, bf)
        pnp = relative_motion(seq, i, j, orb, bf)
        if len(X_i) < 50 or pnp is None:
            continue
        G = invert_pose(g_i) @ g_j  # cam_i_from_cam_j
        Y = X_j @ G[:3, :3].T + G[:3, 3]
        uv = np.stack([K.fx * Y[:, 0] / Y[:, 2] + K.cx, K.fy * Y[:, 1] / Y[:, 2] + K.cy], 1)
        agree = np.linalg.norm(uv - p_i, axis=1) < 3.0  # the ground truth says it is the same point
        columns += zip(p_i[agree, 0], Y[agree, 2] - X_i[agree, 2], X_i[agree, 2])
        T, inl = _ransac_kabsch(X_j, X_i, rng)
        angles["ground truth"].append(rotation_angle_deg(G[:3, :3]))
        angles["PnP"].append(rotation_angle_deg(pnp[:3, :3]))
        angles["Kabsch"].append(rotation_angle_deg(T[:3, :3]))
        for w in WEIGHTS:
            Tw = ray_weighted_refine(torch.tensor(T), torch.tensor(X_j[inl]), torch.tensor(X_i[inl]), w, 10).numpy()
            angles[f"ray w={w}"].append(rotation_angle_deg(Tw[:3, :3]))
    if not angles["ground truth"]:
        sys.exit("no usable frame pairs")
    c = np.array(columns)
    print(f"{seq.name}: {len(angles['ground truth'])} pairs {args.gap} frames apart, {len(c)} matched points\n")
    print("| image columns | points | median depth (m) | median depth disagreement (cm) |\n|---|---|---|---|")
    band = K.width // 8
    for lo in range(0, K.width, band):
        m = (c[:, 0] >= lo) & (c[:, 0] < lo + band)
        if m.sum() >= 20:
            print(f"| {lo}–{lo + band - 1} | {m.sum()} | {np.median(c[m, 2]):.2f} | {100 * np.median(c[m, 1]):+.1f} |")
    a_gt = np.array(angles.pop("ground truth"))
    print("\n| relative rotation from | angle / ground truth's | RMS difference (°) |\n|---|---|---|")
    for name, a in angles.items():
        a = np.array(a)
        print(f"| {name} | {(a * a_gt).sum() / (a_gt**2).sum():.3f} | {np.sqrt(((a - a_gt) ** 2).mean()):.2f} |")


if __name__ == "__main__":
    main()
