"""Reading an ``.rrd`` back with Rerun's own loader (``rerun.chunk.RrdReader``)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from pathlib import Path

import pytest

Rows = Counter[tuple[str, str]]


def _rrd_rows(path: Path, instances: bool = False) -> Rows:
    """Non-null rows per ``(entity path, component)`` (e.g. ``("/world/online/camera", "Transform3D:translation")``)
    over every chunk of the file's recording, static and temporal; ``instances``: the values in those
    rows instead (e.g. the points of a ``Points3D``)."""
    from rerun.chunk import RrdReader

    rows: Rows = Counter()
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        for name, column in zip(batch.schema.names, batch.columns):
            if ":" in name:  # components are "Archetype:field"; index and control columns are not
                rows[chunk.entity_path, name] += len(column.flatten()) if instances else len(column) - column.null_count
    return rows


@pytest.fixture
def rrd_rows() -> Callable[..., Rows]:
    return _rrd_rows


def entities(rows: Rows, prefix: str, component: str) -> set[str]:
    """Entity paths under ``prefix`` that have ``component``."""
    return {e for (e, c), n in rows.items() if e.startswith(prefix) and c == component and n}


@pytest.fixture
def entities_with() -> Callable[[Rows, str, str], set[str]]:
    return entities
