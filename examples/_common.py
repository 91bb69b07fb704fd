"""Shared by the examples: a local server in a subprocess, one-line failures, progress lines.

``local_server()`` starts ``aceslam-server serve`` on 127.0.0.1 (a free port, a temporary data
dir, CPU, one torch thread) and creates an API key with the server CLI, as an operator would.
The server dies with the process that started it, even when that process is killed (Linux
parent-death signal; elsewhere only a normal exit stops it).

``run_example(main)`` turns the failures a user can cause (server unreachable, bad key, map
missing, bad folder) into one ``error:`` line and exit status 1 instead of a traceback.

Only numpy, httpx and the light client are imported here, so the examples that query a server
also run where only the client is installed; the SDK (``aceslam``) is imported where needed.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib.util
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx

ALL_SCOPES = "maps:write,maps:read,localize,sessions"
EXIT_FAILED = 1
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


class ExampleError(Exception):
    """An expected failure, reported as one ``error:`` line (exit status 1)."""


@dataclass(frozen=True)
class LocalServer:
    url: str
    api_key: str
    data_dir: Path
    pid: int | None = None  # the server process when this program started it


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def die_with_parent() -> Callable[[], None] | None:
    """A ``preexec_fn`` for ``subprocess.Popen``: the child gets SIGTERM when this process dies,
    however it dies (SIGKILL included). Linux only (None elsewhere). The signal is tied to the
    thread that starts the child: start servers from a thread that lives as long as they should."""
    if not sys.platform.startswith("linux"):
        return None
    prctl = ctypes.CDLL(None, use_errno=True).prctl  # looked up before the fork
    parent = os.getpid()

    def preexec() -> None:
        prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent:  # the parent died before prctl took effect
            os._exit(1)

    return preexec


def stop_process_group(proc: subprocess.Popen, grace_s: float = 10.0) -> None:
    """SIGTERM the child's process group (started with ``start_new_session=True``), then SIGKILL."""
    if proc.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def _cli(*args: str, env: dict) -> str:
    out = subprocess.run([sys.executable, "-m", "aceslam_server.cli", *args], capture_output=True, text=True, env=env)
    if out.returncode != 0:
        raise ExampleError(f"aceslam-server {args[0]} failed: {(out.stderr.strip().splitlines() or ['?'])[-1]}")
    return out.stdout.strip()


def create_key(data_dir: Path, tenant: str = "demo", scopes: str = ALL_SCOPES) -> str:
    return _cli("keys", "create", "--tenant", tenant, "--scopes", scopes, "--data-dir", str(data_dir), env=dict(os.environ))


def trust(data_dir: Path, pub_path: Path) -> None:
    _cli("trust", "add", str(pub_path), "--data-dir", str(data_dir), env=dict(os.environ))


@contextlib.contextmanager
def local_server(data_dir: Path | None = None, timeout_s: float = 900.0, extra_env: dict | None = None) -> Iterator[LocalServer]:
    """A server subprocess on 127.0.0.1 for the duration of the ``with`` block.

    ``timeout_s`` only guards against a server that never answers (it is generous: a loaded
    machine can take minutes to import torch); a server that exits fails at once.
    """
    if importlib.util.find_spec("aceslam_server") is None:
        raise ExampleError(
            "no --server given and the server (aceslam_server) is not installed here: pass --server URL --api-key KEY"
        )
    with contextlib.ExitStack() as stack:
        if data_dir is None:
            data_dir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="aceslam-example-")))
        env = {
            **os.environ,
            "ACESLAM_DEVICE": "cpu",
            "ACESLAM_TORCH_THREADS": "1",
            "ACESLAM_LOG_LEVEL": "WARNING",
            **(extra_env or {}),
        }
        key = create_key(data_dir)
        port = _free_port()
        url = f"http://127.0.0.1:{port}"
        note(f"starting a local server at {url} (data in {data_dir})")
        with open(data_dir / "server.log", "ab") as log:  # the child keeps its own copy of the descriptor
            proc = subprocess.Popen(
                [sys.executable, "-m", "aceslam_server.cli", "serve", "--port", str(port), "--data-dir", str(data_dir)],
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
                preexec_fn=die_with_parent(),
            )
        try:
            wait_healthy(url, proc, timeout_s, data_dir / "server.log")
            yield LocalServer(url, key, data_dir, proc.pid)
        finally:
            stop_process_group(proc)


def wait_healthy(url: str, proc: subprocess.Popen | None, timeout_s: float, log_path: Path | None = None) -> None:
    """Poll ``GET url/v1/health`` until it answers 200; ``ExampleError`` when ``proc`` (the server,
    if ours) exits first (with the last line of ``log_path``) or ``timeout_s`` passes."""
    where = f" (log: {log_path})" if log_path is not None else ""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            lines = log_path.read_text(errors="replace").strip().splitlines()[-1:] if log_path is not None else []
            raise ExampleError(f"the server exited ({proc.returncode}): {(lines or ['(no output)'])[0]}{where}")
        try:
            if httpx.get(url + "/v1/health", timeout=1.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise ExampleError(f"the server at {url} did not answer within {timeout_s:.0f} s{where}")


@contextlib.contextmanager
def server_or_local(url: str | None, api_key: str | None) -> Iterator[LocalServer]:
    """``--server URL --api-key KEY`` when given, else a local server."""
    if url:
        yield LocalServer(url.rstrip("/"), api_key or os.environ.get("ACESLAM_API_KEY", ""), Path("."))
    else:
        with local_server() as server:
            yield server


def add_server_args(parser) -> None:
    parser.add_argument("--server", metavar="URL", help="server URL (default: start a local one on 127.0.0.1)")
    parser.add_argument("--api-key", metavar="KEY", help="API key for --server (default: $ACESLAM_API_KEY)")


def add_sequence_args(parser, frames: int = 60, width: int = 320, seed: int = 3) -> None:
    parser.add_argument("--frames", type=int, default=frames, metavar="N", help=f"synthetic frames at 30 Hz (default: {frames})")
    parser.add_argument(
        "--width", type=int, default=width, metavar="PX", help=f"image width; height = 3/4 of it (default: {width})"
    )
    parser.add_argument("--seed", type=int, default=seed, metavar="N", help=f"synthetic room and camera path (default: {seed})")


def add_final_steps_arg(parser) -> None:
    parser.add_argument(
        "--final-steps",
        type=int,
        default=None,
        metavar="N",
        help="map steps of the final refit over all keyframes (default: the config's, "
        "finalize.steps; fewer is faster and a little less accurate)",
    )


# ---- reporting ---------------------------------------------------------------------------------


def note(message: str) -> None:
    """A progress line on stderr (stdout keeps the results)."""
    print(message, file=sys.stderr, flush=True)


class Progress:
    """A ``(done, total)`` callback printing a line at every tenth of the work, on stderr."""

    def __init__(self, label: str, unit: str) -> None:
        self.label, self.unit = label, unit
        self.t0 = time.perf_counter()
        self.shown = -1

    def __call__(self, done: int, total: int) -> None:
        tenth = 10 * done // max(total, 1)
        if tenth > self.shown:
            self.shown = tenth
            note(f"  {self.label}: {done}/{total} {self.unit} ({time.perf_counter() - self.t0:.0f} s)")


def _client_error_message(e: Exception) -> str:
    from aceslam_client import errors

    if isinstance(e, errors.TransportError):
        return f"cannot reach the server ({e}): is it running, and is --server right?"
    if isinstance(e, errors.UnauthorizedError):
        return f"the server refused the API key ({e.status} {e.code}): check --api-key or $ACESLAM_API_KEY"
    if isinstance(e, errors.ForbiddenError):
        return f"the API key may not do this ({e.status} {e.code}: {e.detail})"
    if isinstance(e, errors.MapNotFoundError):
        return f"no such map for this API key ({e.status} {e.code}: {e.detail})"
    if isinstance(e, errors.ArtifactRejectedError):
        return (
            f"the server refused the map ({e.code}: {e.detail}); a server accepts maps of the signers it "
            "trusts: aceslam-server trust add SIGNER.pub"
        )
    return str(e)


def _expected_message(e: BaseException) -> str | None:
    """The one-line message of a failure a user can cause, or None for a bug (traceback)."""
    if isinstance(e, ExampleError):
        return str(e)
    client_errors = sys.modules.get("aceslam_client.errors")
    if client_errors is not None and isinstance(e, client_errors.AceSlamClientError):
        return _client_error_message(e)
    sdk_errors = sys.modules.get("aceslam.errors")  # only when the example uses the SDK
    if sdk_errors is not None and isinstance(e, sdk_errors.AceSlamError):
        return str(e)
    return None


def run_example(main: Callable[[], None]) -> None:
    """Run ``main``; expected failures exit 1 with one ``error:`` line, Ctrl-C exits 130."""
    try:
        main()
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
    except Exception as e:
        message = _expected_message(e)
        if message is None:
            raise
        print(f"error: {message}", file=sys.stderr)
        sys.exit(EXIT_FAILED)


# ---- SDK helpers (import the SDK) ----------------------------------------------------------------


def slam_config(mode: str = "realtime", seed: int = 0, final_steps: int | None = None):
    """The SDK's default config for ``mode``, with ``finalize.steps`` replaced when given."""
    from aceslam.config import SlamConfig

    config = SlamConfig(mode=mode, seed=seed)
    if final_steps is not None:
        if final_steps < 0:
            raise ExampleError("--final-steps must be >= 0")
        config = config.with_overrides(finalize={"steps": final_steps})
    return config


def run_slam_with_progress(sequence, config):
    """``run_slam`` with progress lines for the frames and for the final refit."""
    import inspect

    from aceslam.slam.runner import run_slam

    steps = config.finalize.steps
    note(f"running {config.mode} SLAM on {len(sequence)} frames of {sequence.name}, then {steps} final map steps")
    kwargs = {"progress": Progress("SLAM", "frames")}
    if "finalize_progress" in inspect.signature(run_slam).parameters:
        kwargs["finalize_progress"] = Progress("finalize", "map steps")
    elif steps:
        note(f"  finalizing after the last frame: {steps} map steps over all keyframes (no progress shown)")
    t0 = time.perf_counter()
    run = run_slam(sequence, config, **kwargs)
    note(f"  done in {time.perf_counter() - t0:.0f} s")
    return run


FINISH_TIMEOUT_S = 1800.0  # finish = the final refit on the server: minutes on a loaded machine


def add_stream_args(parser) -> None:
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="playback speed of the capture: 1 = real time, 0.5 = half speed, which gives a busy "
        "machine twice the time per frame (default: 1)",
    )


def stream_realtime(session, frames, camera, on_pose=None, speed: float = 1.0) -> None:
    """Send frames at their timestamps by the wall clock, like a live camera (``speed`` < 1 plays
    it slower): a frame whose time has passed while the previous one was being sent is skipped."""
    if speed <= 0:
        raise ExampleError("--speed must be > 0")
    t0 = time.perf_counter()
    stamps = [(f.timestamp - frames[0].timestamp) / speed for f in frames]
    for i, f in enumerate(frames):
        now = time.perf_counter() - t0
        if i + 1 < len(frames) and now > stamps[i + 1]:
            continue  # the camera has already delivered a newer frame
        if stamps[i] > now:
            time.sleep(stamps[i] - now)
        session.send(f.rgb_HW3, f.depth_HW, camera, index=f.index, timestamp=f.timestamp)
        for pose in session.poll():
            if on_pose:
                on_pose(pose)
