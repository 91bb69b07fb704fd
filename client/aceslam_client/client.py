"""``Client`` (blocking) and ``AsyncClient`` (asyncio) for the relocalization server, on httpx.

Both send the same :class:`~aceslam_client._calls.Call` objects, so every endpoint, error mapping
and retry rule is written once (:mod:`aceslam_client._calls`). ``transport`` lets tests and apps
inject an httpx transport (``httpx.MockTransport``, an ASGI transport, a proxy...).

Errors: every refusal raises a subclass of :class:`~aceslam_client.errors.ApiError` chosen by the
problem+json ``code`` (:mod:`aceslam_client.errors`); network failures after the retries raise
:class:`~aceslam_client.errors.TransportError`.
"""

from __future__ import annotations

import asyncio
import logging
import os
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from . import _calls as calls
from .errors import TransportError
from .features import FeatureExtractor, Features
from .protocol.models import ExtractorInfo, ExtractorList, Health, LocalizeResponse, MapInfo, MapList, Ready
from .protocol.wire import MAX_FEATURES, CameraModel, encode_rgbd_query

log = logging.getLogger(__name__)

USER_AGENT = "aceslam-client/0.1.0"
DEFAULT_EXTRACTOR = "xfeat-dense"


def _headers(api_key: str | None) -> dict[str, str]:
    key = api_key if api_key is not None else os.environ.get("ACESLAM_API_KEY")
    headers = {"User-Agent": USER_AGENT}
    if key:
        headers["Authorization"] = f"Bearer {key}"
    return headers


def _map_body(data: bytes | str | Path) -> bytes:
    return data if isinstance(data, (bytes, bytearray)) else Path(data).read_bytes()


def _query_body(features: Features | bytes, max_features: int, seed: int) -> bytes:
    return features if isinstance(features, (bytes, bytearray)) else features.to_rgbd_query(max_features, seed)


def _request(http: httpx.Client | httpx.AsyncClient, call: calls.Call) -> httpx.Request:
    return http.build_request(call.method, call.path, content=call.content, params=call.params, headers=call.headers)


def _scale_of(info: MapInfo | None) -> float | None:
    if info is None:
        return None
    scale = info.training_stats.get("feature_scale")
    return float(scale) if scale else None


def _http_options(base_url: str, api_key: str | None, timeout) -> tuple[str, str | None, dict]:
    """What both clients configure alike: URL, key (default ``$ACESLAM_API_KEY``), headers, timeout."""
    url = base_url.rstrip("/")
    key = api_key if api_key is not None else os.environ.get("ACESLAM_API_KEY")
    return url, key, {"base_url": url, "headers": _headers(key), "timeout": timeout or calls.default_timeout()}


class Client:
    """Blocking client. ``base_url`` e.g. ``http://127.0.0.1:8000``; ``api_key`` defaults to
    ``$ACESLAM_API_KEY``. Use as a context manager or call :meth:`close`."""

    def __init__(
        self,
        base_url: str,
        api_key: str | None = None,
        *,
        timeout: httpx.Timeout | float | None = None,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.base_url, self.api_key, kwargs = _http_options(base_url, api_key, timeout)
        self._http = httpx.Client(transport=transport, **kwargs)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _run(self, call: calls.Call) -> Any:
        attempt = 0
        while True:
            try:
                response = self._http.send(_request(self._http, call))
            except httpx.HTTPError as e:
                delay = calls.retry_delay(call, attempt, None, e)
                if delay is None:
                    raise TransportError(f"{call.method} {call.path}: {type(e).__name__}: {e}") from e
            else:
                delay = calls.retry_delay(call, attempt, response, None)
                if delay is None:
                    return calls.read_answer(call, response)
                response.close()
            log.debug("retrying %s %s in %.2f s", call.method, call.path, delay)
            time.sleep(delay)
            attempt += 1

    # --- service ------------------------------------------------------------------------------

    def health(self) -> Health:
        return self._run(calls.health())

    def ready(self) -> Ready:
        return self._run(calls.ready())

    # --- maps ---------------------------------------------------------------------------------

    def upload_map(self, data: bytes | str | Path) -> MapInfo:
        """Upload a signed ``.acemap`` (bytes or a file path)."""
        return self._run(calls.upload_map(_map_body(data)))

    def list_maps(self, limit: int = 100, offset: int = 0) -> MapList:
        return self._run(calls.list_maps(limit, offset))

    def get_map(self, map_id: str) -> MapInfo:
        return self._run(calls.get_map(map_id))

    def delete_map(self, map_id: str) -> None:
        self._run(calls.delete_map(map_id))

    # --- localize -----------------------------------------------------------------------------

    def localize(
        self, map_id: str, features: Features | bytes, *, max_features: int = MAX_FEATURES, seed: int = 0
    ) -> LocalizeResponse:
        """Pose of a frame from its features (RGB-D query) or from ready-made request bytes."""
        return self._run(calls.localize(map_id, _query_body(features, max_features, seed)))

    def localize_points(self, map_id: str, descriptors_ND: np.ndarray, points_cam_N3: np.ndarray) -> LocalizeResponse:
        """Pose from precomputed descriptors ``(N, D)`` and camera-frame points ``(N, 3)`` (metres)."""
        return self._run(calls.localize(map_id, encode_rgbd_query(descriptors_ND, points_cam_N3)))

    def localize_rgb(
        self, map_id: str, features: Features, camera: CameraModel, *, max_features: int = MAX_FEATURES
    ) -> LocalizeResponse:
        """Pose from descriptors + pixels only (PnP on the server; no depth sent)."""
        return self._run(calls.localize(map_id, features.to_rgb_query(camera, max_features)))

    def localize_frame(
        self,
        map_id: str,
        extractor: FeatureExtractor,
        rgb_HW3: np.ndarray,
        depth_HW: np.ndarray,
        camera: CameraModel,
        *,
        max_features: int = MAX_FEATURES,
    ) -> LocalizeResponse:
        """Extract features of an RGB-D frame on this device, then localize them."""
        return self.localize(map_id, extractor.extract(rgb_HW3, depth_HW, camera), max_features=max_features)

    # --- extractors ---------------------------------------------------------------------------

    def list_extractors(self) -> ExtractorList:
        return self._run(calls.list_extractors())

    def extractor_info(self, extractor_id: str = DEFAULT_EXTRACTOR) -> ExtractorInfo:
        return self._run(calls.extractor_info(extractor_id))

    def download_extractor(self, extractor_id: str = DEFAULT_EXTRACTOR, cache_dir: str | Path | None = None) -> Path:
        """The extractor's ONNX model in ``cache_dir`` (downloaded unless a verified copy is there);
        raises :class:`~aceslam_client.errors.IntegrityError` when the bytes do not match their SHA-256."""
        folder = Path(cache_dir) if cache_dir else calls.default_cache_dir()
        info = self.extractor_info(extractor_id)
        cached = calls.cached_model(folder, info)
        if cached is not None:
            return cached
        return calls.store_model(folder, info, self._run(calls.extractor_model(extractor_id)))

    def feature_extractor(
        self,
        map_id: str | None = None,
        *,
        extractor_id: str | None = None,
        cache_dir: str | Path | None = None,
        num_threads: int = 1,
    ) -> FeatureExtractor:
        """A :class:`FeatureExtractor` for a map (its extractor and feature scale) or an extractor id."""
        info = self.get_map(map_id) if map_id else None
        ex_id = extractor_id or (info.extractor.id if info else DEFAULT_EXTRACTOR)
        path = self.download_extractor(ex_id, cache_dir)
        return FeatureExtractor(path, scale=_scale_of(info), num_threads=num_threads)

    # --- sessions -----------------------------------------------------------------------------

    def session(self, extractor: FeatureExtractor, **options: Any):
        """Open a streaming SLAM session (:class:`~aceslam_client.session.Session`; see its options)."""
        from .session import Session

        return Session(self.base_url, self.api_key, extractor, **options)


class AsyncClient:
    """asyncio client with the same methods as :class:`Client` (``await``-ed); sessions are
    blocking-only (:meth:`Client.session`)."""

    def __init__(
        self,
        base_url: str,
        api_key: str | None = None,
        *,
        timeout: httpx.Timeout | float | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self.base_url, self.api_key, kwargs = _http_options(base_url, api_key, timeout)
        self._http = httpx.AsyncClient(transport=transport, **kwargs)

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _run(self, call: calls.Call) -> Any:
        attempt = 0
        while True:
            try:
                response = await self._http.send(_request(self._http, call))
            except httpx.HTTPError as e:
                delay = calls.retry_delay(call, attempt, None, e)
                if delay is None:
                    raise TransportError(f"{call.method} {call.path}: {type(e).__name__}: {e}") from e
            else:
                delay = calls.retry_delay(call, attempt, response, None)
                if delay is None:
                    return calls.read_answer(call, response)
                await response.aclose()
            await asyncio.sleep(delay)
            attempt += 1

    async def health(self) -> Health:
        return await self._run(calls.health())

    async def ready(self) -> Ready:
        return await self._run(calls.ready())

    async def upload_map(self, data: bytes | str | Path) -> MapInfo:
        return await self._run(calls.upload_map(_map_body(data)))

    async def list_maps(self, limit: int = 100, offset: int = 0) -> MapList:
        return await self._run(calls.list_maps(limit, offset))

    async def get_map(self, map_id: str) -> MapInfo:
        return await self._run(calls.get_map(map_id))

    async def delete_map(self, map_id: str) -> None:
        await self._run(calls.delete_map(map_id))

    async def localize(
        self, map_id: str, features: Features | bytes, *, max_features: int = MAX_FEATURES, seed: int = 0
    ) -> LocalizeResponse:
        return await self._run(calls.localize(map_id, _query_body(features, max_features, seed)))

    async def localize_points(self, map_id: str, descriptors_ND: np.ndarray, points_cam_N3: np.ndarray) -> LocalizeResponse:
        return await self._run(calls.localize(map_id, encode_rgbd_query(descriptors_ND, points_cam_N3)))

    async def localize_rgb(
        self, map_id: str, features: Features, camera: CameraModel, *, max_features: int = MAX_FEATURES
    ) -> LocalizeResponse:
        return await self._run(calls.localize(map_id, features.to_rgb_query(camera, max_features)))

    async def localize_frame(
        self,
        map_id: str,
        extractor: FeatureExtractor,
        rgb_HW3: np.ndarray,
        depth_HW: np.ndarray,
        camera: CameraModel,
        *,
        max_features: int = MAX_FEATURES,
    ) -> LocalizeResponse:
        # the network runs in a worker thread so the event loop keeps serving
        feats = await asyncio.to_thread(extractor.extract, rgb_HW3, depth_HW, camera)
        return await self.localize(map_id, feats, max_features=max_features)

    async def list_extractors(self) -> ExtractorList:
        return await self._run(calls.list_extractors())

    async def extractor_info(self, extractor_id: str = DEFAULT_EXTRACTOR) -> ExtractorInfo:
        return await self._run(calls.extractor_info(extractor_id))

    async def download_extractor(self, extractor_id: str = DEFAULT_EXTRACTOR, cache_dir: str | Path | None = None) -> Path:
        folder = Path(cache_dir) if cache_dir else calls.default_cache_dir()
        info = await self.extractor_info(extractor_id)
        cached = await asyncio.to_thread(calls.cached_model, folder, info)
        if cached is not None:
            return cached
        response = await self._run(calls.extractor_model(extractor_id))
        return await asyncio.to_thread(calls.store_model, folder, info, response)

    async def feature_extractor(
        self,
        map_id: str | None = None,
        *,
        extractor_id: str | None = None,
        cache_dir: str | Path | None = None,
        num_threads: int = 1,
    ) -> FeatureExtractor:
        info = await self.get_map(map_id) if map_id else None
        ex_id = extractor_id or (info.extractor.id if info else DEFAULT_EXTRACTOR)
        path = await self.download_extractor(ex_id, cache_dir)
        return FeatureExtractor(path, scale=_scale_of(info), num_threads=num_threads)
