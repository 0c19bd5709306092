"""service.admission: the in-flight bound and the drain's idle wait with a quiet window."""

from __future__ import annotations

import asyncio

import pytest

from service.admission import Admission
from service.errors import Overloaded


def test_enter_beyond_the_bound_is_refused_and_leave_frees_a_slot():
    adm = Admission(max_inflight=2)
    adm.enter("grpc")
    adm.enter("grpc")
    with pytest.raises(Overloaded, match="2 requests in flight"):
        adm.enter("grpc")
    adm.leave()
    adm.enter("grpc")
    assert adm.inflight == 2


def test_wait_idle_times_out_while_a_request_is_in_flight():
    async def main():
        adm = Admission(4)
        adm.enter("grpc")
        return await adm.wait_idle(0.05)

    assert asyncio.run(main()) is False


def test_wait_idle_with_a_quiet_window_waits_for_a_request_arriving_inside_it():
    """An RPC accepted as the listener closed reaches enter() a little later: the drain must wait for it too."""

    async def main():
        adm = Admission(4)
        adm.enter("grpc")
        order = []

        async def late_request():
            adm.leave()  # the first request ends: idle for a moment
            await asyncio.sleep(0.02)
            adm.enter("grpc")  # one accepted at the close arrives inside the quiet window
            order.append("entered")
            await asyncio.sleep(0.1)
            order.append("left")
            adm.leave()

        task = asyncio.create_task(late_request())
        drained = await adm.wait_idle(2.0, quiet_s=0.1)
        order.append("drained")
        await task
        return drained, order

    drained, order = asyncio.run(main())
    assert drained is True
    assert order == ["entered", "left", "drained"]


def test_wait_idle_without_quiet_window_returns_at_the_first_idle_moment():
    async def main():
        adm = Admission(4)
        return await adm.wait_idle(0.5)

    assert asyncio.run(main()) is True
