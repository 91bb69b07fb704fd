"""Registry and blob folder: crash leftovers are cleaned at startup, keys are stored hashed, the CLI."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
import uuid

import pytest

from aceslam_server.auth import create_key, hash_key, parse_scopes
from aceslam_server.storage import Storage
from server_helpers import tiny_map


def test_wal_mode_and_startup_recovery(tmp_path):
    st = Storage(tmp_path / "d")
    with sqlite3.connect(st.db_path) as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    tid = st.ensure_tenant("t")
    kept_id = str(uuid.uuid4())
    st.add_map(tid, kept_id, b"blob-bytes", "0" * 64, {"x": 1})
    # what a crash can leave: a temp file mid-write, a renamed blob whose row was never committed
    tmp = st.maps_dir / str(tid) / ".upload-deadbeef.tmp"
    tmp.write_bytes(b"half")
    orphan = st.blob_path(tid, str(uuid.uuid4()))
    orphan.write_bytes(b"no row")
    removed = Storage(tmp_path / "d").recover()
    assert removed == {"temp_files": 1, "orphan_blobs": 1}
    assert not tmp.exists() and not orphan.exists()
    assert st.read_blob(st.get_map(tid, kept_id)) == b"blob-bytes"
    assert [r.map_id for r in st.list_maps(tid, 10, 0)[0]] == [kept_id]


def test_failed_registration_removes_its_blob(tmp_path, monkeypatch):
    st = Storage(tmp_path / "d")
    tid = st.ensure_tenant("t")
    map_id = str(uuid.uuid4())

    def broken_connect():
        raise sqlite3.OperationalError("disk I/O error")

    real = st._connect
    calls = {"n": 0}

    def flaky():
        calls["n"] += 1
        if calls["n"] == 2:  # 1st: the existence check, 2nd: the INSERT
            broken_connect()
        return real()

    monkeypatch.setattr(st, "_connect", flaky)
    with pytest.raises(sqlite3.OperationalError):
        st.add_map(tid, map_id, b"data", "0" * 64, {})
    assert not st.blob_path(tid, map_id).exists()
    assert not list(st.maps_dir.rglob("*.tmp"))


def test_keys_are_stored_hashed_with_scopes(tmp_path):
    st = Storage(tmp_path / "d")
    key = create_key(st, "acme", frozenset({"localize"}))
    raw = b"".join(p.read_bytes() for p in (tmp_path / "d").glob("registry.sqlite3*"))
    assert key.encode() not in raw and hash_key(key).encode() in raw
    rec = st.lookup_key(hash_key(key))
    assert rec.tenant == "acme" and rec.scopes == {"localize"}
    assert st.lookup_key(hash_key(key + "x")) is None
    assert st.revoke_key(key[:10]) == 1 and st.lookup_key(hash_key(key)) is None
    with pytest.raises(ValueError):
        parse_scopes("maps:read,admin")


def test_cli_keys_and_trust(tmp_path, signer):
    exe = [sys.executable, "-m", "aceslam_server.cli"]
    d = str(tmp_path / "d")
    out = subprocess.run(
        exe + ["keys", "create", "--tenant", "acme", "--scopes", "maps:read", "--data-dir", d], capture_output=True, text=True
    )
    assert out.returncode == 0 and out.stdout.strip().startswith("ak_") and "shown once" in out.stderr
    bad = subprocess.run(
        exe + ["keys", "create", "--tenant", "acme", "--scopes", "root", "--data-dir", d], capture_output=True, text=True
    )
    assert bad.returncode == 2 and bad.stderr.startswith("error:") and "Traceback" not in bad.stderr
    ok = subprocess.run(exe + ["trust", "add", str(signer.pub_path), "--data-dir", d], capture_output=True, text=True)
    assert ok.returncode == 0 and len(list((tmp_path / "d" / "trusted").glob("*.pub"))) == 1
    junk = tmp_path / "junk.pub"
    junk.write_bytes(tiny_map()[:100])
    bad = subprocess.run(exe + ["trust", "add", str(junk), "--data-dir", d], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("error:")


@pytest.mark.parametrize(
    "name, value",
    [
        ("ACESLAM_RANSAC_REFINE_ITERATIONS", "0"),
        ("ACESLAM_RANSAC_RAY_ITERATIONS", "-1"),
        ("ACESLAM_RANSAC_THRESHOLD_M", "abc"),
        ("ACESLAM_SESSION_FINAL_STEPS", "-1"),
        ("ACESLAM_RAY_DIRECT_INGRESS_PORT", "80"),
    ],
)
def test_cli_bad_setting_is_a_one_line_error(tmp_path, name, value):
    env = {**os.environ, name: value}
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "aceslam_server.cli",
            "keys",
            "create",
            "--tenant",
            "a",
            "--scopes",
            "maps:read",
            "--data-dir",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        env=env,
    )
    assert out.returncode == 2 and out.stderr.startswith(f"error: invalid setting {name}") and "Traceback" not in out.stderr
