"""Named configuration presets for the hardware.

* ``cpu-fast`` — the default on CPU: half-resolution features, small window, short cycles.
* ``gpu`` — the default on CUDA: full-resolution features, larger batches and windows.
* ``accurate`` — offline quality: full-resolution features, more map steps per frame.
* ``crowd`` — ``cpu-fast`` that waits before taking views filled by moving content as keyframes even
  when the camera moves fast (offline).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from aceslam.config import Mode, SlamConfig
from aceslam.errors import ConfigError

#: offline runs correct their online poses with the live pose graph; real time does not: its edges
#: cost map steps there (docs/design.md#backend.live)
OFFLINE_BACKEND = {"live": True}
#: offline, 10 failed frames in a row (not 3) before one is taken at the last pose: views filled by
#: people stay out of the map (docs/design.md#tracking.max_consecutive_failures; real time keeps 3)
OFFLINE_TRACKING = {"max_consecutive_failures": 10}
#: the final refit takes 80 map steps per keyframe from 4,000 up to 20,000: a long session's map is
#: not left under-trained (docs/design.md#finalize.steps_per_keyframe; gpu real time keeps 4,000)
OFFLINE_FINALIZE = {"steps_per_keyframe": 80}
#: on the CPU, in both modes, the refit trains a new 256-wide head from scratch, from 12,000 steps up:
#: a closer map of the corrected keyframes for 2.5-3x the bytes (docs/design.md#finalize.head_hidden)
CPU_FINALIZE = {**OFFLINE_FINALIZE, "steps": 12000, "head_hidden": 256}


def cpu_fast(mode: Mode = "realtime") -> SlamConfig:
    """The CPU default. In real time, a cheaper head and relocalization buy map steps; offline,
    where steps are not scarce, the default (grid 16) head is kept (docs/design.md#presets)."""
    if mode == "offline":
        return SlamConfig(preset="cpu-fast", mode="offline").with_overrides(
            backend=OFFLINE_BACKEND, tracking=OFFLINE_TRACKING, finalize=CPU_FINALIZE
        )
    return SlamConfig(preset="cpu-fast").with_overrides(
        finalize=CPU_FINALIZE,  # after the stream, the saved map is refitted as offline (on grid 8)
        head={"grid": 8},  # half the map step and relocalization cost: twice the steps
        ransac={"prior_accept_ratio": 0.3},
        tracking={"match_keyframes_back": 2},  # the coarser real-time map leans on matches, which need overlap
        mapping={"steps_per_cycle": 32},  # the window's relocalizations paid half as often
    )


def gpu(mode: Mode = "realtime") -> SlamConfig:
    """CUDA: full-resolution features, larger batches and windows (not measured on a GPU yet)."""
    return SlamConfig(preset="gpu", device="cuda", mode=mode).with_overrides(
        backend=OFFLINE_BACKEND if mode == "offline" else {},
        finalize=OFFLINE_FINALIZE if mode == "offline" else {},
        features={"scale": 1.0, "num_threads": 1},
        head={"hidden": 256},
        ransac={"hypotheses": 256, "max_points": 4096},
        mapping={"batch_size": 4096, "steps_per_cycle": 8, "window_local": 4, "window_global": 6},
    )


def accurate(mode: Mode = "offline") -> SlamConfig:
    """Offline quality: full-resolution features, more cycles per frame."""
    return SlamConfig(preset="accurate", mode=mode).with_overrides(
        backend=OFFLINE_BACKEND if mode == "offline" else {},
        finalize=CPU_FINALIZE,
        features={"scale": 1.0},
        mapping={"offline_cycles_per_frame": 4},
    )


def crowd(mode: Mode = "offline") -> SlamConfig:
    """``cpu-fast`` for people-filled sessions whatever the camera does: a frame mostly on moving
    content becomes a keyframe only after a 1 s wait, even when the camera was moving fast as the
    view filled (the default waits only for a slow camera: ``KeyframeConfig.wait_max_speed_mps``)."""
    return cpu_fast(mode).with_overrides(preset="crowd", keyframes={"wait_max_speed_mps": 0.0})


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
