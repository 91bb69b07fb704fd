"""HTTP routes (``/v1``): health, readiness, maps, localize, metrics. Thin: parsing, auth, status codes.

The binary bodies (artifact upload, localize request) are read from the stream with a size limit
(:mod:`.body`) and described in OpenAPI as ``application/octet-stream``.
"""

from __future__ import annotations

import time
from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, Request, Response
from fastapi.responses import JSONResponse

from aceslam import __version__ as sdk_version
from aceslam_client.protocol.models import Health, LocalizeResponse, MapInfo, MapList, Problem, Ready

from .auth import Principal, require
from .body import read_limited
from .errors import PROBLEM_JSON
from .service import Services, to_map_info

MAP_ID = Path(min_length=1, max_length=64, description="the map's id (a UUID)")


def _binary_body(description: str) -> dict:
    return {
        "requestBody": {
            "required": True,
            "description": description,
            "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
        }
    }


def _problems(*statuses: int) -> dict:
    return {s: {"model": Problem, "content": {PROBLEM_JSON: {}}, "description": "problem+json"} for s in statuses}


def services(request: Request) -> Services:
    return request.app.state.services


router = APIRouter(prefix="/v1")
Svc = Annotated[Services, Depends(services)]


@router.get("/health", response_model=Health, summary="liveness")
async def health() -> Health:
    return Health(version=sdk_version)


@router.get("/ready", response_model=Ready, summary="readiness: storage, trusted keys, compute", responses=_problems(503))
async def ready(svc: Svc) -> JSONResponse:
    checks = svc.readiness()
    body = Ready(ready=all(checks.values()), checks=checks)
    return JSONResponse(body.model_dump(), status_code=200 if body.ready else 503)


@router.post(
    "/maps",
    status_code=201,
    response_model=MapInfo,
    summary="upload a signed .acemap artifact",
    openapi_extra=_binary_body("the .acemap file, at most 32 MB; its signature must verify against the trusted keys"),
    responses=_problems(400, 401, 403, 409, 413, 422),
)
async def upload_map(
    request: Request, svc: Svc, response: Response, who: Annotated[Principal, Depends(require("maps:write"))]
) -> MapInfo:
    async with svc.upload_slots:  # bounds the memory held by uploads in flight
        data = await read_limited(request, svc.settings.max_upload_bytes)
        record = await svc.upload(who, data)
    response.headers["Location"] = f"/v1/maps/{record.map_id}"
    return to_map_info(record)


@router.get("/maps", response_model=MapList, summary="the tenant's maps", responses=_problems(401, 403, 422))
async def list_maps(
    svc: Svc,
    who: Annotated[Principal, Depends(require("maps:read"))],
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=2**31)] = 0,
) -> MapList:
    records, total = await svc.list_maps(who, limit, offset)
    return MapList(maps=[to_map_info(r) for r in records], total=total)


@router.get("/maps/{map_id}", response_model=MapInfo, summary="one map's metadata", responses=_problems(401, 403, 404, 422))
async def get_map(svc: Svc, who: Annotated[Principal, Depends(require("maps:read"))], map_id: Annotated[str, MAP_ID]) -> MapInfo:
    return to_map_info(await svc.get_map(who, map_id))


@router.delete("/maps/{map_id}", status_code=204, summary="delete a map", responses=_problems(401, 403, 404, 422))
async def delete_map(
    svc: Svc, who: Annotated[Principal, Depends(require("maps:write"))], map_id: Annotated[str, MAP_ID]
) -> Response:
    await svc.delete_map(who, map_id)
    return Response(status_code=204)


@router.post(
    "/maps/{map_id}/localize",
    response_model=LocalizeResponse,
    summary="pose of a query frame (binary request, docs/protocol.md)",
    openapi_extra=_binary_body("a localize request (magic ACEQ), at most 4 MB"),
    responses=_problems(400, 401, 403, 404, 413, 422),
)
async def localize(
    request: Request, svc: Svc, who: Annotated[Principal, Depends(require("localize"))], map_id: Annotated[str, MAP_ID]
) -> LocalizeResponse:
    started = time.perf_counter()
    body = await read_limited(request, svc.settings.max_query_bytes)
    return await svc.localize(who, map_id, body, started)


ops_router = APIRouter()


@ops_router.get("/metrics", summary="Prometheus metrics", response_class=Response)
async def metrics(request: Request) -> Response:
    m = request.app.state.metrics
    return Response(m.render(), media_type=m.content_type)
