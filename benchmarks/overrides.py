"""``--set SECTION.FIELD=VALUE`` config overrides shared by the benchmarks."""

from __future__ import annotations

import json


def parse_overrides(items: list[str]) -> dict:
    """``["head.grid=24", "finalize.steps=8000"]`` → ``{"head": {"grid": 24}, "finalize": {"steps": 8000}}``."""
    out: dict = {}
    for item in items:
        key, _, value = item.partition("=")
        section, _, field = key.partition(".")
        if not field or not value:
            raise SystemExit(f"--set wants SECTION.FIELD=VALUE, got {item!r}")
        try:
            parsed = json.loads(value)  # numbers, true / false / null, lists
        except json.JSONDecodeError:
            parsed = value  # a bare word: a string (head.kind=hommlp)
        out.setdefault(section, {})[field] = parsed
    return out
