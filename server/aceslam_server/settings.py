"""Server settings: environment variables with the prefix ``ACESLAM_`` (pydantic-settings), frozen.

``ACESLAM_DATA_DIR`` holds everything the server writes (SQLite registry, map blobs, the default
trusted-key folder), unless ``ACESLAM_DATABASE_URL=postgresql://...`` puts all of it in a
PostgreSQL database that several nodes share (storage/postgres.py, docs/deploy.md). Limits default to the issue's contract: map upload ≤ 32 MB, query ≤ 4 MB,
N ≤ 16384 features.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from aceslam.config import QUERY_MIN_INLIER_RATIO, QUERY_RAY_ITERATIONS, QUERY_REFINE_ITERATIONS

from . import AceSlamServerError

MB = 1024 * 1024


class SettingsError(AceSlamServerError, ValueError):
    """A bad ``ACESLAM_*`` value, as one line."""


class Settings(BaseSettings):
    """Every knob of the server, with its default (environment: ``ACESLAM_<NAME>``)."""

    model_config = SettingsConfigDict(env_prefix="ACESLAM_", frozen=True, extra="ignore")

    data_dir: Path = Field(default=Path("./aceslam-data"), description="registry, blobs, trusted keys")
    trusted_keys: Path | None = Field(default=None, description="folder of signer .pub files (default DATA_DIR/trusted)")
    # shared state (tenants, keys, maps + blobs, trusted signers) in PostgreSQL; None = SQLite in DATA_DIR
    database_url: str | None = Field(default=None, description="postgresql://user@host:port/dbname, or None")
    database_pool_size: int = Field(default=8, ge=1, le=256, description="PostgreSQL connections per process")
    database_timeout_s: float = Field(default=10.0, gt=0.0, le=300.0, description="seconds to wait for a connection")
    device: Literal["auto", "cpu", "cuda"] = "auto"
    cache_size: int = Field(default=8, ge=1, le=1024, description="loaded maps kept in the LRU cache")
    max_upload_bytes: int = Field(default=32 * MB, ge=1024)
    max_query_bytes: int = Field(default=4 * MB, ge=64)
    max_features: int = Field(default=16384, ge=1, le=16384)
    compute_workers: int = Field(default=2, ge=1, le=64, description="localize jobs run at once (threads)")
    torch_threads: int | None = Field(default=None, ge=1, description="torch intra-op threads (serve only)")
    # RANSAC: the SDK's query defaults (RansacConfig, QUERY_*_ITERATIONS, QUERY_MIN_INLIER_RATIO); a fixed seed
    # makes a query's answer reproducible
    ransac_seed: int = 0
    ransac_hypotheses: int = Field(default=64, ge=1, le=4096)
    ransac_max_points: int = Field(default=1024, ge=3, le=16384)
    ransac_threshold_m: float = Field(default=0.10, gt=0.0)
    ransac_refine_iterations: int = Field(default=QUERY_REFINE_ITERATIONS, ge=1, le=100)
    ransac_ray_iterations: int = Field(default=QUERY_RAY_ITERATIONS, ge=0, le=20)
    min_inliers: int = Field(default=12, ge=3)
    min_inlier_ratio: float = Field(default=QUERY_MIN_INLIER_RATIO, ge=0.0, le=1.0)
    # RGB-only queries: OpenCV solvePnPRansac (its λ is a share of reprojection inliers, gated apart)
    pnp_min_inlier_ratio: float = Field(default=0.10, ge=0.0, le=1.0)
    pnp_reprojection_px: float = Field(default=8.0, gt=0.0)
    pnp_iterations: int = Field(default=200, ge=1, le=100000)
    # CUDA: concurrent queries on one map share one head forward pass (see compute.py)
    batch_window_ms: float = Field(default=2.0, ge=0.0, le=100.0)
    batching: Literal["auto", "on", "off"] = "auto"
    max_concurrent_uploads: int = Field(default=2, ge=1, le=64)
    # streaming SLAM sessions (sessions.py): each runs a mapping thread, so keep them few
    max_sessions: int = Field(default=2, ge=1, le=64)
    session_idle_timeout_s: float = Field(default=30.0, gt=0.0, le=3600.0)
    session_max_frames: int = Field(default=108000, ge=1, description="frames per session (1 h at 30 Hz)")
    session_preset: str | None = Field(default=None, description="SDK preset of sessions; None = hardware default")
    # a session's final refit holds a mapping thread for ~1-2.5 min on a CPU: cap it on a busy server
    session_final_steps: int | None = Field(default=None, ge=0, description="final refit map steps; None = the preset's")
    log_level: str = "INFO"
    # Ray Serve engine (`serve --engine ray`, ray_engine.py; docs/deploy.md)
    # the Ray cluster to join ("auto" = the one `ray start` runs here); None starts one in-process
    ray_address: str | None = None
    # Localizer replicas: autoscaling bounds and the start count between them
    ray_min_replicas: int = Field(default=1, ge=1, le=1024)
    ray_max_replicas: int = Field(default=2, ge=1, le=1024)
    ray_initial_replicas: int | None = Field(default=None, ge=1, le=1024)
    # queries in flight per Localizer replica the autoscaler aims at
    ray_target_ongoing_requests: float = Field(default=2.0, gt=0.0, le=1000.0)
    # maps each Localizer replica keeps loaded (@serve.multiplexed LRU); queries route to holders
    ray_max_maps_per_replica: int = Field(default=8, ge=1, le=1024)
    # CPUs reserved per Localizer replica (Ray also sets its OMP/torch threads from this)
    ray_replica_cpus: float = Field(default=1.0, ge=0.0, le=256.0)
    # GPUs per Localizer replica, used when the cluster has GPUs and ACESLAM_DEVICE is not cpu
    ray_replica_gpus: float = Field(default=1.0, ge=0.0, le=16.0)
    # replicas of the HTTP ingress (auth, uploads, listing, sessions); 1 with SQLite
    ray_ingress_replicas: int = Field(default=1, ge=1, le=64)
    # a query whose replica died is sent once more per retry (localize is read-only), then 503
    ray_localize_retries: int = Field(default=1, ge=0, le=5)
    # a query not answered by the Localizer deployment in this many seconds is a 503
    ray_localize_timeout_s: float = Field(default=30.0, gt=0.0, le=600.0)
    # Ray Serve's experimental direct ingress (the ingress replica takes HTTP on this port, no proxy
    # hop) + throughput-optimized mode, for the in-process cluster; None = off (docs/deploy.md)
    ray_direct_ingress_port: int | None = Field(default=None, ge=1024, le=65535)

    @field_validator("database_url")
    @classmethod
    def _postgres_url(cls, v: str | None) -> str | None:
        if v and not v.startswith(("postgresql://", "postgres://")):
            raise ValueError("must be a postgresql:// URL (unset it for the embedded SQLite registry)")
        return v or None

    @property
    def trusted_dir(self) -> Path:
        return self.trusted_keys if self.trusted_keys is not None else self.data_dir / "trusted"

    @property
    def db_path(self) -> Path:
        return self.data_dir / "registry.sqlite3"

    @property
    def maps_dir(self) -> Path:
        return self.data_dir / "maps"
