"""Optimisation-window and feature sampling (paper §3.3), as pure functions of inlier ratios.

Both are O(#keyframes) bookkeeping on small arrays and O(B) sampling: the cost per cycle does not
grow with the number of frames seen.
"""

from __future__ import annotations

import numpy as np


def select_window(
    inlier_ratios_K: np.ndarray,
    window_local: int,
    window_global: int,
    alpha: float,
    rng: np.random.Generator,
) -> list[int]:
    """Keyframe indices of one optimisation window.

    The newest ``window_local`` keyframes always; then up to ``window_global`` of the others,
    drawn without replacement with ``p ∝ 1/K + α (1 - λ)``. (The latest frame, keyframe or not,
    is added by the caller.)
    """
    k = len(inlier_ratios_K)
    newest = list(range(max(0, k - window_local), k))
    others = k - len(newest)
    if others <= 0 or window_global <= 0:
        return newest
    lam = np.clip(inlier_ratios_K[:others], 0.0, 1.0)
    p = 1.0 / k + alpha * (1.0 - lam)
    p = p / p.sum()
    picked = rng.choice(others, size=min(window_global, others), replace=False, p=p)
    return sorted(picked.tolist()) + newest


def feature_counts(
    sizes_W: np.ndarray, inlier_ratios_W: np.ndarray, total: int, beta: float, rng: np.random.Generator
) -> np.ndarray:
    """How many of ``total`` samples each window frame gives.

    Each feature of frame ``t`` has ``p ∝ 1/Σ|F| + β (1 - λ_t)``, so frame ``t`` gets a share
    ∝ ``|F_t| · (1/Σ|F| + β (1 - λ_t))`` (a multinomial draw).
    """
    sizes = np.asarray(sizes_W, dtype=np.float64)
    if sizes.sum() <= 0:
        return np.zeros(len(sizes), dtype=np.int64)
    w = sizes * (1.0 / sizes.sum() + beta * (1.0 - np.clip(inlier_ratios_W, 0.0, 1.0)))
    return rng.multinomial(total, w / w.sum())
