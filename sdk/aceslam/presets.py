"""Named configuration presets for the hardware.

* ``cpu-fast`` — the default on CPU: half-resolution features, small window, short cycles.
* ``gpu`` — the default on CUDA: full-resolution features, larger batches and windows.
* ``accurate`` — offline quality: full-resolution features, more map steps per frame.
* ``crowd`` — ``cpu-fast`` that waits before taking views filled by moving content as keyframes even
  when the camera moves fast (offline).
"""

from __future__ import annotations

from typing import Callable

import torch

from aceslam.config import SlamConfig
from aceslam.errors import ConfigError


def cpu_fast(mode: str = "realtime") -> SlamConfig:
    """The CPU default. In real time, a cheaper head and relocalization buy map steps; offline,
    where steps are not scarce, the default (grid 16) head is kept."""
    if mode == "offline":
        return SlamConfig(preset="cpu-fast", mode="offline")
    # Measured in real time on this 2-core CPU (150 frames): TriMLP grid 8 halves the map step
    # (4.2 → 2.2 ms) and the relocalization (7.5 → 3.5 ms with prior-first), so the map gets 2x
    # the steps and is half the size; keyframe ATE moved within run-to-run noise (synthetic 7.3 cm
    # mean of 4 runs vs 6.7 cm of 2; fr1/rpy 21.9 vs 25.2 cm). Offline, where steps are not
    # scarce, grid 16 is more accurate (fr1/rpy 5.3 vs 7.2 cm; 150 frames).
    # Tracking matches to the 2nd newest keyframe, not the 3rd: the real-time map is coarser, so
    # tracking leans on matches, which need overlap (300 frames, keyframe ATE, 1 / 2 / 3 back:
    # fr1/rpy SLAM seed 1 10.4 / 8.7 / 12.2 cm, synthetic scene seed 0 4.9 / 3.8 / 3.8 cm).
    # 32 map steps per cycle instead of 16: the window's relocalizations (a quarter of the mapping
    # thread) are paid half as often, so more of it trains the map, and the window is still
    # refreshed at least once per 10 Hz frame. fr1/rpy, 300 frames, 11 runs alternating the two
    # (SLAM seeds 0-7, then 0-2), keyframe ATE mean 5.7 → 4.4 cm (better in 9 of 11); synthetic
    # static 2.6 / 1.4 → 1.7 / 1.2, walking person 1.6 / 1.9 → 1.9 / 2.2 (within noise).
    # Moving-content masks off: at 10 frames/s the real-time poses are coarser, and static points
    # under fr1/rpy's fast rotations look moved (300 frames, keyframe ATE, masks on → off: fr1/rpy
    # SLAM seeds 1 / 4 8.9 / 3.9 → 5.5 / 3.0 cm; Bonn crowd 26.6 → 22.5; walking person 1.8 → 1.9).
    return SlamConfig(preset="cpu-fast").with_overrides(
        head={"grid": 8},
        ransac={"prior_accept_ratio": 0.3},
        mapping={"match_keyframes_back": 2, "steps_per_cycle": 32, "moving_threshold_m": 0.0},
    )


def gpu(mode: str = "realtime") -> SlamConfig:
    return SlamConfig(preset="gpu", device="cuda", mode=mode).with_overrides(
        features={"scale": 1.0, "num_threads": 1},
        head={"hidden": 256},
        ransac={"hypotheses": 256, "max_points": 4096},
        mapping={"batch_size": 4096, "steps_per_cycle": 8, "window_local": 4, "window_global": 6}
        | ({"moving_threshold_m": 0.0} if mode == "realtime" else {}),  # as cpu-fast (not measured on a GPU)
    )


def accurate(mode: str = "offline") -> SlamConfig:
    return SlamConfig(preset="accurate", mode=mode).with_overrides(
        features={"scale": 1.0},
        mapping={"offline_cycles_per_frame": 4},
    )


def crowd(mode: str = "offline") -> SlamConfig:
    """``cpu-fast`` for people-filled sessions whatever the camera does (offline; real time keeps
    the moving mask off): a frame mostly on moving content becomes a keyframe only after a 1 s wait,
    even when the camera was moving fast as the view filled (the default waits only for a slow
    camera: ``MappingConfig.keyframe_wait_max_speed_mps``)."""
    # measured (offline keyframe ATE, SLAM seeds 0 / 1, before ransac.ray_noise_inflation): whole
    # Bonn crowd the same as the default (13.3 / 12.9 cm: its camera is slow); synthetic walking person at a 25-40 cm/s camera, scene
    # seed 2: 3.4 / 6.4 against the default's 1.3 / 1.6
    return cpu_fast(mode).with_overrides(preset="crowd", mapping={"keyframe_wait_max_speed_mps": 0.0})


PRESETS: dict[str, Callable[..., SlamConfig]] = {"cpu-fast": cpu_fast, "gpu": gpu, "accurate": accurate, "crowd": crowd}


def preset_config(name: str | None, device: str = "auto", mode: str | None = None) -> SlamConfig:
    """The preset ``name``, or the hardware default (``gpu`` on CUDA, ``cpu-fast`` otherwise),
    tuned for ``mode`` ("realtime" | "offline"; None: the preset's own mode)."""
    if name is None:
        cuda = device == "cuda" or (device == "auto" and torch.cuda.is_available())
        name = "gpu" if cuda else "cpu-fast"
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}")
    return PRESETS[name]() if mode is None else PRESETS[name](mode)
