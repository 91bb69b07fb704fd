"""Light ACE-SLAM client for AR apps: HTTP + sessions + ONNX features; never imports torch.

Its own distribution, ``aceslam-client`` (``pip install ./client``): numpy, OpenCV, onnxruntime,
httpx, websockets, pydantic. Public API (``from aceslam_client import ...``)::

    Client, AsyncClient                 maps, localize, extractor download (client.py)
    Session                             streaming SLAM session over a WebSocket (session.py)
    FeatureExtractor, Features          on-device features with onnxruntime (features.py)
    CameraModel                         pinhole intrinsics (+ OpenCV distortion) (protocol/wire.py)
    poses                               OpenCV <-> OpenGL/ARKit <-> Unity world_from_cam (poses.py)
    geometry                            numpy rotations, rigid transforms, unprojection (geometry.py)
    protocol                            the wire format and JSON models, shared with the server
    errors                              typed exceptions, one per problem+json code family

Every exception it raises is an :class:`AceSlamClientError` (``errors.py``)::

    AceSlamClientError
    ├── TransportError              server unreachable, connection broken (after the retries)
    ├── IntegrityError              downloaded bytes do not match their SHA-256
    ├── SessionError                a session ended without its ``finished`` message
    ├── FeatureError                extractor model unloadable, frame does not fit it
    ├── WireError (+ ValueError)    a request / frame that cannot be encoded or decoded; ``code``
    └── ApiError                    the server refused: ``status``, ``code``, ``detail``
        ├── BadRequestError             400
        ├── UnauthorizedError           401
        ├── ForbiddenError              403
        ├── NotFoundError               404
        │   ├── MapNotFoundError            map_not_found
        │   └── ExtractorNotFoundError      extractor_not_found
        ├── ConflictError               409 (map_exists)
        ├── PayloadTooLargeError        413
        ├── UnprocessableError          422
        │   ├── ArtifactRejectedError       artifact_*
        │   └── DescriptorMismatchError     descriptor_dim_mismatch, extractor_mismatch
        ├── SessionBusyError            503 too_many_sessions
        └── ServerError                 other 5xx

Names are imported on first use, so the server (which needs only ``aceslam_client.protocol``)
does not load httpx, websockets or onnxruntime through this package.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS: dict[str, str] = {
    "Client": "client",
    "AsyncClient": "client",
    "Session": "session",
    "FeatureExtractor": "features",
    "Features": "features",
    "CameraModel": "protocol.wire",
    "LocalizeResponse": "protocol.models",
    "MapInfo": "protocol.models",
    "MapList": "protocol.models",
    "ExtractorInfo": "protocol.models",
    "FinishedMessage": "protocol.messages",
    "PoseMessage": "protocol.messages",
    "ReadyMessage": "protocol.messages",
    "SessionIntrinsics": "protocol.messages",
    **{
        name: "errors"
        for name in (
            "AceSlamClientError",
            "ApiError",
            "ArtifactRejectedError",
            "BadRequestError",
            "ConflictError",
            "DescriptorMismatchError",
            "ExtractorNotFoundError",
            "FeatureError",
            "ForbiddenError",
            "IntegrityError",
            "MapNotFoundError",
            "NotFoundError",
            "PayloadTooLargeError",
            "ServerError",
            "SessionBusyError",
            "SessionError",
            "TransportError",
            "UnauthorizedError",
            "UnprocessableError",
            "WireError",
        )
    },
}
_MODULES = ("errors", "geometry", "poses", "protocol", "features", "client", "session")

__all__ = sorted([*_EXPORTS, *_MODULES, "__version__"])


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    elif name in _MODULES:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
