"""The examples run as written (subprocesses, small synthetic sequences).

Work is bounded by frames and map steps (``--frames``, ``--width``, ``--mode offline``,
``--final-steps``), never by the wall clock: the only timeout is a guard against a hang.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import textwrap
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from client_helpers import EXAMPLES, free_port_url, tiny_map

pytestmark = pytest.mark.slow

HANG_GUARD_S = 1800  # a hang, not slowness: a loaded machine may take many minutes
SMALL = ("--frames", "30", "--width", "160")
FAST_MAP = ("--mode", "offline", "--final-steps", "100")  # offline: the same work on any machine


def _run(name: str, *args: str, expect: int = 0, python: str = sys.executable) -> subprocess.CompletedProcess:
    r = subprocess.run([python, str(EXAMPLES / name), *args], capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert r.returncode == expect, f"{name} exited {r.returncode}, expected {expect}:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    return r


def _one_error_line(r: subprocess.CompletedProcess) -> str:
    assert "Traceback" not in r.stderr, r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and r.stderr.rstrip().endswith(errors[0]), r.stderr
    return errors[0]


# ---- the examples as a newcomer runs them -------------------------------------------------------


def test_quickstart(tmp_path):
    r = _run("quickstart.py", *SMALL, *FAST_MAP, "--out", str(tmp_path))
    assert (tmp_path / "map.acemap").is_file() and "relocalized" in r.stdout
    assert "SLAM: 30/30 frames" in r.stderr and "finalize:" in r.stderr  # progress while it works


def test_build_map_from_tum(tmp_path):
    r = _run("build_map_from_tum.py", *SMALL, *FAST_MAP, "--out", str(tmp_path / "m.acemap"))
    assert (tmp_path / "m.acemap").stat().st_size > 1000 and "keyframe ATE" in r.stdout


def test_upload_and_query_with_its_own_server():
    r = _run("upload_and_query.py", *SMALL, *FAST_MAP, "--queries", "3")
    assert r.stdout.count("success True") + r.stdout.count("success False") == 4 and "uploaded" in r.stdout
    assert re.search(r"localized [123]/3 frames", r.stdout)


# A session is real time on the server (a busy server skips frames): half-speed playback gives a
# loaded machine slack; a weak run still prints its lines.
def test_stream_session(live):
    r = _run(
        "stream_session.py",
        "--frames",
        "60",
        "--width",
        "160",
        "--speed",
        "0.5",
        "--server",
        live.url,
        "--api-key",
        live.keys["all"],
    )
    assert re.search(r"keyframe ATE vs ground truth: (\d+\.\d+ m|n/a)", r.stdout) and "registered:" in r.stdout


def test_ar_app_loop(live):
    r = _run(
        "ar_app_loop.py",
        "--frames",
        "45",
        "--width",
        "160",
        "--reloc-every",
        "10",
        "--speed",
        "0.5",
        "--server",
        live.url,
        "--api-key",
        live.keys["all"],
    )
    assert "anchor drift without relocalization" in r.stdout and "anchor drift with relocalization" in r.stdout


# ---- upload_and_query against a map already on the server ------------------------------------------


@dataclass(frozen=True)
class UploadedMap:
    map_id: str
    path: Path  # the signed .acemap that was uploaded
    frames_dir: Path  # its frames in TUM layout


@pytest.fixture(scope="module")
def frames_dir(tmp_path_factory) -> Path:
    """30 frames of the demo room at 160x120, seed 0, in TUM layout (what `aceslam demo` writes, smaller)."""
    from _frames import demo_sequence  # examples/ is on sys.path (client_helpers)
    from aceslam.io.tum import write_tum_sequence

    return write_tum_sequence(demo_sequence(30, 160, 0), tmp_path_factory.mktemp("frames") / "demo-small")


@pytest.fixture(scope="module")
def uploaded_map(live, frames_dir, tmp_path_factory) -> UploadedMap:
    """A trained map of ``frames_dir`` (offline, 100 final steps), signed by the live server's
    trusted signer and uploaded."""
    from aceslam.artifact.maps import write_map_file
    from aceslam.config import SlamConfig
    from aceslam.io.tum import TumSequence
    from aceslam.slam.runner import run_slam
    from aceslam_client import Client

    config = SlamConfig(mode="offline", seed=0).with_overrides(finalize={"steps": 100})
    run = run_slam(TumSequence(frames_dir), config)
    path = tmp_path_factory.mktemp("uploaded") / "map.acemap"
    write_map_file(run, path, live.signing_key)
    with Client(live.url, live.keys["all"]) as client:
        return UploadedMap(client.upload_map(path).map_id, path, frames_dir)


def _map_id_args(live, uploaded_map) -> list[str]:
    """Query 3 frames of the uploaded map's folder by map id on the live server."""
    return ["--server", live.url, "--api-key", live.keys["all"], "--map-id", uploaded_map.map_id,
            "--frames-dir", str(uploaded_map.frames_dir), "--queries", "3"]  # fmt: skip


def test_upload_and_query_takes_a_map_id_and_a_frames_dir(live, uploaded_map):
    r = _run("upload_and_query.py", *_map_id_args(live, uploaded_map))
    assert "uploaded" not in r.stdout and re.search(r"localized [123]/3 frames", r.stdout)


def test_upload_and_query_uses_the_map_when_the_server_has_it(live, uploaded_map):
    r = _run(
        "upload_and_query.py",
        "--server",
        live.url,
        "--api-key",
        live.keys["all"],
        "--map",
        str(uploaded_map.path),
        "--frames-dir",
        str(uploaded_map.frames_dir),
        "--queries",
        "2",
    )
    assert f"map {uploaded_map.map_id} is already on the server: using it" in r.stdout
    assert re.search(r"localized [12]/2 frames", r.stdout)


def test_upload_and_query_exits_1_when_every_query_fails(live, frames_dir):
    from aceslam_client import Client

    with Client(live.url, live.keys["all"]) as client:
        untrained = client.upload_map(tiny_map(live.signing_key, seed=7)).map_id  # a random head: no pose anywhere
    r = _run(
        "upload_and_query.py",
        "--server",
        live.url,
        "--api-key",
        live.keys["all"],
        "--map-id",
        untrained,
        "--frames-dir",
        str(frames_dir),
        "--queries",
        "2",
        expect=1,
    )
    assert _one_error_line(r).startswith("error: all 2 queries failed") and r.stdout.count("success False") == 2


@pytest.mark.parametrize("problem", ["missing map", "bad key", "no server"])
def test_upload_and_query_fails_in_one_line(live, frames_dir, problem):
    server, key, map_id = live.url, live.keys["all"], str(uuid.uuid4())
    if problem == "bad key":
        key = "not-a-key"
    if problem == "no server":
        server = free_port_url()
    r = _run(
        "upload_and_query.py", "--server", server, "--api-key", key, "--map-id", map_id, "--frames-dir", str(frames_dir), expect=1
    )
    line = _one_error_line(r)
    assert {"missing map": "no such map", "bad key": "refused the API key", "no server": "cannot reach the server"}[
        problem
    ] in line


def test_upload_and_query_in_a_venv_with_only_the_client(client_only_venv, live, uploaded_map):
    """The client distribution alone (no torch, no SDK) runs the example against a server."""
    python = client_only_venv
    r = _run("upload_and_query.py", *_map_id_args(live, uploaded_map), python=str(python))
    assert re.search(r"localized [123]/3 frames", r.stdout) and "RGB-only query" in r.stdout
    no_sdk = subprocess.run([str(python), "-c", "import aceslam"], capture_output=True, text=True)
    assert no_sdk.returncode != 0  # the example really ran without the SDK


# ---- the numpy-only frame reader and the demo defaults ----------------------------------------------


def _same_camera(ours, K) -> bool:
    return (ours.fx, ours.fy, ours.cx, ours.cy, tuple(ours.dist)) == (K.fx, K.fy, K.cx, K.cy, tuple(K.dist))


def test_frames_dir_reader_matches_the_sdk(frames_dir, tmp_path):
    import shutil

    from _frames import TumFrames
    from aceslam.io.tum import TumSequence

    ours, sdk = TumFrames(frames_dir), TumSequence(frames_dir)
    assert len(ours) == len(sdk) and np.allclose(ours.timestamps_F, sdk.timestamps_F)
    assert _same_camera(ours.camera, sdk.intrinsics)
    for i in (0, len(sdk) - 1):
        a, b = ours.frame(i), sdk.frame(i)
        assert np.array_equal(a.rgb_HW3, b.rgb_HW3) and np.array_equal(a.depth_HW, b.depth_HW)
    gt = sdk.ground_truth.world_from_cam_F44
    assert np.allclose(ours.world_from_cam_F44, gt, atol=1e-6)
    distorted = shutil.copytree(frames_dir, tmp_path / "distorted")  # the 12-number camera.txt
    (distorted / "camera.txt").write_text("160 120 131.25 131.25 80 60 0.1 -0.2 0.001 0.002 0.05 5000\n")
    assert _same_camera(TumFrames(distorted).camera, TumSequence(distorted).intrinsics)


def test_the_examples_default_to_the_demo_scene():
    from _frames import DEMO_FRAMES, DEMO_FRAMES_DIR, DEMO_SEED, DEMO_WIDTH, demo_sequence
    from aceslam.cli.app import build_parser
    from aceslam.io.synthetic import SyntheticSequence, preset

    demo = build_parser().parse_args(["demo"])
    cli_scene = preset(demo.scene, seed=demo.seed)  # what `aceslam demo` renders
    assert demo_sequence(DEMO_FRAMES, DEMO_WIDTH, DEMO_SEED).config == cli_scene
    assert SyntheticSequence(cli_scene).name == DEMO_FRAMES_DIR


# ---- child servers die with their parent ----------------------------------------------------------


def _gone(pid: int) -> bool:
    """Whether ``pid`` has exited (a zombie not reaped yet counts as gone)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return True
    return state in ("Z", "X")


_PARENTS = {
    "examples/_common.local_server": """
        from _common import local_server
        running = local_server(Path(sys.argv[1]))  # held: a collected generator would stop the server
        pid = running.__enter__().pid
    """,
    "tests/server/server_helpers.start_server": """
        from server_helpers import start_server
        pid = start_server(Path(sys.argv[1]), Path(sys.argv[1]) / "server.log").proc.pid
    """,
}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal is Linux's")
@pytest.mark.parametrize("launcher", sorted(_PARENTS))
def test_a_server_dies_with_its_killed_parent(tmp_path, launcher):
    code = (
        "import sys, time\nfrom pathlib import Path\n"
        + textwrap.dedent(_PARENTS[launcher])
        + "print(pid, flush=True)\ntime.sleep(3600)\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(EXAMPLES), str(EXAMPLES.parent / "tests" / "server")])}
    parent = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE, text=True, env=env)
    pid = None
    try:
        line = parent.stdout.readline()  # once the server answers
        assert line.strip().isdigit(), f"the parent did not start a server: {line!r}"
        pid = int(line)
        assert not _gone(pid)
        parent.kill()  # SIGKILL: no finally, no atexit runs in the parent
        parent.wait()
        for _ in range(600):  # polls, not a deadline: the server shuts down on its SIGTERM
            if _gone(pid):
                break
            time.sleep(0.1)
        assert _gone(pid), f"server {pid} outlived its killed parent"
    finally:
        if parent.poll() is None:
            parent.kill()
        if pid is not None and not _gone(pid):
            os.kill(pid, signal.SIGKILL)


def test_a_server_that_exits_before_answering_is_one_error_line(tmp_path):
    from _common import ExampleError, wait_healthy

    log = tmp_path / "server.log"
    log.write_text("starting\nerror: invalid setting ACESLAM_PORT\n")
    proc = subprocess.Popen([sys.executable, "-c", "raise SystemExit(2)"])
    proc.wait()
    with pytest.raises(ExampleError, match=r"exited \(2\): error: invalid setting ACESLAM_PORT \(log: .*server.log\)"):
        wait_healthy(free_port_url(), proc, timeout_s=60, log_path=log)
    with pytest.raises(ExampleError, match="did not answer within 0 s"):  # nothing listens there
        wait_healthy(free_port_url(), None, timeout_s=0.3)
