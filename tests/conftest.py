import os

# One intra-op thread for torch in the tests and the processes they start (inherited): beside a
# competing process, two OpenMP threads on a shared core wait on each other (measured: an offline
# SLAM test 65 s with one thread, 214 s with two, next to a 2-thread benchmark). Set it yourself
# to override.
os.environ.setdefault("OMP_NUM_THREADS", "1")

from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(autouse=True)
def _isolated_home(tmp_path_factory, monkeypatch):
    """Per-user signing keys go to a temporary ACESLAM_HOME, never the real home."""
    home = tmp_path_factory.mktemp("aceslam-home")
    monkeypatch.setenv("ACESLAM_HOME", str(home))
    yield


def shared_sequence(name: str) -> Path:
    path = SHARED_DATA / name
    if not path.is_dir():
        pytest.skip(f"{path} not present")
    return path
