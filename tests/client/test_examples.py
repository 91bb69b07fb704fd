"""The examples run as written (subprocesses, small synthetic sequences)."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
from client_helpers import EXAMPLES

pytestmark = pytest.mark.slow


def _run(name: str, *args: str, timeout: float = 240) -> str:
    r = subprocess.run([sys.executable, str(EXAMPLES / name), *args], capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{name} failed:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    return r.stdout


def test_quickstart(tmp_path):
    out = _run("quickstart.py", "--frames", "30", "--width", "160", "--out", str(tmp_path))
    assert (tmp_path / "map.acemap").is_file() and "relocalized" in out


def test_build_map_from_tum(tmp_path):
    out = _run("build_map_from_tum.py", "--frames", "30", "--width", "160", "--out", str(tmp_path / "m.acemap"))
    assert (tmp_path / "m.acemap").stat().st_size > 1000 and "keyframe ATE" in out


def test_upload_and_query_with_its_own_server():
    out = _run("upload_and_query.py", "--frames", "30", "--width", "160", "--queries", "3")
    assert out.count("success True") + out.count("success False") == 4 and "uploaded" in out


def test_stream_session(live):
    out = _run("stream_session.py", "--frames", "30", "--width", "160", "--server", live.url, "--api-key", live.keys["all"])
    assert re.search(r"keyframe ATE vs ground truth: \d+\.\d+ m", out) and "registered:" in out


def test_ar_app_loop(live):
    out = _run("ar_app_loop.py", "--frames", "45", "--width", "160", "--reloc-every", "10",
               "--server", live.url, "--api-key", live.keys["all"])
    assert "anchor drift without relocalization" in out and "anchor drift with relocalization" in out
