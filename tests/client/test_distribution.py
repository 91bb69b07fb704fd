"""The light client as its own distribution: ``pip install client/`` into a fresh venv gives a
working client (a real round trip to a server) with neither torch nor the SDK importable."""

from __future__ import annotations

import json
import os
import subprocess
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

# run by the fresh venv's python: what imports, where from, and one round trip
PROBE = textwrap.dedent(
    """
    import importlib, json, sys
    out = {}
    for name in ("torch", "aceslam", "aceslam_server"):
        try:
            importlib.import_module(name)
            out[name] = "imported"
        except ModuleNotFoundError:
            out[name] = "ModuleNotFoundError"
    import aceslam_client
    from aceslam_client import Client, CameraModel, poses, protocol
    out["client_file"] = aceslam_client.__file__
    with Client(sys.argv[1], sys.argv[2]) as c:
        out["health"] = c.health().status
        out["maps_total"] = c.list_maps().total
    out["torch_loaded"] = "torch" in sys.modules
    print(json.dumps(out))
    """
)


def _probe(python: Path, url: str, key: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # nothing of the dev tree on the path
    r = subprocess.run([str(python), "-c", PROBE, url, key], capture_output=True, text=True, env=env, cwd=python.parents[2])
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_client_only_venv_talks_to_a_server_without_torch(client_only_venv, live):
    out = _probe(client_only_venv, live.url, live.keys["read"])
    venv = client_only_venv.parents[1]
    assert Path(out["client_file"]).is_relative_to(venv)  # the installed copy, not the checkout
    assert out["torch"] == "ModuleNotFoundError"
    assert out["aceslam"] == "ModuleNotFoundError"
    assert out["aceslam_server"] == "ModuleNotFoundError"
    assert out["health"] == "ok" and out["maps_total"] >= 0
    assert out["torch_loaded"] is False


def test_client_distribution_ships_its_type_marker_and_protocol(client_only_venv):
    code = (
        "import aceslam_client, json, pathlib; p = pathlib.Path(aceslam_client.__file__).parent; "
        "print(json.dumps([(p / 'py.typed').is_file(), sorted(f.name for f in (p / 'protocol').glob('*.py'))]))"
    )
    r = subprocess.run(
        [str(client_only_venv), "-c", code], capture_output=True, text=True, cwd=client_only_venv.parents[2], check=True
    )
    typed, protocol_files = json.loads(r.stdout)
    assert typed is True
    assert {"wire.py", "framing.py", "models.py", "messages.py"} <= set(protocol_files)
