"""Event-loop lag monitor: how long the serving loop could not run a ready callback (issue 11).

One task sleeps `period_s` at a time and records how much later than asked it woke up. Anything that blocks the
loop (a parse, a decode, a validation run on it) shows up as lag: `cuae_event_loop_lag_seconds` (histogram) and
`cuae_event_loop_lag_max_seconds` (the worst since start; benchmarks.serve_faults reports it as loop.max_stall_ms).
"""

from __future__ import annotations

import asyncio
import contextlib
import time

from service import metrics


class LoopMonitor:
    def __init__(self, period_s: float = 0.01):
        self.period_s = period_s
        self.max_lag_s = 0.0
        self._task: asyncio.Task | None = None

    def start(self) -> None:
        if self._task is None:
            self._task = asyncio.get_running_loop().create_task(self._run(), name="loop-monitor")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    async def _run(self) -> None:
        while True:
            asked = time.monotonic()
            await asyncio.sleep(self.period_s)
            lag = max(0.0, time.monotonic() - asked - self.period_s)
            metrics.LOOP_LAG_SECONDS.observe(lag)
            if lag > self.max_lag_s:
                self.max_lag_s = lag
                metrics.LOOP_LAG_MAX_SECONDS.set(lag)
