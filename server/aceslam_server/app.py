"""The app factory: ``create_app(settings)`` → a FastAPI app with its own services and metrics."""

from __future__ import annotations

import logging
from collections.abc import Callable

from fastapi import FastAPI

from . import __version__, extractors, sessions
from .errors import install_handlers
from .metrics import Metrics, MetricsMiddleware
from .routes import ops_router, router
from .service import Services
from .settings import Settings

log = logging.getLogger(__name__)


def create_app(settings: Settings | None = None, services: Callable[[Settings, Metrics], Services] = Services) -> FastAPI:
    """A ready-to-serve app. Opens (and recovers) the data dir now, so TestClient needs no lifespan.

    ``services`` builds the use cases: :class:`Services` computes poses in this process; the Ray
    engine's ingress passes one that sends them to its ``Localizer`` deployment (``ray_engine.py``).
    """
    settings = settings or Settings()
    metrics = Metrics()
    app = FastAPI(
        title="ACE-SLAM relocalization server",
        version=__version__,
        description="Hosts signed scene-coordinate maps and answers pose queries. Wire format: docs/protocol.md.",
    )
    app.state.settings = settings
    app.state.metrics = metrics
    app.state.services = services(settings, metrics)
    install_handlers(app)
    app.include_router(router)
    app.include_router(ops_router)
    extractors.install(app)
    sessions.install(app)
    app.add_middleware(MetricsMiddleware, metrics=metrics)
    return app
