"""Fixtures for the server tests: signing keys, a trained map of a short synthetic sequence (built
once per session), a throwaway PostgreSQL server (one per session, a fresh database per test), and
an app with three API keys (two tenants) on each storage backend: ``env`` and ``env_factory`` run
every test that uses them twice, on SQLite (``[sqlite]``) and on PostgreSQL (``[postgres]``), and
``env`` tests once more on the Ray Serve engine (``[ray]``, one local Ray cluster per session)."""

from __future__ import annotations

import os

import pytest

from aceslam.artifact import build_artifact, serialize
from aceslam.config import SlamConfig
from aceslam.io.synthetic import SyntheticSequence, preset
from aceslam.slam.runner import run_slam
from server_helpers import Env, EveryOther, Signer, TrainedMap, _signer, make_env

BACKENDS = ["sqlite", "postgres"]
# an `env` test runs on the local engine on each backend, and on the Ray Serve engine over real HTTP
ENV_KINDS = ["sqlite", "postgres", "ray"]
_TEMPLATE_DB = "aceslam_template"


@pytest.fixture(scope="session")
def pg_server():
    """A throwaway PostgreSQL server (tests/server/pg.py) with a template database holding the schema.

    Skipped when no PostgreSQL binaries are found, failed instead when ACESLAM_REQUIRE_POSTGRES=1
    (.ci/run sets it, so a missing install step cannot pass as skips).
    """
    from pg import PgUnavailable, start_pg

    try:
        import psycopg  # noqa: F401

        server = start_pg()
    except (PgUnavailable, ImportError) as e:
        reason = f"PostgreSQL tests need a server and psycopg: {e}"
        if os.environ.get("ACESLAM_REQUIRE_POSTGRES") == "1":
            pytest.fail(reason)
        pytest.skip(reason)
    from aceslam_server.storage.postgres import PostgresStorage

    server.admin(f"CREATE DATABASE {_TEMPLATE_DB}")
    PostgresStorage(server.url(_TEMPLATE_DB), pooled=False).close()  # schema once; copied per test
    yield server
    server.stop()


@pytest.fixture()
def pg_url(pg_server) -> str:
    """A fresh database (a copy of the schema template) for this test alone."""
    return pg_server.new_database(template=_TEMPLATE_DB)


@pytest.fixture(params=BACKENDS)
def backend(request) -> str | None:
    """The storage backend of this test run: None (SQLite in the data dir) or a PostgreSQL URL."""
    return request.getfixturevalue("pg_url") if request.param == "postgres" else None


@pytest.fixture(scope="session")
def signer(tmp_path_factory) -> Signer:
    return _signer(tmp_path_factory.mktemp("signer"))


@pytest.fixture(scope="session")
def other_signer(tmp_path_factory) -> Signer:
    return _signer(tmp_path_factory.mktemp("other-signer"))


@pytest.fixture(scope="session")
def trained_map(signer) -> TrainedMap:
    """ACE-SLAM offline on the even frames of a 40-frame synthetic orbit (320×240), features of the odd frames; a short finalize (1,000 steps)."""
    seq = SyntheticSequence(preset("demo", num_frames=40, width=320, height=240, fx=262.5, fy=262.5))
    cfg = SlamConfig(mode="offline", seed=0).with_overrides(features={"scale": 1.0}, finalize={"steps": 1000})
    run = run_slam(EveryOther(seq, 0), cfg)
    ex = run.extractor
    art = build_artifact(run.system.head, ex.extractor_id, ex.weights_sha256, ex.descriptor_dim, {"feature_scale": 1.0})
    held_out = {i: ex.extract(seq.frame(i), seq.intrinsics) for i in range(1, len(seq), 2)}
    return TrainedMap(seq, art, serialize(art, signer.private_key), ex, held_out, seq.frame(1))


def pytest_generate_tests(metafunc):
    """``env`` tests run on each of ENV_KINDS; ``@pytest.mark.local_only`` ones (in-process internals) not on Ray."""
    if "env" in metafunc.fixturenames:
        local_only = metafunc.definition.get_closest_marker("local_only") is not None
        metafunc.parametrize("env_kind", [k for k in ENV_KINDS if not (local_only and k == "ray")])


def pytest_collection_modifyitems(items):
    # the tests on the Ray cluster last: it starts once, at the first of them, and ends with the
    # session, never idling beside other tests
    def on_ray(item) -> bool:
        callspec = getattr(item, "callspec", None)
        return "ray_serve" in getattr(item, "fixturenames", ()) or (
            callspec is not None and callspec.params.get("env_kind") == "ray"
        )

    items.sort(key=on_ray)


@pytest.fixture(scope="session")
def ray_serve(request, tmp_path_factory, signer):
    """The Ray Serve engine on a local Ray cluster (tests/server/ray_helpers.py), one per session:
    on PostgreSQL when there is one, else SQLite. Skipped when Ray is not installed."""
    pytest.importorskip("ray.serve", reason="the Ray engine tests need the scale extra (ray[serve])")
    from ray_helpers import start_ray_serve, stop_ray_serve

    try:
        url = request.getfixturevalue("pg_server").new_database(template=_TEMPLATE_DB)
    except pytest.skip.Exception:
        url = None  # no PostgreSQL here: the deployment's replicas share one SQLite data dir
    served = start_ray_serve(tmp_path_factory.mktemp("ray") / "data", signer, database_url=url)
    yield served
    stop_ray_serve()


@pytest.fixture()
def env(request, tmp_path, signer, env_kind) -> Env:
    """The app of one ENV_KINDS entry, with keys ``a``, ``a_read`` (tenant A), ``b`` (tenant B)."""
    if env_kind == "ray":
        e: Env = request.getfixturevalue("ray_serve").env()
    else:
        url = request.getfixturevalue("pg_url") if env_kind == "postgres" else None
        e = make_env(tmp_path, signer, database_url=url)
    yield e
    e.close()


@pytest.fixture()
def env_factory(tmp_path, signer, backend, request):
    """``env_factory(name, **settings)`` → an :class:`Env` on its own data dir (and, on PostgreSQL,
    its own database); all closed after the test."""
    made: list[Env] = []

    def factory(name: str = "custom", **overrides) -> Env:
        url = request.getfixturevalue("pg_server").new_database(template=_TEMPLATE_DB) if backend else None
        made.append(make_env(tmp_path / name, signer, database_url=url, **overrides))
        return made[-1]

    yield factory
    for e in made:
        e.close()
