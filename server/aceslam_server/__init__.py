"""ACE-SLAM relocalization server: signed maps over HTTP, pose queries, multi-tenant API keys."""

__version__ = "0.1.0"

__all__ = ["__version__", "create_app"]


def __getattr__(name: str):
    # lazy, so `aceslam-server keys create` does not pay for importing FastAPI and torch
    if name == "create_app":
        from .app import create_app

        return create_app
    raise AttributeError(name)
