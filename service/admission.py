"""Front-door admission: a bound on the requests in flight before any parsing, and early refusal of work whose
deadline cannot be met (issue 11).

Under overload the costly part is not the model's queue but what comes before it: receiving, parsing and converting
requests. `Admission.enter()` is the first thing a handler does (gRPC and REST share one instance per process):
beyond `max_inflight` requests it raises Overloaded (RESOURCE_EXHAUSTED / 429) at once, counted, before a byte is
parsed. The batcher's `estimated_finish_s` then refuses a request whose deadline lies before the time its forward
would end (DeadlineUnmeetable: DEADLINE_EXCEEDED / 504, counted as dropped "deadline_unmeetable"), instead of
letting it queue, time out and waste a slot. `wait_idle` is what the drain waits on.
"""

from __future__ import annotations

import asyncio

from service import metrics
from service.errors import Overloaded


class Admission:
    """Counts the requests in flight of one process; refuses beyond `max_inflight`."""

    def __init__(self, max_inflight: int):
        if max_inflight < 1:
            raise ValueError(f"max_inflight must be >= 1, got {max_inflight}")
        self.max_inflight = max_inflight
        self.inflight = 0
        self._idle = asyncio.Event()
        self._idle.set()

    def enter(self, transport: str) -> None:
        """Take a slot or raise Overloaded (counted as rejected `inflight_full`)."""
        if self.inflight >= self.max_inflight:
            metrics.REJECTED_TOTAL.labels(transport, "inflight_full").inc()
            raise Overloaded(f"{self.inflight} requests in flight, the limit is {self.max_inflight}; retry later "
                             "or elsewhere")
        self.inflight += 1
        self._idle.clear()

    def leave(self) -> None:
        self.inflight -= 1
        if self.inflight <= 0:
            self.inflight = 0
            self._idle.set()

    async def wait_idle(self, timeout_s: float, quiet_s: float = 0.0) -> bool:
        """True once no request has been in flight for `quiet_s` on end (False when `timeout_s` passed first).

        The drain passes a quiet window: an RPC the transport accepted just before its listener closed reaches
        `enter` a few milliseconds later (longer on a busy loop), and must not be cancelled as if it never came.
        """
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            try:
                await asyncio.wait_for(self._idle.wait(), max(0.0, deadline - loop.time()))
            except TimeoutError:
                return False
            quiet_until = min(deadline, loop.time() + quiet_s)
            while self.inflight == 0 and loop.time() < quiet_until:
                await asyncio.sleep(min(0.01, quiet_until - loop.time()))
            if self.inflight == 0:
                return True
