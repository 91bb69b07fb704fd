"""A throwaway PostgreSQL server for tests and benchmarks: ``initdb`` into a temp dir, ``postgres``
listening on 127.0.0.1 only (a free port; its socket in the temp dir), trust auth, stopped and
deleted by :meth:`PgServer.stop`. As root the server runs as the ``postgres`` user (PostgreSQL
refuses root). The server dies with the process that started it (parent-death signal).

Binaries: ``initdb`` on PATH, else the newest ``/usr/lib/postgresql/*/bin`` (Debian's layout).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import pwd
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

_PR_SET_PDEATHSIG = 1


class PgUnavailable(RuntimeError):
    """No PostgreSQL server binaries (or no user to run them as): the reason, as one line."""


def find_pg_bin() -> Path | None:
    """The folder holding ``initdb`` and ``postgres``, or None."""
    on_path = shutil.which("initdb")
    candidates = [Path(on_path).resolve().parent] if on_path else []
    candidates += sorted(Path("/usr/lib/postgresql").glob("*/bin"), key=lambda p: p.parent.name, reverse=True)
    for c in candidates:
        if (c / "initdb").is_file() and (c / "postgres").is_file():
            return c
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _as_user(uid: int | None, gid: int | None):
    """``preexec_fn``: drop to ``uid``/``gid`` (as root), then die with this process."""
    prctl = ctypes.CDLL(None, use_errno=True).prctl if sys.platform.startswith("linux") else None
    parent = os.getpid()

    def preexec() -> None:
        if gid is not None:
            os.setgroups([])
            os.setgid(gid)
        if uid is not None:
            os.setuid(uid)
        if prctl is not None:  # after setuid: a change of credentials clears the parent-death signal
            prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
            if os.getppid() != parent:
                os._exit(1)

    return preexec


@dataclass
class PgServer:
    """A running throwaway server; :meth:`url` names a database on it."""

    root: Path
    port: int
    proc: subprocess.Popen
    _made: list[str] = field(default_factory=list)

    def url(self, dbname: str = "postgres") -> str:
        return f"postgresql://postgres@127.0.0.1:{self.port}/{dbname}"

    def admin(self, sql: str) -> None:
        import psycopg

        with psycopg.connect(self.url(), autocommit=True) as conn:
            conn.execute(sql.encode())

    def new_database(self, template: str | None = None) -> str:
        """CREATE DATABASE with a fresh name (from ``template`` when given); returns its URL."""
        name = "t_" + uuid.uuid4().hex[:12]
        self.admin(f"CREATE DATABASE {name}" + (f" TEMPLATE {template}" if template else ""))
        self._made.append(name)
        return self.url(name)

    def stop(self) -> None:
        """Fast shutdown (SIGINT), SIGKILL after 20 s, then delete the data dir."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        shutil.rmtree(self.root, ignore_errors=True)


def start_pg(timeout_s: float = 60.0) -> PgServer:
    """initdb + postgres on a free 127.0.0.1 port; raises :class:`PgUnavailable` without binaries."""
    bin_dir = find_pg_bin()
    if bin_dir is None:
        raise PgUnavailable("no PostgreSQL server binaries (initdb, postgres): install Debian's postgresql (.ci/run does)")
    uid = gid = None
    if os.geteuid() == 0:
        try:
            pw = pwd.getpwnam("postgres")
        except KeyError:
            raise PgUnavailable("running as root and there is no 'postgres' user to run the server as") from None
        uid, gid = pw.pw_uid, pw.pw_gid
    root = Path(tempfile.mkdtemp(prefix="aceslam-pg-"))
    data = root / "data"
    if uid is not None:
        os.chown(root, uid, gid if gid is not None else -1)
    log = root / "postgres.log"
    preexec = _as_user(uid, gid)
    init = subprocess.run(
        [
            str(bin_dir / "initdb"),
            "-D",
            str(data),
            "-U",
            "postgres",
            "-A",
            "trust",
            "-E",
            "UTF8",
            "--no-sync",
            "--no-instructions",
        ],
        capture_output=True,
        text=True,
        preexec_fn=preexec,
        cwd=root,
    )
    if init.returncode != 0:
        shutil.rmtree(root, ignore_errors=True)
        raise RuntimeError(f"initdb failed: {init.stderr.strip()[-1000:]}")
    port = _free_port()
    settings = {
        "listen_addresses": "127.0.0.1",
        "port": str(port),
        "unix_socket_directories": str(root),
        "max_connections": "300",
        "fsync": "off",  # a throwaway server: no power-loss durability needed (commits still are atomic)
        "full_page_writes": "off",
        "shared_buffers": "32MB",
        "log_min_messages": "warning",
    }
    args = [str(bin_dir / "postgres"), "-D", str(data)]
    for k, v in settings.items():
        args += ["-c", f"{k}={v}"]
    with open(log, "ab") as out:
        os.chown(log, uid if uid is not None else -1, gid if gid is not None else -1)
        proc = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, preexec_fn=preexec, cwd=root)
    server = PgServer(root, port, proc)
    import psycopg

    deadline = time.monotonic() + timeout_s
    while True:
        if proc.poll() is not None:
            text = log.read_text(errors="replace")[-2000:]
            shutil.rmtree(root, ignore_errors=True)
            raise RuntimeError(f"postgres exited with {proc.returncode}: {text}")
        with contextlib.suppress(psycopg.OperationalError), psycopg.connect(server.url(), connect_timeout=2):
            return server
        if time.monotonic() > deadline:
            server.stop()
            raise RuntimeError(f"postgres did not answer within {timeout_s} s")
        time.sleep(0.1)
