"""Is a sequence's ground truth the camera's pose? A check independent of our SLAM.

For frame pairs ``gap`` frames apart, ORB keypoints of the first frame are lifted with its depth
and matched into the second; OpenCV's PnP-RANSAC gives the relative camera motion. It is compared
with the ground truth's relative motion taken as is (camera frame) and after a fixed
marker-to-camera transform (``--marker``, e.g. Bonn's ``T_m`` quoted in its camera.txt). The
frame in which the ground truth is expressed is the one whose relative motions agree.

    python benchmarks/gt_frame_check.py --tum ../shared/data/bonn_crowd_head --gap 6

Prints the median translation / rotation disagreement per hypothesis.
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from aceslam.geometry import invert_pose, rotation_angle_deg
from aceslam.io.tum import TumSequence

# Bonn RGB-D Dynamic's marker-to-camera transform (its compute_global_transformation.py), with the
# rotation block orthonormalised (the published one carries a ~6% scale)
BONN_T_M = np.array(
    [[1.0157, 0.1828, -0.2389, 0.0113], [0.0009, -0.8431, -0.6413, -0.0098], [-0.3009, 0.6147, -0.8085, 0.0111], [0, 0, 0, 1]]
)


def _orthonormal(T: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(T[:3, :3])
    out = T.copy()
    out[:3, :3] = U @ Vt
    return out


def relative_motion(seq: TumSequence, i: int, j: int, orb, matcher) -> np.ndarray | None:
    """cam_i_from_cam_j from ORB + depth PnP-RANSAC, or None when too few inliers."""
    K = seq.intrinsics
    Km = np.array([[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1]])
    f0, f1 = seq.frame(i), seq.frame(j)
    k0, d0 = orb.detectAndCompute(cv2.cvtColor(f0.rgb_HW3, cv2.COLOR_RGB2GRAY), None)
    k1, d1 = orb.detectAndCompute(cv2.cvtColor(f1.rgb_HW3, cv2.COLOR_RGB2GRAY), None)
    if d0 is None or d1 is None:
        return None
    m = matcher.match(d0, d1)
    p0 = np.array([k0[x.queryIdx].pt for x in m]).reshape(-1, 2)
    p1 = np.array([k1[x.trainIdx].pt for x in m]).reshape(-1, 2)
    z = f0.depth_HW[p0[:, 1].astype(int), p0[:, 0].astype(int)]
    ok = z > 0
    p0, p1, z = p0[ok], p1[ok], z[ok]
    if len(z) < 50:
        return None
    X = np.stack([(p0[:, 0] - K.cx) / K.fx * z, (p0[:, 1] - K.cy) / K.fy * z, z], 1)
    found, rvec, tvec, inl = cv2.solvePnPRansac(X, p1, Km, None, reprojectionError=2.0, iterationsCount=2000)
    if not found or inl is None or len(inl) < 50:
        return None
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec[:, 0]
    return invert_pose(T)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tum", required=True)
    ap.add_argument("--gap", type=int, default=6)
    args = ap.parse_args()
    seq = TumSequence(args.tum)
    gt = seq.ground_truth
    if gt is None:
        raise SystemExit("no groundtruth.txt")
    hyps = {"as is (camera frame)": np.eye(4), "x T_m (marker frame)": _orthonormal(BONN_T_M)}
    hyps["x T_m^-1"] = invert_pose(hyps["x T_m (marker frame)"])
    orb, matcher = cv2.ORB_create(3000), cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
    errs = {k: [] for k in hyps}
    for i in range(0, len(seq) - args.gap, args.gap):
        j = i + args.gap
        g0, g1 = gt.pose_near(seq.timestamps_F[i], 0.02), gt.pose_near(seq.timestamps_F[j], 0.02)
        est = relative_motion(seq, i, j, orb, matcher)
        if g0 is None or g1 is None or est is None:
            continue
        for k, X in hyps.items():
            d = invert_pose(invert_pose(g0 @ X) @ (g1 @ X)) @ est
            errs[k].append((np.linalg.norm(d[:3, 3]) * 100, rotation_angle_deg(d[:3, :3])))
    print(f"{seq.name}: {len(errs['as is (camera frame)'])} pairs, {args.gap} frames apart")
    print("| ground truth taken | median translation disagreement (cm) | median rotation disagreement (deg) |")
    print("|---|---|---|")
    for k, e in errs.items():
        a = np.array(e)
        print(f"| {k} | {np.median(a[:, 0]):.2f} | {np.median(a[:, 1]):.2f} |")


if __name__ == "__main__":
    main()
