"""Light ACE-SLAM client for AR apps: HTTP + sessions + ONNX features; never imports torch.

Public API (``from aceslam_client import ...``)::

    Client, AsyncClient                 maps, localize, extractor download (client.py)
    Session                             streaming SLAM session over a WebSocket (session.py)
    FeatureExtractor, Features          on-device features with onnxruntime (features.py)
    CameraModel                         pinhole intrinsics (+ OpenCV distortion) (wire.py)
    poses                               OpenCV <-> OpenGL/ARKit <-> Unity world_from_cam (poses.py)
    errors                              typed exceptions, one per problem+json code family

Names are imported on first use, so the server (which needs only ``aceslam_client.wire``) does
not load httpx, websockets or onnxruntime through this package.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS: dict[str, str] = {
    "Client": "client", "AsyncClient": "client",
    "Session": "session",
    "FeatureExtractor": "features", "Features": "features", "FeatureError": "features",
    "CameraModel": "wire", "LocalizeResponse": "wire", "MapInfo": "wire", "MapList": "wire", "WireError": "wire",
    "ExtractorInfo": "models", "FinishedMessage": "models", "PoseMessage": "models", "ReadyMessage": "models",
    "SessionIntrinsics": "models",
    **{name: "errors" for name in (
        "AceSlamClientError", "ApiError", "ArtifactRejectedError", "BadRequestError", "ConflictError",
        "DescriptorMismatchError", "ExtractorNotFoundError", "ForbiddenError", "IntegrityError", "MapNotFoundError",
        "NotFoundError", "PayloadTooLargeError", "ServerError", "SessionBusyError", "SessionError", "TransportError",
        "UnauthorizedError", "UnprocessableError",
    )},
}
_MODULES = ("errors", "poses", "wire", "models", "framing", "features", "client", "session")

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
