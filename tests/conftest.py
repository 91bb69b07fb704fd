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
