"""The server's use cases (upload, list, get, delete, localize), independent of HTTP routing.

Blocking work (SQLite, artifact verification, map loading, torch, OpenCV) runs in worker threads
via anyio so the event loop keeps serving; compute threads are capped by ``compute_workers``.
Query payloads live only in memory: they are never logged or written anywhere.
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Callable
from typing import TypeVar

import anyio
import anyio.to_thread
import torch

from aceslam.artifact import MapArtifact, parse
from aceslam.device import resolve_device
from aceslam.errors import AceSlamError
from aceslam_client.protocol.models import LocalizeResponse, MapInfo, Timings, pose_fields
from aceslam_client.protocol.wire import KIND_RGBD, Query, decode_query

from . import AceSlamServerError
from .auth import Principal
from .batching import HeadBatcher
from .compute import LoadedMap, Localizer, MapCache, MapKey, Outcome
from .errors import ProblemError
from .metrics import Metrics
from .settings import Settings
from .storage import MapExistsError, MapRecord, MapStore, open_storage

log = logging.getLogger(__name__)
T = TypeVar("T")


def map_info_dict(artifact: MapArtifact) -> dict:
    """The header fields the API shows for a map (stored in the registry row)."""
    ex = artifact.extractor
    return {
        "created_utc": artifact.created_utc,
        "producer": artifact.producer,
        "signer_key_id": artifact.signer_key_id,
        "extractor": {"id": ex.id, "weights_sha256": ex.weights_sha256, "descriptor_dim": ex.descriptor_dim},
        "head_kind": artifact.head.kind,
        "training_stats": dict(artifact.training_stats),
    }


def to_map_info(record: MapRecord) -> MapInfo:
    return MapInfo(
        map_id=record.map_id,
        size_bytes=record.size_bytes,
        sha256=record.sha256,
        uploaded_utc=record.uploaded_utc,
        **record.info,
    )


def _not_found(map_id: str) -> ProblemError:
    # the same answer whether the map does not exist or belongs to another tenant
    return ProblemError(404, "map_not_found", f"no map {map_id!r} for this tenant")


def load_map(storage: MapStore, key: MapKey, trusted_keys: Callable[[], dict], device: torch.device) -> LoadedMap:
    """Read a map's blob and verify it again (a blob changed at rest is refused); 404 when gone.

    The one loader of the local cache and of the Ray engine's ``Localizer`` replicas.
    """
    tenant_id, map_id = key
    record = storage.get_map(tenant_id, map_id)
    if record is None:
        raise _not_found(map_id)
    artifact = parse(storage.read_blob(record), trusted_keys())
    head = artifact.to_head(device).eval()
    return LoadedMap(key, artifact, head, device)


class Services:
    """Everything a request handler needs: storage, map cache, localizer, metrics, limits."""

    def __init__(self, settings: Settings, metrics: Metrics) -> None:
        self.settings = settings
        self.metrics = metrics
        self.storage = open_storage(settings)
        self.storage.recover()
        self.device = resolve_device(settings.device)
        self.localizer = Localizer(settings, self.device)
        self.cache = MapCache(settings.cache_size, self._load_map, metrics)
        self.compute_limiter = anyio.CapacityLimiter(settings.compute_workers)
        self.upload_slots = anyio.Semaphore(settings.max_concurrent_uploads)
        use_batching = settings.batching == "on" or (settings.batching == "auto" and self.device.type == "cuda")
        self.batcher = HeadBatcher(settings.batch_window_ms / 1000, self._compute, metrics) if use_batching else None
        log.info(
            "compute device %s, batching %s, cache %d maps", self.device, "on" if self.batcher else "off", settings.cache_size
        )

    # --- helpers ------------------------------------------------------------------------------

    async def _io(self, fn: Callable[..., T], *args) -> T:
        return await anyio.to_thread.run_sync(fn, *args)

    async def _compute(self, fn: Callable[[], T]) -> T:
        return await anyio.to_thread.run_sync(fn, limiter=self.compute_limiter)

    def trusted_keys(self) -> dict:
        """Signer keys trusted now, from the storage (re-read each time, so ``trust add`` needs no restart)."""
        return self.storage.trusted_keys()

    def _load_map(self, key: MapKey) -> LoadedMap:
        """Cache loader: read the blob and verify it again (a blob changed on disk is refused)."""
        return load_map(self.storage, key, self.trusted_keys, self.device)

    async def _record(self, principal: Principal, map_id: str) -> MapRecord:
        record = await self._io(self.storage.get_map, principal.tenant_id, map_id)
        if record is None:
            raise _not_found(map_id)
        return record

    # --- maps ---------------------------------------------------------------------------------

    async def upload(self, principal: Principal, data: bytes) -> MapRecord:
        """Verify an artifact against the trusted keys, then store and register it."""
        artifact = await self._io(lambda: parse(data, self.trusted_keys(), allow_unsigned=False))
        sha = hashlib.sha256(data).hexdigest()
        try:
            record = await self._io(
                self.storage.add_map, principal.tenant_id, artifact.map_id, data, sha, map_info_dict(artifact)
            )
        except MapExistsError:
            raise ProblemError(409, "map_exists", f"map {artifact.map_id} is already registered") from None
        log.info("map %s registered (%d bytes, signer %s)", artifact.map_id, len(data), artifact.signer_key_id)
        return record

    async def list_maps(self, principal: Principal, limit: int, offset: int) -> tuple[list[MapRecord], int]:
        return await self._io(self.storage.list_maps, principal.tenant_id, limit, offset)

    async def get_map(self, principal: Principal, map_id: str) -> MapRecord:
        return await self._record(principal, map_id)

    async def delete_map(self, principal: Principal, map_id: str) -> None:
        if not await self._io(self.storage.delete_map, principal.tenant_id, map_id):
            raise _not_found(map_id)
        self.cache.evict((principal.tenant_id, map_id))
        log.info("map %s deleted", map_id)

    # --- localize -----------------------------------------------------------------------------

    async def localize(self, principal: Principal, map_id: str, body: bytes, started: float) -> LocalizeResponse:
        """Decode, check against the map, compute the pose; ``started`` is the request's perf_counter."""
        record = await self._record(principal, map_id)
        t0 = time.perf_counter()
        query = decode_query(body, max_features=self.settings.max_features)
        decode_ms = (time.perf_counter() - t0) * 1000
        dim = int(record.info["extractor"]["descriptor_dim"])
        if query.descriptor_dim != dim:
            raise ProblemError(
                422,
                "descriptor_dim_mismatch",
                f"{query.descriptor_dim}-d descriptors sent, map {map_id} was built from {dim}-d "
                f"{record.info['extractor']['id']} descriptors",
            )
        outcome = await self._outcome((principal.tenant_id, map_id), record, query)
        kind = "rgbd" if query.kind == KIND_RGBD else "rgb"
        total_ms = (time.perf_counter() - started) * 1000
        self.metrics.localize_seconds.labels(kind).observe(time.perf_counter() - t0)
        self.metrics.localize_results.labels(kind, str(outcome.success).lower()).inc()
        return self._response(map_id, outcome, decode_ms, total_ms)

    async def _outcome(self, key: MapKey, record: MapRecord, query: Query) -> Outcome:
        """The pose of a checked query on this process's cache (``ray_engine`` overrides this)."""
        if self.batcher is None:
            return await self._compute(lambda: self.localizer.localize(self.cache.get(key), query))
        return await self._localize_batched(key, query)

    async def _localize_batched(self, key: MapKey, query) -> Outcome:
        lm, prepared = await self._compute(lambda: (self.cache.get(key), self.localizer.prepare(query)))
        assert self.batcher is not None  # only called when batching is on
        world, predict_ms = await self.batcher.predict(lm, prepared.descriptors_MD)
        return await self._compute(lambda: self.localizer.solve(prepared, world, predict_ms, lm.depth_correction))

    @staticmethod
    def _response(map_id: str, o: Outcome, decode_ms: float, total_ms: float) -> LocalizeResponse:
        return LocalizeResponse(
            success=o.success,
            **pose_fields(o.world_from_cam),
            inlier_ratio=min(max(o.inlier_ratio, 0.0), 1.0),
            inliers=o.inliers,
            num_features=o.num_features,
            map_id=map_id,
            timings_ms=Timings(decode=decode_ms, predict=o.predict_ms, ransac=o.ransac_ms, total=total_ms),
        )

    # --- readiness ----------------------------------------------------------------------------

    def _trusted_keys_readable(self) -> bool:
        try:
            self.storage.trusted_keys()
            return True
        except (AceSlamError, AceSlamServerError, OSError):
            return False

    def readiness(self) -> dict[str, bool]:
        checks = {"storage": self.storage.check(), "trusted_keys": self._trusted_keys_readable()}
        try:
            torch.zeros(1, device=self.device)
            checks["compute"] = True
        except RuntimeError:
            checks["compute"] = False
        checks["cache"] = len(self.cache) <= self.cache.capacity
        return checks
