"""A local Ray cluster running the Ray Serve engine, HTTP on 127.0.0.1, for the server tests.

One cluster per test session (``conftest.ray_serve``): 2 CPUs, 2 ``Localizer`` replicas holding
at most 2 maps each, an ingress on a free port, on PostgreSQL when the tests have one (else
SQLite). Each test gets an :class:`Env` of its own tenants on the one storage (fresh API keys);
its maps and the signers it trusted are removed when it ends.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

from aceslam_server.auth import create_key
from aceslam_server.settings import Settings
from aceslam_server.storage import open_storage
from server_helpers import ALL_SCOPES, Env, Signer, free_port

REPLICAS = 2
MAPS_PER_REPLICA = 2
_tenants = itertools.count()


def ray_settings(data_dir: Path, **overrides) -> Settings:
    """The test deployment: CPU, 1 torch thread per replica, 2 replicas of at most 2 maps."""
    base = dict(
        data_dir=data_dir,
        device="cpu",
        torch_threads=1,
        ray_min_replicas=REPLICAS,
        ray_max_replicas=REPLICAS,
        ray_max_maps_per_replica=MAPS_PER_REPLICA,
        ray_replica_cpus=1.0,
    )
    return Settings(**{**base, **overrides})


def _trusted_ids(storage) -> set[str]:
    return set(storage.trusted_keys())


def _untrust(settings: Settings, key_ids: set[str]) -> None:
    """Remove signer keys a test trusted: their ``.pub`` files, or their ``trusted_signers`` rows."""
    if not key_ids:
        return
    if settings.database_url:
        import psycopg

        with psycopg.connect(settings.database_url, autocommit=True) as conn:
            conn.execute("DELETE FROM trusted_signers WHERE key_id = ANY(%s)", (sorted(key_ids),))
    else:
        for kid in key_ids:
            (settings.trusted_dir / f"{kid}.pub").unlink(missing_ok=True)


@dataclass
class RayEnv(Env):
    """An :class:`Env` whose client is a real HTTP client (httpx) of the Ray deployment. ``close``
    deletes the tenants' maps and untrusts the signers the test added, so tests do not see each
    other on the one shared deployment."""

    store: Any = None
    trusted_before: set[str] = field(default_factory=set)

    @property
    def storage(self):
        return self.store

    def close(self) -> None:
        try:
            for who in ("a", "b"):
                listed = self.client.get("/v1/maps?limit=1000", headers=self.h(who)).json()
                for m in listed.get("maps", []):
                    self.client.delete(f"/v1/maps/{m['map_id']}", headers=self.h(who))
            _untrust(self.settings, _trusted_ids(self.store) - self.trusted_before)
        finally:
            self.client.close()
            self.store.close()


@dataclass
class RayServe:
    """The running deployment: its URL and settings; handles on its Localizer replicas."""

    url: str
    settings: Settings

    def env(self) -> RayEnv:
        """Fresh tenants ``a`` / ``a_read`` / ``b`` (as :func:`server_helpers.make_env`) on the deployment."""
        n = next(_tenants)
        storage = open_storage(self.settings)
        keys = {
            "a": create_key(storage, f"tenant-a-{n}", ALL_SCOPES),
            "a_read": create_key(storage, f"tenant-a-{n}", frozenset({"maps:read"})),
            "b": create_key(storage, f"tenant-b-{n}", ALL_SCOPES),
        }
        client = httpx.Client(base_url=self.url, timeout=120.0)
        return RayEnv(client, self.settings, keys, storage, _trusted_ids(storage))

    def localizer(self):
        """A handle on the Localizer deployment (this process is the cluster's driver)."""
        from ray import serve

        from aceslam_server.ray_engine import APP_NAME

        return serve.get_deployment_handle("Localizer", app_name=APP_NAME)

    def replica_stats(self) -> list[dict]:
        """``stats()`` of every live Localizer replica: ``{"replica", "maps", "loads"}`` (a replica
        that died but is still known to this process's router answers nothing)."""
        results = self.localizer().broadcast("stats").results(timeout_s=60, return_exceptions=True)
        return [r for r in results if isinstance(r, dict)]


def start_ray_serve(data_dir: Path, signer: Signer, database_url: str | None = None, num_cpus: int = 2, **overrides) -> RayServe:
    """``ray.init`` a one-machine cluster (this process is its driver; Ray maps 127.0.0.1 to the
    node's address for its own ports, so none is asked for), serve HTTP on 127.0.0.1, deploy the engine
    on SQLite in ``data_dir`` or on the PostgreSQL database ``database_url``."""
    import ray

    from aceslam_server.ray_engine import RAY_SYSTEM_CONFIG, deploy

    settings = ray_settings(data_dir, database_url=database_url, **overrides)
    storage = open_storage(settings)  # creates the registry before any replica opens it
    try:
        storage.add_trusted_key(signer.pub_path.read_bytes())
    finally:
        storage.close()
    ray.init(
        address="local",
        num_cpus=num_cpus,
        include_dashboard=False,
        object_store_memory=128 * 1024 * 1024,
        log_to_driver=False,
        configure_logging=False,
        _system_config=RAY_SYSTEM_CONFIG,
    )
    try:
        url = deploy(settings, "127.0.0.1", free_port())
    except BaseException:
        ray.shutdown()
        raise
    return RayServe(url, settings)


def stop_ray_serve() -> None:
    import ray
    from ray import serve

    try:
        serve.shutdown()
    finally:
        ray.shutdown()
