"""The PostgreSQL backend on a real (throwaway) server: one-transaction uploads, racing nodes, the
schema version, trusted keys shared by every node, the CLI against ACESLAM_DATABASE_URL, and a
SIGKILLed server mid-upload on both backends (benchmarks/upload_crash.py)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import threading
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import psycopg  # the dev extra brings it (with the scale extra's pool)
import pytest

from aceslam.errors import KeyFileError
from aceslam_server.app import create_app
from aceslam_server.settings import Settings
from aceslam_server.storage import (
    MapExistsError,
    SchemaVersionError,
    Storage,
    StorageError,
    StorageUnavailableError,
    open_storage,
)
from aceslam_server.storage.postgres import SCHEMA_VERSION, PostgresStorage
from server_helpers import make_env, tiny_map

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "upload_crash.py"


def _load_upload_crash():
    spec = importlib.util.spec_from_file_location("upload_crash", BENCH)
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    sys.modules["upload_crash"] = module
    spec.loader.exec_module(module)
    return module


def _count(url: str, table: str) -> int:
    with psycopg.connect(url) as conn:
        row = conn.execute(f"SELECT count(*) FROM {table}".encode()).fetchone()
    assert row is not None
    return int(row[0])


def _cli(*args: str, url: str | None = None, data_dir: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "ACESLAM_DATABASE_URL"}
    if url:
        env["ACESLAM_DATABASE_URL"] = url
    return subprocess.run(
        [sys.executable, "-m", "aceslam_server.cli", *args, "--data-dir", str(data_dir)], capture_output=True, text=True, env=env
    )


@pytest.fixture()
def st(pg_url):
    s = PostgresStorage(pg_url)
    yield s
    s.close()


@pytest.mark.parametrize("failure", ["exception", "connection_lost"])
def test_upload_is_one_transaction(st, pg_url, monkeypatch, failure):
    tid = st.ensure_tenant("t")
    map_id = str(uuid.uuid4())

    def fail_between_the_inserts(conn, *args):
        # the maps row is inserted (not committed); now the upload dies before its blob
        if failure == "exception":
            raise RuntimeError("worker died")
        with psycopg.connect(pg_url, autocommit=True) as admin:
            admin.execute("SELECT pg_terminate_backend(%s)", (conn.info.backend_pid,))
        conn.execute("SELECT 1")

    monkeypatch.setattr(PostgresStorage, "_insert_blob", staticmethod(fail_between_the_inserts))
    with pytest.raises(RuntimeError if failure == "exception" else StorageUnavailableError):
        st.add_map(tid, map_id, b"blob" * 1000, "0" * 64, {})
    monkeypatch.undo()
    assert st.get_map(tid, map_id) is None and st.list_maps(tid, 10, 0) == ([], 0)
    assert _count(pg_url, "maps") == 0 and _count(pg_url, "map_blobs") == 0
    # the pool replaced the killed connection; the same upload now succeeds, row and blob together
    st.add_map(tid, map_id, b"blob" * 1000, "0" * 64, {"k": 1})
    assert st.read_blob(st.get_map(tid, map_id)) == b"blob" * 1000
    assert st.delete_map(tid, map_id) and _count(pg_url, "map_blobs") == 0  # the blob goes with its row


def test_two_nodes_racing_on_one_map_id(pg_url, monkeypatch):
    node_a, node_b = PostgresStorage(pg_url), PostgresStorage(pg_url, pooled=False)
    try:
        tid = node_a.ensure_tenant("t")
        map_id = str(uuid.uuid4())
        inside = threading.Event()
        real = PostgresStorage._insert_blob

        def slow_blob(conn, *args):
            inside.set()  # node A holds its uncommitted row...
            threading.Event().wait(0.5)  # ...while node B tries the same id
            real(conn, *args)

        monkeypatch.setattr(PostgresStorage, "_insert_blob", staticmethod(slow_blob))
        outcomes: dict[str, object] = {}

        def upload(name, node, data):
            try:
                outcomes[name] = node.add_map(tid, map_id, data, "0" * 64, {})
            except MapExistsError as e:
                outcomes[name] = e

        a = threading.Thread(target=upload, args=("a", node_a, b"A" * 5000))
        a.start()
        assert inside.wait(10)
        monkeypatch.setattr(PostgresStorage, "_insert_blob", staticmethod(real))
        upload("b", node_b, b"B" * 5000)  # waits for A's commit, then loses on the primary key
        a.join()
        assert not isinstance(outcomes["a"], MapExistsError) and isinstance(outcomes["b"], MapExistsError)
        assert node_b.read_blob(node_b.get_map(tid, map_id)) == b"A" * 5000
    finally:
        node_a.close()
        node_b.close()


def test_two_servers_on_one_database_one_201_the_rest_409(pg_server, tmp_path, signer):
    url = pg_server.new_database()
    envs = [make_env(tmp_path / name, signer, database_url=url) for name in ("node1", "node2")]
    try:
        data = tiny_map(signer.private_key, seed=3)
        with ThreadPoolExecutor(8) as pool:
            codes = sorted(pool.map(lambda i: envs[i % 2].upload(data).status_code, range(8)))
        assert codes == [201] + [409] * 7
        map_id = envs[0].client.get("/v1/maps", headers=envs[0].h()).json()["maps"][0]["map_id"]
        # node 2 serves the map node 1 (or 2) stored: same registry, same blob
        assert envs[1].client.get(f"/v1/maps/{map_id}", headers=envs[1].h()).status_code == 200
        assert envs[1].client.get("/v1/maps", headers=envs[1].h()).json()["total"] == 1
    finally:
        for e in envs:
            e.close()


def test_schema_version_created_checked_and_newer_refused(pg_server, tmp_path):
    url = pg_server.new_database()  # empty: no template
    nodes = []
    with ThreadPoolExecutor(3) as pool:  # nodes starting together on an empty database
        nodes = list(pool.map(lambda _: PostgresStorage(url, pooled=False), range(3)))
    assert all(n.schema_version() == SCHEMA_VERSION == 1 for n in nodes) and all(n.check() for n in nodes)
    assert _count(url, "schema_version") == 1
    with psycopg.connect(url) as conn:
        conn.execute("INSERT INTO schema_version VALUES (%s, 'future')", (SCHEMA_VERSION + 1,))
    assert not nodes[0].check()  # a running node notices (readiness)
    with pytest.raises(SchemaVersionError, match="schema version 2"):
        PostgresStorage(url)
    out = _cli("keys", "create", "--tenant", "a", "--scopes", "maps:read", url=url, data_dir=tmp_path / "d")
    assert out.returncode == 2 and out.stderr.startswith("error: database 127.0.0.1:") and "Traceback" not in out.stderr
    # tables made by hand (or another program) without a version row are refused too
    url2 = pg_server.new_database()
    with psycopg.connect(url2) as conn:
        conn.execute("CREATE TABLE tenants (id int)")
    with pytest.raises(SchemaVersionError, match="no schema version 1"):
        PostgresStorage(url2)


def test_a_role_without_create_runs_an_up_to_date_schema(pg_server, pg_url):
    """Nodes may run with a role that can read and write the tables but not create any."""
    db = pg_url.rsplit("/", 1)[1]
    role = "app_" + db
    pg_server.admin(f"CREATE ROLE {role} LOGIN")
    with psycopg.connect(pg_url, autocommit=True) as conn:
        conn.execute(f"GRANT SELECT, INSERT, UPDATE, DELETE ON ALL TABLES IN SCHEMA public TO {role}".encode())
        conn.execute(f"GRANT USAGE ON ALL SEQUENCES IN SCHEMA public TO {role}".encode())
    app = PostgresStorage(pg_url.replace("postgres@", f"{role}@"), pooled=False)
    assert app.check() and app.ensure_tenant("t") == app.ensure_tenant("t")
    # on an empty database the same role cannot create the schema: one line, no traceback
    empty = pg_server.new_database()
    with pytest.raises(StorageError, match="cannot create or check the schema.*permission denied"):
        PostgresStorage(empty.replace("postgres@", f"{role}@"), pooled=False)


def test_sqlite_schema_version(tmp_path):
    st = Storage(tmp_path / "d")
    import sqlite3

    with sqlite3.connect(st.db_path) as db:
        assert db.execute("PRAGMA user_version").fetchone()[0] == 1
        db.execute("PRAGMA user_version=7")
    with pytest.raises(SchemaVersionError, match="schema version 7"):
        Storage(tmp_path / "d")


def test_trusted_keys_are_shared_by_every_node(pg_url, tmp_path, signer, other_signer):
    node_a, node_b = PostgresStorage(pg_url), PostgresStorage(pg_url)
    try:
        assert node_b.trusted_keys() == {}
        pem = other_signer.pub_path.read_bytes()
        kid = node_a.add_trusted_key(pem)
        assert node_a.add_trusted_key(pem) == kid  # idempotent
        assert list(node_b.trusted_keys()) == [kid]
        with psycopg.connect(pg_url) as conn:
            row = conn.execute("SELECT pem FROM trusted_signers").fetchone()
        assert row is not None and bytes(row[0]) == pem  # byte for byte
        with pytest.raises(KeyFileError):
            node_a.add_trusted_key(b"-----BEGIN PUBLIC KEY-----\nnope\n-----END PUBLIC KEY-----\n")
    finally:
        node_a.close()
        node_b.close()
    # a server on node B accepts maps signed by a key trusted on node A, without a restart
    env = make_env(tmp_path, signer, database_url=pg_url)
    try:
        assert env.upload(tiny_map(other_signer.private_key, seed=5)).status_code == 201
        assert not (env.settings.trusted_dir).exists()  # nothing in a folder: the database holds them
    finally:
        env.close()


def test_cli_against_the_database_url(pg_server, tmp_path, signer):
    url = pg_server.new_database()
    d = tmp_path / "unused-data-dir"
    out = _cli("keys", "create", "--tenant", "acme", "--scopes", "maps:write,maps:read", url=url, data_dir=d)
    assert out.returncode == 0, out.stderr
    key = out.stdout.strip()
    trust = _cli("trust", "add", str(signer.pub_path), url=url, data_dir=d)
    assert trust.returncode == 0 and "trusted_signers" in trust.stdout, trust.stderr
    assert not d.exists()  # every command used the database, none the data dir
    app = create_app(Settings(data_dir=d, device="cpu", database_url=url))
    from fastapi.testclient import TestClient

    with TestClient(app) as client:
        h = {"Authorization": f"Bearer {key}"}
        r = client.post(
            "/v1/maps", content=tiny_map(signer.private_key), headers={**h, "Content-Type": "application/octet-stream"}
        )
        assert r.status_code == 201, r.text
        assert _cli("keys", "revoke", key, url=url, data_dir=d).returncode == 0
        assert client.get("/v1/maps", headers=h).status_code == 401
    app.state.services.storage.close()


def test_bad_database_settings_are_one_line_errors(tmp_path, pg_server):
    out = _cli("keys", "create", "--tenant", "a", "--scopes", "maps:read", url="mysql://x", data_dir=tmp_path)
    assert out.returncode == 2 and out.stderr.startswith("error: invalid setting ACESLAM_DATABASE_URL")
    closed = f"postgresql://postgres@127.0.0.1:{pg_server.port + 1}/nope"  # nothing listens there
    with pytest.raises(StorageUnavailableError, match="cannot reach PostgreSQL at 127.0.0.1"):
        PostgresStorage(closed, connect_timeout_s=2)
    with pytest.raises(StorageError, match="ACESLAM_TRUSTED_KEYS"):
        open_storage(Settings(data_dir=tmp_path, database_url=pg_server.url(), trusted_keys=tmp_path))


def test_database_gone_is_503_not_500(pg_server, tmp_path, signer):
    url = pg_server.new_database()
    env = make_env(tmp_path, signer, database_url=url, database_timeout_s=1.0)
    try:
        pg_server.admin(f"DROP DATABASE {url.rsplit('/', 1)[1]} WITH (FORCE)")
        r = env.client.get("/v1/maps", headers=env.h())
        assert r.status_code == 503 and r.json()["code"] == "storage_unavailable" and "Traceback" not in r.text
        ready = env.client.get("/v1/ready")
        assert ready.status_code == 503 and ready.json()["checks"]["storage"] is False
    finally:
        env.close()


@pytest.mark.slow
def test_sigkill_mid_upload_loses_no_acknowledged_map(tmp_path, signer, backend):
    """A real server SIGKILLed while uploads are in flight: after restart every 201 is served and
    no half map is visible (listing, GET, localize and re-upload agree)."""
    upload_crash = _load_upload_crash()
    maps = upload_crash.make_maps(7, signer.private_key, seed=11)
    r = upload_crash.crash_round(
        "postgres" if backend else "sqlite", tmp_path, backend, maps, signer.pub_path.read_bytes(), kill_after_acks=3
    )
    assert r.acknowledged >= 3 and r.in_flight_at_kill >= 1, r
    assert r.acknowledged_lost == 0 and r.half_maps_visible == 0, r.problems


def test_session_signing_key_is_trusted_through_the_storage(tmp_path, signer, backend):
    """The server's own session key is trusted where every node looks: the folder or the database."""
    from aceslam.artifact import key_id

    env = make_env(tmp_path, signer, database_url=backend)
    try:
        manager = env.client.app.state.sessions
        kid = key_id(manager.signing_key())
        assert kid in env.storage.trusted_keys()
        assert (env.settings.trusted_dir / f"{kid}.pub").exists() == (backend is None)
    finally:
        env.close()
