"""Extractor models for devices: ``GET /v1/extractors``, ``/v1/extractors/{id}/info``, ``/v1/extractors/{id}``.

A device must compute exactly the features the server's maps were built from, so the server
serves the ONNX export of its extractor (``aceslam.features.onnx_export``) with its SHA-256
(``X-Content-SHA256``, also the strong ``ETag``; ``If-None-Match`` answers 304). The model is
exported once, on first request, into ``DATA_DIR/extractors/`` (model then sidecar JSON, each
written atomically: a sidecar exists only next to a complete model) and re-exported if the files
no longer match. The model is the openly licensed XFeat network: these endpoints need no API key.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
import threading
from pathlib import Path
from typing import Annotated

import anyio.to_thread
from fastapi import APIRouter, FastAPI, Request, Response
from fastapi import Path as PathParam

from aceslam.config import FeatureConfig
from aceslam.features.extractors import sha256_file
from aceslam.features.onnx_export import export_extractor
from aceslam_client.protocol.models import ExtractorInfo, ExtractorList

from .errors import ProblemError
from .routes import _problems

log = logging.getLogger(__name__)

SHA256_HEADER = "X-Content-SHA256"
ONNX_MEDIA_TYPE = "application/octet-stream"
#: extractors the server can export (the ACE encoder needs user weights: never served)
EXPORTABLE: dict[str, FeatureConfig] = {"xfeat-dense": FeatureConfig(kind="xfeat")}
EXTRACTOR_ID = PathParam(min_length=1, max_length=64, pattern=r"^[a-z0-9][a-z0-9._-]*$")


class ExtractorStore:
    """The exported models under one folder; thread-safe, exports at most once per id."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self._lock = threading.Lock()
        self._infos: dict[str, ExtractorInfo] = {}

    def model_path(self, extractor_id: str) -> Path:
        return self.folder / f"{extractor_id}.onnx"

    def info(self, extractor_id: str) -> ExtractorInfo:
        """The model's info, exporting it first when needed (blocking: seconds on first use)."""
        if extractor_id not in EXPORTABLE:
            raise ProblemError(404, "extractor_not_found", f"this server serves {sorted(EXPORTABLE)}, not {extractor_id!r}")
        with self._lock:
            if extractor_id not in self._infos:
                self._infos[extractor_id] = self._load(extractor_id) or self._export(extractor_id)
            return self._infos[extractor_id]

    def _load(self, extractor_id: str) -> ExtractorInfo | None:
        """The info of an earlier export whose model still hashes to what its sidecar says."""
        model, sidecar = self.model_path(extractor_id), self.folder / f"{extractor_id}.json"
        if not (model.is_file() and sidecar.is_file()):
            return None
        try:
            raw = json.loads(sidecar.read_text())
            raw["size_bytes"] = model.stat().st_size
            info = ExtractorInfo.model_validate(raw)
        except (OSError, ValueError) as e:
            log.warning("ignoring unreadable extractor sidecar %s: %s", sidecar, e)
            return None
        if sha256_file(model) != info.onnx_sha256:
            log.warning("extractor model %s does not match its sidecar: exporting again", model)
            return None
        return info

    def _export(self, extractor_id: str) -> ExtractorInfo:
        self.folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=self.folder, prefix=".export-") as tmp:
            path, meta = export_extractor(tmp, EXPORTABLE[extractor_id])
            # model first, sidecar last: a sidecar is only ever next to a complete model
            os.replace(path, self.model_path(extractor_id))
            os.replace(Path(tmp) / f"{extractor_id}.json", self.folder / f"{extractor_id}.json")
        info = self._load(extractor_id)
        if info is None:
            raise ProblemError(500, "extractor_export_failed", "the extractor model could not be exported")
        log.info("exported extractor %s (%d bytes, sha256 %s)", extractor_id, info.size_bytes, info.onnx_sha256)
        return info


def store(request: Request) -> ExtractorStore:
    return request.app.state.extractors


router = APIRouter(prefix="/v1/extractors", tags=["extractors"])


@router.get("", response_model=ExtractorList, summary="extractor models this server serves")
async def list_extractors(request: Request) -> ExtractorList:
    st = store(request)
    infos = [await anyio.to_thread.run_sync(st.info, ex_id) for ex_id in sorted(EXPORTABLE)]
    return ExtractorList(extractors=infos)


@router.get(
    "/{extractor_id}/info",
    response_model=ExtractorInfo,
    summary="an extractor model's hashes, dim, scale",
    responses=_problems(404, 422),
)
async def extractor_info(request: Request, extractor_id: Annotated[str, EXTRACTOR_ID]) -> ExtractorInfo:
    return await anyio.to_thread.run_sync(store(request).info, extractor_id)


@router.get(
    "/{extractor_id}",
    summary="the extractor's ONNX model (bytes; SHA-256 in X-Content-SHA256 and ETag)",
    response_class=Response,
    responses={200: {"content": {ONNX_MEDIA_TYPE: {}}}, 304: {"description": "If-None-Match matched"}, **_problems(404, 422)},
)
async def extractor_model(request: Request, extractor_id: Annotated[str, EXTRACTOR_ID]) -> Response:
    st = store(request)
    info = await anyio.to_thread.run_sync(st.info, extractor_id)
    etag = f'"{info.onnx_sha256}"'
    headers = {SHA256_HEADER: info.onnx_sha256, "ETag": etag, "Cache-Control": "public, max-age=86400"}
    if etag in [t.strip() for t in request.headers.get("if-none-match", "").split(",")]:
        return Response(status_code=304, headers=headers)
    data = await anyio.to_thread.run_sync(st.model_path(extractor_id).read_bytes)
    return Response(content=data, media_type=ONNX_MEDIA_TYPE, headers=headers)


def install(app: FastAPI) -> None:
    """Register the extractor routes and their store (``DATA_DIR/extractors``) on ``app``."""
    app.state.extractors = ExtractorStore(app.state.settings.data_dir / "extractors")
    app.include_router(router)
