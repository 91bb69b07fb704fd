"""Per-stage wall-clock accounting (thread-safe), for summaries and the profiler."""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager


class StageTimer:
    """Accumulates calls and milliseconds per named stage."""

    def __init__(self, trace: tuple[str, ...] = ()) -> None:
        self._lock = threading.Lock()
        self.total_ms: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        # stages whose every call is kept as (perf_counter at its end, ms), in order (the
        # profiler's cost-per-cycle check)
        self.traces: dict[str, list[tuple[float, float]]] = {name: [] for name in trace}

    @contextmanager
    def maybe(self: StageTimer | None, name: str) -> Iterator[None]:
        """``timer.stage(name)`` when there is a timer (``StageTimer.maybe(None, ...)`` is a no-op)."""
        if self is None:
            yield
        else:
            with self.stage(name):
                yield

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, (time.perf_counter() - t0) * 1000.0)

    def add(self, name: str, ms: float) -> None:
        with self._lock:
            self.total_ms[name] += ms
            self.calls[name] += 1
            if name in self.traces:
                self.traces[name].append((time.perf_counter(), ms))

    def mean_ms(self, name: str) -> float | None:
        c = self.calls.get(name, 0)
        return self.total_ms[name] / c if c else None

    def summary(self) -> dict[str, dict[str, float]]:
        with self._lock:
            return {
                k: {"calls": self.calls[k], "total_ms": round(v, 3), "ms_per_call": round(v / max(1, self.calls[k]), 3)}
                for k, v in sorted(self.total_ms.items())
            }
