"""Prometheus metrics, one :class:`CollectorRegistry` per app (so tests can build many apps).

Labels are low-cardinality only: route *templates* (``/v1/maps/{map_id}``), methods, status codes,
query kinds. Never map ids, tenants or keys.
"""

from __future__ import annotations

import time

from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from starlette.types import ASGIApp, Message, Receive, Scope, Send

_LATENCY_BUCKETS = (0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.25, 0.5, 1.0, 2.5, 5.0)


class Metrics:
    """The server's metric families."""

    content_type = CONTENT_TYPE_LATEST

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.requests = Counter("aceslam_http_requests", "HTTP requests", ["route", "method", "status"], registry=r)
        self.request_seconds = Histogram(
            "aceslam_http_request_duration_seconds", "HTTP request latency", ["route"], buckets=_LATENCY_BUCKETS, registry=r
        )
        self.localize_seconds = Histogram(
            "aceslam_localize_duration_seconds",
            "localize compute latency (decode to pose)",
            ["kind"],
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.localize_results = Counter("aceslam_localize_results", "localize outcomes", ["kind", "success"], registry=r)
        self.maps_loaded = Gauge("aceslam_maps_loaded", "maps held in the model cache", registry=r)
        self.cache_hits = Counter("aceslam_map_cache_hits", "model cache hits", registry=r)
        self.cache_misses = Counter("aceslam_map_cache_misses", "model cache misses (map loaded from disk)", registry=r)
        self.batch_size = Histogram(
            "aceslam_localize_batch_size", "queries per head forward pass", buckets=(1, 2, 4, 8, 16, 32, 64), registry=r
        )

    def render(self) -> bytes:
        return generate_latest(self.registry)


class MetricsMiddleware:
    """Pure ASGI middleware counting requests by matched route template, method and status."""

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        status = {"code": 500}
        start = time.perf_counter()

        async def send_wrapper(message: Message) -> None:
            if message["type"] == "http.response.start":
                status["code"] = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            route = scope.get("route")
            template = getattr(route, "path", None) or "unmatched"
            self.metrics.requests.labels(template, scope.get("method", ""), str(status["code"])).inc()
            self.metrics.request_seconds.labels(template).observe(time.perf_counter() - start)
