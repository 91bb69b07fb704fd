"""The Ray Serve engine (``aceslam-server serve --engine ray``): the same HTTP API on a Ray cluster.

::

    HTTP ─► Serve proxy ─► Ingress replica: create_app (auth, uploads, listing, sessions; decodes
                           and checks every query, so bad input is the local engine's 4xx)
                              └─ handle.options(multiplexed_model_id="<tenant_id>:<map_id>")
                                     .localize(query, sha256) ─► a Localizer replica

A ``Localizer`` replica loads maps on demand through ``@serve.multiplexed`` (at most
``ray_max_maps_per_replica``, least recently used unloaded first), and Serve routes a query to a
replica that already holds its map when one does. It loads with the local engine's own loader
(:func:`.service.load_map`) and answers with its :class:`.compute.Localizer`, so an answer is
exactly the local engine's for the same query and ``ransac_seed``. Failures it meets come back as
the same problem+json (``status, code, detail``) the local engine would give; a replica that dies
costs only the queries it held, and those are sent once more (``ray_localize_retries``: localize is
read-only) before a 503 ``localizer_unavailable``. Every replica reads the one storage
``open_storage(settings)`` selects: the shared SQLite data dir of one machine, or PostgreSQL.
"""

from __future__ import annotations

import asyncio
import logging
import os
import signal
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import torch
from ray import serve
from ray.exceptions import ActorDiedError, ActorUnavailableError, RayActorError
from ray.serve.exceptions import ReplicaUnavailableError
from ray.serve.handle import DeploymentHandle

from aceslam import errors as sdk
from aceslam.device import resolve_device
from aceslam_client.protocol import WireError
from aceslam_client.protocol.wire import Query

from .app import create_app
from .compute import LoadedMap, Localizer, MapKey, Outcome
from .errors import WIRE_STATUS, ProblemError, sdk_status
from .metrics import Metrics
from .service import Services, load_map
from .settings import Settings, SettingsError
from .storage import MapRecord, open_storage

log = logging.getLogger(__name__)

APP_NAME = "aceslam"
_REPLICA_LOST = (RayActorError, ActorDiedError, ActorUnavailableError, ReplicaUnavailableError)
_HIDDEN = "the server could not complete the request"
# Ray passes arguments over 100 KB through its object store, a detour of ~9 ms per query measured
# here (2048 features ~290 KB); a query is at most 4 MB, so inline it. Clusters this module does not
# start: `ray start --head --system-config='{"max_direct_call_object_size": 8388608}'`.
RAY_SYSTEM_CONFIG = {"max_direct_call_object_size": 8 * 1024 * 1024}


def model_id(key: MapKey) -> str:
    """The multiplexed model id of a map: ``"<tenant_id>:<map_id>"``."""
    return f"{key[0]}:{key[1]}"


def parse_model_id(mid: str) -> MapKey:
    tenant, _, map_id = mid.partition(":")
    return int(tenant), map_id


def problem_of(exc: BaseException) -> tuple[int, str, str] | None:
    """``(status, code, detail)`` the ingress's handlers (errors.py) give ``exc``; None: not a known refusal."""
    if isinstance(exc, ProblemError):
        return exc.status, exc.code, exc.detail
    if isinstance(exc, WireError):
        return WIRE_STATUS.get(exc.code, 400), exc.code, str(exc)
    if isinstance(exc, sdk.AceSlamError):
        status = sdk_status(exc)
        return status, exc.code, str(exc) if status < 500 else _HIDDEN
    return None


@dataclass(frozen=True)
class Reply:
    """A Localizer replica's answer: the outcome or a refusal, and what the replica holds now."""

    outcome: Outcome | None
    problem: tuple[int, str, str] | None
    cache_hit: bool
    replica: str
    maps_held: int


class _Held:
    """A map a replica holds; ``@serve.multiplexed`` calls ``__del__`` when it unloads it (LRU)."""

    def __init__(self, owner: dict[str, _Held], mid: str, lm: LoadedMap, sha256: str) -> None:
        self.owner, self.mid, self.lm, self.sha256 = owner, mid, lm, sha256
        owner[mid] = self

    def __del__(self) -> None:  # also run by the GC later: only drop our own entry
        if self.owner.get(self.mid) is self:
            del self.owner[self.mid]


def localizer_deployment(max_maps: int) -> Any:
    """The ``Localizer`` deployment class, holding at most ``max_maps`` maps per replica."""

    @serve.deployment(name="Localizer")
    class LocalizerDeployment:
        """One replica: the storage, the local engine's localizer, the maps it holds."""

        def __init__(self, settings: Settings) -> None:
            if settings.torch_threads:
                torch.set_num_threads(settings.torch_threads)
            self.settings = settings
            self.storage = open_storage(settings)
            self.device = resolve_device(settings.device)
            self.localizer = Localizer(settings, self.device)
            self.pool = ThreadPoolExecutor(settings.compute_workers, thread_name_prefix="localize")
            self.held: dict[str, _Held] = {}
            self.loads = 0
            self.replica = serve.get_replica_context().replica_id.unique_id
            log.info("Localizer replica %s on %s, at most %d maps", self.replica, self.device, max_maps)

        async def _run(self, fn, *args):
            return await asyncio.get_running_loop().run_in_executor(self.pool, fn, *args)

        @serve.multiplexed(max_num_models_per_replica=max_maps)
        async def load(self, mid: str) -> _Held:
            lm = await self._run(load_map, self.storage, parse_model_id(mid), self.storage.trusted_keys, self.device)
            self.loads += 1
            return _Held(self.held, mid, lm, "")

        async def localize(self, query: Query, sha256: str) -> Reply:
            """The pose of a query the ingress decoded and checked, on the request's map."""
            mid = serve.get_multiplexed_model_id()
            hit = mid in self.held
            try:
                held = await self.load(mid)
                if not held.sha256:
                    held.sha256 = sha256  # the registry row the first query on it was checked against
                elif held.sha256 != sha256:  # deleted and registered again with other bytes: reload
                    held.lm = await self._run(load_map, self.storage, parse_model_id(mid), self.storage.trusted_keys, self.device)
                    held.sha256 = sha256
                if query.descriptor_dim != held.lm.descriptor_dim:
                    raise ProblemError(
                        422,
                        "descriptor_dim_mismatch",
                        f"{query.descriptor_dim}-d descriptors sent, map has {held.lm.descriptor_dim}-d",
                    )
                outcome = await self._run(self.localizer.localize, held.lm, query)
            except Exception as e:
                problem = problem_of(e)
                if problem is None:
                    raise  # the ingress logs it and answers 500 internal_error
                return Reply(None, problem, hit, self.replica, len(self.held))
            return Reply(outcome, None, hit, self.replica, len(self.held))

        def stats(self) -> dict:
            """What this replica holds: ``{"replica", "maps" (model ids), "loads"}``."""
            return {"replica": self.replica, "maps": sorted(self.held), "loads": self.loads}

    return LocalizerDeployment


class RayServices(Services):
    """The ingress's use cases: everything local except the pose, which a Localizer replica computes."""

    def __init__(self, settings: Settings, metrics: Metrics, localizer: DeploymentHandle) -> None:
        super().__init__(settings, metrics)
        self.localizer_handle = localizer
        self._held: dict[str, tuple[int, float]] = {}  # replica -> (maps held, monotonic time reported)

    async def _outcome(self, key: MapKey, record: MapRecord, query: Query) -> Outcome:
        handle = self.localizer_handle.options(multiplexed_model_id=model_id(key))
        deadline = time.monotonic() + self.settings.ray_localize_timeout_s
        for attempt in range(self.settings.ray_localize_retries + 1):
            response = handle.localize.remote(query, record.sha256)
            try:
                reply: Reply = await asyncio.wait_for(_result(response), max(deadline - time.monotonic(), 0.001))
                break
            except TimeoutError:
                response.cancel()
                raise ProblemError(
                    503, "localizer_timeout", "no Localizer answered in time; retry later", {"Retry-After": "1"}
                ) from None
            except _REPLICA_LOST as e:
                log.warning("Localizer replica lost during a query (attempt %d): %s", attempt + 1, type(e).__name__)
        else:
            raise ProblemError(503, "localizer_unavailable", "the Localizer replica was lost; retry", {"Retry-After": "1"})
        self._count(reply)
        if reply.problem is not None:
            raise ProblemError(*reply.problem)
        assert reply.outcome is not None  # a Reply has one or the other
        return reply.outcome

    def _count(self, reply: Reply) -> None:
        """The local engine's cache metrics, from the replicas' reports (maps_loaded: all replicas)."""
        (self.metrics.cache_hits if reply.cache_hit else self.metrics.cache_misses).inc()
        now = time.monotonic()
        self._held[reply.replica] = (reply.maps_held, now)
        for replica in [r for r, (_, t) in self._held.items() if now - t > 300]:  # gone or idle: forget
            del self._held[replica]
        self.metrics.maps_loaded.set(sum(n for n, _ in self._held.values()))


async def _result(response) -> Reply:
    return await response


@serve.ingress()
class _Ingress:
    """The FastAPI app of ``create_app``, with poses from the Localizer deployment."""

    def __init__(self, settings: Settings, localizer: DeploymentHandle) -> None:
        if settings.torch_threads:
            torch.set_num_threads(settings.torch_threads)
        self._settings, self._localizer = settings, localizer

    def __serve_build_asgi_app__(self):
        return create_app(self._settings, lambda s, m: RayServices(s, m, self._localizer))


IngressDeployment = serve.deployment(_Ingress, name="Ingress")


def initial_replicas(settings: Settings) -> int:
    """The Localizer replicas at start; raises ``SettingsError`` unless min <= initial <= max."""
    s = settings
    initial = s.ray_initial_replicas or s.ray_min_replicas
    if not s.ray_min_replicas <= initial <= s.ray_max_replicas:
        raise SettingsError("need ACESLAM_RAY_MIN_REPLICAS <= ACESLAM_RAY_INITIAL_REPLICAS <= ACESLAM_RAY_MAX_REPLICAS")
    return initial


def build_app(settings: Settings, gpus_available: bool = False):
    """The Serve application (ingress bound to the Localizer) for ``serve.run``; bounds from settings."""
    s = settings
    initial = initial_replicas(s)
    actor: dict[str, Any] = {"num_cpus": s.ray_replica_cpus}
    if gpus_available and s.device != "cpu":
        actor["num_gpus"] = s.ray_replica_gpus
    autoscaling = {
        "min_replicas": s.ray_min_replicas,
        "initial_replicas": initial,
        "max_replicas": s.ray_max_replicas,
        "target_ongoing_requests": s.ray_target_ongoing_requests,
    }
    localizer = localizer_deployment(s.ray_max_maps_per_replica).options(
        autoscaling_config=autoscaling,
        ray_actor_options=actor,
        max_ongoing_requests=max(4, 2 * s.compute_workers),
    )
    ingress = IngressDeployment.options(num_replicas=s.ray_ingress_replicas, ray_actor_options={"num_cpus": 0})
    return ingress.bind(s, localizer.bind(s))


def app_builder(args: dict[str, Any]):
    """``serve run aceslam_server.ray_engine:app_builder`` (deploy/serve.yaml): ``args`` override ``ACESLAM_*``."""
    import ray

    return build_app(Settings(**args), ray.cluster_resources().get("GPU", 0) > 0)


def deploy(settings: Settings, host: str, port: int) -> str:
    """Start Serve's HTTP proxy on ``host:port`` and run the application; returns its URL.

    Needs ``ray.init`` first (this process is the driver). Blocks until every replica is up.
    """
    import ray

    serve.start(http_options={"host": host, "port": port})
    serve.run(build_app(settings, ray.cluster_resources().get("GPU", 0) > 0), name=APP_NAME, route_prefix="/")
    return f"http://{host}:{port}"


# Ray's default worker port range: a direct ingress port inside it fails to bind at random
RAY_WORKER_PORTS = range(10002, 20000)


def direct_ingress_env(settings: Settings, proxy_port: int) -> dict[str, str]:
    """The ``RAY_SERVE_*`` flags of the direct-ingress fast path (``ray_direct_ingress_port``); {}
    when off. Every Ray process must see them at start, hence the in-process cluster only."""
    first = settings.ray_direct_ingress_port
    if first is None:
        return {}
    last = first + settings.ray_ingress_replicas - 1  # one port per ingress replica on this node
    if settings.ray_address:
        raise SettingsError(
            "ACESLAM_RAY_DIRECT_INGRESS_PORT applies to the in-process cluster only; on a cluster start every node "
            "with the RAY_SERVE_* flags of docs/deploy.md instead"
        )
    ports = range(first, last + 1)
    if proxy_port in ports or any(p in RAY_WORKER_PORTS for p in ports):
        raise SettingsError(
            f"ACESLAM_RAY_DIRECT_INGRESS_PORT: {first}-{last} must lie outside Ray's worker ports "
            f"{RAY_WORKER_PORTS.start}-{RAY_WORKER_PORTS.stop - 1} and differ from --port {proxy_port}"
        )
    return {
        "RAY_SERVE_ENABLE_DIRECT_INGRESS": "1",
        "RAY_SERVE_THROUGHPUT_OPTIMIZED": "1",
        "RAY_SERVE_DIRECT_INGRESS_MIN_HTTP_PORT": str(first),
        "RAY_SERVE_DIRECT_INGRESS_MAX_HTTP_PORT": str(last + 1),
    }


def serve_forever(settings: Settings, host: str, port: int) -> None:
    """``aceslam-server serve --engine ray``: join (or start) the cluster, deploy, wait for SIGINT/SIGTERM."""
    import ray

    initial_replicas(settings)  # bad bounds: one line before any Ray process starts
    fast = direct_ingress_env(settings, port)
    os.environ.update(fast)  # before ray.init: the cluster's processes inherit them
    if settings.ray_address:
        ray.init(address=settings.ray_address)
    else:  # a one-machine cluster of this process (Ray's own ports: every interface, docs/deploy.md)
        ray.init(include_dashboard=False, _system_config=RAY_SYSTEM_CONFIG)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        url = deploy(settings, host, port)
        if fast:
            url = f"http://{host}:{settings.ray_direct_ingress_port} (direct ingress; the proxy stays on {url})"
        log.info("serving on %s (Ray Serve, %s)", url, ray.get_runtime_context().gcs_address)
        stop.wait()
    finally:
        if settings.ray_address:
            serve.delete(APP_NAME)  # the cluster and its proxies stay for others
        else:
            serve.shutdown()
        ray.shutdown()
