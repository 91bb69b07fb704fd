"""The typed map artifact: what an ``.acemap`` holds, and :func:`build_artifact` from a trained head.

What the file holds: ids and hashes, the head's architecture, scene bounds, the head's fp16
weights and buffers, training statistics (numbers only), and — only when asked — keyframe poses.
It holds no images, no descriptors and no point cloud.
"""

from __future__ import annotations

import dataclasses
import math
import uuid
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import numpy as np
import torch

from aceslam import __version__
from aceslam.artifact.format import DERIVED_BUFFERS, FORMAT_VERSION, HEX64, MAX_STATS, MAX_STR
from aceslam.config import HeadConfig
from aceslam.errors import ArtifactNonFiniteError, ExtractorMismatchError, InputError
from aceslam.reloc.heads import SceneHead, build_head


@dataclass(frozen=True)
class ExtractorIdentity:
    """The feature extractor a map was trained with."""

    id: str
    weights_sha256: str
    descriptor_dim: int


@dataclass(frozen=True)
class Bounds:
    """Basis / scene bounds, world frame, metres: the basis spans ``centre_3 ± half_extent_m``."""

    centre_3: tuple[float, float, float]
    half_extent_m: float


@dataclass(frozen=True)
class KeyframeRecord:
    """A keyframe's timestamp (seconds) and ``world_from_cam`` (4×4, row-major, 16 floats)."""

    t: float
    world_from_cam: tuple[float, ...]

    def matrix(self) -> np.ndarray:
        return np.asarray(self.world_from_cam, dtype=np.float64).reshape(4, 4)


@dataclass(frozen=True, eq=False)
class MapArtifact:
    """A map: header fields (typed) and the head's fp16 ``state_dict``.

    ``signer_key_id`` and ``signature_verified`` are filled in by :func:`~aceslam.artifact.parse`
    (they are not written by :func:`~aceslam.artifact.serialize`, which signs with whatever key
    it is given).
    """

    format_version: int
    map_id: str
    created_utc: str
    producer: str
    extractor: ExtractorIdentity
    head: HeadConfig
    bounds: Bounds
    training_stats: Mapping[str, int | float]
    state_dict: Mapping[str, torch.Tensor] = field(repr=False)
    keyframe_poses: tuple[KeyframeRecord, ...] | None = None
    signer_key_id: str | None = None
    signature_verified: bool = False

    @property
    def descriptor_dim(self) -> int:
        return self.extractor.descriptor_dim

    def header_dict(self) -> dict[str, Any]:
        """The header as written (less ``tensors_sha256``, which :func:`~aceslam.artifact.serialize` adds)."""
        header: dict[str, Any] = {
            "format_version": self.format_version,
            "map_id": self.map_id,
            "created_utc": self.created_utc,
            "producer": self.producer,
            "extractor": dataclasses.asdict(self.extractor),
            "head": dataclasses.asdict(self.head),
            "bounds": {"centre_3": list(self.bounds.centre_3), "half_extent_m": self.bounds.half_extent_m},
            "training_stats": dict(self.training_stats),
        }
        if self.keyframe_poses is not None:
            header["keyframe_poses"] = [{"t": k.t, "world_from_cam": list(k.world_from_cam)} for k in self.keyframe_poses]
        return header

    def to_head(self, device: str | torch.device = "cpu") -> SceneHead:
        """Rebuild the head (float32, on ``device``) with these weights; strict ``load_state_dict``.

        The scene bounds come from the header at full precision and the derived buffers from the
        head config (the blob's fp16 copies of both were checked against them by
        :func:`~aceslam.artifact.parse`).
        Building the head does not advance torch's global RNG.
        """
        head = fresh_head(self.extractor.descriptor_dim, self.head)
        exact = {n: b.detach().clone() for n, b in head.named_buffers() if n in DERIVED_BUFFERS}
        head.load_state_dict({k: v.to(torch.float32) for k, v in self.state_dict.items()}, strict=True)
        with torch.no_grad():
            head.centre_3.copy_(torch.tensor(self.bounds.centre_3, dtype=torch.float32))
            head.half_extent.fill_(float(self.bounds.half_extent_m))
            for name, value in exact.items():
                head.get_buffer(name).copy_(value)
        return head.to(device)


def fresh_head(descriptor_dim: int, config: HeadConfig, device: str | torch.device = "cpu") -> SceneHead:
    """``build_head`` without touching the caller's RNG stream (init draws are discarded anyway)."""
    with torch.random.fork_rng(devices=[]):
        if str(device) == "meta":
            with torch.device("meta"):
                return build_head(descriptor_dim, config)
        return build_head(descriptor_dim, config)


def _now_utc() -> str:
    return datetime.now(UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def _number(value: Any, what: str) -> int | float:
    """A finite Python int/float from an int/float/numpy scalar/0-d tensor (bools refused)."""
    if isinstance(value, torch.Tensor) and value.numel() == 1:
        value = value.item()
    if hasattr(value, "item") and not isinstance(value, (int, float)):
        value = value.item()  # numpy scalar
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{what} must be a number, got {type(value).__name__}")
    if isinstance(value, float) and not math.isfinite(value):
        raise InputError(f"{what} must be finite, got {value}")
    return int(value) if isinstance(value, int) else float(value)


def _normalise_poses(keyframe_poses: Any) -> tuple[KeyframeRecord, ...]:
    if hasattr(keyframe_poses, "timestamps_F") and hasattr(keyframe_poses, "world_from_cam_F44"):
        items: Iterable[Any] = zip(keyframe_poses.timestamps_F, keyframe_poses.world_from_cam_F44)
    else:
        items = keyframe_poses
    out = []
    for i, item in enumerate(items):
        if isinstance(item, KeyframeRecord):
            t, pose = item.t, item.world_from_cam
        elif isinstance(item, Mapping):
            t, pose = item["t"], item["world_from_cam"]
        else:
            t, pose = item
        flat = torch.as_tensor(pose).detach().to("cpu", torch.float64).reshape(-1)
        if flat.numel() != 16:
            raise InputError(f"keyframe pose {i} must be a 4x4 matrix (16 numbers), got {flat.numel()} numbers")
        values = tuple(_number(float(v), f"keyframe pose {i}") for v in flat.tolist())
        out.append(KeyframeRecord(t=float(_number(t, f"keyframe {i} timestamp")), world_from_cam=values))
    return tuple(out)


def build_artifact(
    head: SceneHead,
    extractor_id: str,
    extractor_sha256: str,
    descriptor_dim: int,
    training_stats: Mapping[str, Any],
    keyframe_poses: Any = None,
    *,
    map_id: str | None = None,
    created_utc: str | None = None,
) -> MapArtifact:
    """Snapshot a trained head into an artifact (fp16 weights and buffers, on the CPU).

    ``keyframe_poses`` (off by default): a :class:`~aceslam.io.trajectory.Trajectory`, or an iterable
    of ``(t, world_from_cam 4×4)`` pairs, ``{"t", "world_from_cam"}`` dicts or
    :class:`KeyframeRecord`. ``training_stats``: a flat dict of numbers (frames, keyframes,
    map_steps, samples, ...). Raises :class:`ArtifactNonFiniteError` when a weight is NaN/inf
    or overflows fp16.
    """
    if head.descriptor_dim != descriptor_dim:
        raise ExtractorMismatchError(
            f"the head takes {head.descriptor_dim}-d descriptors but the extractor gives {descriptor_dim}-d"
        )
    if not isinstance(extractor_id, str) or not 0 < len(extractor_id) <= MAX_STR:
        raise InputError(f"extractor id must be a non-empty string, got {extractor_id!r}")
    if not isinstance(extractor_sha256, str) or not HEX64.fullmatch(extractor_sha256):
        raise InputError(f"extractor weights sha256 must be 64 lowercase hex digits, got {extractor_sha256!r}")
    if not isinstance(training_stats, Mapping) or len(training_stats) > MAX_STATS:
        raise InputError(f"training_stats must be a dict of at most {MAX_STATS} numbers")
    stats = {}
    for k, v in training_stats.items():
        if not isinstance(k, str) or not 0 < len(k) <= MAX_STR:
            raise InputError(f"training_stats keys must be non-empty strings, got {k!r}")
        stats[k] = _number(v, f"training_stats[{k!r}]")

    state: dict[str, torch.Tensor] = {}
    for name, tensor in head.state_dict().items():
        t16 = tensor.detach().to("cpu", torch.float16).contiguous().clone()
        bad = int((~torch.isfinite(t16)).sum())
        if bad:
            was_finite = bool(torch.isfinite(tensor.detach()).all())
            why = "overflow fp16 (|value| > 65504)" if was_finite else "are NaN or infinite"
            raise ArtifactNonFiniteError(f"cannot save the map: {bad} value(s) of {name} {why}")
        state[name] = t16

    centre = tuple(float(v) for v in head.centre_3.detach().to("cpu", torch.float32).tolist())
    half_extent = float(head.half_extent.detach().float().item())
    if not half_extent > 0:
        raise InputError(f"the head's half extent must be positive, got {half_extent}")
    if map_id is not None:
        try:
            ok = str(uuid.UUID(map_id)) == map_id
        except (ValueError, TypeError, AttributeError):
            ok = False
        if not ok:
            raise InputError(f"map_id must be a lowercase UUID string, got {map_id!r}")
    if created_utc is not None:
        try:
            datetime.fromisoformat(created_utc)
        except (ValueError, TypeError):
            raise InputError(f"created_utc must be an ISO-8601 date and time, got {created_utc!r}") from None
    try:
        poses = None if keyframe_poses is None else _normalise_poses(keyframe_poses)
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise InputError(f"keyframe_poses must be (t, 4x4 world_from_cam) pairs ({type(e).__name__}: {e})") from None
    cfg = dataclasses.replace(head.config, basis_half_extent_m=float(head.config.basis_half_extent_m))
    return MapArtifact(
        format_version=FORMAT_VERSION,
        map_id=map_id or str(uuid.uuid4()),
        created_utc=created_utc or _now_utc(),
        producer=f"aceslam {__version__}",
        extractor=ExtractorIdentity(id=extractor_id, weights_sha256=extractor_sha256, descriptor_dim=int(descriptor_dim)),
        head=cfg,
        bounds=Bounds(centre_3=centre, half_extent_m=half_extent),  # type: ignore[arg-type]
        training_stats=stats,
        state_dict=state,
        keyframe_poses=poses,
    )
