"""What-if: a TUM sequence whose depth is warped to its colour image's time with ground-truth motion.

TUM's Kinect takes colour and depth at different instants (fr1/rpy: 12 ms apart at the median);
under fast rotation each feature then reads depth from where the camera looked a moment earlier.
This wrapper moves every depth pixel by the ground-truth motion between the two timestamps and
re-renders it at the colour time (nearest surface wins), so a run on it shows how much of the
error that offset explains. An experiment only: ground truth is not available to a real run.
"""

from __future__ import annotations

import numpy as np

from aceslam.geometry import rotation_exp, rotation_log
from aceslam.io.camera import RGBDFrame
from aceslam.io.tum import TumSequence


def _interpolate(gt, t: float) -> np.ndarray | None:
    """world_from_cam at ``t`` (s), linear in translation and rotation between the two nearest poses."""
    ts = gt.timestamps_F
    j = int(np.searchsorted(ts, t))
    if j == 0 or j >= len(ts):
        return None
    a, b = gt.world_from_cam_F44[j - 1], gt.world_from_cam_F44[j]
    s = (t - ts[j - 1]) / (ts[j] - ts[j - 1])
    out = np.eye(4)
    out[:3, :3] = a[:3, :3] @ rotation_exp(s * rotation_log(a[:3, :3].T @ b[:3, :3]))
    out[:3, 3] = (1 - s) * a[:3, 3] + s * b[:3, 3]
    return out


class GroundTruthSyncedDepth(TumSequence):
    def frame(self, i: int) -> RGBDFrame:
        f = super().frame(i)
        t_depth = float(self._depth_paths[i % len(self)].stem)
        gt = self._gt
        a, b = _interpolate(gt, t_depth), _interpolate(gt, f.timestamp)
        if a is None or b is None:
            return f
        K = self._intrinsics
        d = f.depth_HW
        v, u = np.nonzero(np.isfinite(d) & (d > 0))
        z = d[v, u].astype(np.float64)
        pts = np.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z], 1)
        rel = np.linalg.inv(b) @ a  # colour-time camera from depth-time camera
        q = pts @ rel[:3, :3].T + rel[:3, 3]
        ok = q[:, 2] > 0.1
        q = q[ok]
        uu = np.rint(q[:, 0] / q[:, 2] * K.fx + K.cx).astype(np.int64)
        vv = np.rint(q[:, 1] / q[:, 2] * K.fy + K.cy).astype(np.int64)
        h, w = d.shape
        inside = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
        flat = vv[inside] * w + uu[inside]
        out = np.full(h * w, np.inf)
        np.minimum.at(out, flat, q[inside, 2])
        out[~np.isfinite(out)] = 0.0
        return RGBDFrame(index=f.index, timestamp=f.timestamp, rgb_HW3=f.rgb_HW3, depth_HW=out.reshape(h, w).astype(np.float32))
