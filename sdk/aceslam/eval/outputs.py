"""Files a SLAM run leaves behind: a coloured point cloud (PLY) and a top-view trajectory plot (PNG).

Both writers are atomic (:func:`aceslam.fileio.atomic_write_bytes`: a temporary file next to the
target, then ``os.replace``), so a reader never sees a half-written file. Plots are drawn with
OpenCV (no matplotlib).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import cv2
import numpy as np

from aceslam.errors import InputError
from aceslam.eval.ate import ate_rmse
from aceslam.fileio import atomic_write_bytes
from aceslam.io.trajectory import Trajectory

logger = logging.getLogger(__name__)

PLOT_SIZE_PX = 800
_MARGIN_PX = 60
_AXIS_NAMES = "xyz"
# BGR colours
_REF_BGR = (90, 90, 90)
_EST_BGR = (40, 110, 230)
_TEXT_BGR = (20, 20, 20)


# -- PLY ------------------------------------------------------------------------------------------
def ply_bytes(points_N3: np.ndarray, colors_N3_uint8: np.ndarray) -> bytes:
    """Binary little-endian PLY: ``x y z`` float32 (metres) + ``red green blue`` uchar per vertex."""
    pts = np.asarray(points_N3)
    cols = np.asarray(colors_N3_uint8)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"points must be (N, 3), got {pts.shape}")
    if cols.shape != pts.shape:
        raise InputError(f"colors {cols.shape} must match points {pts.shape}")
    if cols.dtype != np.uint8:
        raise InputError(f"colors must be uint8, got {cols.dtype}")
    if not np.all(np.isfinite(pts)):
        raise InputError("points contain NaN or inf")
    vertex = np.empty(len(pts), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    vertex["x"], vertex["y"], vertex["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    vertex["red"], vertex["green"], vertex["blue"] = cols[:, 0], cols[:, 1], cols[:, 2]
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment aceslam point cloud, metres\n"
        f"element vertex {len(pts)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    return header.encode("ascii") + vertex.tobytes()


def write_ply(path: str | Path, points_N3: np.ndarray, colors_N3_uint8: np.ndarray) -> None:
    """Write an ``(N, 3)`` point cloud (metres, world frame) with ``(N, 3)`` uint8 RGB colours."""
    atomic_write_bytes(path, ply_bytes(points_N3, colors_N3_uint8))
    logger.info("wrote %d points to %s", len(points_N3), path)


# -- trajectory plot ------------------------------------------------------------------------------
def _finite_positions(traj: Trajectory | None) -> np.ndarray:
    if traj is None or len(traj) == 0:
        return np.zeros((0, 3))
    p = traj.positions_F3
    return p[np.all(np.isfinite(p), axis=1)]


def choose_plot_axes(positions_N3: np.ndarray) -> tuple[int, int]:
    """The two world axes with the largest extent, in index order; x–z (top view in OpenCV axes,
    y down) when the extent is degenerate."""
    if len(positions_N3) < 2:
        return 0, 2
    extent = positions_N3.max(0) - positions_N3.min(0)
    if np.sort(extent)[-2] < 1e-9:
        return 0, 2
    a, b = sorted(int(i) for i in np.argsort(extent)[-2:])
    return a, b


def _nice_length(x: float) -> float:
    """Largest 1/2/5 × 10^k not above ``x`` (x > 0)."""
    k = math.floor(math.log10(x))
    for m in (5.0, 2.0, 1.0):
        if m * 10**k <= x:
            return m * 10**k
    return 10**k


class _Canvas:
    """Maps world coordinates on two axes to pixels with equal scale, second axis pointing up."""

    def __init__(self, pts_N2: np.ndarray, size: int) -> None:
        lo, hi = pts_N2.min(0), pts_N2.max(0)
        span = float(max((hi - lo).max(), 1e-3))
        self.scale = (size - 2 * _MARGIN_PX) / span  # px per metre
        self.center = (lo + hi) / 2
        self.size = size

    def px(self, pts_N2: np.ndarray) -> np.ndarray:
        uv = (pts_N2 - self.center) * self.scale
        u = self.size / 2 + uv[:, 0]
        v = self.size / 2 - uv[:, 1]
        return np.round(np.stack([u, v], 1)).astype(np.int32)


def _draw_path(img: np.ndarray, canvas: _Canvas, pts_N2: np.ndarray, bgr: tuple, thickness: int) -> None:
    if len(pts_N2) == 0:
        return
    uv = canvas.px(pts_N2)
    cv2.polylines(img, [uv.reshape(-1, 1, 2)], False, bgr, thickness, cv2.LINE_AA)
    cv2.circle(img, tuple(int(c) for c in uv[0]), 5, bgr, -1, cv2.LINE_AA)


def _draw_legend(img: np.ndarray, entries: list[tuple[str, tuple]]) -> None:
    for k, (text, bgr) in enumerate(entries):
        y = 24 + 24 * k
        cv2.line(img, (16, y - 5), (44, y - 5), bgr, 3, cv2.LINE_AA)
        cv2.putText(img, text, (52, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5, _TEXT_BGR, 1, cv2.LINE_AA)


def _draw_scale_bar(img: np.ndarray, canvas: _Canvas, axes: tuple[int, int]) -> None:
    size = canvas.size
    length_m = _nice_length(0.2 * (size - 2 * _MARGIN_PX) / canvas.scale)
    length_px = int(round(length_m * canvas.scale))
    x1, y = size - 24, size - 24
    x0 = x1 - length_px
    cv2.line(img, (x0, y), (x1, y), _TEXT_BGR, 2)
    for x in (x0, x1):
        cv2.line(img, (x, y - 5), (x, y + 5), _TEXT_BGR, 2)
    label = f"{length_m:g} m"
    cv2.putText(img, label, (x0, y - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, _TEXT_BGR, 1, cv2.LINE_AA)
    axes_text = f"horizontal: {_AXIS_NAMES[axes[0]]} [m], vertical: {_AXIS_NAMES[axes[1]]} [m]"
    cv2.putText(img, axes_text, (16, size - 20), cv2.FONT_HERSHEY_SIMPLEX, 0.45, _TEXT_BGR, 1, cv2.LINE_AA)


def _align_for_plot(estimate: Trajectory, reference: Trajectory | None) -> tuple[Trajectory, str]:
    if reference is None or len(reference) == 0:
        return estimate, "estimate"
    try:
        ate = ate_rmse(reference, estimate)
    except InputError as e:
        logger.warning("trajectory plot: estimate not aligned (%s)", e)
        return estimate, "estimate (not aligned: too few matching stamps)"
    return ate.aligned_estimate, f"estimate (SE(3)-aligned, ATE RMSE {ate.rmse_m * 100:.1f} cm)"


def render_trajectory_plot(estimate: Trajectory, reference: Trajectory | None = None, size_px: int = PLOT_SIZE_PX) -> np.ndarray:
    """Top-view plot as a ``(size_px, size_px, 3)`` uint8 **BGR** image.

    With a reference, the estimate is rigidly aligned to it (:func:`evaluation.ate_rmse`). The
    two axes with the largest extent of the reference (else the estimate) are drawn, equal scale.
    """
    est_aligned, est_label = _align_for_plot(estimate, reference)
    p_ref, p_est = _finite_positions(reference), _finite_positions(est_aligned)
    if len(p_ref) == 0 and len(p_est) == 0:
        raise InputError("nothing to plot: the trajectories have no finite positions")
    axes = choose_plot_axes(p_ref if len(p_ref) >= 2 else p_est)
    sel = list(axes)
    canvas = _Canvas(np.concatenate([p_ref[:, sel], p_est[:, sel]]), size_px)
    img = np.full((size_px, size_px, 3), 255, dtype=np.uint8)
    _draw_path(img, canvas, p_ref[:, sel], _REF_BGR, 2)
    _draw_path(img, canvas, p_est[:, sel], _EST_BGR, 2)
    legend = [(f"{est_label}, {len(p_est)} poses", _EST_BGR)]
    if len(p_ref):
        legend.insert(0, (f"reference, {len(p_ref)} poses", _REF_BGR))
    _draw_legend(img, legend)
    _draw_scale_bar(img, canvas, axes)
    return img


def plot_trajectory_png(path: str | Path, estimate: Trajectory, reference: Trajectory | None = None) -> None:
    """Write the 800×800 top-view plot of :func:`render_trajectory_plot` to ``path`` (PNG, atomic)."""
    ok, buf = cv2.imencode(".png", render_trajectory_plot(estimate, reference))
    if not ok:
        raise InputError(f"cannot encode trajectory plot for {path}")
    atomic_write_bytes(path, buf.tobytes())
    logger.info("wrote trajectory plot %s", path)
