"""Micro-batching of head predictions: concurrent queries on one map share one forward pass.

On CUDA the head's forward pass is a few small matmuls whose cost is dominated by launch
overhead, so running 16 queries' descriptors as one (ΣM, D) batch costs about as much as one query.
A query waits at most ``window_s`` for companions. RANSAC then runs per query (it is already
batched over hypotheses inside :func:`aceslam.reloc.ransac.ransac_pose`). On CPU the forward pass is
a small share of a query's time and batching only adds the wait, so it is off by default there
(``ACESLAM_BATCHING=auto``).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable
from typing import Protocol, TypeVar

import torch

from .compute import LoadedMap, MapKey
from .metrics import Metrics

T = TypeVar("T")


class RunInThread(Protocol):
    """Runs a blocking function in a worker thread and awaits its result."""

    def __call__(self, fn: Callable[[], T], /) -> Awaitable[T]: ...


class HeadBatcher:
    """Collects ``predict`` calls per map for ``window_s`` seconds, then runs them as one batch."""

    def __init__(self, window_s: float, run_in_thread: RunInThread, metrics: Metrics, max_rows: int = 65536) -> None:
        self.window_s = window_s
        self.max_rows = max_rows
        self._run = run_in_thread
        self._metrics = metrics
        self._pending: dict[MapKey, list[tuple[torch.Tensor, asyncio.Future]]] = {}

    async def predict(self, lm: LoadedMap, descriptors_MD: torch.Tensor) -> tuple[torch.Tensor, float]:
        """World points (M, 3) for this query's descriptors, and the batch's forward time in ms."""
        fut: asyncio.Future = asyncio.get_running_loop().create_future()
        batch = self._pending.setdefault(lm.key, [])
        batch.append((descriptors_MD, fut))
        if len(batch) == 1:
            asyncio.get_running_loop().create_task(self._flush_after_window(lm))
        elif sum(len(d) for d, _ in batch) >= self.max_rows:
            self._pending.pop(lm.key, None)
            asyncio.get_running_loop().create_task(self._run_batch(lm, batch))
        return await fut

    async def _flush_after_window(self, lm: LoadedMap) -> None:
        await asyncio.sleep(self.window_s)
        batch = self._pending.pop(lm.key, None)
        if batch:
            await self._run_batch(lm, batch)

    async def _run_batch(self, lm: LoadedMap, batch: list[tuple[torch.Tensor, asyncio.Future]]) -> None:
        sizes = [len(d) for d, _ in batch]
        self._metrics.batch_size.observe(len(batch))

        def forward() -> tuple[torch.Tensor, float]:
            t0 = time.perf_counter()
            world = lm.predict(torch.cat([d for d, _ in batch]))
            if world.is_cuda:
                torch.cuda.synchronize(world.device)
            return world, (time.perf_counter() - t0) * 1000

        try:
            world, ms = await self._run(forward)
        except BaseException as e:  # hand the failure to every waiting query
            for _, fut in batch:
                if not fut.done():
                    fut.set_exception(e)
            return
        for (_, fut), part in zip(batch, torch.split(world, sizes)):
            if not fut.done():
                fut.set_result((part, ms))
